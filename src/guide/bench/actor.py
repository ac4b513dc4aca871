"""``actor_ms_per_step``: one ``GuideActorCritic.act`` per policy step, inference mode.

The model is the bench preset's network and variant (``guide.workflows.factory.build_model``)
in eval mode; its inputs are random observations of the env's shapes. The recurrent state comes
from one earlier ``act`` call, so the depth feature cache is warm and only the newest frame is
encoded, as in a rollout. Batch 1 is the robot's case; 2048 a GPU-scale rollout.

``actor_depth_cnn_ms`` is the model's depth CNN alone on one new frame per env (what the
rollout's feature cache encodes each step); ``actor_depth_cache_speedup`` is the same CNN on
all the history's frames per env (8, the uncached path) over it.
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
    """Fill ``actor_ms_per_step[batch]`` and the depth-CNN figures for every
    ``cfg.actor_batches``."""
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

        if "actor_ms_per_step" in ctx.results:
            put(ctx.results, "actor_ms_per_step", b, 1e3 * ctx.timing(one).median_s)
        depth_cnn(ctx, model, obs["depth"], b)


def depth_cnn(ctx: RunContext, model: torch.nn.Module, depth: torch.Tensor, b: int) -> None:
    """Fill ``actor_depth_cnn_ms[b]`` and ``actor_depth_cache_speedup[b]`` from the depth
    windows ``depth (b, F, H, W)`` (None with a note for a model without a depth CNN)."""
    keys = ("actor_depth_cnn_ms", "actor_depth_cache_speedup")
    if not any(k in ctx.results for k in keys):
        return
    cnn = getattr(model, "depth_cnn", None)
    if cnn is None:
        ctx.skip(keys, [b], "the model has no depth_cnn")
        return
    newest = depth[:, -1].contiguous()
    every = depth.reshape(-1, *depth.shape[2:])
    with torch.inference_mode():
        t1 = ctx.timing(lambda: cnn(newest)).median_s
        t_all = ctx.timing(lambda: cnn(every)).median_s
    put(ctx.results, "actor_depth_cnn_ms", b, 1e3 * t1)
    put(ctx.results, "actor_depth_cache_speedup", b, t_all / t1)
