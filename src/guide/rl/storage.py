"""Rollout storage: ``T`` policy steps of ``N`` envs, replayed as whole env sequences.

Everything is time-major ``(T, N, ...)``. The recurrent state is kept only for the start of
the rollout (``state0``, batch-first ``(N, ...)`` tensors); the PPO update replays each env's
36-step sequence from it, resetting the state wherever ``done_prev`` is set, exactly as the
collection did. The algorithm fills one :class:`Transition` per step and stores it with
:meth:`RolloutStorage.add` (the observation goes in earlier, with :meth:`add_obs`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping

import torch
from torch import Tensor

from guide.rl.gae import combine_advantages, compute_gae

__all__ = ["MiniBatch", "RolloutStorage", "Transition", "index_state"]


def index_state(state: Mapping[str, Tensor], env_ids: Tensor) -> dict[str, Tensor]:
    """Select envs ``env_ids (B,)`` from a batch-first recurrent state ``{name: (N, ...)}``."""
    return {k: v.index_select(0, env_ids) for k, v in state.items()}


@dataclasses.dataclass
class Transition:
    """One policy step of ``N`` envs, filled by the algorithm (``PPO.act`` sets the policy's
    part, ``PPO.process_env_step`` the env's) and stored with :meth:`RolloutStorage.add`."""

    obs: dict[str, Tensor] | None = None
    """Observation the action was taken on, ``{key: (N, ...)}``; None when it was already
    stored with :meth:`RolloutStorage.add_obs` (before ``env.step`` may reuse its buffers)."""
    actions: Tensor | None = None
    """``(N, A)`` raw actions taken."""
    log_probs: Tensor | None = None
    """``(N,)`` log-probability of ``actions`` under the acting policy."""
    action_mean: Tensor | None = None
    """``(N, A)`` mean of the acting policy's Gaussian."""
    action_std: Tensor | None = None
    """``(N, A)`` standard deviation of the acting policy's Gaussian."""
    values: Tensor | None = None
    """``(N, G)`` critic values of ``obs`` in reward units."""
    rewards: Tensor | None = None
    """``(N, G)`` rewards per value group received for this step."""
    dones: Tensor | None = None
    """``(N,)`` bool: the episode ended at this step."""
    time_outs: Tensor | None = None
    """``(N,)`` bool: ended by truncation only (GAE bootstraps it)."""
    done_prev: Tensor | None = None
    """``(N,)`` bool: an episode began at this step (the state was reset before acting)."""

    def missing(self) -> list[str]:
        """Names of the tensor fields not set yet (``obs`` is optional)."""
        return [
            f.name
            for f in dataclasses.fields(self)
            if f.name != "obs" and getattr(self, f.name) is None
        ]

    def clear(self) -> None:
        """Unset every field (ready for the next step)."""
        for f in dataclasses.fields(self):
            setattr(self, f.name, None)


@dataclasses.dataclass
class MiniBatch:
    """Whole sequences of ``B`` envs (time-major ``(T, B, ...)``)."""

    env_ids: Tensor
    """``(B,)`` long: which envs of the rollout."""
    obs: dict[str, Tensor]
    """Observation groups, ``{key: (T, B, ...)}``."""
    state0: dict[str, Tensor]
    """Recurrent state before the first step, ``{name: (B, ...)}``."""
    done_prev: Tensor
    """``(T, B)`` bool: the state must be reset before step ``t`` (an episode began there)."""
    actions: Tensor
    """``(T, B, A)`` raw actions taken."""
    old_log_probs: Tensor
    """``(T, B)`` log-probability of the actions under the collecting policy."""
    old_mean: Tensor
    """``(T, B, A)`` mean of the collecting policy's Gaussian."""
    old_std: Tensor
    """``(T, B, A)`` standard deviation of the collecting policy's Gaussian."""
    old_values: Tensor
    """``(T, B, G)`` values predicted during collection."""
    advantages: Tensor
    """``(T, B)`` combined, normalised advantage."""
    returns: Tensor
    """``(T, B, G)`` per-group returns (critic targets)."""


class RolloutStorage:
    """Fixed-size buffer of one rollout; buffers are allocated on the first :meth:`add`.

    Args:
        num_steps: ``T``, policy steps per env per rollout (36 in the paper).
        num_envs: ``N``.
        num_groups: ``G``, number of value groups (critics).
        device: where the buffers live.
    """

    def __init__(self, num_steps: int, num_envs: int, num_groups: int, device: torch.device | str):
        if num_steps < 1 or num_envs < 1 or num_groups < 1:
            raise ValueError(
                f"num_steps, num_envs and num_groups must be >= 1; got {num_steps}, {num_envs}, "
                f"{num_groups}"
            )
        self.num_steps = num_steps
        self.num_envs = num_envs
        self.num_groups = num_groups
        self.device = torch.device(device)
        self.step = 0
        self.obs: dict[str, Tensor] = {}
        self.state0: dict[str, Tensor] = {}
        t, n, g = num_steps, num_envs, num_groups
        kw = {"device": self.device}
        self.rewards = torch.zeros(t, n, g, **kw)
        self.values = torch.zeros(t, n, g, **kw)
        self.log_probs = torch.zeros(t, n, **kw)
        self.dones = torch.zeros(t, n, dtype=torch.bool, **kw)
        self.time_outs = torch.zeros(t, n, dtype=torch.bool, **kw)
        self.done_prev = torch.zeros(t, n, dtype=torch.bool, **kw)
        self.actions: Tensor | None = None
        self.action_mean: Tensor | None = None
        self.action_std: Tensor | None = None
        self.returns = torch.zeros(t, n, g, **kw)
        self.group_advantages = torch.zeros(t, n, g, **kw)
        self.advantages = torch.zeros(t, n, **kw)

    # -- collection -------------------------------------------------------------------------

    def set_initial_state(self, state: Mapping[str, Tensor]) -> None:
        """Keep a detached copy of the recurrent state ``{name: (N, ...)}`` before step 0."""
        for k, v in state.items():
            if v.shape[0] != self.num_envs:
                raise ValueError(
                    f"recurrent state {k!r} must be batch-first (N={self.num_envs}, ...); "
                    f"got {tuple(v.shape)}"
                )
        self.state0 = {k: v.detach().clone() for k, v in state.items()}

    def add_obs(self, obs: Mapping[str, Tensor]) -> None:
        """Copy the observation of the current step now (before ``env.step`` may reuse its
        buffers); the following :meth:`add` then gets a transition with ``obs=None``."""
        if self.step >= self.num_steps:
            raise RuntimeError(f"rollout storage is full ({self.num_steps} steps); call clear()")
        if not self.obs:
            self.obs = {
                k: torch.zeros((self.num_steps, *v.shape), dtype=v.dtype, device=self.device)
                for k, v in obs.items()
            }
        if set(obs) != set(self.obs):
            raise ValueError(f"obs keys changed: {sorted(obs)} vs {sorted(self.obs)}")
        for k, v in obs.items():
            self.obs[k][self.step].copy_(v)

    def add(self, transition: Transition) -> None:
        """Store one step (the algorithm's :class:`Transition`, every field but ``obs`` set).

        ``transition.obs`` None: the observation was already stored with :meth:`add_obs`.
        """
        if self.step >= self.num_steps:
            raise RuntimeError(f"rollout storage is full ({self.num_steps} steps); call clear()")
        missing = transition.missing()
        if missing:
            raise ValueError(f"transition lacks {', '.join(missing)}")
        t = self.step
        if transition.obs is not None:
            self.add_obs(transition.obs)
        if self.actions is None:
            a = transition.actions.shape[-1]
            shape = (self.num_steps, self.num_envs, a)
            self.actions = torch.zeros(shape, device=self.device)
            self.action_mean = torch.zeros(shape, device=self.device)
            self.action_std = torch.zeros(shape, device=self.device)
        assert self.actions is not None and self.action_mean is not None
        assert self.action_std is not None
        self.actions[t].copy_(transition.actions)
        self.log_probs[t].copy_(transition.log_probs)
        self.action_mean[t].copy_(transition.action_mean)
        self.action_std[t].copy_(transition.action_std)
        self.values[t].copy_(transition.values)
        self.rewards[t].copy_(transition.rewards)
        self.dones[t].copy_(transition.dones)
        self.time_outs[t].copy_(transition.time_outs)
        self.done_prev[t].copy_(transition.done_prev)
        self.step += 1

    def clear(self) -> None:
        """Start a new rollout (buffers are reused)."""
        self.step = 0

    # -- advantages ---------------------------------------------------------------------------

    def compute_advantages(
        self,
        last_values: Tensor,
        gamma: float,
        lam: float,
        weights: Tensor,
        eps: float = 1e-8,
        all_reduce=None,
    ) -> None:
        """Per-group GAE, returns and the combined normalised advantage.

        Args:
            last_values: ``(N, G)`` values of the observation after the last step.
            weights: ``(G,)`` group weights; ``all_reduce`` see :func:`combine_advantages`.
        """
        if self.step != self.num_steps:
            raise RuntimeError(f"rollout holds {self.step} of {self.num_steps} steps")
        self.group_advantages, self.returns = compute_gae(
            self.rewards, self.values, last_values, self.dones, self.time_outs, gamma, lam
        )
        self.advantages = combine_advantages(self.group_advantages, weights, eps, all_reduce)

    # -- replay ------------------------------------------------------------------------------

    def mini_batches(
        self, num_mini_batches: int, num_epochs: int, generator: torch.Generator
    ) -> Iterator[MiniBatch]:
        """Yield ``num_epochs * num_mini_batches`` batches of whole env sequences.

        Each epoch shuffles the envs (with ``generator``, on CPU) and splits them into
        ``num_mini_batches`` groups of (nearly) equal size.
        """
        if not 1 <= num_mini_batches <= self.num_envs:
            raise ValueError(
                f"num_mini_batches must be in [1, num_envs={self.num_envs}]; got {num_mini_batches}"
            )
        assert self.actions is not None and self.action_mean is not None
        assert self.action_std is not None
        for _ in range(num_epochs):
            perm = torch.randperm(self.num_envs, generator=generator)  # CPU generator
            if self.device.type == "cuda":  # an asynchronous copy (a blocking one syncs)
                perm = perm.pin_memory().to(self.device, non_blocking=True)
            else:
                perm = perm.to(self.device)
            for ids in perm.tensor_split(num_mini_batches):
                yield MiniBatch(
                    env_ids=ids,
                    obs={k: v.index_select(1, ids) for k, v in self.obs.items()},
                    state0=index_state(self.state0, ids),
                    done_prev=self.done_prev.index_select(1, ids),
                    actions=self.actions.index_select(1, ids),
                    old_log_probs=self.log_probs.index_select(1, ids),
                    old_mean=self.action_mean.index_select(1, ids),
                    old_std=self.action_std.index_select(1, ids),
                    old_values=self.values.index_select(1, ids),
                    advantages=self.advantages.index_select(1, ids),
                    returns=self.returns.index_select(1, ids),
                )
