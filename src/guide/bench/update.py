"""PPO-update figures: samples/s, FLOPs per sample, MFU, depth-feature reuse, matmul rate.

For each size ``N`` the harness fills a :class:`guide.rl.storage.RolloutStorage` with one PPO
mini-batch's worth of envs, ``B = N // num_mini_batches`` envs x ``T`` steps of random
observations of the env's shapes (episode resets with probability 1/100 per step, as in
training), the collecting policy's log-probabilities, means and values computed by the model
itself (so the importance ratios start at 1) and GAE advantages. One call is
``guide.rl.ppo.PPO.update`` with one epoch and one mini-batch: exactly one gradient step of the
real training loss (clipped surrogate, clipped multi-critic value loss, entropy, anchor loss,
gradient clipping, Adam) on ``B x T`` samples.

- ``update_samples_per_s`` = ``B * T / median step time``; the full update of an iteration
  (``epochs`` passes over ``T * N`` samples) takes ``epochs * T * N / update_samples_per_s``;
- ``update_mflop_per_sample``: FLOPs of one such step counted by
  ``torch.utils.flop_counter.FlopCounterMode`` (matmuls, convolutions, attention, the GRU
  scans; forward and backward; torch's CPU flash-attention kernels by the standard formula,
  which the counter lacks), divided by ``B * T``;
- ``matmul_gflops``: median rate of a ``matmul_size``-squared fp32 matmul in the same run;
- ``update_mfu`` = ``update_mflop_per_sample * update_samples_per_s / matmul rate``;
- ``feature_reuse_speedup``: the same step with ``evaluate(..., reencode_depth=True)`` (every
  step's 8-frame depth window re-encoded by the CNN, the naive reference) over the default
  (each frame encoded once and its feature reused across the windows).
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import torch
from torch import nn
from torch.utils import flop_counter
from torch.utils.flop_counter import FlopCounterMode

from guide.bench.actor import build_model, synthetic_obs
from guide.bench.harness import RunContext, put


class ReencodeDepth(nn.Module):
    """Wraps a ``GuideActorCritic`` so that :class:`~guide.rl.ppo.PPO` replays sequences on the
    naive reference path (``evaluate(..., reencode_depth=True)``); shares its parameters."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    @property
    def log_std(self) -> torch.Tensor:
        """The wrapped model's log standard deviation parameter."""
        return self.model.log_std

    @property
    def critic(self) -> nn.Module:
        """The wrapped model's critics (clipped apart from the actor, as in training)."""
        return self.model.critic

    def evaluate(self, obs_seq: Any, state0: Any, done_prev: Any, actions: Any) -> Any:
        """``model.evaluate`` with every depth window re-encoded."""
        return self.model.evaluate(obs_seq, state0, done_prev, actions, reencode_depth=True)

    def estimation_loss(self, anchors: Any, obs: Any) -> Any:
        """The wrapped model's anchor loss."""
        return self.model.estimation_loss(anchors, obs)


def matmul_gflops(ctx: RunContext, n: int) -> float:
    """Median dense fp32 ``(n, n) @ (n, n)`` rate on the run's device [GFLOP/s]."""
    gen = torch.Generator(device="cpu").manual_seed(ctx.cfg.seed + 5)
    a = torch.randn(n, n, generator=gen).to(ctx.device)
    b = torch.randn(n, n, generator=gen).to(ctx.device)
    out = torch.empty(n, n, device=ctx.device)
    t = ctx.timing(lambda: torch.matmul(a, b, out=out)).median_s
    return 2.0 * n**3 / t / 1e9


def advantage_weights(ctx: RunContext, model: nn.Module) -> torch.Tensor:
    """Per-critic advantage weights as the runner sets them (one per reward group, or 1 for a
    single critic)."""
    names = tuple(getattr(model, "value_names", ctx.reward_groups))
    if names == tuple(ctx.reward_groups):
        return torch.tensor(ctx.train_cfg.ppo.group_weights, dtype=torch.float32, device=ctx.device)
    return torch.ones(1, device=ctx.device)


def fill_storage(ctx: RunContext, model: nn.Module, b: int, gen: torch.Generator) -> Any:
    """A full :class:`RolloutStorage` of ``b`` envs x ``T`` steps of synthetic data (see the
    module docstring)."""
    from guide.rl.storage import RolloutStorage, Transition

    ppo = ctx.train_cfg.ppo
    t_len, dev = ppo.num_steps, ctx.device
    obs = synthetic_obs(ctx.obs_shapes, (t_len, b), dev, gen)
    done_prev = (torch.rand(t_len + 1, b, generator=gen) < 0.01).to(dev)
    dones = done_prev[1:]
    done_prev = done_prev[:t_len]
    time_outs = dones & (torch.rand(t_len, b, generator=gen) < 0.5).to(dev)
    actions = (0.5 * torch.randn(t_len, b, 3, generator=gen)).to(dev)
    state0 = model.initial_state(b, dev)
    with torch.no_grad():
        ev = model.evaluate(obs, state0, done_prev, actions)
        log_prob = ev.log_prob
        std = ev.log_std.exp().expand_as(ev.mean)
    groups = ev.values.shape[-1]
    rewards = (0.1 * torch.randn(t_len, b, groups, generator=gen)).to(dev)
    st = RolloutStorage(t_len, b, groups, dev)
    st.set_initial_state(state0)
    for t in range(t_len):
        st.add(
            Transition(
                obs={k: v[t] for k, v in obs.items()}, actions=actions[t],
                log_probs=log_prob[t], action_mean=ev.mean[t], action_std=std[t],
                values=ev.values[t], rewards=rewards[t], dones=dones[t],
                time_outs=time_outs[t], done_prev=done_prev[t],
            )
        )  # fmt: skip
    with torch.no_grad():
        last_values = model.value({k: v[-1] for k, v in obs.items()})
    st.compute_advantages(
        last_values, ppo.gamma, ppo.lam, advantage_weights(ctx, model), ppo.adv_eps
    )
    return st


def _sdpa_cpu_flop(query_shape: Any, key_shape: Any, value_shape: Any, *_: Any,
                   **__: Any) -> int:  # fmt: skip
    return flop_counter.sdpa_flop_count(query_shape, key_shape, value_shape)


def _sdpa_cpu_backward_flop(
    grad_out_shape: Any, query_shape: Any, key_shape: Any, value_shape: Any, *_: Any, **__: Any
) -> int:
    return flop_counter.sdpa_backward_flop_count(
        grad_out_shape, query_shape, key_shape, value_shape
    )


CPU_ATTENTION_FLOPS = {
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _sdpa_cpu_flop,
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward: _sdpa_cpu_backward_flop,
}
"""The standard attention FLOP formulas for torch's CPU flash-attention kernels, which
``FlopCounterMode`` does not count by itself (it would read 0 for every CPU attention)."""


def count_flops(fn: Any) -> int:
    """FLOPs of one ``fn()`` call as ``FlopCounterMode`` counts them (CPU attention included:
    :data:`CPU_ATTENTION_FLOPS`)."""
    counter = FlopCounterMode(display=False, custom_mapping=CPU_ATTENTION_FLOPS)
    with counter:
        fn()
    return int(counter.get_total_flops())


def measure(ctx: RunContext) -> None:
    """Fill ``matmul_gflops``, ``update_samples_per_s``, ``update_mflop_per_sample``,
    ``update_mfu`` and ``feature_reuse_speedup`` at every ``cfg.sizes``."""
    from guide.rl.ppo import PPO

    res = ctx.results
    mm = None
    if any(k in res for k in ("matmul_gflops", "update_mfu")):
        mm = matmul_gflops(ctx, ctx.cfg.matmul_size)
        put(res, "matmul_gflops", ctx.cfg.matmul_size, mm)
    wants_step = any(
        k in res
        for k in ("update_samples_per_s", "update_mflop_per_sample", "update_mfu",
                  "feature_reuse_speedup")
    )  # fmt: skip
    if not wants_step:
        return
    ppo_cfg = dataclasses.replace(ctx.train_cfg.ppo, num_epochs=1, num_mini_batches=1)
    model = build_model(ctx)
    can_reencode = "reencode_depth" in inspect.signature(model.evaluate).parameters
    if "feature_reuse_speedup" in res and not can_reencode:
        ctx.notes.append("feature_reuse_speedup: the model's evaluate has no reencode_depth path")
    gen = torch.Generator(device="cpu").manual_seed(ctx.cfg.seed + 6)
    weights = advantage_weights(ctx, model)
    names = tuple(getattr(model, "value_names", ctx.reward_groups))
    step_gen = torch.Generator(device="cpu").manual_seed(ctx.cfg.seed + 7)  # mini-batch order
    for n in ctx.cfg.sizes:
        b = max(1, n // ctx.train_cfg.ppo.num_mini_batches)
        samples = b * ctx.train_cfg.ppo.num_steps
        st = fill_storage(ctx, model, b, gen)
        ppo = PPO(model, ppo_cfg, weights, group_names=names)
        t_reuse = ctx.timing(lambda p=ppo, s=st: p.update(s, step_gen)).median_s
        put(res, "update_samples_per_s", n, samples / t_reuse)
        if "update_mflop_per_sample" in res or "update_mfu" in res:
            flops = count_flops(lambda p=ppo, s=st: p.update(s, step_gen))
            put(res, "update_mflop_per_sample", n, flops / samples / 1e6)
            if mm is not None:
                put(res, "update_mfu", n, flops / t_reuse / (mm * 1e9))
        if "feature_reuse_speedup" in res:
            if can_reencode:
                ref = PPO(ReencodeDepth(model), ppo_cfg, weights, group_names=names)
                t_ref = ctx.timing(lambda p=ref, s=st: p.update(s, step_gen)).median_s
                put(res, "feature_reuse_speedup", n, t_ref / t_reuse)
            else:
                put(res, "feature_reuse_speedup", n, None)
        del st
