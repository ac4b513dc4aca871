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
"""

from __future__ import annotations

from typing import Any

from guide.bench.harness import DEPTH_BACKENDS, RunContext, put


def measure(ctx: RunContext, env: Any, n: int) -> None:
    """Fill ``depth_rays_per_s[backend][n]`` for every backend this machine runs (the Warp ones
    need Warp), and, with the Warp reference present, ``depth_speedup_extrusion_vs_warp[n]``,
    ``depth_extrusion_within_1cm_pct[n]`` and ``depth_torch_within_1e4_pct[n]``."""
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
        return
    put(ctx.results, "depth_speedup_extrusion_vs_warp", n, seconds["warp"] / seconds["extrusion"])
    close = (frames["extrusion"] - frames["warp"]).abs() <= 0.01
    put(ctx.results, "depth_extrusion_within_1cm_pct", n, 100.0 * float(close.float().mean()))
    close = (frames["torch"] - frames["warp"]).abs() <= 1e-4
    put(ctx.results, "depth_torch_within_1e4_pct", n, 100.0 * float(close.float().mean()))
