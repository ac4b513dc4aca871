"""MuJoCo physics backend configuration: the Lite3 model, joint PD servos, the trot controller.

Imports nothing else of guide. SI units: m, s, rad, N m, kg. Frames: body x forward, y left,
z up; joint order FL, FR, HL, HR x (HipX, HipY, Knee).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from guide.config.base import ConfigError
from guide.config.robot import GaitConfig


@dataclass(frozen=True)
class MujocoConfig:
    """Physics, actuation, low-level trot controller and termination of the MuJoCo backend."""

    # --- physics -------------------------------------------------------------------------
    control_dt: float = 0.005
    """Proprio sampling / PD set-point period [s] (200 Hz); one policy step = 20 of these."""
    physics_substeps: int = 1
    """MuJoCo steps per 200 Hz tick; the physics timestep is ``control_dt / physics_substeps``."""
    controller_decimation: int = 4
    """200 Hz ticks per low-level controller update (4 -> the controller runs at 50 Hz)."""
    substeps_per_policy_step: int = 20
    """200 Hz ticks per ``step()`` call (20 -> a 10 Hz navigation policy)."""
    solver_iterations: int = 20
    """Constraint solver iterations per physics step [-]."""
    floor_friction: float = 1.0
    """Sliding friction coefficient of the foot-floor contact [-] (MuJoCo takes the max)."""
    nthread: int = 0
    """Worker threads of ``mujoco.batch.Batch`` (0: all CPU cores)."""

    # --- joint PD servos ------------------------------------------------------------------
    kp: float = 60.0
    """Joint position gain [N m / rad] (all 12 joints)."""
    kd: float = 1.5
    """Joint velocity gain [N m s / rad]."""
    torque_limit: float = 30.0
    """Symmetric joint torque limit [N m] (Lite3: ~30 N m)."""
    armature: float = 0.01
    """Reflected rotor inertia added to every joint [kg m^2]."""

    # --- trot controller (50 Hz) ------------------------------------------------------------
    base_height: float = 0.335
    """Commanded height of the base frame above the floor [m]; the surrogate stands at the FK
    height of its default pose (0.336 m), so both backends show the same joint posture."""
    gait: GaitConfig = field(
        default_factory=lambda: GaitConfig(
            freq_base=2.2, freq_per_speed=1.4, freq_per_yaw_rate=0.0, raibert_gain=0.12
        )
    )
    """Trot gait parameters (the surrogate's GaitConfig: duty, frequency law, swing height,
    Raibert gain, activity ramp). Physics needs quicker steps than the surrogate's defaults
    (2.2 Hz + 1.4 Hz/(m/s) vs 1.8 + 0.8) and twice its Raibert gain to stay upright at
    0.8 m/s sideways."""
    velocity_gain: float = 0.4
    """Stance sweep feedback: sweep speed = cmd + gain * (cmd - measured) [-]."""
    yaw_rate_gain: float = 0.5
    """Stance rotation feedback: rate = wz_cmd + gain * (wz_cmd - wz_measured) [-]."""
    velocity_ki: float = 2.0
    """Integral gain on the twist error added to the stance sweep [1/s] (removes slip bias)."""
    integral_limit: float = 0.5
    """Bound on the integral correction [m/s, rad/s]."""
    attitude_kp: float = 0.5
    """Leg-length correction per radian of roll / pitch, times the hip lever arm [m / (rad m)]."""
    attitude_kd: float = 0.03
    """Leg-length correction per rad/s of roll / pitch rate, times the lever arm [m s / (rad m)]."""
    load_feedforward: float = 1.0
    """Fraction of the robot's weight fed forward as stance-leg joint torques ``-J^T f`` [-]."""
    max_stance: float = 0.22
    """Bound on a stance foot's planar distance from its nominal foothold [m]."""
    cmd_max: tuple[float, float, float] = (1.5, 0.8, 0.8)
    """Magnitude limit of the tracked command [vx m/s, vy m/s, wz rad/s]."""

    # --- termination / contact reading -------------------------------------------------------
    fall_tilt: float = 1.0
    """A fall: angle between body z and world z above this [rad]."""
    fall_height: float = 0.14
    """A fall: base height below this [m]."""
    contact_force_threshold: float = 1.0
    """Foot contact when the foot's normal force exceeds this [N]."""
    init_noise_q: float = 0.0
    """Uniform noise on the joint angles at reset [rad] (seeded per backend)."""
    gyro_noise: float = 0.02
    """White noise std of the IMU angular velocity in the frames [rad/s] (surrogate: 0.02)."""
    gravity_noise: float = 0.01
    """White noise std of the projected gravity in the frames [1] (surrogate: 0.01)."""
    joint_pos_noise: float = 0.005
    """White noise std of the encoder joint positions in the frames [rad] (surrogate: 0.005)."""
    joint_vel_noise: float = 0.05
    """White noise std of the encoder joint velocities in the frames [rad/s] (surrogate: 0.05)."""

    def __post_init__(self) -> None:
        positive = {
            "control_dt": self.control_dt,
            "kp": self.kp,
            "torque_limit": self.torque_limit,
            "base_height": self.base_height,
            "fall_height": self.fall_height,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ConfigError(f"MujocoConfig.{name} must be > 0, got {value}")
        for name in ("physics_substeps", "controller_decimation", "substeps_per_policy_step"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"MujocoConfig.{name} must be an int >= 1, got {value!r}")
        if self.substeps_per_policy_step % self.controller_decimation:
            raise ConfigError(
                "MujocoConfig.substeps_per_policy_step must be a multiple of "
                f"controller_decimation, got {self.substeps_per_policy_step} and "
                f"{self.controller_decimation}"
            )
        window = self.control_dt * self.controller_decimation
        shortest = min(self.gait.duty, 1 - self.gait.duty) / self.gait.freq_max
        if shortest <= window:
            raise ConfigError(
                f"MujocoConfig: a swing or stance phase ({shortest:.3f} s) must outlast one "
                f"controller update ({window:.3f} s); lower gait.freq_max"
            )
        if not 0.2 <= self.base_height <= 0.38:
            raise ConfigError(
                f"MujocoConfig.base_height must be in [0.2, 0.38] m (leg reach), got "
                f"{self.base_height}"
            )
        for name in ("gyro_noise", "gravity_noise", "joint_pos_noise", "joint_vel_noise"):
            if getattr(self, name) < 0:
                raise ConfigError(f"MujocoConfig.{name} must be >= 0, got {getattr(self, name)}")
        if len(self.cmd_max) != 3 or min(self.cmd_max) <= 0:
            raise ConfigError(f"MujocoConfig.cmd_max must be 3 positive floats, got {self.cmd_max}")

    @property
    def physics_dt(self) -> float:
        """MuJoCo timestep [s]."""
        return self.control_dt / self.physics_substeps

    def noiseless(self) -> MujocoConfig:
        """The same backend without sensor noise in the frames (convention / calibration checks)."""
        return dataclasses.replace(
            self, gyro_noise=0.0, gravity_noise=0.0, joint_pos_noise=0.0, joint_vel_noise=0.0
        )
