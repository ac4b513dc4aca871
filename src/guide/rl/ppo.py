"""Recurrent PPO with Multi-Critic value loss and the spatial-anchor estimation loss.

The loss of one mini-batch of whole env sequences (paper Section 3.3, Table 3):

``L = L_clip + c_v * sum_k L_value^k - c_e * H + c_est * L_est``

where ``L_clip`` is the clipped surrogate on the combined normalised advantage, ``L_value^k``
the (optionally clipped) squared error of critic ``k`` against its own return, ``H`` the
policy entropy and ``L_est`` the network's anchor loss (``MSE(v) + Huber(g) + Huber(s)``).
The learning rate adapts toward a target KL (rsl_rl's rule). On several ranks the gradients,
the loss values and the KL are all-reduced, so every replica takes the same step.

As in rsl_rl the algorithm owns the rollout storage and fills one :class:`Transition` per
step: the runner calls :meth:`PPO.start_rollout`, then per step :meth:`PPO.act` and
:meth:`PPO.process_env_step`, then :meth:`PPO.compute_returns` and :meth:`PPO.update`.

What the trainer reads of the model (declared by it, see ``GuideActorCritic``):
``act(obs, state[, generator=])``, ``value(obs)``, ``evaluate(obs_seq, state0, done_prev,
actions)`` (an output with ``mean``, ``log_std``, ``log_prob`` of the actions, ``entropy``,
``anchors``, ``values``), ``estimation_loss(anchors, obs)`` (a scalar, or ``(scalar, {name:
term})``), ``reset_state`` / ``detach_state`` / ``refresh_depth_cache`` (each returns the new
state), the parameters ``log_std`` (state-independent action log std) and the module
``critic`` (its own gradient clip), and the flags ``samples_with_generator`` and
``has_depth_cache``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import Tensor, nn

from guide.config.rl import PPOConfig
from guide.rl.distributed import DistContext
from guide.rl.estimator import freeze_estimator
from guide.rl.normalizer import ValueNormalizer
from guide.rl.storage import MiniBatch, RolloutStorage, Transition

__all__ = ["PPO", "BatchLoss", "NonFiniteLossError", "gaussian_kl"]

log = logging.getLogger(__name__)

LOSS_PARTS = ("surrogate", "value", "entropy", "estimation")
"""The loss terms all-reduced and checked with the gradients, in this order."""


class NonFiniteLossError(FloatingPointError):
    """A loss or gradient became NaN / inf; the message names which ones."""


def gaussian_kl(mu0: Tensor, std0: Tensor, mu1: Tensor, std1: Tensor) -> Tensor:
    """``KL(N(mu0, std0) || N(mu1, std1))`` of diagonal Gaussians, summed over the last dim.

    Args: all ``(..., A)``. Returns ``(...)`` [nats].
    """
    return (
        torch.log(std1 / std0)
        + (std0.square() + (mu0 - mu1).square()) / (2.0 * std1.square())
        - 0.5
    ).sum(-1)


def _estimation(model: nn.Module, anchors: Any, obs: Mapping[str, Tensor]) -> tuple[Tensor, dict]:
    res = model.estimation_loss(anchors, obs)
    if isinstance(res, tuple):
        loss, info = res[0], (res[1] if len(res) > 1 else {})
        return loss, dict(info)
    return res, {}


@dataclasses.dataclass
class BatchLoss:
    """The loss of one mini-batch and what its statistics need (see :meth:`PPO.batch_loss`)."""

    total: Tensor
    """Scalar to minimise (only ``value_coef * value`` while the actor is frozen)."""
    surrogate: Tensor
    """Clipped surrogate ``L_clip`` (scalar)."""
    value: Tensor
    """Value loss summed over the critics (scalar)."""
    value_per_group: Tensor
    """``(G,)`` value loss of each critic."""
    entropy: Tensor
    """Mean policy entropy (scalar)."""
    estimation: Tensor
    """The model's anchor loss (scalar)."""
    estimation_terms: dict[str, Any]
    """Per-head anchor losses, when the model reports them."""
    kl: Tensor
    """Mean ``KL(acting policy || current policy)`` over the batch (all ranks), a 0-d tensor
    (read on the host once per mini-batch, with the NaN guard: :meth:`PPO._backward_synced`)."""
    ratio: Tensor
    """``(T, B)`` probability ratios (for the clip fraction)."""
    std: Tensor
    """``(T, B, A)`` current action standard deviation."""


class PPO:
    """PPO on a recurrent actor-critic that follows ``guide.contracts.ActorCritic``.

    Args:
        model: the actor-critic (see the module docstring for what is read of it).
        cfg: hyper-parameters.
        group_weights: ``(G,)`` weights of the per-group advantages.
        dist_ctx: distributed context (single process by default).
        group_names: names of the value groups (for the per-group statistics).
    """

    def __init__(
        self,
        model: nn.Module,
        cfg: PPOConfig,
        group_weights: Tensor,
        dist_ctx: DistContext | None = None,
        group_names: tuple[str, ...] | None = None,
    ) -> None:
        self.model = model
        self.group_names = group_names or tuple(str(k) for k in range(len(group_weights)))
        self.cfg = cfg
        self.group_weights = group_weights
        self.dist = dist_ctx or DistContext()
        self._learning_rate = cfg.learning_rate
        if cfg.freeze_estimator:  # no gradient reaches it: the update skips it
            freeze_estimator(model)
        self.optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
        self.value_norm: ValueNormalizer | None = None
        if cfg.normalize_values:
            self.value_norm = ValueNormalizer(len(group_weights), group_weights.device)
        self._critic_ids: set[int] | None = None
        if cfg.separate_critic_grad_clip:
            self._critic_ids = {id(p) for p in model.critic.parameters()}
        self.actor_frozen = False
        """True: updates fit the critics only (``critic_warmup_iterations``); set by the runner."""
        self.storage: RolloutStorage | None = None
        """The rollout :meth:`act` / :meth:`process_env_step` fill (:meth:`init_storage`)."""
        self.transition = Transition()
        """The step being collected."""

    # -- learning rate --------------------------------------------------------------------------

    @property
    def learning_rate(self) -> float:
        """The current learning rate of every parameter group (the adaptive schedule moves it)."""
        return self._learning_rate

    def set_learning_rate(self, lr: float) -> None:
        """Set the learning rate of every parameter group."""
        self._learning_rate = float(lr)
        for group in self.optimizer.param_groups:
            group["lr"] = self._learning_rate

    def reset_optimizer(self) -> None:
        """A fresh Adam state at the configured learning rate (after a warm start)."""
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.cfg.learning_rate)
        self.set_learning_rate(self.cfg.learning_rate)

    def _adapt_lr(self, kl: float) -> None:
        c = self.cfg
        if c.schedule != "adaptive" or not math.isfinite(kl):
            return
        lr = self.learning_rate
        if kl > 2.0 * c.desired_kl:
            lr = max(c.lr_min, lr / c.lr_factor)
        elif 0.0 < kl < 0.5 * c.desired_kl:
            lr = min(c.lr_max, lr * c.lr_factor)
        self.set_learning_rate(lr)

    # -- collection -----------------------------------------------------------------------------

    def init_storage(
        self, num_steps: int, num_envs: int, device: torch.device | str
    ) -> RolloutStorage:
        """Allocate the rollout storage (``num_steps x num_envs``, one column per critic)."""
        self.storage = RolloutStorage(num_steps, num_envs, len(self.group_weights), device)
        return self.storage

    def _rollout(self) -> RolloutStorage:
        if self.storage is None:
            raise RuntimeError("PPO.init_storage(...) must be called before collecting")
        return self.storage

    def values_from_model(self, raw: Tensor) -> Tensor:
        """Critic outputs ``(..., G)`` in reward units (de-normalised when values are)."""
        return raw if self.value_norm is None else self.value_norm.denormalize(raw)

    def start_rollout(self, obs: Mapping[str, Tensor], state: dict[str, Tensor]) -> dict:
        """Empty the storage and keep the recurrent state before step 0; returns the state
        with its depth-feature cache re-encoded by the current weights (``has_depth_cache``)."""
        st = self._rollout()
        st.clear()
        self.transition.clear()
        if self.model.has_depth_cache:  # the cached depth features predate the last update
            state = self.model.refresh_depth_cache(state, obs["depth"])
        st.set_initial_state(self.model.detach_state(state))
        return state

    @torch.no_grad()
    def act(
        self,
        obs: Mapping[str, Tensor],
        state: Mapping[str, Tensor],
        done_prev: Tensor,
        generator: torch.Generator | None = None,
    ) -> Any:
        """One policy step: returns the model's ``act`` output and records the policy's part of
        the transition (``obs`` is copied into the storage now, before ``env.step`` may reuse
        its buffers). ``done_prev (N,)``: an episode began at this step; ``generator`` draws
        the action noise where the model ``samples_with_generator``."""
        m = self.model
        if m.samples_with_generator:
            out = m.act(obs, state, generator=generator)
        else:  # the policy samples from torch's global generator (seeded by the runner)
            out = m.act(obs, state)
        t = self.transition
        t.values = self.values_from_model(m.value(obs))
        self._rollout().add_obs(obs)
        t.actions, t.log_probs, t.action_mean = out.action, out.log_prob, out.mean
        t.action_std = m.log_std.exp().expand_as(out.mean)
        t.done_prev = done_prev
        return out

    def process_env_step(
        self,
        rewards: Tensor,
        dones: Tensor,
        time_outs: Tensor,
        state: Mapping[str, Tensor],
    ) -> dict[str, Tensor]:
        """Complete the transition with the env's answer and store it; returns ``state`` (the
        ``act`` output's) with the ended envs reset.

        Args: rewards ``(N, G)`` per value group; dones ``(N,)`` bool (terminated or
        truncated); time_outs ``(N,)`` bool (truncated only: bootstrapped).
        """
        t = self.transition
        t.rewards, t.dones, t.time_outs = rewards, dones, time_outs
        self._rollout().add(t)
        t.clear()
        return self.model.reset_state(state, dones)

    @torch.no_grad()
    def compute_returns(self, last_obs: Mapping[str, Tensor]) -> None:
        """After the last step: check the rewards are finite (all ranks), then per-group GAE
        and the combined advantage, bootstrapped from the values of ``last_obs``.

        Raises :class:`NonFiniteLossError` naming the groups with NaN / inf rewards."""
        st = self._rollout()
        finite = torch.isfinite(st.rewards).all(dim=1).all(dim=0)  # (G,)
        if not bool(self.dist.all_reduce_sum((~finite).float()).sum() == 0):
            bad = [g for g, ok in zip(self.group_names, finite.tolist()) if not ok]
            raise NonFiniteLossError(
                f"non-finite rewards in group(s) {', '.join(bad) or '?'} from the env"
            )
        last_values = self.values_from_model(self.model.value(last_obs))
        self.compute_advantages(st, last_values)

    def compute_advantages(self, storage: RolloutStorage, last_values: Tensor) -> None:
        """Per-group GAE and the combined advantage (global statistics across ranks)."""
        storage.compute_advantages(
            last_values,
            self.cfg.gamma,
            self.cfg.lam,
            self.group_weights,
            self.cfg.adv_eps,
            self.dist.all_reduce_sum if self.dist.enabled else None,
        )

    # -- update ---------------------------------------------------------------------------------

    def update(self, storage: RolloutStorage, generator: torch.Generator) -> dict[str, float]:
        """Run ``num_epochs x num_mini_batches`` gradient steps on the stored rollout.

        Returns mean statistics (``loss/*``, ``policy/*``); raises :class:`NonFiniteLossError`
        (before any non-finite step is applied) when a loss or gradient is NaN / inf.

        Host syncs: one per mini-batch (:meth:`_backward_synced` reads the KL, which sets this
        step's learning rate, together with the NaN guard's flags) plus the recurrent replay's
        fragment layout inside ``evaluate``; the statistics stay on the device, summed in
        float64 (as Python floats would be), and are read once, in :meth:`_summary`.
        """
        c = self.cfg
        params = [p for p in self.model.parameters() if p.requires_grad]
        if self.value_norm is not None:  # statistics of this rollout's returns, before fitting
            self.value_norm.update(
                storage.returns, self.dist.all_reduce_sum if self.dist.enabled else None
            )
        self.model.train()
        names: tuple[str, ...] = ()
        sums: Tensor | None = None
        n_batches, replay_kl = 0, float("nan")
        for i, mb in enumerate(storage.mini_batches(c.num_mini_batches, c.num_epochs, generator)):
            loss = self.batch_loss(mb)

            def on_kl(kl: float, first: bool = i == 0) -> None:
                nonlocal replay_kl
                if first:  # before any step: the update must replay the acting policy (~0)
                    replay_kl = kl
                if not self.actor_frozen:
                    self._adapt_lr(kl)

            with_grad, parts = self._backward_synced(
                loss, params, *divmod(i, c.num_mini_batches), on_kl=on_kl
            )
            grad_norm, critic_norm = self._clip_and_step(with_grad)
            stats = self._batch_stats(loss, parts, grad_norm, critic_norm)
            if sums is not None and tuple(stats) != names:
                raise RuntimeError(f"mini-batch statistics changed: {tuple(stats)} vs {names}")
            names = tuple(stats)
            # float32 values, summed in float64: the sums Python floats would give
            vec = torch.stack([v.reshape(()) for v in stats.values()]).double()
            sums = vec if sums is None else sums + vec
            n_batches += 1
        return self._summary(names, sums, n_batches, replay_kl)

    def batch_loss(self, mb: MiniBatch) -> BatchLoss:
        """The PPO loss of one mini-batch: clipped surrogate, value loss per critic, entropy,
        anchor estimation loss (and the KL to the acting policy, reduced over ranks)."""
        c = self.cfg
        out = self.model.evaluate(mb.obs, mb.state0, mb.done_prev, mb.actions)
        std = out.log_std.exp().expand_as(out.mean)
        with torch.no_grad():  # stays on the device: read with the NaN guard's flags
            kl_local = gaussian_kl(mb.old_mean, mb.old_std, out.mean, std).mean()
            kl = self.dist.all_reduce_mean(kl_local)
        adv = mb.advantages
        ratio = torch.exp(out.log_prob - mb.old_log_probs)
        surrogate = -torch.min(ratio * adv, ratio.clamp(1.0 - c.clip, 1.0 + c.clip) * adv).mean()
        value_per_group = self._value_loss(out.values, mb)
        value_loss = value_per_group.sum()
        entropy = out.entropy.mean()
        est_loss, est_info = _estimation(self.model, out.anchors, mb.obs)
        if self.actor_frozen:  # critic warm-up: only the value loss moves anything
            total = c.value_coef * value_loss
        else:
            total = (
                surrogate
                + c.value_coef * value_loss
                - c.entropy_coef * entropy
                + c.estimation_coef * est_loss
            )
        return BatchLoss(
            total, surrogate, value_loss, value_per_group, entropy, est_loss, est_info, kl,
            ratio, std,
        )  # fmt: skip

    def _value_loss(self, values: Tensor, mb: MiniBatch) -> Tensor:
        """``(G,)`` mean (optionally clipped) squared error of each critic against its return,
        in normalised units when ``normalize_values``; ``values (T, B, G)`` from ``evaluate``."""
        c, norm = self.cfg, self.value_norm
        returns, old_values = mb.returns, mb.old_values
        if norm is not None:
            returns, old_values = norm.normalize(returns), norm.normalize(old_values)
        if c.clip_value_loss:
            clipped = old_values + (values - old_values).clamp(-c.clip, c.clip)
            v_err = torch.max((values - returns).square(), (clipped - returns).square())
        else:
            v_err = (values - returns).square()
        return v_err.mean(dim=(0, 1))

    def _backward_synced(
        self,
        loss: BatchLoss,
        params: list[Tensor],
        epoch: int,
        batch: int,
        on_kl: Callable[[float], None] | None = None,
    ) -> tuple[list[Tensor], Tensor]:
        """Backward, then one all-reduce of the gradients and the loss parts (several ranks),
        the NaN guard, and (several ranks) the averaged gradients written back. Returns the
        parameters with a
        gradient and the reduced loss parts ``(4,)`` (:data:`LOSS_PARTS` order).

        The mini-batch's one host sync: the KL and the finiteness of the loss parts and of the
        gradient are read together, after the backward pass has been queued; ``on_kl(kl)``
        (the learning-rate rule, which this step's ``optimizer.step`` needs) is called with
        the KL before the guard decides.

        Raises :class:`NonFiniteLossError` naming the non-finite loss terms (or the gradient)."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.total.backward()
        with_grad = [p for p in params if p.grad is not None]
        parts = torch.stack(
            [loss.surrogate.detach(), loss.value.detach(), loss.entropy.detach(),
             loss.estimation.detach()]
        ).to(loss.total.device)  # fmt: skip
        flat = torch.cat([p.grad.reshape(-1) for p in with_grad] + [parts])
        if self.dist.enabled:
            flat = self.dist.all_reduce_mean(flat)
        parts = flat[-len(LOSS_PARTS) :]
        read = torch.cat([
            loss.kl.detach().double().reshape(1), torch.isfinite(parts).double(),
            torch.isfinite(flat).all().double().reshape(1),
        ]).tolist()  # fmt: skip
        kl, parts_finite, grad_finite = read[0], read[1:-1], read[-1]
        if on_kl is not None:
            on_kl(kl)
        if not all(parts_finite):
            bad = [name for name, ok in zip(LOSS_PARTS, parts_finite) if not ok]
            raise NonFiniteLossError(
                f"non-finite loss ({', '.join(bad)}) in epoch {epoch}, mini-batch {batch}"
            )
        if not grad_finite:
            raise NonFiniteLossError(
                f"non-finite gradient in epoch {epoch}, mini-batch {batch} (losses were finite)"
            )
        if self.dist.enabled:  # one process: flat is the gradients themselves (no copy back)
            offset = 0
            for p in with_grad:
                n = p.numel()
                p.grad.copy_(flat[offset : offset + n].view_as(p))
                offset += n
        return with_grad, parts

    def _clip_and_step(self, with_grad: list[Tensor]) -> tuple[Tensor, Tensor]:
        """Clip the gradient norms (actor and critic apart with ``separate_critic_grad_clip``)
        and take the optimizer step; returns the (actor, critic) norms before clipping."""
        max_norm = self.cfg.max_grad_norm
        if self._critic_ids is None:
            grad_norm = nn.utils.clip_grad_norm_(with_grad, max_norm)
            critic_norm = grad_norm
        else:  # actor and critic share no weights: clip each side on its own
            ids = self._critic_ids
            grad_norm = nn.utils.clip_grad_norm_(
                [p for p in with_grad if id(p) not in ids], max_norm
            )
            critic_norm = nn.utils.clip_grad_norm_([p for p in with_grad if id(p) in ids], max_norm)
        self.optimizer.step()
        return grad_norm, critic_norm

    def _batch_stats(
        self, loss: BatchLoss, parts: Tensor, grad_norm: Tensor, critic_norm: Tensor
    ) -> dict[str, Tensor]:
        """Statistics of one mini-batch as float32 0-d tensors on the device (``parts``: the
        reduced loss terms); :meth:`update` sums them and :meth:`_summary` reads them once."""
        with torch.no_grad():
            clip_frac = ((loss.ratio - 1.0).abs() > self.cfg.clip).float().mean()
        parts = parts.detach().float()
        stats = {f"loss/{name}": parts[j] for j, name in enumerate(LOSS_PARTS)}
        stats.update({
            "policy/kl": loss.kl.detach().float(),
            "policy/clip_fraction": clip_frac,
            "policy/grad_norm": grad_norm.detach().float(),
            "policy/critic_grad_norm": critic_norm.detach().float(),
            "policy/mean_std": loss.std.detach().mean().float(),
        })  # fmt: skip
        per_group = loss.value_per_group.detach().float()
        for j, name in enumerate(self.group_names):
            stats[f"loss/value_{name}"] = per_group[j]
        for k, v in loss.estimation_terms.items():
            stats[f"loss/estimation_{k}"] = torch.as_tensor(v).detach().float().mean()
        return stats

    def _summary(
        self, names: tuple[str, ...], sums: Tensor | None, n_batches: int, replay_kl: float
    ) -> dict:
        """Mean statistics over the mini-batches (``sums (S,)`` float64 of the statistics
        ``names``), the replay KL of the first one, the learning rate and the value
        normaliser's return statistics: one host read for all of them."""
        vec = [] if sums is None else [sums]
        norm = self.value_norm
        if norm is not None:
            vec += [norm.mean.double(), norm.std.double()]
        values = torch.cat(vec).tolist() if vec else []
        result = {k: v / max(n_batches, 1) for k, v in zip(names, values)}
        result["policy/replay_kl"] = replay_kl
        result["policy/learning_rate"] = self.learning_rate
        if norm is not None:
            g = len(self.group_names)
            means, stds = values[len(names) : len(names) + g], values[len(names) + g :]
            for name, m, sd in zip(self.group_names, means, stds):
                result[f"value/return_mean_{name}"] = m
                result[f"value/return_std_{name}"] = sd
        return result
