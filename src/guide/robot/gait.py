"""Trot gait generator: phase oscillator, Raibert foot placement, swing trajectories, leg IK.

The generator is independent of any base model. It is driven by the *planar* base state over a
window of ``K`` sub-steps -- world xy, yaw, measured heading-frame twist ``[vx, vy, wz]`` -- and
the desired twist, and returns world foot positions, the contact schedule and (via
:meth:`TrotGait.joint_targets`) the joint angles that put the feet there from any base pose. The
surrogate calls it once per policy step with ``K = 20`` (vectorised over the sub-steps); a
physics backend calls it closed-loop with ``K = 1`` around the measured base state
(:meth:`TrotGait.step`).

Model. A gait phase ``phi`` in [0, 1) advances at ``f = freq_base + freq_per_speed |v_xy| +
freq_per_yaw_rate |wz|`` (clipped to ``freq_max``). Leg ``i`` has phase ``psi_i = phi + offset_i``
(trot: FL and HR at 0, FR and HL at 0.5); it is in stance while ``psi_i < duty``. A stance foot
stays at its world anchor. A swing foot moves from its lift-off anchor towards the Raibert target
``hip(t_td) + R(wz T_st / 2) p_nom + v T_st / 2 + k (v - v_ref)`` (``t_td`` the predicted
touch-down time, ``T_st`` the stance duration, ``v_ref`` the desired velocity low-passed with
``reference_tau`` so that command steps move targets smoothly) along a cycloid in xy with a
``(1 - cos 2 pi s) / 2`` height profile, lands on the target, which becomes its new anchor. An
activity level in [0, 1] ramps the swing height to 0 when the robot is commanded to stand, so a
standing robot keeps all four feet down (contacts all True).
"""

from __future__ import annotations

import dataclasses
import math

import torch

from guide.config.robot import GaitConfig
from guide.robot import kinematics, lite3

TROT_OFFSETS = (0.0, 0.5, 0.5, 0.0)
"""Phase offset of FL, FR, HL, HR (diagonal pairs move together)."""


@dataclasses.dataclass
class GaitState:
    """Per-env gait state. ``N`` envs."""

    phase: torch.Tensor
    """``(N,)`` gait phase in [0, 1)."""
    anchor_w: torch.Tensor
    """``(N, 4, 2)`` world xy of each foot's current (stance) or last (swing: lift-off) ground
    point [m]."""
    activity: torch.Tensor
    """``(N,)`` stepping activity in [0, 1] (0 = standing, 1 = full swing height)."""
    reference: torch.Tensor
    """``(N, 2)`` low-passed desired planar velocity (heading frame) [m/s] that the Raibert
    feedback compares the measured velocity with."""

    def index(self, ids: torch.Tensor) -> GaitState:
        """The state of envs ``ids (M,)``."""
        return GaitState(
            self.phase[ids], self.anchor_w[ids], self.activity[ids], self.reference[ids]
        )

    def assign(self, ids: torch.Tensor, other: GaitState) -> None:
        """Overwrite envs ``ids (M,)`` in place with ``other`` (M envs)."""
        self.phase[ids] = other.phase
        self.anchor_w[ids] = other.anchor_w
        self.activity[ids] = other.activity
        self.reference[ids] = other.reference


@dataclasses.dataclass
class GaitPlan:
    """What the gait asks for over a window of ``K`` sub-steps (after each sub-step)."""

    foot_w: torch.Tensor
    """``(N, K, 4, 3)`` foot sphere centres in the world [m] (z = foot radius in stance)."""
    contacts: torch.Tensor
    """``(N, K, 4)`` bool, foot on the ground."""
    stance: torch.Tensor
    """``(N, K, 4)`` bool, leg in its stance phase (``contacts`` also holds zero-height swings)."""
    phase: torch.Tensor
    """``(N, K)`` gait phase in [0, 1)."""
    frequency: torch.Tensor
    """``(N, K)`` stepping frequency [Hz]."""
    activity: torch.Tensor
    """``(N, K)`` stepping activity in [0, 1]."""


class TrotGait:
    """Batched trot generator (see the module docstring for the model).

    Args:
        cfg: gait parameters.
        device: torch device of every tensor it makes.
        dtype: float dtype.
    """

    def __init__(
        self,
        cfg: GaitConfig | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.cfg = cfg or GaitConfig()
        self.device = torch.device(device)
        self.dtype = dtype
        self.offsets = torch.tensor(TROT_OFFSETS, device=self.device, dtype=dtype)
        feet = kinematics.nominal_feet_b(self.device, dtype)
        self.nominal_xy_b = feet[:, :2].contiguous()
        """``(4, 2)`` nominal (default pose) foot xy in the body frame [m]."""
        self.nominal_feet_b = feet
        """``(4, 3)`` nominal foot centres in the body frame [m]."""
        self.stand_height = kinematics.standing_height()
        """Base height of the default pose [m]."""

    # ------------------------------------------------------------------------------------------
    def initial_state(self, pose_w: torch.Tensor, phase: torch.Tensor | None = None) -> GaitState:
        """Standing state: feet at their nominal points under ``pose_w (M, 3) = [x, y, yaw]``.

        ``phase (M,)`` in [0, 1) defaults to 0.
        """
        pose_w = pose_w.to(self.device, self.dtype)
        m = pose_w.shape[0]
        anchor = pose_w[:, None, :2] + _rotate(self.nominal_xy_b[None], pose_w[:, 2:3])
        ph = torch.zeros(m, device=self.device, dtype=self.dtype) if phase is None else phase
        ph = ph.to(self.dtype)
        return GaitState(ph, anchor, torch.zeros_like(ph), torch.zeros_like(anchor[:, 0]))

    def frequency(self, twist: torch.Tensor) -> torch.Tensor:
        """Stepping frequency [Hz] for heading-frame twists ``(..., 3)``; shape ``(...)``."""
        c = self.cfg
        speed = torch.linalg.vector_norm(twist[..., :2], dim=-1)
        f = c.freq_base + c.freq_per_speed * speed + c.freq_per_yaw_rate * twist[..., 2].abs()
        return torch.clamp(f, max=c.freq_max)

    def plan(
        self,
        state: GaitState,
        base_xy_w: torch.Tensor,
        yaw: torch.Tensor,
        twist: torch.Tensor,
        cmd: torch.Tensor,
        dt: float,
    ) -> tuple[GaitState, GaitPlan]:
        """Plan the feet over the next ``K`` sub-steps.

        Args:
            state: gait state at the start of the window (N envs); not modified.
            base_xy_w: ``(N, K, 2)`` base world xy after each sub-step [m].
            yaw: ``(N, K)`` base heading after each sub-step [rad].
            twist: ``(N, K, 3)`` measured heading-frame twist ``[vx, vy, wz]`` (m/s, rad/s).
            cmd: ``(N, 3)`` desired twist over the window (same frame and units).
            dt: sub-step [s]. ``K * dt`` must be shorter than a swing and a stance phase.
        Returns:
            ``(state after the window, plan)``.
        """
        c = self.cfg
        n, k = yaw.shape
        if base_xy_w.shape != (n, k, 2) or twist.shape != (n, k, 3) or cmd.shape != (n, 3):
            raise ValueError(
                "plan expects base_xy_w (N, K, 2), yaw (N, K), twist (N, K, 3), cmd (N, 3); got "
                f"{tuple(base_xy_w.shape)}, {tuple(yaw.shape)}, {tuple(twist.shape)}, "
                f"{tuple(cmd.shape)}"
            )
        shortest = min(c.duty, 1 - c.duty) / c.freq_max
        if k * dt >= shortest:
            raise ValueError(
                f"a gait window of {k} x {dt} s must be shorter than a swing/stance phase "
                f"({shortest:.3f} s at freq_max {c.freq_max} Hz)"
            )
        steps = torch.arange(1, k + 1, device=self.device, dtype=self.dtype)
        # --- activity: ramps towards 1 while asked to move (or moving), towards 0 otherwise
        moving = (cmd[:, :2].abs() > c.move_cmd_threshold).any(-1)
        moving |= cmd[:, 2].abs() > c.move_cmd_threshold
        peak = twist.abs().amax(dim=1)
        moving |= (peak[:, :2] > c.move_speed_threshold).any(-1)
        moving |= peak[:, 2] > c.move_speed_threshold
        direction = moving.to(self.dtype) * 2 - 1
        act = torch.clamp(
            state.activity[:, None] + direction[:, None] * steps * dt / c.activity_ramp, 0, 1
        )
        # --- phase oscillator
        freq = self.frequency(twist)
        phase_u = state.phase[:, None] + torch.cumsum(freq * dt, dim=1)  # (N, K) unwrapped
        psi0 = torch.remainder(state.phase[:, None] + self.offsets, 1.0)  # (N, 4)
        psi = torch.remainder(phase_u[..., None] + self.offsets, 1.0)  # (N, K, 4)
        stance0 = psi0 < c.duty
        stance = psi < c.duty
        prev_stance = torch.cat([stance0[:, None], stance[:, :-1]], dim=1)
        touchdown = stance & ~prev_stance
        landed = torch.cumsum(touchdown.to(torch.int8), dim=1) > 0
        swing_s = torch.clamp((psi - c.duty) / (1 - c.duty), 0, 1)  # progress, valid in swing
        # --- Raibert targets (world xy) for every sub-step, predicted at touch-down
        t_swing = (1 - c.duty) / freq  # (N, K)
        t_stance = c.duty / freq
        t_rem = torch.where(stance, torch.zeros_like(swing_s), (1 - swing_s) * t_swing[..., None])
        v_h = twist[..., :2]  # (N, K, 2)
        wz = twist[..., 2]
        nominal = _rotate(self.nominal_xy_b, (wz * t_stance / 2)[..., None])  # (N, K, 4, 2)
        # desired velocity low-passed (tau = reference_tau): a command step moves the targets
        # smoothly instead of making swing feet jump
        rho = torch.exp(-steps * (dt / c.reference_tau))[None, :, None]  # (1, K, 1)
        ref = cmd[:, None, :2] + (state.reference[:, None] - cmd[:, None, :2]) * rho
        offset = v_h * (t_stance / 2)[..., None] + c.raibert_gain * (v_h - ref)
        offset = _clip_norm(offset, c.max_reach)
        yaw_td = yaw[..., None] + wz[..., None] * t_rem  # (N, K, 4)
        drift = _rotate(v_h, yaw)[:, :, None, :] * t_rem[..., None]  # (N, K, 4, 2)
        target = base_xy_w[:, :, None, :] + drift + _rotate(nominal + offset[:, :, None, :], yaw_td)
        landing = (target * touchdown[..., None]).sum(dim=1)  # (N, 4, 2): one touch-down max
        any_td = touchdown.any(dim=1)
        anchor_k = torch.where(landed[..., None], landing[:, None], state.anchor_w[:, None])
        blend = swing_s - torch.sin(2 * math.pi * swing_s) / (2 * math.pi)  # cycloid 0 -> 1
        swing_xy = state.anchor_w[:, None] + blend[..., None] * (target - state.anchor_w[:, None])
        foot_xy = torch.where(stance[..., None], anchor_k, swing_xy)
        lift = c.swing_height * act[..., None] * 0.5 * (1 - torch.cos(2 * math.pi * swing_s))
        lift = torch.where(stance, torch.zeros_like(lift), lift)
        foot_w = torch.cat([foot_xy, (lite3.FOOT_RADIUS + lift)[..., None]], dim=-1)
        contacts = stance | (c.swing_height * act[..., None] < 0.005)
        new_anchor = torch.where((any_td & stance[:, -1])[..., None], landing, state.anchor_w)
        new_state = GaitState(
            torch.remainder(phase_u[:, -1], 1.0), new_anchor, act[:, -1], ref[:, -1]
        )
        plan = GaitPlan(
            foot_w=foot_w,
            contacts=contacts,
            stance=stance,
            phase=torch.remainder(phase_u, 1.0),
            frequency=freq,
            activity=act,
        )
        return new_state, plan

    @staticmethod
    def joint_targets(
        foot_w: torch.Tensor, base_pos_w: torch.Tensor, base_rot_w: torch.Tensor
    ) -> torch.Tensor:
        """Joint angles that put the feet at ``foot_w (..., 4, 3)`` from the base pose
        ``base_pos_w (..., 3)``, ``base_rot_w (..., 3, 3)`` (body -> world); ``(..., 12)`` [rad]."""
        rel = foot_w - base_pos_w[..., None, :]
        r = base_rot_w[..., None, :, :]  # (..., 1, 3, 3)
        foot_b = (  # R^T (p - base), written out: no tiny batched matmuls
            r[..., 0, :] * rel[..., 0:1]
            + r[..., 1, :] * rel[..., 1:2]
            + r[..., 2, :] * rel[..., 2:3]
        )
        return kinematics.leg_ik(foot_b)

    def step(
        self,
        state: GaitState,
        base_pos_w: torch.Tensor,
        base_rot_w: torch.Tensor,
        twist: torch.Tensor,
        cmd: torch.Tensor,
        dt: float,
    ) -> tuple[GaitState, GaitPlan, torch.Tensor]:
        """One closed-loop control step around a measured base state (e.g. MuJoCo at 50 Hz).

        Args:
            state: gait state (N envs).
            base_pos_w: ``(N, 3)`` measured base position [m].
            base_rot_w: ``(N, 3, 3)`` measured base orientation (body -> world).
            twist: ``(N, 3)`` measured heading-frame twist ``[vx, vy, wz]``.
            cmd: ``(N, 3)`` desired twist.
            dt: time to advance [s] (one control period).
        Returns:
            ``(new state, plan with K = 1, joint targets (N, 12) [rad])``.
        """
        yaw = torch.atan2(base_rot_w[:, 1, 0], base_rot_w[:, 0, 0])
        new_state, plan = self.plan(
            state, base_pos_w[:, None, :2], yaw[:, None], twist[:, None], cmd, dt
        )
        q = self.joint_targets(plan.foot_w[:, 0], base_pos_w, base_rot_w)
        return new_state, plan, q


def _rotate(xy: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``xy (..., 2)`` by ``angle (...)`` [rad] counter-clockwise (broadcasting)."""
    c, s = torch.cos(angle), torch.sin(angle)
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def _clip_norm(v: torch.Tensor, max_norm: float) -> torch.Tensor:
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return v * torch.clamp(max_norm / torch.clamp(norm, min=1e-9), max=1.0)
