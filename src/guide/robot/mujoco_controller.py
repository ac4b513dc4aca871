"""The 50 Hz low-level trot controller that drives the MuJoCo Lite3 through joint PD servos.

It runs the surrogate's own gait generator, :meth:`guide.robot.gait.TrotGait.plan` (phase
oscillator, activity ramp so that a standing robot keeps four feet down, contact schedule,
Raibert footholds from the *measured* heading-frame twist, cycloid swing arcs with the
``(1 - cos 2 pi s) / 2`` lift), around the measured base pose, and the shared leg IK / Jacobian
(:mod:`guide.robot.kinematics`), so the joint stream has the same meaning in both backends.
What physics needs on top of the plan:

* **stance sweep** -- ``TrotGait`` pins stance feet at world anchors, which seen from the
  measured base gives no propulsion; here stance feet are instead swept backwards under the
  body at the commanded twist plus a PI correction from the measured twist (``velocity_gain``,
  ``yaw_rate_gain``, ``velocity_ki``; bounded by ``cmd_max`` and ``max_stance``), so the
  position servos carry the body and slip / lag are fed back. The gait's anchors are kept on
  these stance targets, so each swing starts where its foot really is;
* **attitude feedback** -- stance legs are lengthened / shortened from the measured roll,
  pitch and their rates; targets are body-frame and level, so the stance geometry levels the
  base at ``base_height``;
* **load feed-forward** -- the weight share of the legs in contact, ``tau = -J^T f``, is added
  to the PD set-point as ``tau / kp`` (``q_target`` is what the servo tracks, as the surrogate
  reports it).

Batched over envs (torch, on the backend's device); the only Python loop is over the
``controller_decimation`` 200 Hz ticks of one update.
"""

from __future__ import annotations

import torch

from guide.config.mujoco import MujocoConfig
from guide.robot import kinematics, lite3
from guide.robot.gait import GaitState, TrotGait


def gravity_to_roll_pitch(gravity_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll (left side up +) and pitch (nose down +) [rad] from the projected gravity ``(N, 3)``."""
    g = gravity_b / gravity_b.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    pitch = torch.asin(g[:, 0].clamp(-1.0, 1.0))
    roll = kinematics.invariant_atan2(-g[:, 1], -g[:, 2])  # per env, whatever N
    return roll, pitch


class TrotController:
    """Batched closed-loop trot controller (gait state, stance targets, integrators per env).

    Args:
        cfg: gains, gait parameters (``cfg.gait``), height (:class:`MujocoConfig`).
        num_envs: N.
        device: torch device of every tensor in and out.
    """

    def __init__(self, cfg: MujocoConfig, num_envs: int, device: torch.device | str) -> None:
        self.cfg = cfg
        self.num_envs = num_envs
        self.device = torch.device(device)
        f32 = dict(dtype=torch.float32, device=self.device)
        self.dt = cfg.control_dt
        self.weight = lite3.TOTAL_MASS * lite3.GRAVITY
        self.cmd_max = torch.tensor(cfg.cmd_max, **f32)
        nominal = kinematics.nominal_feet_b(self.device, torch.float32).clone()
        nominal[:, 2] = -(cfg.base_height - lite3.FOOT_RADIUS)
        self.nominal = nominal  # (4, 3) body-frame footholds at the commanded height
        self.gait = TrotGait(cfg.gait, self.device, torch.float32)
        self.state: GaitState = self.gait.initial_state(torch.zeros(num_envs, 3, **f32))
        self.foot = nominal.expand(num_envs, 4, 3).clone()
        """``(N, 4, 3)`` current foot targets, level body frame [m]."""
        self.swing = torch.zeros(num_envs, 4, dtype=torch.bool, device=self.device)
        self.v_int = torch.zeros(num_envs, 1, 2, **f32)
        self.w_int = torch.zeros(num_envs, 1, 1, **f32)

    def standing_pose(self) -> torch.Tensor:
        """``(12,)`` joint angles [rad] with the nominal footholds at ``cfg.base_height``."""
        return kinematics.leg_ik(self.nominal)

    def reset(self, env_ids: torch.Tensor, pose_w: torch.Tensor) -> None:
        """Restart envs ``env_ids (M,)`` standing at ``pose_w (M, 3) = [x, y, yaw]`` (world):
        all feet down at the nominal footholds, gait phase 0, integrators cleared."""
        pose = pose_w.to(self.device, torch.float32).reshape(-1, 3)
        state = self.gait.initial_state(pose)
        state.anchor_w = pose[:, None, :2] + _rotate(self.nominal[None, :, :2], pose[:, 2:3])
        self.state.assign(env_ids, state)
        self.foot[env_ids] = self.nominal
        self.swing[env_ids] = False
        self.v_int[env_ids] = 0.0
        self.w_int[env_ids] = 0.0

    def update(
        self,
        cmd: torch.Tensor,
        base_xy_w: torch.Tensor,
        yaw: torch.Tensor,
        lin_vel_b: torch.Tensor,
        ang_vel_b: torch.Tensor,
        gravity_b: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One 50 Hz update: joint set-points for the next ``cfg.controller_decimation`` ticks.

        Args:
            cmd: ``(N, 3)`` commanded twist ``[vx, vy, wz]`` [m/s, m/s, rad/s], body frame.
            base_xy_w: ``(N, 2)`` measured base position, world [m].
            yaw: ``(N,)`` measured heading [rad].
            lin_vel_b: ``(N, 3)`` measured base linear velocity [m/s], body frame.
            ang_vel_b: ``(N, 3)`` measured base angular velocity [rad/s], body frame.
            gravity_b: ``(N, 3)`` unit gravity direction in the body frame (``(0, 0, -1)`` level).

        Returns:
            ``(q_set (N, K, 12), contact (N, K, 4) bool)``: PD set-points [rad] (leg IK of the
            foot targets plus the load feed-forward ``tau / kp``) for each of the ``K`` 200 Hz
            ticks, and the gait's planned contacts (stance, or a zero-height swing when
            standing).
        """
        cfg = self.cfg
        k, n = cfg.controller_decimation, cmd.shape[0]
        cmd = torch.maximum(torch.minimum(cmd, self.cmd_max), -self.cmd_max)
        v_cmd, w_cmd = cmd[:, None, :2], cmd[:, None, 2:3]  # (N,1,2), (N,1,1)
        v_meas, w_meas = lin_vel_b[:, None, :2], ang_vel_b[:, None, 2:3]
        # --- PI feedback on the measured twist, sampled once per update, held over its ticks;
        # the sweep never exceeds the command range (a blocked robot scrabbles, no wind-up)
        v_err, w_err = v_cmd - v_meas, w_cmd - w_meas
        gain_i, lim = cfg.velocity_ki * k * self.dt, cfg.integral_limit
        self.v_int = (self.v_int + gain_i * v_err).clamp(-lim, lim)
        self.w_int = (self.w_int + gain_i * w_err).clamp(-lim, lim)
        v_max, w_max = self.cmd_max[:2], self.cmd_max[2:]
        v_sweep = v_cmd + cfg.velocity_gain * v_err + self.v_int
        v_sweep = torch.maximum(torch.minimum(v_sweep, v_max), -v_max)
        w_sweep = (w_cmd + cfg.yaw_rate_gain * w_err + self.w_int).clamp(-w_max, w_max)
        # --- the surrogate's gait around the measured base, predicted over the K ticks
        twist = torch.cat((lin_vel_b[:, :2], ang_vel_b[:, 2:3]), dim=-1)  # heading ~ body frame
        t_k = torch.arange(1, k + 1, device=self.device, dtype=torch.float32) * self.dt
        yaw_k = yaw[:, None] + twist[:, None, 2] * t_k  # (N, K)
        base_k = base_xy_w[:, None] + _rotate(twist[:, None, :2], yaw[:, None]) * t_k[:, None]
        # stance anchors follow the stance targets, so a swing lifts off where the foot is
        anchor = base_xy_w[:, None] + _rotate(self.foot[..., :2], yaw[:, None])
        self.state.anchor_w = torch.where(~self.swing[..., None], anchor, self.state.anchor_w)
        self.state, plan = self.gait.plan(
            self.state, base_k, yaw_k, twist[:, None].expand(n, k, 3).contiguous(), cmd, self.dt
        )
        swing_xy_b = _rotate(plan.foot_w[..., :2] - base_k[:, :, None], -yaw_k[..., None])
        lift = plan.foot_w[..., 2] - lite3.FOOT_RADIUS  # (N, K, 4)
        # --- attitude feedback: nose down (+pitch) -> extend front legs; left up -> shorten left
        roll, pitch = gravity_to_roll_pitch(gravity_b)
        nom, nom_xy = self.nominal, self.nominal[:, :2]
        dz = -(cfg.attitude_kp * pitch + cfg.attitude_kd * ang_vel_b[:, 1])[:, None] * nom[:, 0]
        dz = dz + (cfg.attitude_kp * roll + cfg.attitude_kd * ang_vel_b[:, 0])[:, None] * nom[:, 1]
        feet = []
        for j in range(k):
            swing = ~plan.stance[:, j]
            # stance: the ground point under the foot moves at -(v + w x r) in the body frame
            r = self.foot[..., :2]
            w_cross_r = torch.cat((-r[..., 1:2], r[..., 0:1]), dim=-1) * w_sweep
            stance_xy = r - self.dt * (v_sweep + w_cross_r)
            off = stance_xy - nom_xy  # a stance foot stays within reach of its foothold
            off = off * (cfg.max_stance / off.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(
                max=1.0
            )
            xy = torch.where(swing[..., None], swing_xy_b[:, j], nom_xy + off)
            z = nom[:, 2] + torch.where(swing, lift[:, j], dz)
            self.foot = torch.cat((xy, z[..., None]), dim=-1)
            self.swing = swing
            feet.append(self.foot)
        q = kinematics.leg_ik(torch.stack(feet, dim=1))  # (N, K, 12), clipped to the limits
        contact = plan.contacts
        if cfg.load_feedforward > 0:
            on = contact.float()
            load = cfg.load_feedforward * self.weight / on.sum(-1, keepdim=True).clamp_min(1.0)
            jac = kinematics.foot_jacobian_b(q)  # (N, K, 4, 3, 3)
            tau = -(load * on)[..., None] * jac[..., 2, :]
            q = q + tau.flatten(-2) / cfg.kp
        return q, contact


def _rotate(xy: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate ``xy (..., 2)`` counter-clockwise by ``angle`` (broadcast to ``(...)``) [rad]."""
    c, s = torch.cos(angle)[..., None], torch.sin(angle)[..., None]
    return torch.cat((c * xy[..., :1] - s * xy[..., 1:], s * xy[..., :1] + c * xy[..., 1:]), -1)
