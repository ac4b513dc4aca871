"""Network configuration: widths and depths of the GUIDE actor-critic, presets and ablation variants.

``NetworkConfig`` holds every width / depth; ``NETWORK_PRESETS`` names a CPU-sized ``small`` and
a ``paper``-scale instance. ``VARIANTS`` maps each ablation of the paper to a ``VariantSpec``
of switches (which anchor heads exist, which proprio stream is used, oracle inputs, critics).
Use :func:`guide.config.base.select` to look a name up (unknown -> ConfigError listing valid ones).
"""

from __future__ import annotations

import dataclasses

from guide.config.base import ConfigError, select


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Widths and depths of :class:`guide.networks.GuideActorCritic` (all sizes in features)."""

    prop_dim: int = 64
    """Token width of both proprioceptive streams (frame encoders, attention layers)."""
    prop_heads: int = 4
    """Attention heads of the proprioceptive self-attention layers (must divide ``prop_dim``)."""
    high_layers: int = 1
    """Self-attention blocks over the high-frequency (200 Hz) frame tokens."""
    joint_layers: int = 1
    """Joint self-attention blocks over ``[low-frequency tokens, z_h]``."""
    ffn_mult: int = 2
    """Feed-forward width of every attention block, as a multiple of its token width."""
    prop_gru_dim: int = 128
    """Hidden size of the proprioceptive GRU; also the width of the proprio token ``z_p``."""
    anchor_hidden: tuple[int, ...] = (64,)
    """Hidden widths of each spatial-anchor MLP head (velocity, target, spawn)."""
    depth_channels: tuple[int, ...] = (16, 32, 32)
    """Output channels of the shared per-frame depth CNN layers (each stride 2)."""
    depth_kernels: tuple[int, ...] = (5, 3, 3)
    """Kernel sizes of the depth CNN layers (same length as ``depth_channels``), in pixels."""
    depth_dim: int = 64
    """Width of a depth frame feature and of the temporal / cross-attention tokens."""
    depth_heads: int = 4
    """Heads of the depth temporal self-attention and the cross-attention (divides ``depth_dim``)."""
    depth_layers: int = 1
    """Temporal self-attention blocks over the 8 depth-frame features."""
    spatial_gru_dim: int = 128
    """Hidden size of the spatial GRU; also the width of the spatial latent ``z_s``."""
    actor_hidden: tuple[int, ...] = (256, 128)
    """Hidden widths of the actor MLP."""
    input_scaling: bool = True
    """Map every input by fixed physical scales (``guide.networks.scaling``) before the
    encoders: episode time, joint velocities and metre-sized goal offsets come in O(1)."""
    odometry_prior: bool = False
    """Integrate the base pose in the spawn frame from the proprio frames (executed command,
    gyro yaw rate; ``guide.networks.odometry``) in the recurrent state, and let the goal and
    spawn heads predict corrections to the anchors it gives. False: the paper's heads, which
    learn the integration themselves (``cpu`` sets True: docs/training.md)."""
    odometry_velocity: str = "command"
    """What velocity the odometry prior integrates: ``"command"``, the executed command of
    every frame (wrong whenever the base does not follow it: a wall, a slip), or ``"head"``,
    the velocity head's estimate of the step (needs a variant with the velocity head; the goal
    and spawn losses then train it through the integration as well)."""
    odometry_gyro_bias: bool = False
    """Calibrate the gyro's bias: the odometry prior subtracts the yaw rate of the episode's
    reset frame (the robot standing still: ``LocomotionConfig.gyro_rest_s``, the deploy
    runner's ``rest_frames``) from every later frame's, and keeps it in the recurrent state
    (``pose`` gains a fourth value). False: the raw yaw rate, bias included."""
    proprio_dt: float = 0.005
    """Period of the proprio frames the odometry prior integrates [s] (200 Hz)."""
    time_saturation_s: float = 0.0
    """Clamp the episode-time input of the actor at this many seconds; 0 = no clamp. For a
    preset that trains shorter episodes than the 60 s benchmark (``cpu-ppo``: 20 s), so the
    policy never sees a time it was not trained on."""
    init_log_std: float = -0.5
    """Initial value of the state-independent log standard deviation of each action (log of
    m/s or rad/s)."""
    critic_hidden: tuple[int, ...] = (256, 128)
    """Hidden widths of each value network's MLP over [vector features, map features]."""
    critic_vec_dim: int = 128
    """Width of each critic's privileged-vector encoder output."""
    map_channels: tuple[int, ...] = (8, 16, 32)
    """Channels of each critic's map CNN; the first layer is a stride-``map_stride`` patchify
    conv, the others 3x3 stride 2."""
    map_stride: int = 4
    """Kernel and stride of the first map-CNN layer, in map cells (60 / 4 -> 15 x 15)."""
    map_dim: int = 128
    """Width of each critic's map feature."""
    huber_delta: float = 1.0
    """Threshold of the Huber loss on the target and spawn anchors, in metres (or rad for yaw)."""
    no_high_freq_stride: int = 4
    """``no-high-freq`` variant: keep every this-many 200 Hz frames ending at the newest one
    (4 -> 5 frames at 50 Hz)."""

    def __post_init__(self) -> None:
        positive = (
            "prop_dim prop_heads ffn_mult prop_gru_dim depth_dim depth_heads spatial_gru_dim "
            "critic_vec_dim map_stride map_dim no_high_freq_stride"
        ).split()
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"NetworkConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("high_layers", "joint_layers", "depth_layers"):
            if getattr(self, name) < 1:
                raise ConfigError(f"NetworkConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.prop_dim % self.prop_heads:
            raise ConfigError(
                f"NetworkConfig.prop_heads ({self.prop_heads}) must divide prop_dim ({self.prop_dim})"
            )
        if self.depth_dim % self.depth_heads:
            raise ConfigError(
                f"NetworkConfig.depth_heads ({self.depth_heads}) must divide depth_dim "
                f"({self.depth_dim})"
            )
        if len(self.depth_channels) != len(self.depth_kernels) or not self.depth_channels:
            raise ConfigError(
                "NetworkConfig.depth_channels and depth_kernels must be non-empty and equally long, "
                f"got {self.depth_channels} and {self.depth_kernels}"
            )
        if not self.map_channels:
            raise ConfigError("NetworkConfig.map_channels must be non-empty")
        if self.huber_delta <= 0:
            raise ConfigError(f"NetworkConfig.huber_delta must be > 0, got {self.huber_delta}")
        if self.odometry_velocity not in ("command", "head"):
            raise ConfigError(
                "NetworkConfig.odometry_velocity must be 'command' or 'head', got "
                f"{self.odometry_velocity!r}"
            )
        if self.odometry_gyro_bias and not self.odometry_prior:
            raise ConfigError("NetworkConfig.odometry_gyro_bias calibrates the odometry prior: "
                              "it needs odometry_prior=True")


@dataclasses.dataclass(frozen=True)
class VariantSpec:
    """Switches of one ablation variant (the paper's Section 4.1)."""

    high_freq: bool = True
    """True: the 20 x 200 Hz stream feeds the high-frequency branch; False (``no-high-freq``):
    only the 50 Hz history (``prop_high`` subsampled by ``NetworkConfig.no_high_freq_stride``)."""
    predict_vel: bool = True
    """Velocity anchor head exists, is trained and feeds the actor."""
    predict_goal: bool = True
    """Target anchor head exists, is trained and feeds the actor."""
    predict_spawn: bool = True
    """Spawn anchor head exists, is trained and feeds the actor."""
    gt_inference: bool = False
    """Ground-truth ``goal_b`` / ``spawn_b`` replace the predictions at inference
    (``act(..., deterministic=True)``); training is as ``full``."""
    gt_train: bool = False
    """No estimator at all: ground-truth ``goal_b`` / ``spawn_b`` are actor inputs at every step."""
    multi_critic: bool = True
    """One value network per reward group; False: one value network for the summed return."""


VARIANTS: dict[str, VariantSpec] = {
    "full": VariantSpec(),
    "no-high-freq": VariantSpec(high_freq=False),
    "no-target": VariantSpec(predict_goal=False),
    "no-spawn": VariantSpec(predict_spawn=False),
    "no-velocity": VariantSpec(predict_vel=False),
    "single-critic": VariantSpec(multi_critic=False),
    "gt-inference": VariantSpec(gt_inference=True),
    "gt-train": VariantSpec(
        predict_vel=False, predict_goal=False, predict_spawn=False, gt_train=True
    ),
}
"""Ablation variants by name; ``select(VARIANTS, name, "variant")``."""

NETWORK_PRESETS: dict[str, NetworkConfig] = {
    "small": NetworkConfig(),
    "paper": NetworkConfig(
        prop_dim=128,
        prop_heads=4,
        high_layers=2,
        joint_layers=2,
        prop_gru_dim=256,
        anchor_hidden=(128, 64),
        depth_channels=(32, 64, 64),
        depth_dim=128,
        depth_heads=4,
        depth_layers=2,
        spatial_gru_dim=256,
        actor_hidden=(512, 256, 128),
        critic_hidden=(512, 256, 128),
        critic_vec_dim=256,
        map_channels=(32, 64, 64),
        map_dim=256,
    ),
}
"""Named network sizes: ``small`` (CPU training, tests) and ``paper`` (GPU scale)."""


def get_variant(name: str) -> VariantSpec:
    """The ``VariantSpec`` named ``name``; unknown -> ConfigError listing the valid variants."""
    return select(VARIANTS, name, "variant")
