"""Two locomotion backends side by side behind one ``LocomotionBackend``.

``EnvConfig.locomotion_backend = "mixed"`` puts the first envs on the surrogate and the last
``round(N * EnvConfig.mixed_mujoco_share)`` on MuJoCo, so one env (and one rollout, one
mini-batch) holds both: a trainer fits the estimator to both backends' proprioception at once
instead of to whichever it saw last. Each part has its own collision view (a slice of the
env's tile tensor, so the env's in-place tile writes reach it); an env keeps its backend for
the whole run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch

from guide.contracts import LocomotionStep
from guide.envs.state import load_tensor_state, tensor_state


class MixedLocomotion:
    """Envs ``[starts[i], starts[i + 1])`` run on ``parts[i]``; the parts' steps are concatenated.

    Args:
        parts: backends of ``n_i >= 1`` envs each, all with the same ``dt``, ``substeps`` and
            device, all ``episode_keyed`` or none.
    """

    def __init__(self, parts: Sequence[Any]) -> None:
        if not parts:
            raise ValueError("MixedLocomotion needs at least one backend")
        first = parts[0]
        for p in parts[1:]:
            if (p.dt, p.substeps, p.device) != (first.dt, first.substeps, first.device):
                raise ValueError(
                    f"backends disagree on the step: {p.substeps} x {p.dt} s on {p.device} "
                    f"against {first.substeps} x {first.dt} s on {first.device}"
                )
        keyed = {bool(p.episode_keyed) for p in parts}
        if len(keyed) > 1:
            raise ValueError("backends disagree on episode_keyed")
        self._parts = list(parts)
        sizes = [int(p.num_envs) for p in parts]
        self._bounds = [(sum(sizes[:i]), sum(sizes[: i + 1])) for i in range(len(sizes))]
        self.num_envs = sum(sizes)
        self.device = first.device
        self.dt = first.dt
        self.substeps = first.substeps
        self.episode_keyed = keyed.pop()

    @property
    def parts(self) -> tuple[Any, ...]:
        """The backends, in env order."""
        return tuple(self._parts)

    def reset(self, env_ids: torch.Tensor, pose_w: torch.Tensor, **kw: Any) -> None:
        """Reset envs ``env_ids (M,)`` at ``pose_w (M, 3)``; each part gets its own envs (and
        their ``episode_keys``)."""
        ids = torch.as_tensor(env_ids, device=self.device).to(torch.long).reshape(-1)
        keys = kw.get("episode_keys")
        for part, (a, b) in zip(self._parts, self._bounds, strict=True):
            mine = (ids >= a) & (ids < b)
            sub = {"episode_keys": keys[mine]} if keys is not None else {}
            part.reset(ids[mine] - a, pose_w[mine], **sub)

    def step(self, cmd: torch.Tensor, t_ep: torch.Tensor) -> LocomotionStep:
        """One policy step of every part on its envs' ``cmd`` and ``t_ep``, concatenated."""
        steps = [
            part.step(cmd[a:b], t_ep[a:b])
            for part, (a, b) in zip(self._parts, self._bounds, strict=True)
        ]
        return LocomotionStep(
            **{
                f.name: torch.cat([getattr(s, f.name) for s in steps])
                for f in dataclasses.fields(LocomotionStep)
            }
        )

    def observe(self, t_ep: torch.Tensor) -> torch.Tensor:
        """``(N, 46)`` proprio frames of every part, in env order."""
        return torch.cat(
            [
                part.observe(t_ep[a:b])
                for part, (a, b) in zip(self._parts, self._bounds, strict=True)
            ]
        )

    def state_dict(self) -> dict[str, Any]:
        """Each part's state (its own ``state_dict`` or its public tensors)."""
        return {"parts": [tensor_state(p) for p in self._parts]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a mixed backend with the same parts."""
        parts = state.get("parts")
        if not isinstance(parts, list) or len(parts) != len(self._parts):
            raise ValueError(
                f"state holds {len(parts) if isinstance(parts, list) else 'no'} backends, "
                f"this mixed backend has {len(self._parts)}"
            )
        for part, s in zip(self._parts, parts, strict=True):
            load_tensor_state(part, s)
