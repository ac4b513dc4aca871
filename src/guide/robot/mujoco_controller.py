"""The 50 Hz low-level trot controller that drives the MuJoCo Lite3 through joint PD servos.

A position-based trot closed around the measured base state. It shares the surrogate's gait
timing and shape (:class:`guide.config.robot.GaitConfig`: trot phase offsets, duty, stepping
frequency law ``freq_base + freq_per_speed |v| + freq_per_yaw_rate |wz|``, swing height and
``(1 - cos 2 pi s) / 2`` lift profile, cycloid swing blend, Raibert gain) and its leg kinematics
(:mod:`guide.robot.kinematics` IK and Jacobian), so the joint stream has the same meaning:

* stance feet are swept backwards under the body at the commanded twist plus a PI correction
  from the measured twist (``velocity_gain``, ``yaw_rate_gain``, ``velocity_ki``): the position
  servos then carry the body at that twist, and slip or lag is fed back;
* swing feet travel from lift-off to a Raibert foothold
  ``p_nom + T_st / 2 (v_cmd + w x p_nom) + k_r (v_meas - v_cmd)`` (body frame);
* stance leg lengths are corrected from the measured roll / pitch and rates (attitude feedback),
  and footholds are body-frame, so the stance geometry also levels the base;
* the stance legs' share of the weight is fed forward as joint torques ``-J^T f``, realised
  through the PD servo as a set-point offset ``tau / kp`` (``q_target`` is what the servo
  tracks, as on the robot).

Why not ``TrotGait.plan`` itself: it pins stance feet at world anchors and takes joint targets
from IK seen from the *given* base pose; seen from the measured pose that gives no propulsion,
and a leashed reference-base variant tried here was unstable in yaw. The stance sweep below is
the closed-loop counterpart of the same plan.

Batched over envs (torch, on the backend's device); the only Python loop is over the
``controller_decimation`` 200 Hz ticks of one update.
"""

from __future__ import annotations

import math

import torch

from guide.config.mujoco import MujocoConfig
from guide.robot import kinematics, lite3
from guide.robot.gait import TROT_OFFSETS, TrotGait


def gravity_to_roll_pitch(gravity_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll (left side up +) and pitch (nose down +) [rad] from the projected gravity ``(N, 3)``."""
    g = gravity_b / gravity_b.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    pitch = torch.asin(g[:, 0].clamp(-1.0, 1.0))
    roll = torch.atan2(-g[:, 1], -g[:, 2])
    return roll, pitch


class TrotController:
    """Batched closed-loop trot controller (gait phase, foot targets, integrators per env).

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
        self.hip_b = torch.tensor(lite3.HIP_OFFSETS_B, **f32)  # (4, 3)
        nominal = kinematics.nominal_feet_b(self.device, torch.float32).clone()
        nominal[:, 2] = -(cfg.base_height - lite3.FOOT_RADIUS)
        self.nominal = nominal  # (4, 3) body-frame footholds at the commanded height
        self.offsets = torch.tensor(TROT_OFFSETS, **f32)
        self.gait = TrotGait(cfg.gait, self.device, torch.float32)
        self.phase = torch.zeros(num_envs, **f32)
        self.foot = nominal.expand(num_envs, 4, 3).clone()
        self.liftoff = self.foot.clone()
        self.swing = torch.zeros(num_envs, 4, dtype=torch.bool, device=self.device)
        self.activity = torch.zeros(num_envs, **f32)
        self.v_int = torch.zeros(num_envs, 1, 2, **f32)
        self.w_int = torch.zeros(num_envs, 1, 1, **f32)

    def standing_pose(self) -> torch.Tensor:
        """``(12,)`` joint angles [rad] with the nominal footholds at ``cfg.base_height``."""
        return kinematics.leg_ik(self.nominal)

    def reset(self, env_ids: torch.Tensor) -> None:
        """Restart envs ``env_ids (M,)``: all feet down at the nominal footholds, phase 0."""
        self.phase[env_ids] = 0.0
        self.foot[env_ids] = self.nominal
        self.liftoff[env_ids] = self.nominal
        self.swing[env_ids] = False
        self.activity[env_ids] = 0.0
        self.v_int[env_ids] = 0.0
        self.w_int[env_ids] = 0.0

    def update(
        self,
        cmd: torch.Tensor,
        lin_vel_b: torch.Tensor,
        ang_vel_b: torch.Tensor,
        gravity_b: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One 50 Hz update: joint set-points for the next ``cfg.controller_decimation`` ticks.

        Args:
            cmd: ``(N, 3)`` commanded twist ``[vx, vy, wz]`` [m/s, m/s, rad/s], body frame.
            lin_vel_b: ``(N, 3)`` measured base linear velocity [m/s], body frame.
            ang_vel_b: ``(N, 3)`` measured base angular velocity [rad/s], body frame.
            gravity_b: ``(N, 3)`` unit gravity direction in the body frame (``(0, 0, -1)`` level).

        Returns:
            ``(q_set (N, K, 12), contact (N, K, 4) bool)``: PD set-points [rad] (leg IK of the
            foot targets plus the load feed-forward ``tau / kp``) for each of the ``K`` 200 Hz
            ticks, and the planned foot contacts (stance, or a zero-height swing when standing).
        """
        cfg, g = self.cfg, self.cfg.gait
        k = cfg.controller_decimation
        cmd = torch.maximum(torch.minimum(cmd, self.cmd_max), -self.cmd_max)
        v_cmd, w_cmd = cmd[:, None, :2], cmd[:, None, 2:3]  # (N,1,2), (N,1,1)
        v_meas, w_meas = lin_vel_b[:, None, :2], ang_vel_b[:, None, 2:3]
        # feedback terms are sampled once per 50 Hz update and held over its ticks
        t_update = k * self.dt
        v_err, w_err = v_cmd - v_meas, w_cmd - w_meas
        lim = cfg.integral_limit
        self.v_int = (self.v_int + cfg.velocity_ki * t_update * v_err).clamp(-lim, lim)
        self.w_int = (self.w_int + cfg.velocity_ki * t_update * w_err).clamp(-lim, lim)
        # the sweep never exceeds the controller's command range (a blocked robot scrabbles at
        # most that fast instead of winding up)
        v_max, w_max = self.cmd_max[:2], self.cmd_max[2:]
        v_sweep = v_cmd + cfg.velocity_gain * v_err + self.v_int
        v_sweep = torch.maximum(torch.minimum(v_sweep, v_max), -v_max)
        w_sweep = (w_cmd + cfg.yaw_rate_gain * w_err + self.w_int).clamp(-w_max, w_max)
        freq = self.gait.frequency(cmd)  # (N,) the surrogate's frequency law
        t_stance = (g.duty / freq)[:, None, None]
        nom_xy = self.nominal[None, :, :2]
        w_cross_nom = torch.cat((-nom_xy[..., 1:2], nom_xy[..., 0:1]), dim=-1) * w_cmd
        td = nom_xy + 0.5 * t_stance * (v_cmd + w_cross_nom) + g.raibert_gain * (v_meas - v_cmd)
        step = td - nom_xy
        step = step * (cfg.max_step / step.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(
            max=1.0
        )
        td = nom_xy + step
        # stepping activity (as the surrogate's gait): ramps up while asked to move
        moving = (cmd.abs() > g.move_cmd_threshold).any(-1)
        moving |= (lin_vel_b[:, :2].abs() > g.move_speed_threshold).any(-1)
        moving |= ang_vel_b[:, 2].abs() > g.move_speed_threshold
        roll, pitch = gravity_to_roll_pitch(gravity_b)
        # leg-length correction: nose down (+pitch) -> extend front legs; left up -> shorten left
        nom = self.nominal
        dz = -(cfg.attitude_kp * pitch + cfg.attitude_kd * ang_vel_b[:, 1])[:, None] * nom[:, 0]
        dz = dz + (cfg.attitude_kp * roll + cfg.attitude_kd * ang_vel_b[:, 0])[:, None] * nom[:, 1]
        out_feet, out_c = [], []
        for _ in range(k):
            ramp = self.dt / g.activity_ramp
            self.activity = (self.activity + torch.where(moving, ramp, -ramp)).clamp(0.0, 1.0)
            stepping = self.activity > 0
            # the phase only runs while stepping, so a standing robot keeps all feet down
            self.phase = torch.where(
                stepping, torch.remainder(self.phase + freq * self.dt, 1.0), self.phase
            )
            leg_phase = torch.remainder(self.phase[:, None] + self.offsets, 1.0)  # (N, 4)
            swing = leg_phase >= g.duty
            lift = swing & ~self.swing
            self.liftoff = torch.where(lift[..., None], self.foot, self.liftoff)
            self.swing = swing
            # stance: the ground point under the foot moves at -(v + w x r) in the body frame
            r = self.foot[..., :2]
            w_cross_r = torch.cat((-r[..., 1:2], r[..., 0:1]), dim=-1) * w_sweep
            stance_xy = r - self.dt * (v_sweep + w_cross_r)
            # a stance foot stays within reach of its nominal foothold
            off = stance_xy - nom_xy[0]
            scale = (cfg.max_stance / off.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(max=1.0)
            stance_xy = nom_xy[0] + off * scale
            s = ((leg_phase - g.duty) / (1.0 - g.duty)).clamp(0.0, 1.0)
            blend = (s - torch.sin(2 * math.pi * s) / (2 * math.pi))[..., None]  # cycloid
            swing_xy = self.liftoff[..., :2] + (td - self.liftoff[..., :2]) * blend
            xy = torch.where(swing[..., None], swing_xy, stance_xy)
            height = (
                g.swing_height * self.activity[:, None] * 0.5 * (1 - torch.cos(2 * math.pi * s))
            )
            z = nom[:, 2] + torch.where(swing, height, dz)
            self.foot = torch.cat((xy, z[..., None]), dim=-1)
            out_feet.append(self.foot)
            out_c.append(~swing | (g.swing_height * self.activity[:, None] < 0.005))
        feet, contact = torch.stack(out_feet, dim=1), torch.stack(out_c, dim=1)  # (N, K, 4, .)
        q = kinematics.leg_ik(feet)  # (N, K, 12), clipped to the joint limits
        if cfg.load_feedforward > 0:
            on = contact.float()
            load = cfg.load_feedforward * self.weight / on.sum(-1, keepdim=True).clamp_min(1.0)
            jac = kinematics.foot_jacobian_b(q)  # (N, K, 4, 3, 3)
            tau = -(load * on)[..., None] * jac[..., 2, :]
            q = q + tau.flatten(-2) / cfg.kp
        return q, contact
