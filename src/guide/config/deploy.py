"""Configs of the export step and of the onboard runtime (``guide.deploy``).

The exported ONNX file carries everything the policy was trained with (observation layout,
timing, camera model, command filter); these configs hold only what is chosen at export or on
the robot: the opset, the parity check, the halt rule and the fault handling of the runner, and
the RealSense filter settings.
"""

from __future__ import annotations

import dataclasses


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
    """Behaviour of ``GuidePolicyRunner`` on the robot (halt rule, fault handling)."""

    halt_radius: float = 0.2
    """The runner halts when its own target estimate satisfies |g_hat_xy| < halt_radius, m."""

    latch_halt: bool = True
    """Once halted, stay halted (zero twist) until the next ``reset``; if False the halt flag is
    re-evaluated at every step."""

    min_new_proprio_frames: int = 15
    """Fewest 200 Hz proprio frames that must arrive between two 10 Hz steps (20 nominal); fewer
    is a ``missing_proprio`` fault (zero twist), count."""

    max_invalid_depth_fraction: float = 0.5
    """Largest fraction of 'no data' (<= 0) pixels in one depth frame before the frame is a
    ``invalid_depth`` fault (zero twist), in [0, 1]."""

    intra_op_threads: int = 1
    """onnxruntime intra-op threads (the paper runs one policy on a Jetson CPU), count."""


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
