"""``actor_ms_per_step``: one ``GuideActorCritic.act`` per policy step, inference mode.

The model is the bench preset's network and variant (``guide.workflows.factory.build_model``)
in eval mode; its inputs are random observations of the env's shapes. The recurrent state comes
from one earlier ``act`` call, so the depth feature cache is warm and only the newest frame is
encoded, as in a rollout. Batch 1 is the robot's case; 2048 a GPU-scale rollout.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from guide.bench.harness import RunContext, put


def synthetic_obs(
    shapes: Mapping[str, tuple[int, ...]],
    lead: tuple[int, ...],
    device: torch.device,
    gen: torch.Generator,
) -> dict[str, torch.Tensor]:
    """Random observations ``{key: (*lead, *shape)}`` in the env's ranges: depth uniform in
    [-0.5, 0.5], critic maps 0/1, everything else N(0, 0.5^2)."""
    out = {}
    for k, s in shapes.items():
        if k == "depth":
            x = torch.rand(*lead, *s, generator=gen) - 0.5
        elif k == "critic_maps":
            x = (torch.rand(*lead, *s, generator=gen) < 0.3).float()
        else:
            x = 0.5 * torch.randn(*lead, *s, generator=gen)
        out[k] = x.to(device)
    return out


def build_model(ctx: RunContext) -> torch.nn.Module:
    """The preset's ``GuideActorCritic`` for the env's shapes, seeded, on the run's device."""
    from guide.workflows.factory import build_model as factory_build

    assert ctx.obs_shapes is not None, "build an env first (its shapes size the model)"
    with torch.random.fork_rng(devices=[ctx.device] if ctx.device.type == "cuda" else []):
        torch.manual_seed(ctx.cfg.seed)
        model = factory_build(ctx.train_cfg, ctx.obs_shapes, ctx.reward_groups)
    return model.to(ctx.device)


def measure(ctx: RunContext) -> None:
    """Fill ``actor_ms_per_step[batch]`` for every ``cfg.actor_batches``."""
    model = build_model(ctx).eval()
    gen = torch.Generator(device="cpu").manual_seed(ctx.cfg.seed + 3)
    act_gen = torch.Generator(device=ctx.device).manual_seed(ctx.cfg.seed + 4)
    for b in ctx.cfg.actor_batches:
        obs = synthetic_obs(ctx.obs_shapes, (b,), ctx.device, gen)
        with torch.inference_mode():
            state = model.act(obs, model.initial_state(b, ctx.device), generator=act_gen).state

        def one(obs=obs, state=state) -> None:
            with torch.inference_mode():
                model.act(obs, state, generator=act_gen)

        put(ctx.results, "actor_ms_per_step", b, 1e3 * ctx.timing(one).median_s)
