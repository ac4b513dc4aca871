"""Fixed input scaling of the GUIDE networks (legged_gym-style observation scales).

Raw inputs span very different ranges (episode time up to 60 s, joint velocities up to
~30 rad/s, goal offsets up to ~12 m next to unit gravity vectors); left raw they slow learning
badly. Every input is mapped by a fixed affine ``(x - offset) * scale`` derived from physical
ranges, so the networks see O(1) values. The constants are buffers (not learned, not in the
state dict), identical in rollouts, updates and the exported ONNX graph.

Layouts (``guide.contracts``): the 46-dim proprio frame of :data:`PROPRIO_SLICES`; ``goal0``
and the goal / spawn anchors ``[x, y, yaw]``; ``critic_vec`` in :data:`CRITIC_VEC_FIELDS` order
(``p_t 46, lin_vel_b 3, reachable 1, goal_b 3, spawn_b 3, a_max 3, da_max 3, contacts 4``).
"""

from __future__ import annotations

import torch
from torch import nn

from guide.contracts import CRITIC_VEC_DIM, CRITIC_VEC_FIELDS, PROPRIO_DIM, PROPRIO_SLICES

#: Scale of each proprio field: t_ep [s], a_prev [m/s, rad/s], ang_vel [rad/s], gravity [1],
#: q and q_target_prev [rad] (offset: the default pose), dq [rad/s].
FRAME_SCALES = {
    "t_ep": 0.1,
    "a_prev": 1.0,
    "ang_vel_b": 0.5,
    "gravity_b": 1.0,
    "q": 1.0,
    "dq": 0.1,
    "q_target_prev": 1.0,
}
#: Scale of a planar pose ``[x, y, yaw]`` in the body frame [1/m, 1/m, 1/rad].
POSE_SCALE = (0.2, 0.2, 1.0)
#: Scale of each critic-vector field after ``p_t``: velocity [s/m], reachable [1], goal / spawn
#: (None: the pose scale), a_max [s/m, s/rad], da_max [s/m, s/rad], contacts [1].
CRITIC_SCALES = {
    "lin_vel_b": 1.0,
    "reachable": 1.0,
    "goal_b": None,
    "spawn_b": None,
    "a_max": 1.0,
    "da_max": 2.0,
    "contacts": 1.0,
}
#: ``(name, width, scale)`` of the critic vector's fields after ``p_t``, in layout order.
CRITIC_TAIL = tuple((name, n, CRITIC_SCALES[name]) for name, n in CRITIC_VEC_FIELDS[1:])
CRITIC_DIM = CRITIC_VEC_DIM


def frame_affine() -> tuple[torch.Tensor, torch.Tensor]:
    """``(offset, scale)`` of the 46-dim proprio frame."""
    from guide.robot.kinematics import default_joint_pos

    offset = torch.zeros(PROPRIO_DIM)
    scale = torch.ones(PROPRIO_DIM)
    q0 = default_joint_pos().reshape(-1).to(torch.float32)
    for name, sl in PROPRIO_SLICES.items():
        scale[sl] = FRAME_SCALES[name]
        if name in ("q", "q_target_prev"):
            offset[sl] = q0
    return offset, scale


class InputScaling(nn.Module):
    """Fixed affine maps of the network inputs (see the module docstring).

    Args:
        frame_dim: proprio frame width (46; anything else leaves frames unscaled).
        critic_dim: critic vector width (66 = :data:`CRITIC_VEC_DIM`; anything else scales
            only its leading proprio frame when it has one).
        enabled: False makes every map the identity (``NetworkConfig.input_scaling``).
        time_max_s: clamp of the episode-time input of the actor's frames [s]; 0 = none
            (``NetworkConfig.time_saturation_s``).
    """

    def __init__(
        self, frame_dim: int, critic_dim: int, enabled: bool = True, time_max_s: float = 0.0
    ) -> None:
        super().__init__()
        self.time_max_s = float(time_max_s)
        f_off, f_scale = torch.zeros(frame_dim), torch.ones(frame_dim)
        c_off, c_scale = torch.zeros(critic_dim), torch.ones(critic_dim)
        pose = torch.ones(3)
        if enabled and frame_dim == PROPRIO_DIM:
            f_off, f_scale = frame_affine()
            if critic_dim >= PROPRIO_DIM:
                c_off[:PROPRIO_DIM], c_scale[:PROPRIO_DIM] = f_off, f_scale
            if critic_dim == CRITIC_DIM:
                i = PROPRIO_DIM
                for _name, n, s in CRITIC_TAIL:
                    c_scale[i : i + n] = torch.tensor(POSE_SCALE) if s is None else s
                    i += n
        if enabled:
            pose = torch.tensor(POSE_SCALE)
        self.register_buffer("frame_offset", f_off, persistent=False)
        self.register_buffer("frame_scale", f_scale, persistent=False)
        self.register_buffer("critic_offset", c_off, persistent=False)
        self.register_buffer("critic_scale", c_scale, persistent=False)
        self.register_buffer("pose_scale", pose, persistent=False)

    def frames(self, x: torch.Tensor) -> torch.Tensor:
        """(..., 46) proprio frames -> scaled (episode time first clamped to ``time_max_s``
        when that is > 0, so an evaluation longer than training shows no unseen times)."""
        if self.time_max_s > 0:
            x = torch.cat([x[..., :1].clamp(max=self.time_max_s), x[..., 1:]], -1)
        return (x - self.frame_offset) * self.frame_scale

    def pose(self, x: torch.Tensor) -> torch.Tensor:
        """(..., 3) planar poses ``[x, y, yaw]`` (goal0, anchors) -> scaled."""
        return x * self.pose_scale

    def critic(self, x: torch.Tensor) -> torch.Tensor:
        """(..., C) critic vector -> scaled."""
        return (x - self.critic_offset) * self.critic_scale
