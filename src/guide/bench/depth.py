"""Depth figures: rays/s of both ray casters, their speed ratio and their agreement.

The poses are the ``N`` robots of the bench env where its other figures left them (spawned on
the curriculum tiles and walked a few steps), so each ray sees the scenes training renders. One
call is ``DepthRenderer.render(base_pos_w, base_rot_w, tile_ids)`` of the crop region (no noise,
no preprocessing): ``rays/s = N * rays_per_frame / median call time``. ``warp`` is the general
reference (``wp.mesh_query_ray`` on the merged mesh BVH), ``extrusion`` the fast path for
vertical boxes on a flat floor; ``depth_extrusion_within_1cm_pct`` is the share of pixels of
one render on which the two agree within 1 cm. ``torch`` is the Warp-free backend
(``guide.sensors.torch_renderer``, the CUDA default); ``depth_torch_within_1e4_pct`` its
agreement with the reference within 0.1 mm.

``depth_preprocess_ms`` and ``depth_noise_preprocess_ms`` time what follows a render in the
env: ``preprocess_depth`` of the env's own renderer's N frames, without and with the env's
depth noise (``DepthNoise`` / ``TorchDepthNoise``, per-env streams), per call on all N frames.
"""

from __future__ import annotations

from typing import Any

from guide.bench.harness import DEPTH_BACKENDS, RunContext, put

CASTER_KEYS = ("depth_rays_per_s", "depth_speedup_extrusion_vs_warp",
               "depth_extrusion_within_1cm_pct", "depth_torch_within_1e4_pct")  # fmt: skip
"""The figures comparing the ray casters."""


def measure(ctx: RunContext, env: Any, n: int) -> None:
    """Fill ``depth_rays_per_s[backend][n]`` for every backend this machine runs (the Warp ones
    need Warp), and, with the Warp reference present, ``depth_speedup_extrusion_vs_warp[n]``,
    ``depth_extrusion_within_1cm_pct[n]`` and ``depth_torch_within_1e4_pct[n]``; then the
    preprocessing figures (:func:`pipeline`)."""
    if any(k in ctx.results for k in ("depth_preprocess_ms", "depth_noise_preprocess_ms")):
        pipeline(ctx, env, n)
    if not any(k in ctx.results for k in CASTER_KEYS):
        return
    from guide.sensors.backends import warp_available
    from guide.sensors.torch_renderer import TorchBoxRenderer

    pos = env.base_pos_w.clone()
    rot = env.base_rot_w.clone()
    tiles = env.tile.clone()
    threads = ctx.cfg.depth_threads or None
    seconds: dict[str, float] = {}
    frames = {}
    for backend in DEPTH_BACKENDS:
        if backend == "torch":
            renderer = TorchBoxRenderer(env.cfg.camera, env.world, ctx.device)
        elif warp_available():
            from guide.sensors.renderer import DepthRenderer

            renderer = DepthRenderer(
                env.cfg.camera, env.world, ctx.device, backend=backend, num_threads=threads
            )
            ctx.meta["depth_threads"] = renderer.num_threads
        else:
            continue
        frames[backend] = renderer.render(pos, rot, tiles)
        t = ctx.timing(lambda r=renderer: r.render(pos, rot, tiles)).median_s
        seconds[backend] = t
        put(ctx.results, "depth_rays_per_s", n, n * renderer.rays_per_frame / t, sub=backend)
        del renderer
    if "warp" not in frames:
        _no_warp(ctx, n)
        return
    put(ctx.results, "depth_speedup_extrusion_vs_warp", n, seconds["warp"] / seconds["extrusion"])
    close = (frames["extrusion"] - frames["warp"]).abs() <= 0.01
    put(ctx.results, "depth_extrusion_within_1cm_pct", n, 100.0 * float(close.float().mean()))
    close = (frames["torch"] - frames["warp"]).abs() <= 1e-4
    put(ctx.results, "depth_torch_within_1e4_pct", n, 100.0 * float(close.float().mean()))


def _no_warp(ctx: RunContext, n: int) -> None:
    """None (with a note) for the Warp casters and the figures comparing with the reference."""
    reason = "warp does not import (the torch caster is measured alone)"
    if "depth_rays_per_s" in ctx.results:
        for backend in ("warp", "extrusion"):
            put(ctx.results, "depth_rays_per_s", n, None, sub=backend)
        ctx.notes.append(f"depth_rays_per_s.warp / .extrusion at N={n}: {reason}")
    ctx.skip(CASTER_KEYS[1:], [n], reason)


def pipeline(ctx: RunContext, env: Any, n: int) -> None:
    """Fill ``depth_preprocess_ms[n]`` and ``depth_noise_preprocess_ms[n]`` (None with a note
    where the env renders no depth or has no noise)."""
    from guide.sensors import preprocess_depth

    if env.renderer is None:
        ctx.skip(("depth_preprocess_ms", "depth_noise_preprocess_ms"), [n],
                 "the env renders no depth (render_depth = False)")  # fmt: skip
        return
    frames = env.renderer.render(env.base_pos_w, env.base_rot_w, env.tile)
    cam = env.cfg.camera
    t = ctx.timing(lambda: preprocess_depth(frames, cam)).median_s
    put(ctx.results, "depth_preprocess_ms", n, 1e3 * t)
    if env.depth_noise is None:
        ctx.skip(("depth_noise_preprocess_ms",), [n], "the env has no depth noise")
        return
    t = ctx.timing(lambda: preprocess_depth(frames, cam, env.depth_noise)).median_s
    put(ctx.results, "depth_noise_preprocess_ms", n, 1e3 * t)
