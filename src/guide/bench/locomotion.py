"""``locomotion_substeps_per_s``: the env's locomotion backend alone.

One call is ``env.locomotion.step(cmd, t_ep)`` for all ``N`` envs: 20 sub-steps at 200 Hz with
the collision map of the curriculum world (the surrogate's clearance screening and the
re-simulation of envs touching a wall). Commands are drawn once per call, uniform within half
the Lite3 command range, from a seeded generator. ``sub-steps/s = N * substeps / median time``.
"""

from __future__ import annotations

from typing import Any

import torch

from guide.bench.harness import RunContext, put


def measure(ctx: RunContext, env: Any, n: int) -> None:
    """Fill ``locomotion_substeps_per_s[n]`` (the env's locomotion state advances)."""
    from guide.robot.lite3 import COMMAND_LIMITS

    loco = env.locomotion
    gen = torch.Generator(device="cpu").manual_seed(ctx.cfg.seed + 2)
    limits = 0.5 * torch.tensor(COMMAND_LIMITS)
    t_ep = (env.episode_steps.float() * env.step_dt).to(ctx.device)

    def one() -> None:
        cmd = ((torch.rand(n, 3, generator=gen) * 2 - 1) * limits).to(ctx.device)
        loco.step(cmd, t_ep)

    timing = ctx.timing(one)
    put(ctx.results, "locomotion_substeps_per_s", n, n * loco.substeps / timing.median_s)
