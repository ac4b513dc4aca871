"""``env_steps_per_s`` and the env-step breakdown: NavEnv policy steps, depth included.

One call of the measured function is ``env.step(action)`` on all ``N`` envs with random raw
twists (its own seeded generator): locomotion (20 sub-steps), rewards, terminations, the resets
of the envs that finished, depth rendering + noise + preprocessing and the observation histories.
The figure is ``N / median step time``. ``env_steps_per_s_warp_depth`` is the same with the
Warp mesh caster (the general reference) in place of the env's own depth backend: the env-level
"before" of the extrusion fast path. The env is the bench preset's (``TrainConfig.env``),
built once per size and shared with the depth, locomotion and train figures.

The breakdown (``env_locomotion_ms``, ``env_depth_ms``, ``env_resets_ms``, ``env_rest_ms``,
``env_resets_per_step``) times the same steps in one more loop, with the env's
``locomotion.step``, ``observer.render`` (render + noise + preprocessing) and ``_reset_envs``
wrapped by clocks (the device is synchronised around each); every part is its mean per policy
step of all N envs over the loop's timed calls (warm-up excluded), ``rest`` the step time
minus the parts.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import torch

from guide.bench.harness import RunContext, device_sync, put

BREAKDOWN = ("env_locomotion_ms", "env_depth_ms", "env_resets_ms", "env_rest_ms",
             "env_resets_per_step")  # fmt: skip
"""The breakdown figures (measured together)."""


def build_env(ctx: RunContext, n: int) -> Any:
    """The preset's ``NavEnv`` with ``n`` envs on the run's device (reset); records its
    observation shapes and reward groups in ``ctx``."""
    from guide.envs import make_env

    env = make_env(ctx.train_cfg.env, num_envs=n, seed=ctx.cfg.seed, device=str(ctx.device))
    if ctx.obs_shapes is None:
        ctx.obs_shapes = {k: tuple(int(x) for x in v) for k, v in env.obs_shapes.items()}
        ctx.reward_groups = tuple(env.reward_groups)
    return env


def random_actions(n: int, device: torch.device, seed: int) -> Any:
    """A function returning fresh ``(n, 3)`` raw twists ~ N(0, 0.5^2) [m/s, m/s, rad/s] from a
    generator of its own (so the figure does not depend on the global RNG)."""
    gen = torch.Generator(device="cpu").manual_seed(seed)

    def draw() -> torch.Tensor:
        return (0.5 * torch.randn(n, 3, generator=gen)).to(device)

    return draw


def measure(ctx: RunContext, env: Any, n: int) -> None:
    """Fill ``env_steps_per_s[n]``, ``env_steps_per_s_warp_depth[n]`` (the same env with
    its depth renderer swapped for the Warp mesh reference for the time of the measurement)
    and the breakdown figures at ``n``."""
    _throughput(ctx, env, n)
    if any(k in ctx.results for k in BREAKDOWN):
        breakdown(ctx, env, n)


def _throughput(ctx: RunContext, env: Any, n: int) -> None:
    draw = random_actions(n, ctx.device, ctx.cfg.seed + 1)
    if "env_steps_per_s" in ctx.results:
        timing = ctx.timing(lambda: env.step(draw()))
        put(ctx.results, "env_steps_per_s", n, n / timing.median_s)
    from guide.sensors.backends import warp_available

    if "env_steps_per_s_warp_depth" not in ctx.results:
        return
    if not warp_available():
        ctx.skip(("env_steps_per_s_warp_depth",), [n], "warp does not import")
        return
    from guide.sensors.renderer import DepthRenderer

    own = env.renderer
    env.renderer = DepthRenderer(
        env.cfg.camera, env.world, ctx.device, backend="warp",
        num_threads=ctx.cfg.depth_threads or None,
    )  # fmt: skip
    try:
        timing = ctx.timing(lambda: env.step(draw()))
    finally:
        env.renderer = own
    put(ctx.results, "env_steps_per_s_warp_depth", n, n / timing.median_s)


@contextlib.contextmanager
def stage_clock(
    stages: Mapping[str, tuple[Any, str]], sync: Callable[[], None]
) -> Iterator[dict[str, float]]:
    """Wrap the method ``getattr(obj, name)`` of each stage so that its wall time (the device
    synchronised before and after) adds to ``seconds[stage]``; yields ``seconds`` and puts the
    methods back on exit."""
    seconds = dict.fromkeys(stages, 0.0)
    saved = []
    for stage, (obj, name) in stages.items():
        saved.append((obj, name, vars(obj).get(name)))
        fn = getattr(obj, name)

        def timed(*args: Any, _fn: Any = fn, _stage: str = stage, **kwargs: Any) -> Any:
            sync()
            t0 = time.perf_counter()
            out = _fn(*args, **kwargs)
            sync()
            seconds[_stage] += time.perf_counter() - t0
            return out

        setattr(obj, name, timed)
    try:
        yield seconds
    finally:
        for obj, name, own in reversed(saved):
            if own is None:
                delattr(obj, name)  # the class's method shows again
            else:
                setattr(obj, name, own)


def breakdown(ctx: RunContext, env: Any, n: int) -> None:
    """Fill the :data:`BREAKDOWN` figures at ``n`` (see the module docstring)."""
    draw = random_actions(n, ctx.device, ctx.cfg.seed + 8)
    sync = device_sync(ctx.device)
    for _ in range(ctx.cfg.warmup):
        env.step(draw())
    total = [0.0]
    resets = torch.zeros((), dtype=torch.long, device=ctx.device)
    stages = {
        "env_locomotion_ms": (env.locomotion, "step"),
        "env_depth_ms": (env.observer, "render"),
        "env_resets_ms": (env, "_reset_envs"),
    }
    with stage_clock(stages, sync) as seconds:

        def one() -> None:
            nonlocal resets
            action = draw()
            sync()
            t0 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            sync()
            total[0] += time.perf_counter() - t0
            resets = resets + (terminated | truncated).sum()

        calls = ctx.timing(one, warmup=0).calls
    for key, s in seconds.items():
        put(ctx.results, key, n, 1e3 * s / calls)
    put(ctx.results, "env_rest_ms", n, 1e3 * (total[0] - sum(seconds.values())) / calls)
    put(ctx.results, "env_resets_per_step", n, int(resets) / calls)
