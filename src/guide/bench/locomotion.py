"""``locomotion_substeps_per_s``: the env's locomotion backend alone; ``..._open``: no walls.

One call is ``loco.step(cmd, t_ep)`` for all ``N`` envs: 20 sub-steps at 200 Hz. The main
figure steps the env's own backend with the collision map of the curriculum world (the
surrogate's clearance screening and the re-simulation of envs touching a wall);
``locomotion_substeps_per_s_open`` steps a fresh ``SurrogateLocomotion`` of the same config
without a collision map (an open floor), so the difference is the collision path's cost.
Commands are drawn once per call, uniform within half the Lite3 command range, from a seeded
generator. ``sub-steps/s = N * substeps / median time``.
"""

from __future__ import annotations

from typing import Any

import torch

from guide.bench.harness import RunContext, put


def substeps_per_s(ctx: RunContext, loco: Any, n: int, t_ep: torch.Tensor) -> float:
    """Median sub-steps x envs per second of ``loco.step`` under random commands."""
    from guide.robot.lite3 import COMMAND_LIMITS

    gen = torch.Generator(device="cpu").manual_seed(ctx.cfg.seed + 2)
    limits = 0.5 * torch.tensor(COMMAND_LIMITS)

    def one() -> None:
        cmd = ((torch.rand(n, 3, generator=gen) * 2 - 1) * limits).to(ctx.device)
        loco.step(cmd, t_ep)

    return n * loco.substeps / ctx.timing(one).median_s


def measure(ctx: RunContext, env: Any, n: int) -> None:
    """Fill ``locomotion_substeps_per_s[n]`` (the env's locomotion state advances) and
    ``locomotion_substeps_per_s_open[n]`` (None with a note for a non-surrogate env)."""
    t_ep = (env.episode_steps.float() * env.step_dt).to(ctx.device)
    if "locomotion_substeps_per_s" in ctx.results:
        rate = substeps_per_s(ctx, env.locomotion, n, t_ep)
        put(ctx.results, "locomotion_substeps_per_s", n, rate)
    if "locomotion_substeps_per_s_open" not in ctx.results:
        return
    if env.cfg.locomotion_backend != "surrogate":
        ctx.skip(("locomotion_substeps_per_s_open",), [n],
                 f"the env's locomotion is {env.cfg.locomotion_backend!r}, not the surrogate")  # fmt: skip
        return
    from guide.robot.surrogate import SurrogateLocomotion

    loco = SurrogateLocomotion(env.cfg.locomotion, n, ctx.device, ctx.cfg.seed, collision=None)
    loco.reset(torch.arange(n, device=ctx.device), torch.zeros(n, 3, device=ctx.device))
    rate = substeps_per_s(ctx, loco, n, t_ep)
    put(ctx.results, "locomotion_substeps_per_s_open", n, rate)
