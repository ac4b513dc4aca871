"""Dead-reckoning prior of the spatial anchors (``NetworkConfig.odometry_prior``).

The goal and spawn anchors are functions of the base's pose in the spawn frame; a GRU has to
learn to integrate that pose from the proprio history, and at a few million samples it does
so poorly (docs/training.md). With the prior, the network integrates the pose itself, in its
recurrent state: a planar body velocity rotated by the heading that the gyro's yaw rate
integrates, at 200 Hz. The velocity is either the executed command ``a_prev`` (``vx``, ``vy``)
of every proprio frame, or, given ``velocity``, one estimate per policy step held over its
frames (the network's velocity head: unlike the command, it stops when a wall stops the base).
The goal and spawn heads then predict *corrections* to the anchors this pose gives, so the
learned part only has to explain tracking error and drift. Nothing here is learned and
everything is differentiable tensor algebra (it exports to ONNX).

Pose ``[x, y, psi]``: the base in the spawn body frame (m, m, rad), zero at an episode start.
With the gyro's bias calibrated (``NetworkConfig.odometry_gyro_bias``) the pose carries a
fourth value, ``b``: the yaw rate of the episode's reset frame (the robot standing still, so
the gyro reads its bias), held over the episode and subtracted from every frame's rate.
"""

from __future__ import annotations

import torch

from guide.contracts import PROPRIO_SLICES

_CMD = PROPRIO_SLICES["a_prev"]
_GYRO = PROPRIO_SLICES["ang_vel_b"]


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(a), torch.cos(a))


def _yaw_rate(frames: torch.Tensor) -> torch.Tensor:
    """``(..., K)`` gyro yaw rate of ``frames (..., K, 46)``."""
    return frames[..., _GYRO][..., 2]


def _increments(
    frames: torch.Tensor, wz: torch.Tensor, yaw0: torch.Tensor, dt: float, velocity=None
):
    """Yaw and planar position increments of ``frames (..., K, 46)`` with yaw rates ``wz (...,
    K)`` (the gyro's, its bias taken out where calibrated) from heading ``yaw0``; the body
    velocity is each frame's command, or ``velocity (..., >= 2)`` over all K."""
    yaw = yaw0[..., None] + torch.cumsum(wz, -1) * dt  # heading after each frame
    v = frames[..., _CMD] if velocity is None else velocity[..., None, :2]
    c, s = torch.cos(yaw), torch.sin(yaw)
    dx = ((c * v[..., 0] - s * v[..., 1]).sum(-1)) * dt
    dy = ((s * v[..., 0] + c * v[..., 1]).sum(-1)) * dt
    return yaw[..., -1] - yaw0, torch.stack([dx, dy], -1)


def integrate_step(
    pose: torch.Tensor,
    frames: torch.Tensor,
    fresh: torch.Tensor,
    dt: float,
    velocity: torch.Tensor | None = None,
    gyro_bias: bool = False,
):
    """Pose ``(B, 3)`` (``(B, 4)`` with ``gyro_bias``) after one policy step's frames ``(B, K,
    46)``; zero where ``fresh`` (an episode start: its frames are the first frame repeated, not
    motion), the bias there the yaw rate of its oldest frame (the reset frame). ``velocity
    (B, >= 2)``: the body velocity over the step instead of the frames' commands."""
    is_fresh = fresh[:, None] > 0.5
    wz, bias = _yaw_rate(frames), None
    if gyro_bias:
        bias = torch.where(is_fresh[:, 0], wz[:, 0], pose[:, 3])
        wz = wz - bias[:, None]
    dyaw, dxy = _increments(frames, wz, pose[:, 2], dt, velocity)
    new = torch.cat([pose[:, :2] + dxy, (pose[:, 2] + dyaw)[:, None]], -1)
    new = torch.where(is_fresh, torch.zeros_like(new), new)
    return new if bias is None else torch.cat([new, bias[:, None]], -1)


def _segment_cumsum(x: torch.Tensor, reset: torch.Tensor, init: torch.Tensor) -> torch.Tensor:
    """``y_t = sum of x over [last reset <= t, t]``, plus ``init`` before the first reset.
    x (T, B, D), reset (T, B) bool, init (B, D)."""
    t_len = x.shape[0]
    cs = torch.cumsum(x, 0)
    prev = torch.cat([torch.zeros_like(cs[:1]), cs[:-1]], 0)  # sum over [0, t-1]
    t = torch.arange(t_len, device=x.device)[:, None]
    last = torch.cummax(torch.where(reset, t, torch.full_like(t, -1)), 0).values  # (T, B)
    base = prev.gather(0, last.clamp(min=0)[..., None].expand_as(prev))
    started = (last >= 0)[..., None]
    return torch.where(started, cs - base, cs + init[None])


def integrate_sequence(
    pose0: torch.Tensor,
    frames: torch.Tensor,
    reset: torch.Tensor,
    dt: float,
    velocity: torch.Tensor | None = None,
    gyro_bias: bool = False,
) -> torch.Tensor:
    """Poses ``(T, B, 3)`` (``(T, B, 4)`` from a ``pose0 (B, 4)`` with ``gyro_bias``) after each
    step of ``frames (T, B, K, 46)``, from ``pose0``, restarting at zero where ``reset (T, B)`` (the
    replay of :func:`integrate_step`, with ``velocity (T, B, >= 2)`` where it had one). The
    bias is held from each reset, the headings are a segmented cumulative sum, then the
    rotated position increments are."""
    wz = _yaw_rate(frames)  # (T, B, K)
    bias = None
    if gyro_bias:
        at_reset = torch.where(reset, wz[..., 0], torch.zeros_like(wz[..., 0]))
        bias = _segment_cumsum(at_reset[..., None], reset, pose0[:, 3:])[..., 0]  # (T, B)
        wz = wz - bias[..., None]
    dyaw = torch.where(reset, torch.zeros_like(wz[..., 0]), wz.sum(-1) * dt)
    yaw_end = _segment_cumsum(dyaw[..., None], reset, pose0[:, 2:3])[..., 0]
    _, dxy = _increments(frames, wz, yaw_end - dyaw, dt, velocity)
    dxy = torch.where(reset[..., None], torch.zeros_like(dxy), dxy)
    xy = _segment_cumsum(dxy, reset, pose0[:, :2])
    parts = [xy, yaw_end[..., None]] + ([] if bias is None else [bias[..., None]])
    return torch.cat(parts, -1)


def anchors_from_pose(pose: torch.Tensor, goal0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(goal_b, spawn_b)`` ``(..., 3)`` in the current body frame, from the pose in the
    spawn frame (``[..., :3]``) and the goal given at the start ``goal0`` (spawn frame)."""
    x, y, psi = pose[..., :3].unbind(-1)
    c, s = torch.cos(psi), torch.sin(psi)
    gx, gy = goal0[..., 0] - x, goal0[..., 1] - y
    goal = torch.stack([c * gx + s * gy, -s * gx + c * gy, _wrap(goal0[..., 2] - psi)], -1)
    spawn = torch.stack([-(c * x + s * y), -(-s * x + c * y), _wrap(-psi)], -1)
    return goal, spawn
