"""``env_steps_per_s``: NavEnv policy steps per second, depth included.

One call of the measured function is ``env.step(action)`` on all ``N`` envs with random raw
twists (its own seeded generator): locomotion (20 sub-steps), rewards, terminations, the resets
of the envs that finished, depth rendering + noise + preprocessing and the observation histories.
The figure is ``N / median step time``. ``env_steps_per_s_warp_depth`` is the same with the
Warp mesh caster (the general reference) in place of the env's own depth backend: the env-level
"before" of the extrusion fast path. The env is the bench preset's (``TrainConfig.env``),
built once per size and shared with the depth, locomotion and train figures.
"""

from __future__ import annotations

from typing import Any

import torch

from guide.bench.harness import RunContext, put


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
    """Fill ``env_steps_per_s[n]`` and ``env_steps_per_s_warp_depth[n]`` (the same env with
    its depth renderer swapped for the Warp mesh reference for the time of the measurement)."""
    draw = random_actions(n, ctx.device, ctx.cfg.seed + 1)
    if "env_steps_per_s" in ctx.results:
        timing = ctx.timing(lambda: env.step(draw()))
        put(ctx.results, "env_steps_per_s", n, n / timing.median_s)
    from guide.sensors.backends import warp_available

    if "env_steps_per_s_warp_depth" in ctx.results and warp_available():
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
