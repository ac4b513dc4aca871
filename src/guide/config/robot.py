"""Configs of the Lite3 locomotion: the trot gait (shared by every backend) and the surrogate.

The MuJoCo backend's ``MujocoConfig`` lives in :mod:`guide.config.mujoco` (it reuses
:class:`GaitConfig`). Imports nothing else of guide. Units are SI (m, s, rad); "per env"
ranges ``(lo, hi)`` are sampled uniformly for every env at every reset (domain randomization
of the low-level controller). Timing: physics / proprio sub-step ``dt`` = 0.005 s (200 Hz), controller
``dt * control_decimation`` = 0.02 s (50 Hz), policy step ``dt * substeps`` = 0.1 s (10 Hz).
"""

from __future__ import annotations

import dataclasses

from guide.config.base import ConfigError


def _check_range(owner: str, name: str, rng: tuple[float, float], lo: float | None = None) -> None:
    if len(rng) != 2 or rng[0] > rng[1]:
        raise ConfigError(f"{owner}.{name} must be a (low, high) pair with low <= high, got {rng}")
    if lo is not None and rng[0] < lo:
        raise ConfigError(f"{owner}.{name} must be >= {lo}, got {rng}")


@dataclasses.dataclass(frozen=True)
class GaitConfig:
    """Trot gait generator (``guide.robot.gait.TrotGait``), shared by every backend."""

    duty: float = 0.5
    """Fraction of the gait cycle a foot is on the ground [1] (0.5 = trot)."""
    freq_base: float = 1.8
    """Stepping frequency at zero speed [Hz]."""
    freq_per_speed: float = 0.8
    """Frequency increase per m/s of planar base speed [Hz / (m/s)]."""
    freq_per_yaw_rate: float = 0.4
    """Frequency increase per rad/s of yaw rate [Hz / (rad/s)]."""
    freq_max: float = 3.5
    """Upper bound of the stepping frequency [Hz]; swing and stance must each outlast one
    policy step (checked by the backend)."""
    swing_height: float = 0.07
    """Peak foot clearance of a swing [m] above the floor contact height."""
    raibert_gain: float = 0.06
    """Raibert feedback gain on (measured - desired) planar velocity [s]."""
    reference_tau: float = 0.05
    """Time constant of the low-pass on the desired velocity used by the Raibert feedback [s]."""
    activity_ramp: float = 0.25
    """Time to go from standing to full stepping or back [s]."""
    move_cmd_threshold: float = 0.05
    """A command component above this (m/s or rad/s) starts stepping [m/s, rad/s]."""
    move_speed_threshold: float = 0.1
    """A measured planar speed (m/s) or yaw rate (rad/s) above this keeps stepping."""
    max_reach: float = 0.30
    """Largest horizontal foot offset from its nominal position a target may ask for [m]."""

    def __post_init__(self) -> None:
        if not 0.2 <= self.duty <= 0.8:
            raise ConfigError(f"GaitConfig.duty must be in [0.2, 0.8], got {self.duty}")
        if self.freq_base <= 0 or self.freq_max < self.freq_base:
            raise ConfigError(
                f"GaitConfig needs 0 < freq_base <= freq_max, got {self.freq_base}, {self.freq_max}"
            )
        if (
            self.swing_height < 0
            or min(self.activity_ramp, self.max_reach, self.reference_tau) <= 0
        ):
            raise ConfigError(
                "GaitConfig.swing_height must be >= 0 and activity_ramp, max_reach, "
                "reference_tau > 0"
            )


@dataclasses.dataclass(frozen=True)
class LocomotionConfig:
    # Tracking-error, bias and gait-motion defaults are refitted to the MuJoCo backend's step
    # responses (docs/calibration.md, scripts/calibrate_surrogate.py) so its figures fall
    # inside the surrogate's randomization.
    """Batched surrogate of a tracking low-level controller (``SurrogateLocomotion``)."""

    dt: float = 0.005
    """Sub-step: physics and proprioception sampling period [s] (200 Hz)."""
    substeps: int = 20
    """Sub-steps per policy step [1] (policy at 10 Hz)."""
    control_decimation: int = 4
    """Sub-steps per low-level control step [1] (controller at 50 Hz)."""
    gait: GaitConfig = dataclasses.field(default_factory=GaitConfig)
    """Trot gait generator parameters."""
    # --- base twist tracking model (randomized per env) ----------------------------------------
    lag_tau: tuple[float, float] = (0.08, 0.25)
    """Time constant of the first-order lag from command to base twist [s]."""
    lin_acc_max: tuple[float, float] = (2.5, 4.0)
    """Planar acceleration limit of the base [m/s^2]."""
    yaw_acc_max: tuple[float, float] = (4.0, 8.0)
    """Yaw acceleration limit of the base [rad/s^2]."""
    gain_error: float = 0.08
    """Tracking gain per axis is ``1 + U(-gain_error, gain_error)`` [1]."""
    bias_lin: float = 0.035
    """Constant planar velocity bias per env, ``U(-b, b)``, while stepping [m/s]."""
    bias_yaw: float = 0.057
    """Constant yaw-rate bias per env, ``U(-b, b)``, while stepping [rad/s]."""
    twist_noise_lin: float = 0.06
    """Stationary std of the planar velocity tracking noise (Ornstein-Uhlenbeck) [m/s]."""
    twist_noise_yaw: float = 0.148
    """Stationary std of the yaw-rate tracking noise (Ornstein-Uhlenbeck) [rad/s]."""
    twist_noise_tau: float = 0.15
    """Correlation time of the tracking noise [s]."""
    # --- gait-induced body motion --------------------------------------------------------------
    roll_amplitude: float = 0.04
    """Roll oscillation at the stepping frequency while trotting [rad]."""
    pitch_amplitude: float = 0.015
    """Pitch oscillation at twice the stepping frequency while trotting [rad]."""
    height_amplitude: float = 0.004
    """Base height oscillation at twice the stepping frequency while trotting [m]."""
    height_amplitude_scale: tuple[float, float] = (1.0, 1.0)
    """Per-episode factor ``U(low, high)`` on ``height_amplitude``; (1, 1): the fixed bob."""
    height_phase_jitter: float = 0.0
    """Per-episode offset ``U(-j, j)`` of the height bob's phase against the gait's [rad]. With
    0 the height is a fixed function of the gait phase; physics (MuJoCo) does not keep to one,
    so an estimator trained on a jittered bob has to read the height from the legs instead."""
    pitch_per_acc: float = 0.01
    """Nose-up pitch per m/s^2 of forward acceleration [rad / (m/s^2)]."""
    roll_per_acc: float = 0.01
    """Roll (towards the outside) per m/s^2 of lateral + centripetal acceleration."""
    tilt_tau: float = 0.05
    """Time constant of the body's tilt response to acceleration [s]."""
    # --- sensors -------------------------------------------------------------------------------
    gyro_noise: float = 0.02
    """White noise std of the IMU angular velocity [rad/s]."""
    gyro_bias: float = 0.01
    """Per-env constant IMU angular-velocity bias ``U(-b, b)`` per axis [rad/s]."""
    gyro_rest_s: float = 1.0
    """The standstill before an episode that its reset frame's IMU rate averages [s]: the reset
    frame's ``ang_vel_b`` is the bias plus ``gyro_noise / sqrt(gyro_rest_s / dt)`` of white
    error per axis (a 1 s calibration at 200 Hz: 0.0014 rad/s). What the odometry prior's bias
    calibration (``NetworkConfig.odometry_gyro_bias``) subtracts; 0: the exact bias."""
    gravity_noise: float = 0.01
    """White noise std of the projected gravity [1] (unit vector)."""
    joint_pos_noise: float = 0.005
    """White noise std of the encoder joint positions [rad]."""
    joint_vel_noise: float = 0.05
    """White noise std of the encoder joint velocities [rad/s]."""
    # --- stance-load model ---------------------------------------------------------------------
    kp: float = 60.0
    """Joint PD stiffness of the low-level controller; target = desired + torque / kp [N m/rad]."""
    leg_inertia: float = 0.012
    """Effective inertia about each joint for the inertial torque of a moving leg [kg m^2]."""
    joint_damping: float = 0.1
    """Viscous joint friction added to the torque [N m s/rad]."""
    torque_limit: float = 30.0
    """Clip of the joint torques [N m] (Lite3 motors ~30 N m)."""
    # --- collisions ----------------------------------------------------------------------------
    footprint_x: tuple[float, float] = (-0.30, 0.31)
    """Body footprint (torso plus legs' reach) along body x [m]."""
    footprint_half_width: float = 0.18
    """Half width of the body footprint along body y [m]."""
    footprint_spacing: float = 0.045
    """Spacing of the sample points on the footprint's outline [m]; keep < grid resolution."""
    fall_impact_speed: float = 1.0
    """Speed into an obstacle (normal to it) above which an impact is a fall [m/s]."""

    def __post_init__(self) -> None:
        name = "LocomotionConfig"
        if self.dt <= 0 or self.substeps < 1 or self.control_decimation < 1:
            raise ConfigError(f"{name}: dt must be > 0 and substeps, control_decimation >= 1")
        if self.substeps % self.control_decimation:
            raise ConfigError(
                f"{name}.substeps ({self.substeps}) must be a multiple of control_decimation "
                f"({self.control_decimation})"
            )
        window = self.dt * self.substeps
        shortest = min(self.gait.duty, 1 - self.gait.duty) / self.gait.freq_max
        if shortest <= window:
            raise ConfigError(
                f"{name}: a swing or stance phase ({shortest:.3f} s at gait.freq_max "
                f"{self.gait.freq_max} Hz) must outlast one policy step ({window:.3f} s); "
                "lower gait.freq_max"
            )
        _check_range(name, "lag_tau", self.lag_tau, lo=1e-4)
        _check_range(name, "lin_acc_max", self.lin_acc_max, lo=1e-3)
        _check_range(name, "yaw_acc_max", self.yaw_acc_max, lo=1e-3)
        _check_range(name, "footprint_x", self.footprint_x)
        _check_range(name, "height_amplitude_scale", self.height_amplitude_scale, lo=0.0)
        if self.footprint_half_width <= 0 or self.footprint_spacing <= 0:
            raise ConfigError(f"{name}: footprint_half_width and footprint_spacing must be > 0")
        if min(self.twist_noise_tau, self.tilt_tau, self.kp, self.fall_impact_speed) <= 0:
            raise ConfigError(
                f"{name}: twist_noise_tau, tilt_tau, kp, fall_impact_speed must be > 0"
            )
        for f in (
            "gain_error",
            "bias_lin",
            "bias_yaw",
            "twist_noise_lin",
            "twist_noise_yaw",
            "gyro_noise",
            "gyro_bias",
            "gyro_rest_s",
            "gravity_noise",
            "joint_pos_noise",
            "joint_vel_noise",
            "height_phase_jitter",
        ):
            if getattr(self, f) < 0:
                raise ConfigError(f"{name}.{f} must be >= 0, got {getattr(self, f)}")

    def noiseless(self) -> LocomotionConfig:
        """The same model without noise, biases, gain errors or randomized lag (analytic tests)."""
        tau = 0.5 * (self.lag_tau[0] + self.lag_tau[1])
        lin = 0.5 * (self.lin_acc_max[0] + self.lin_acc_max[1])
        yaw = 0.5 * (self.yaw_acc_max[0] + self.yaw_acc_max[1])
        return dataclasses.replace(
            self,
            lag_tau=(tau, tau),
            lin_acc_max=(lin, lin),
            yaw_acc_max=(yaw, yaw),
            gain_error=0.0,
            bias_lin=0.0,
            bias_yaw=0.0,
            twist_noise_lin=0.0,
            twist_noise_yaw=0.0,
            gyro_noise=0.0,
            gyro_bias=0.0,
            gravity_noise=0.0,
            joint_pos_noise=0.0,
            joint_vel_noise=0.0,
        )
