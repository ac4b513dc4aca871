"""Reward terms of the paper's Appendix B as pure functions, and their explicit table.

Every term is ``f(ctx: RewardContext, cfg: RewardConfig) -> (N,)`` *unweighted*; the env
multiplies by the weight from :meth:`RewardConfig.weights` and sums the terms of each group.
``RewardContext`` holds plain tensors, so a term can be checked on a hand-made case without an
env. Distances are metres (cell distance: maze cells on mazes, geodesic metres on clutter),
velocities are body frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch

from guide.config.env import REWARD_GROUPS, RewardConfig


@dataclasses.dataclass(frozen=True)
class RewardContext:
    """Per-step quantities the reward terms read. Every tensor is batch-first, ``N`` envs."""

    complete: torch.Tensor
    """(N,) bool: success (distance and heading held below threshold for ``T_hold``) now."""
    fell: torch.Tensor
    """(N,) bool: the robot fell this step (bad termination)."""
    collided: torch.Tensor
    """(N,) bool: the body touched an obstacle during this step."""
    d_euc: torch.Tensor
    """(N,) straight-line base-goal distance after the step [m]."""
    d_euc_best: torch.Tensor
    """(N,) smallest ``d_euc`` of the episode *before* this step [m]."""
    d_euc0: torch.Tensor
    """(N,) ``d_euc`` at the episode start [m] (> 0)."""
    d_cell: torch.Tensor
    """(N,) maze-cell (maze) or geodesic (clutter) distance after the step [cells or m]."""
    d_cell_best: torch.Tensor
    """(N,) smallest ``d_cell`` of the episode before this step."""
    d_cell0: torch.Tensor
    """(N,) ``d_cell`` at the episode start (> 0)."""
    yaw_error: torch.Tensor
    """(N,) goal yaw minus base yaw, wrapped to [-pi, pi] [rad]."""
    reachable: torch.Tensor
    """(N,) bool: goal within ``sigma_soft`` and in line of sight (``I_soft``)."""
    cmd: torch.Tensor
    """(N, 3) filtered command ``a_t`` [m/s, m/s, rad/s]."""
    cmd_prev: torch.Tensor
    """(N, 3) filtered command of the previous step ``a_{t-1}``."""
    raw_action: torch.Tensor
    """(N, 3) raw action ``a_raw`` as the policy sent it (finite)."""
    a_max: torch.Tensor
    """(N, 3) per-env magnitude limit [m/s, m/s, rad/s]."""
    lin_vel_b: torch.Tensor
    """(N, 3) base linear velocity, body frame [m/s]."""
    ang_vel_b: torch.Tensor
    """(N, 3) base angular velocity, body frame [rad/s]."""
    gravity_b: torch.Tensor
    """(N, 3) projected gravity (unit vector), body frame."""
    joint_acc: torch.Tensor
    """(N, 12) joint accelerations [rad/s^2]."""
    torques: torch.Tensor
    """(N, 12) joint torques [N m]."""
    maze: torch.Tensor | None = None
    """(N,) bool: the env is on a maze tile (the cell-progress term pays only there, as the
    paper's "in maze environments"); None counts every env as a maze."""


# --- sparse -----------------------------------------------------------------------------------


def position_reaching(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``I_complete / (1 + (d / sigma_pos)^2)`` -> (N,)."""
    return ctx.complete.float() / (1.0 + (ctx.d_euc / cfg.sigma_pos) ** 2)


def heading_reaching(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``I_complete / (1 + (psi / sigma_head)^2)`` -> (N,), psi the wrapped yaw error."""
    return ctx.complete.float() / (1.0 + (ctx.yaw_error / cfg.sigma_head) ** 2)


def bad_termination(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``I_bad`` (the robot fell) -> (N,)."""
    return ctx.fell.float()


# --- dense ------------------------------------------------------------------------------------


def progress(d: torch.Tensor, d_best: torch.Tensor, d0: torch.Tensor) -> torch.Tensor:
    """``max(0, d_best - d) / d0`` -> (N,): pays only for ground never covered before."""
    return torch.clamp(d_best - d, min=0.0) / torch.clamp(d0, min=1e-6)


def euclidean_progress(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """Progress on the straight-line distance -> (N,)."""
    return progress(ctx.d_euc, ctx.d_euc_best, ctx.d_euc0)


def cell_progress(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """Progress on the maze-cell distance -> (N,); 0 off mazes (the paper's maze term; on
    clutter the Euclidean term alone pays for progress)."""
    p = progress(ctx.d_cell, ctx.d_cell_best, ctx.d_cell0)
    return p if ctx.maze is None else p * ctx.maze.float()


def near_goal_damping(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``exp(-sum_i |a_i| / a_max_i) * I_soft`` -> (N,): rewards slowing down near the goal."""
    ratio = (ctx.cmd.abs() / ctx.a_max).sum(dim=-1)
    return torch.exp(-ratio) * ctx.reachable.float()


def no_motion(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``I_static``: near-zero base motion while farther than ``sigma_soft`` -> (N,)."""
    still = (torch.linalg.vector_norm(ctx.lin_vel_b[:, :2], dim=-1) < cfg.static_lin_speed) & (
        ctx.ang_vel_b[:, 2].abs() < cfg.static_ang_speed
    )
    return (still & (ctx.d_euc > cfg.sigma_soft)).float()


def collision(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``I_coll`` -> (N,)."""
    return ctx.collided.float()


#: The overspeed term reads ``|a_raw_i|`` clipped at this many ``a_max_i`` (flat beyond), so
#: any finite action gives at most ``sum_i ((OVERSPEED_CLIP - lambda) a_max_i)^2``.
OVERSPEED_CLIP = 10.0


def command_overspeed(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``sum_i max(min(|a_raw_i|, c a_max_i) - lambda a_max_i, 0)^2`` on the raw action,
    ``c`` = :data:`OVERSPEED_CLIP` (bounded for any finite action) -> (N,)."""
    speed = torch.minimum(ctx.raw_action.abs(), OVERSPEED_CLIP * ctx.a_max)
    excess = torch.clamp(speed - cfg.overspeed_lambda * ctx.a_max, min=0.0)
    return (excess**2).sum(dim=-1)


def command_rate(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``||a_t - a_{t-1}||^2`` on the filtered command -> (N,)."""
    return ((ctx.cmd - ctx.cmd_prev) ** 2).sum(dim=-1)


def joint_acceleration(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``||qdd||^2`` -> (N,)."""
    return (ctx.joint_acc**2).sum(dim=-1)


def joint_torque(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``||tau||^2`` -> (N,)."""
    return (ctx.torques**2).sum(dim=-1)


def lin_vel_z(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``v_z^2`` (body frame) -> (N,)."""
    return ctx.lin_vel_b[:, 2] ** 2


def roll_pitch_ang_vel(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``||omega_xy||^2`` (body frame) -> (N,)."""
    return (ctx.ang_vel_b[:, :2] ** 2).sum(dim=-1)


def orientation(ctx: RewardContext, cfg: RewardConfig) -> torch.Tensor:
    """``||g_xy||^2`` of the projected gravity -> (N,)."""
    return (ctx.gravity_b[:, :2] ** 2).sum(dim=-1)


TermFn = Callable[[RewardContext, RewardConfig], torch.Tensor]

#: The explicit term table: name -> (function, group). Weights come from ``RewardConfig``.
REWARD_TERMS: dict[str, tuple[TermFn, str]] = {
    "position_reaching": (position_reaching, "sparse"),
    "heading_reaching": (heading_reaching, "sparse"),
    "bad_termination": (bad_termination, "sparse"),
    "euclidean_progress": (euclidean_progress, "dense"),
    "cell_progress": (cell_progress, "dense"),
    "near_goal_damping": (near_goal_damping, "dense"),
    "no_motion": (no_motion, "dense"),
    "collision": (collision, "dense"),
    "command_overspeed": (command_overspeed, "dense"),
    "command_rate": (command_rate, "dense"),
    "joint_acceleration": (joint_acceleration, "dense"),
    "joint_torque": (joint_torque, "dense"),
    "lin_vel_z": (lin_vel_z, "dense"),
    "roll_pitch_ang_vel": (roll_pitch_ang_vel, "dense"),
    "orientation": (orientation, "dense"),
}


@dataclasses.dataclass(frozen=True)
class RewardTerm:
    """One row of the resolved reward table."""

    fn: TermFn
    """The pure term function (unweighted)."""
    weight: float
    """Its coefficient."""
    group: str
    """``"sparse"`` or ``"dense"``."""


def reward_table(cfg: RewardConfig) -> dict[str, RewardTerm]:
    """Resolve :data:`REWARD_TERMS` with the weights of ``cfg`` (name -> RewardTerm)."""
    weights = cfg.weights()
    missing = set(REWARD_TERMS) ^ set(weights)
    if missing:  # a term added on one side only
        raise ValueError(f"reward terms and RewardConfig.weights() disagree on {sorted(missing)}")
    return {
        name: RewardTerm(fn, float(weights[name]), group)
        for name, (fn, group) in REWARD_TERMS.items()
    }


def compute_rewards(
    ctx: RewardContext, cfg: RewardConfig, table: dict[str, RewardTerm] | None = None
) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Evaluate every term and sum them per group.

    Returns ``(groups, terms)``: ``groups`` {"sparse": (N,), "dense": (N,)} and ``terms``
    {name: (N,)} already weighted (a zero-weight term is logged as zeros without evaluating it).
    """
    table = reward_table(cfg) if table is None else table
    n = ctx.d_euc.shape[0]
    zeros = torch.zeros(n, dtype=torch.float32, device=ctx.d_euc.device)
    groups = {g: zeros.clone() for g in REWARD_GROUPS}
    terms: dict[str, torch.Tensor] = {}
    for name, term in table.items():
        value = term.fn(ctx, cfg) * term.weight if term.weight != 0.0 else zeros.clone()
        terms[name] = value
        groups[term.group] = groups[term.group] + value
    return groups, terms
