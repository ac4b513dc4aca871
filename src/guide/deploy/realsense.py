"""Intel RealSense (D435i) depth source for :class:`guide.deploy.GuidePolicyRunner`.

Optional: needs ``pyrealsense2`` (``pip install 'guide[realsense]'``). Importing this module
works without it; constructing :class:`RealSenseDepth` raises an ImportError that says what to
install. Nothing else of ``guide.deploy`` depends on it.

As in the paper's deployment, each frame goes through the SDK's own post-processing — depth to
disparity, spatial filter, temporal filter, back to depth (``RealSenseConfig``) — and is handed
to the runner as z-depth in metres, ``(height, width)`` float32, with 0 where the sensor has
no data (the runner reads those pixels as ``far``, like the simulated dropout). The structural
preprocessing (clip, normalize, crop, pool) is the runner's, shared with simulation. A raw
uint16 frame handed to the runner directly needs its unit (``PolicyRunnerConfig.depth_scale``
or ``step(..., depth_scale=)``: the runner converts with :func:`z16_to_metres`); without one
the runner refuses it rather than read millimetres as metres.

Pick a stream that is an integer multiple of the policy's camera model (the default 424x240 is
4x the 106x60 model, with the D435i's ~87x58 deg depth FOV); :meth:`RealSenseDepth.fov_deg`
reports the stream's actual FOV so it can be checked against ``runner.camera``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from guide.config.deploy import RealSenseConfig

INSTALL_HINT = (
    "guide.deploy.realsense needs the Intel RealSense SDK Python bindings: "
    "pip install 'guide[realsense]' (or pip install pyrealsense2)"
)


def _import_rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        raise ImportError(INSTALL_HINT) from err
    return rs


def z16_to_metres(raw: np.ndarray, depth_scale: float) -> np.ndarray:
    """Convert a Z16 depth image to metres.

    Args:
        raw: ``(H, W)`` uint16 depth units as the SDK delivers them (0 = no data).
        depth_scale: metres per unit (``depth_sensor.get_depth_scale()``, 0.001 on a D435i).

    Returns:
        ``(H, W)`` float32 z-depth in metres, 0 where there is no data.
    """
    a = np.asarray(raw)
    if a.ndim != 2 or a.dtype != np.uint16:
        raise ValueError(f"raw depth must be a 2-D uint16 image, got {a.dtype} {a.shape}")
    if not (depth_scale > 0 and math.isfinite(depth_scale)):
        raise ValueError(f"depth_scale must be > 0 m per unit, got {depth_scale}")
    return a.astype(np.float32) * np.float32(depth_scale)


class RealSenseDepth:
    """A started RealSense depth stream with the SDK's spatial and temporal filters.

    Args:
        cfg: stream mode and filter settings.
        serial: device serial number to open (default: the first camera found).

    Use as a context manager, or call :meth:`start` / :meth:`stop`; :meth:`read` returns the
    newest filtered frame in metres.
    """

    def __init__(self, cfg: RealSenseConfig | None = None, serial: str | None = None) -> None:
        self._rs = _import_rs()
        self.cfg = cfg or RealSenseConfig()
        self.serial = serial
        self._pipe: Any = None
        self.depth_scale: float | None = None
        rs, c = self._rs, self.cfg
        self._filters: list[Any] = []
        spatial = rs.spatial_filter()
        spatial.set_option(rs.option.filter_magnitude, c.spatial_magnitude)
        spatial.set_option(rs.option.filter_smooth_alpha, c.spatial_smooth_alpha)
        spatial.set_option(rs.option.filter_smooth_delta, c.spatial_smooth_delta)
        spatial.set_option(rs.option.holes_fill, c.spatial_holes_fill)
        temporal = rs.temporal_filter()
        temporal.set_option(rs.option.filter_smooth_alpha, c.temporal_smooth_alpha)
        temporal.set_option(rs.option.filter_smooth_delta, c.temporal_smooth_delta)
        temporal.set_option(rs.option.holes_fill, c.temporal_persistence)
        if c.use_disparity_domain:
            self._filters = [rs.disparity_transform(True), spatial, temporal]
            self._filters.append(rs.disparity_transform(False))
        else:
            self._filters = [spatial, temporal]

    def start(self) -> RealSenseDepth:
        """Open the device and start the depth stream (``cfg.width x cfg.height @ cfg.fps``)."""
        rs, c = self._rs, self.cfg
        pipe = rs.pipeline()
        conf = rs.config()
        if self.serial:
            conf.enable_device(self.serial)
        conf.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        profile = pipe.start(conf)
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self._profile = profile
        self._pipe = pipe
        return self

    def stop(self) -> None:
        """Stop the stream (safe to call twice)."""
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None

    def __enter__(self) -> RealSenseDepth:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view of the running depth stream, degrees."""
        if self._pipe is None:
            raise RuntimeError("start() the stream first")
        stream = self._profile.get_stream(self._rs.stream.depth).as_video_stream_profile()
        intr = stream.get_intrinsics()
        return (
            math.degrees(2.0 * math.atan(intr.width / (2.0 * intr.fx))),
            math.degrees(2.0 * math.atan(intr.height / (2.0 * intr.fy))),
        )

    def read(self, timeout_ms: int = 1000) -> np.ndarray:
        """Wait for the next depth frame, filter it, and return ``(height, width)`` float32
        z-depth in metres (0 = no data). Raises RuntimeError if the stream is not started or
        no frame arrives in ``timeout_ms``."""
        if self._pipe is None or self.depth_scale is None:
            raise RuntimeError("start() the stream first")
        frames = self._pipe.wait_for_frames(timeout_ms)
        frame = frames.get_depth_frame()
        if not frame:
            raise RuntimeError("RealSense returned no depth frame")
        for f in self._filters:
            frame = f.process(frame)
        return z16_to_metres(np.asanyarray(frame.get_data()), self.depth_scale)
