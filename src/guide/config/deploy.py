"""Configs of the export step and of the onboard runtime (``guide.deploy``).

The exported ONNX file carries everything the policy was trained with (observation layout,
timing, camera model, command filter); these configs hold only what is chosen at export or on
the robot: the opset, the parity check, the halt rule and the fault handling of the runner, and
the RealSense filter settings.
"""

from __future__ import annotations

import dataclasses
import math

from guide.config.base import ConfigError


@dataclasses.dataclass(frozen=True)
class ExportConfig:
    """How ``guide.deploy.export_onnx`` writes and checks the ONNX graph."""

    opset: int = 17
    """ONNX opset version passed to ``torch.onnx.export`` (must be >= 17)."""

    parity_tolerance: float = 1e-5
    """Largest allowed ``|onnxruntime - torch| / max(1, |torch|)`` over the export self-check:
    absolute in output units (m/s, rad/s, m, rad) for values up to 1, relative above (the
    recurrent state). Export fails above it."""

    parity_steps: int = 6
    """Recurrent steps (with one state reset half-way) run by the export self-check."""

    parity_seed: int = 0
    """Seed of the random inputs of the export self-check."""


@dataclasses.dataclass(frozen=True)
class PolicyRunnerConfig:
    """Behaviour of ``GuidePolicyRunner`` on the robot: halt rule, fault handling, and the
    limits past which an input is physically impossible (a fault, zero twist)."""

    halt_radius: float = 0.2
    """The runner halts when its own target estimate satisfies |g_hat_xy| < halt_radius, m."""

    latch_halt: bool = True
    """Once halted, stay halted (zero twist) until the next ``reset``; if False the halt flag is
    re-evaluated at every step."""

    min_new_proprio_frames: int = 15
    """Fewest 200 Hz proprio frames that must arrive between two 10 Hz steps (20 nominal),
    counted since the previous step whether it was good or a fault; fewer is a
    ``missing_proprio`` fault, none at all a ``stale_proprio`` fault (zero twist), count."""

    max_invalid_depth_fraction: float = 0.5
    """Largest fraction of 'no data' (<= 0) pixels in one depth frame before the frame is a
    ``invalid_depth`` fault (zero twist), in [0, 1]."""

    intra_op_threads: int = 1
    """onnxruntime intra-op threads (the paper runs one policy on a Jetson CPU), count."""

    depth_scale: float | None = None
    """Metres per unit of an integer (uint16 Z16) depth frame handed to ``step`` (a D435i:
    0.001, ``depth_sensor.get_depth_scale()``); the runner converts it with
    ``guide.deploy.realsense.z16_to_metres``. None: integer frames are refused (ValueError), as
    raw millimetres read as metres put every obstacle beyond ``far``. ``step(...,
    depth_scale=)`` overrides it per call."""

    max_depth_m: float = 100.0
    """Largest physically possible depth pixel, m (a D435i sees ~10 m; Z16 at 1 mm per unit
    tops out at 65.5 m); a frame with a pixel above it or below 0 is an ``implausible_depth``
    fault (wrong units or a corrupt frame)."""

    joint_limit_margin: float = 0.5
    """How far a joint angle ``q`` or target ``q_target_prev`` may lie outside the Lite3 joint
    range (``guide.robot.lite3.JOINT_LOWER`` / ``JOINT_UPPER``) before the frame is
    ``implausible_proprio``, rad."""

    max_joint_speed: float = 150.0
    """Largest plausible |dq| per joint, rad/s: 7.5x the Lite3 motor speed limit
    (``guide.robot.lite3.MAX_JOINT_SPEED``, 20 rad/s), since the simulator's gait targets spike
    to ~90 rad/s at swing onset and the policy was trained on them."""

    max_ang_vel: float = 50.0
    """Largest plausible |IMU angular rate| per axis, rad/s: above the 2000 deg/s (34.9 rad/s)
    full scale of common MEMS gyros (the simulator reaches ~30 rad/s in collisions)."""

    gravity_norm_tolerance: float = 0.3
    """Largest plausible ``| |gravity_b| - 1 |`` of the projected gravity (a unit vector), [1]."""

    max_command_factor: float = 2.0
    """``a_prev`` (the executed twist) may reach this multiple of the Lite3 command limits
    (``guide.robot.lite3.COMMAND_LIMITS``) before the frame is ``implausible_proprio``, [1]."""

    max_goal_distance: float = 100.0
    """Largest accepted ``|goal0_xy|`` at ``reset``, m (benchmark layouts are 12 m across);
    beyond it, or a ``|yaw|`` above 2 pi rad, ``reset`` raises ValueError."""

    def __post_init__(self) -> None:
        positive = {
            "max_depth_m": self.max_depth_m,
            "joint_limit_margin": self.joint_limit_margin,
            "max_joint_speed": self.max_joint_speed,
            "max_ang_vel": self.max_ang_vel,
            "gravity_norm_tolerance": self.gravity_norm_tolerance,
            "max_command_factor": self.max_command_factor,
            "max_goal_distance": self.max_goal_distance,
        }
        if self.depth_scale is not None:
            positive["depth_scale"] = self.depth_scale
        for name, v in positive.items():
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"PolicyRunnerConfig.{name} must be finite and > 0, got {v}")
        if not 0.0 <= self.max_invalid_depth_fraction <= 1.0:
            raise ConfigError(
                "PolicyRunnerConfig.max_invalid_depth_fraction must be in [0, 1], got "
                f"{self.max_invalid_depth_fraction}"
            )
        if self.min_new_proprio_frames < 1 or self.intra_op_threads < 1:
            raise ConfigError(
                "PolicyRunnerConfig.min_new_proprio_frames and intra_op_threads must be >= 1, "
                f"got {self.min_new_proprio_frames}, {self.intra_op_threads}"
            )


@dataclasses.dataclass(frozen=True)
class RealSenseConfig:
    """Intel RealSense D435i stream and SDK post-processing filters (``guide.deploy.realsense``)."""

    width: int = 424
    """Depth stream width, pixels (a D435i depth mode)."""

    height: int = 240
    """Depth stream height, pixels (a D435i depth mode)."""

    fps: int = 30
    """Depth stream frame rate, Hz; the runner consumes the newest filtered frame at 10 Hz."""

    spatial_magnitude: int = 2
    """Spatial filter iterations (``rs.option.filter_magnitude``), 1..5."""

    spatial_smooth_alpha: float = 0.5
    """Spatial filter alpha (``rs.option.filter_smooth_alpha``), in [0.25, 1]."""

    spatial_smooth_delta: float = 20.0
    """Spatial filter step threshold (``rs.option.filter_smooth_delta``), disparity units 1..50."""

    spatial_holes_fill: int = 0
    """Spatial filter hole filling (``rs.option.holes_fill``), 0 (off) .. 5 (unlimited)."""

    temporal_smooth_alpha: float = 0.4
    """Temporal filter alpha (``rs.option.filter_smooth_alpha``), in [0, 1]."""

    temporal_smooth_delta: float = 20.0
    """Temporal filter step threshold (``rs.option.filter_smooth_delta``), 1..100."""

    temporal_persistence: int = 3
    """Temporal filter persistence mode (``rs.option.holes_fill``), 0..8 (3 = valid in 2 of last
    4 frames)."""

    use_disparity_domain: bool = True
    """Run the spatial / temporal filters in the disparity domain, as the SDK recommends."""


EXPORT = ExportConfig()
RUNNER = PolicyRunnerConfig()
REALSENSE = RealSenseConfig()
