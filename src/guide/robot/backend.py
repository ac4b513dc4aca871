"""The locomotion backend interface and the 46-dim proprioceptive frame layout.

Every backend (``SurrogateLocomotion`` now, ``MujocoLocomotion`` later) steps one policy step of
20 sub-steps at 200 Hz (low-level controller at 50 Hz) and returns a :class:`LocomotionStep`.
The env only ever sees this interface.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import torch

from guide.robot.lite3 import JOINT_NAMES

__all__ = [
    "JOINT_NAMES",
    "PROPRIO_DIM",
    "PROPRIO_FIELDS",
    "PROPRIO_SLICES",
    "LocomotionBackend",
    "LocomotionStep",
]

PROPRIO_FIELDS: tuple[tuple[str, int], ...] = (
    ("t_ep", 1),
    ("a_prev", 3),
    ("ang_vel_b", 3),
    ("gravity_b", 3),
    ("q", 12),
    ("dq", 12),
    ("q_target_prev", 12),
)
"""(name, width) of each block of a proprio frame, in order (docs/architecture.md / paper Appendix A):
episode time [s]; executed command [vx, vy, wz] (m/s, m/s, rad/s); IMU angular velocity, body
frame [rad/s]; projected gravity, body frame (unit vector); joint positions [rad]; joint
velocities [rad/s]; joint position targets of the previous low-level control step [rad]."""


def _slices() -> dict[str, slice]:
    out, start = {}, 0
    for name, width in PROPRIO_FIELDS:
        out[name] = slice(start, start + width)
        start += width
    return out


PROPRIO_SLICES: dict[str, slice] = _slices()
"""Name -> slice into a 46-dim frame: t_ep 0:1, a_prev 1:4, ang_vel_b 4:7, gravity_b 7:10,
q 10:22, dq 22:34, q_target_prev 34:46."""
PROPRIO_DIM: int = sum(width for _, width in PROPRIO_FIELDS)
"""Width of a proprio frame (46)."""


@dataclasses.dataclass
class LocomotionStep:
    """What one policy step of a backend returns. ``N`` envs, ``S`` = 20 sub-steps.

    All tensors live on the backend's device; world quantities are privileged (critic, rewards,
    rendering), ``frames`` is the only thing an actor may see.
    """

    frames: torch.Tensor
    """``(N, S, 46)`` proprio frames at 200 Hz in :data:`PROPRIO_SLICES` order (sensor noise
    included); ``frames[:, -1]`` is the newest."""
    base_pos_w: torch.Tensor
    """``(N, 3)`` base position in the world at the end of the step [m]."""
    base_rot_w: torch.Tensor
    """``(N, 3, 3)`` base orientation, body -> world rotation matrix."""
    yaw: torch.Tensor
    """``(N,)`` heading [rad], counter-clockwise from world +x, wrapped to (-pi, pi]."""
    lin_vel_b: torch.Tensor
    """``(N, 3)`` true base linear velocity in the body frame [m/s]."""
    ang_vel_b: torch.Tensor
    """``(N, 3)`` true base angular velocity in the body frame [rad/s] (no sensor noise)."""
    contacts: torch.Tensor
    """``(N, 4)`` bool foot contacts (FL, FR, HL, HR) at the end of the step."""
    torques: torch.Tensor
    """``(N, 12)`` joint torques at the end of the step [N m]."""
    joint_acc: torch.Tensor
    """``(N, 12)`` joint accelerations at the end of the step [rad/s^2]."""
    collided: torch.Tensor
    """``(N,)`` bool: the body footprint touched an obstacle during any sub-step."""
    fell: torch.Tensor
    """``(N,)`` bool: a fall (hard impact) happened this step; a bad termination."""


@runtime_checkable
class LocomotionBackend(Protocol):
    """A batched low-level locomotion model: commands in, 200 Hz proprioception out.

    Constructed as ``Backend(cfg, num_envs, device, seed, collision)``; ``collision`` is a
    ``guide.robot.collision.CollisionMap`` or ``None`` (open floor).
    """

    num_envs: int
    device: torch.device
    dt: float
    """Sub-step [s] (0.005)."""
    substeps: int
    """Sub-steps per policy step (20)."""

    def reset(self, env_ids: torch.Tensor, pose_w: torch.Tensor) -> None:
        """Place envs ``env_ids (M,) long`` standing still at ``pose_w (M, 3) = [x, y, yaw]``
        (world, m and rad) in the default pose and draw their per-episode randomization."""
        ...

    def step(self, cmd: torch.Tensor, t_ep: torch.Tensor) -> LocomotionStep:
        """Advance every env by one policy step under the filtered command ``cmd (N, 3)``
        = body-frame ``[vx, vy, wz]`` (m/s, m/s, rad/s); ``t_ep (N,)`` is the episode time [s]
        at the start of the step (frame ``j`` carries ``t_ep + (j + 1) * dt``)."""
        ...

    def observe(self, t_ep: torch.Tensor) -> torch.Tensor:
        """``(N, 46)`` proprio frame of the current state (what the env repeats to fill its
        histories on reset), with episode time ``t_ep (N,)`` [s]."""
        ...
