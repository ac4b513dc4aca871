"""Configs of the depth camera (pinhole model, mount, crop) and of its synthetic noise.

Frames (see ``guide.sensors.camera``):

* body frame ``b``: x forward, y left, z up, origin at the base (torso) frame.
* camera frame ``c``: **x along the optical axis (forward), y left, z up** — the body
  convention, so an un-pitched camera is a translated body frame. The camera is rotated about
  its own y axis by ``pitch_deg`` (positive = nose down).
* image: row ``v`` grows downwards (towards camera -z), column ``u`` grows to the right
  (towards camera -y); pixel (v, u) has its centre at ``(v + 0.5, u + 0.5)``.

Depth is **z-depth**: the distance of the hit point along the optical axis (camera +x), not
the range along the ray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from guide.config.base import ConfigError


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole depth camera (RealSense D435i-like) mounted on the torso front."""

    hfov_deg: float = 87.0
    """Horizontal field of view of the full frame [deg], over ``width`` pixels."""
    vfov_deg: float = 58.0
    """Vertical field of view of the full frame [deg], over ``height`` pixels."""
    width: int = 106
    """Full-frame width [px] (the simulated sensor resolution, columns)."""
    height: int = 60
    """Full-frame height [px] (rows)."""
    crop_width: int = 86
    """Width of the centre crop [px]; only the crop is rendered in simulation."""
    crop_height: int = 60
    """Height of the centre crop [px]."""
    pool: int = 2
    """Average-pooling kernel and stride [px] applied to the crop (60x86 -> 30x43)."""
    pos_b: tuple[float, float, float] = (0.28, 0.0, 0.05)
    """Optical centre in the body frame [m] (x forward, y left, z up)."""
    pitch_deg: float = 15.0
    """Downward pitch of the optical axis about body y [deg]; positive looks at the floor."""
    near: float = 0.1
    """Minimum valid depth [m]; nearer values are clipped to it."""
    far: float = 5.0
    """Maximum sensing range [m] (z-depth); misses, dropout and farther hits read ``far``."""

    def __post_init__(self) -> None:
        for name in ("hfov_deg", "vfov_deg"):
            v = getattr(self, name)
            if not (0.0 < v < 180.0):
                raise ConfigError(f"CameraConfig.{name} must be in (0, 180) deg, got {v}")
        for name in ("width", "height", "crop_width", "crop_height", "pool"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ConfigError(f"CameraConfig.{name} must be a positive int, got {v!r}")
        if self.crop_width > self.width or self.crop_height > self.height:
            raise ConfigError(
                f"CameraConfig crop {self.crop_height}x{self.crop_width} must fit in the frame "
                f"{self.height}x{self.width}"
            )
        if (self.width - self.crop_width) % 2 or (self.height - self.crop_height) % 2:
            raise ConfigError(
                "CameraConfig: frame minus crop must be even on both axes (centre crop), got "
                f"frame {self.height}x{self.width}, crop {self.crop_height}x{self.crop_width}"
            )
        if self.crop_width % self.pool or self.crop_height % self.pool:
            raise ConfigError(
                f"CameraConfig: crop {self.crop_height}x{self.crop_width} must be divisible by "
                f"pool={self.pool}"
            )
        if len(self.pos_b) != 3 or not all(math.isfinite(float(x)) for x in self.pos_b):
            raise ConfigError(f"CameraConfig.pos_b must be 3 finite floats [m], got {self.pos_b}")
        if not (-90.0 < self.pitch_deg < 90.0):
            raise ConfigError(f"CameraConfig.pitch_deg must be in (-90, 90), got {self.pitch_deg}")
        if not (0.0 <= self.near < self.far):
            raise ConfigError(
                f"CameraConfig needs 0 <= near < far [m], got near={self.near}, far={self.far}"
            )

    @property
    def out_height(self) -> int:
        """Rows of the policy frame (crop_height / pool), 30 by default."""
        return self.crop_height // self.pool

    @property
    def out_width(self) -> int:
        """Columns of the policy frame (crop_width / pool), 43 by default."""
        return self.crop_width // self.pool

    @property
    def fx(self) -> float:
        """Horizontal focal length [px] of the full frame."""
        return 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        """Vertical focal length [px] of the full frame."""
        return 0.5 * self.height / math.tan(math.radians(self.vfov_deg) / 2.0)


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Synthetic depth noise of the paper's appendix, applied in this order before
    clip / normalize / crop / pool. Every stage can be switched off.

    The paper gives sigma, the dropout value (max range) and the quantization step; the
    dropout rectangle count, probability and sizes are our choice (not in the paper)."""

    gaussian: bool = True
    """Add zero-mean Gaussian noise to valid pixels (depth < far)."""
    sigma: float = 0.03
    """Standard deviation of the Gaussian noise [m]."""
    dropout: bool = True
    """Set random axis-aligned rectangles of the frame to ``far`` (sensing failures)."""
    dropout_regions: int = 2
    """Number of candidate rectangles per frame; each is active independently."""
    dropout_prob: float = 0.5
    """Probability that one candidate rectangle is active in a frame [-]."""
    dropout_min_frac: float = 0.05
    """Smallest rectangle side as a fraction of the frame side (height resp. width) [-]."""
    dropout_max_frac: float = 0.25
    """Largest rectangle side as a fraction of the frame side [-]."""
    quantize: bool = True
    """Round depth to multiples of ``quant_step``."""
    quant_step: float = 0.01
    """Quantization step [m]."""

    def __post_init__(self) -> None:
        if not (self.sigma >= 0.0 and math.isfinite(self.sigma)):
            raise ConfigError(
                f"DepthNoiseConfig.sigma must be finite and >= 0 [m], got {self.sigma}"
            )
        if not isinstance(self.dropout_regions, int) or self.dropout_regions < 0:
            raise ConfigError(
                f"DepthNoiseConfig.dropout_regions must be an int >= 0, got {self.dropout_regions!r}"
            )
        if not (0.0 <= self.dropout_prob <= 1.0):
            raise ConfigError(
                f"DepthNoiseConfig.dropout_prob must be in [0, 1], got {self.dropout_prob}"
            )
        if not (0.0 < self.dropout_min_frac <= self.dropout_max_frac <= 1.0):
            raise ConfigError(
                "DepthNoiseConfig needs 0 < dropout_min_frac <= dropout_max_frac <= 1, got "
                f"{self.dropout_min_frac}, {self.dropout_max_frac}"
            )
        if not (self.quant_step > 0.0 and math.isfinite(self.quant_step)):
            raise ConfigError(f"DepthNoiseConfig.quant_step must be > 0 [m], got {self.quant_step}")
