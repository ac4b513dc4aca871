"""Recurrent PPO update with Multi-Critic value loss and the spatial-anchor estimation loss.

The loss of one mini-batch of whole env sequences (paper Section 3.3, Table 3):

``L = L_clip + c_v * sum_k L_value^k - c_e * H + c_est * L_est``

where ``L_clip`` is the clipped surrogate on the combined normalised advantage, ``L_value^k``
the (optionally clipped) squared error of critic ``k`` against its own return, ``H`` the
policy entropy and ``L_est`` the network's anchor loss (``MSE(v) + Huber(g) + Huber(s)``).
The learning rate adapts toward a target KL (rsl_rl's rule). On several ranks the gradients,
the loss values and the KL are all-reduced, so every replica takes the same step.
"""

from __future__ import annotations

import inspect
import logging
import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

from guide.config.rl import PPOConfig
from guide.rl.distributed import DistContext
from guide.rl.normalizer import ValueNormalizer
from guide.rl.storage import MiniBatch, RolloutStorage

__all__ = ["PPO", "NonFiniteLossError", "action_std", "gaussian_kl", "sequence_log_prob"]

log = logging.getLogger(__name__)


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


def action_std(out: Any, model: nn.Module | None = None) -> Tensor:
    """Standard deviation ``(..., A)`` of the action distribution of an ``act`` output.

    Uses ``out.std`` or ``out.log_std`` if present, else the model's state-independent
    ``log_std`` parameter broadcast to ``out.mean``.
    """
    std = getattr(out, "std", None)
    if std is not None:
        return std.expand_as(out.mean)
    log_std = getattr(out, "log_std", None)
    if log_std is None and model is not None:
        log_std = getattr(model, "log_std", None)
    if log_std is None:
        raise AttributeError("act output has no std / log_std and the model no log_std parameter")
    return log_std.exp().expand_as(out.mean)


def sequence_log_prob(out: Any, actions: Tensor) -> Tensor:
    """Log-probability ``(T, B)`` of stored ``actions (T, B, A)`` under an ``evaluate`` output."""
    lp = getattr(out, "log_prob", None)
    if callable(lp):
        return lp(actions)
    if isinstance(lp, Tensor):
        return lp
    std = out.log_std.exp().expand_as(out.mean)
    return torch.distributions.Normal(out.mean, std).log_prob(actions).sum(-1)


def _evaluate(model: nn.Module, mb: MiniBatch) -> Any:
    # ActorCritic.evaluate takes the actions (for their log-probability); a minimal model may not
    fn = model.evaluate
    if "actions" in inspect.signature(fn).parameters:
        return fn(mb.obs, mb.state0, mb.done_prev, actions=mb.actions)
    return fn(mb.obs, mb.state0, mb.done_prev)


def _estimation(model: nn.Module, anchors: Any, obs: Mapping[str, Tensor]) -> tuple[Tensor, dict]:
    res = model.estimation_loss(anchors, obs)
    if isinstance(res, tuple):
        loss, info = res[0], (res[1] if len(res) > 1 else {})
        return loss, dict(info)
    return res, {}


class PPO:
    """PPO on a recurrent actor-critic that follows ``guide.contracts.ActorCritic``.

    Args:
        model: the actor-critic (``evaluate``, ``estimation_loss``, parameters; ``log_std`` and
            ``critic`` where it has them).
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
        self.learning_rate = cfg.learning_rate
        self.optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
        self.value_norm: ValueNormalizer | None = None
        if cfg.normalize_values:
            self.value_norm = ValueNormalizer(len(group_weights), group_weights.device)
        critic = getattr(model, "critic", None)
        self._critic_ids: set[int] | None = None
        if cfg.separate_critic_grad_clip and isinstance(critic, nn.Module):
            self._critic_ids = {id(p) for p in critic.parameters()}
        self.actor_frozen = False
        """True: updates fit the critics only (``critic_warmup_iterations``); set by the runner."""

    def reset_optimizer(self) -> None:
        """A fresh Adam state at the configured learning rate (after a warm start)."""
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.cfg.learning_rate)
        self._set_lr(self.cfg.learning_rate)

    def set_learning_rate(self, lr: float) -> None:
        """Set the learning rate of every parameter group (the adaptive schedule moves it)."""
        self._set_lr(float(lr))

    # -- helpers --------------------------------------------------------------------------------

    def _set_lr(self, lr: float) -> None:
        self.learning_rate = lr
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def _adapt_lr(self, kl: float) -> None:
        c = self.cfg
        if c.schedule != "adaptive" or not math.isfinite(kl):
            return
        lr = self.learning_rate
        if kl > 2.0 * c.desired_kl:
            lr = max(c.lr_min, lr / c.lr_factor)
        elif 0.0 < kl < 0.5 * c.desired_kl:
            lr = min(c.lr_max, lr * c.lr_factor)
        self._set_lr(lr)

    def values_from_model(self, raw: Tensor) -> Tensor:
        """Critic outputs ``(..., G)`` in reward units (de-normalised when values are)."""
        return raw if self.value_norm is None else self.value_norm.denormalize(raw)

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
        """
        c = self.cfg
        params = [p for p in self.model.parameters() if p.requires_grad]
        sums: dict[str, float] = {}
        n_batches = 0
        norm = self.value_norm
        if norm is not None:  # statistics of this rollout's returns, before fitting them
            norm.update(storage.returns, self.dist.all_reduce_sum if self.dist.enabled else None)
        self.model.train()
        for i, mb in enumerate(storage.mini_batches(c.num_mini_batches, c.num_epochs, generator)):
            epoch, batch = divmod(i, c.num_mini_batches)
            out = _evaluate(self.model, mb)
            new_lp = sequence_log_prob(out, mb.actions)
            std = out.log_std.exp().expand_as(out.mean)
            with torch.no_grad():
                kl_local = gaussian_kl(mb.old_mean, mb.old_std, out.mean, std).mean()
                kl = float(self.dist.all_reduce_mean(kl_local))
            if i == 0:  # before any step: the update must replay the acting policy (~0)
                sums["policy/replay_kl"] = kl
            if not self.actor_frozen:
                self._adapt_lr(kl)

            adv = mb.advantages
            ratio = torch.exp(new_lp - mb.old_log_probs)
            surrogate = -torch.min(
                ratio * adv, ratio.clamp(1.0 - c.clip, 1.0 + c.clip) * adv
            ).mean()

            values = out.values  # (T, B, G), normalised when value_norm is on
            returns, old_values = mb.returns, mb.old_values
            if norm is not None:
                returns, old_values = norm.normalize(returns), norm.normalize(old_values)
            if c.clip_value_loss:
                clipped = old_values + (values - old_values).clamp(-c.clip, c.clip)
                v_err = torch.max((values - returns).square(), (clipped - returns).square())
            else:
                v_err = (values - returns).square()
            value_per_group = v_err.mean(dim=(0, 1))  # (G,)
            value_loss = value_per_group.sum()
            entropy = out.entropy.mean()
            est_loss, est_info = _estimation(self.model, out.anchors, mb.obs)
            loss = (
                surrogate
                + c.value_coef * value_loss
                - c.entropy_coef * entropy
                + c.estimation_coef * est_loss
            )
            if self.actor_frozen:  # critic warm-up: only the value loss moves anything
                loss = c.value_coef * value_loss

            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            with_grad = [p for p in params if p.grad is not None]
            parts = torch.stack(
                [surrogate.detach(), value_loss.detach(), entropy.detach(), est_loss.detach()]
            ).to(loss.device)
            flat = torch.cat([p.grad.reshape(-1) for p in with_grad] + [parts])
            if self.dist.enabled:
                flat = self.dist.all_reduce_mean(flat)
            parts = flat[-4:]
            if not torch.isfinite(parts).all():
                bad = [
                    name
                    for name, v in zip(("surrogate", "value", "entropy", "estimation"), parts)
                    if not torch.isfinite(v)
                ]
                raise NonFiniteLossError(
                    f"non-finite loss ({', '.join(bad)}) in epoch {epoch}, mini-batch {batch}"
                )
            if not torch.isfinite(flat).all():
                raise NonFiniteLossError(
                    f"non-finite gradient in epoch {epoch}, mini-batch {batch} (losses were finite)"
                )
            offset = 0
            for p in with_grad:
                n = p.numel()
                p.grad.copy_(flat[offset : offset + n].view_as(p))
                offset += n
            if self._critic_ids is None:
                grad_norm = nn.utils.clip_grad_norm_(with_grad, c.max_grad_norm)
                critic_norm = grad_norm
            else:  # actor and critic share no weights: clip each side on its own
                grad_norm = nn.utils.clip_grad_norm_(
                    [p for p in with_grad if id(p) not in self._critic_ids], c.max_grad_norm
                )
                critic_norm = nn.utils.clip_grad_norm_(
                    [p for p in with_grad if id(p) in self._critic_ids], c.max_grad_norm
                )
            self.optimizer.step()

            with torch.no_grad():
                clip_frac = ((ratio - 1.0).abs() > c.clip).float().mean()
            stats = {
                "loss/surrogate": float(parts[0]),
                "loss/value": float(parts[1]),
                "loss/entropy": float(parts[2]),
                "loss/estimation": float(parts[3]),
                "policy/kl": kl,
                "policy/clip_fraction": float(clip_frac),
                "policy/grad_norm": float(grad_norm),
                "policy/critic_grad_norm": float(critic_norm),
                "policy/mean_std": float(std.detach().mean()),
            }
            for name, v in zip(self.group_names, value_per_group.detach()):
                stats[f"loss/value_{name}"] = float(v)
            for k, v in est_info.items():
                stats[f"loss/estimation_{k}"] = float(torch.as_tensor(v).detach().float().mean())
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + v
            n_batches += 1
        replay_kl = sums.pop("policy/replay_kl", float("nan"))
        result = {k: v / max(n_batches, 1) for k, v in sums.items()}
        result["policy/replay_kl"] = replay_kl
        result["policy/learning_rate"] = self.learning_rate
        if norm is not None:
            for name, m, sd in zip(self.group_names, norm.mean.tolist(), norm.std.tolist()):
                result[f"value/return_mean_{name}"] = m
                result[f"value/return_std_{name}"] = sd
        return result
