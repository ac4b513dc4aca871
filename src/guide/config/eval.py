"""Benchmark settings and evaluation options (the paper's Section 4.1).

Each setting fixes a terrain kind, a difficulty level and a geodesic goal-distance range; the
layouts and spawn/goal pairs of a setting are a pure function of the evaluation seed, drawn
from a seed space disjoint from training seeds (see :func:`layout_seeds`).
"""

from __future__ import annotations

import dataclasses
import math

from guide.config.base import ConfigError, select

#: Training layouts use seeds below this; evaluation layouts use seeds at or above it.
EVAL_SEED_BASE = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class EvalSetting:
    """One benchmark setting."""

    name: str
    """Setting name, e.g. ``"maze-hard"``."""
    kind: str
    """Terrain kind: ``"maze"`` or ``"cluttered"``."""
    level: float
    """Terrain difficulty in [0, 1] (maze: grid size; clutter: obstacle density)."""
    goal_distance: tuple[float, float]
    """Range of the geodesic spawn-to-goal distance [m]."""


SETTINGS: dict[str, EvalSetting] = {
    s.name: s
    for s in (
        EvalSetting("cluttered-easy", "cluttered", 0.3, (2.0, 6.0)),
        EvalSetting("cluttered-hard", "cluttered", 0.9, (3.0, 8.0)),
        EvalSetting("maze-easy", "maze", 0.25, (3.0, 8.0)),
        EvalSetting("maze-hard", "maze", 1.0, (5.0, 12.0)),
    )
}


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """How a benchmark run is sized and scored."""

    layouts: int = 50
    """Distinct layouts per setting."""
    episodes: int = 1000
    """Episodes per setting, spread evenly over the layouts."""
    seed: int = 0
    """Evaluation seed: fixes layouts and spawn/goal pairs (disjoint from training seeds)."""
    num_envs: int = 100
    """Episodes simulated in parallel."""
    success_radius: float = 0.2
    """SR counts an episode once the base comes within this distance of the goal [m] (the
    paper's SR: "reaching within a 0.2 m radius of the goal"); the episode ends there and its
    duration is the arrival time."""
    success_heading: float = math.pi
    """... with a yaw error below this [rad]; pi (default) = any heading, the paper's SR. 0.5 is
    the training success criterion (``EnvConfig.success_heading``), a stricter pose SR."""
    success_hold_s: float = 0.0
    """... held for this long [s]; 0 (default) = the first arrival counts, the paper's SR. 0.5
    is the training criterion (``EnvConfig.success_hold_s``)."""
    halt_radius: float = 0.2
    """Deployment mode: the robot halts when its own estimate ``|g_hat_xy|`` is below this [m]."""
    timeout_s: float = 60.0
    """Episode time limit [s]; failed episodes count this long in AT."""
    deterministic: bool = True
    """Use the policy's mean action (no sampling)."""
    deployment_mode: bool = True
    """Also run every episode in deployment mode (halt on own estimate) to measure FD."""
    depth_noise: bool = True
    """Keep the simulated depth noise on during evaluation (as in training)."""

    def __post_init__(self) -> None:
        if self.layouts < 1 or self.episodes < self.layouts or self.num_envs < 1:
            raise ConfigError(
                "eval needs layouts (--layouts) >= 1, episodes (--episodes) >= layouts and "
                f"num_envs (--num-envs) >= 1; got layouts {self.layouts}, episodes "
                f"{self.episodes}, num_envs {self.num_envs}"
            )
        if self.timeout_s <= 0 or self.success_radius <= 0 or self.halt_radius < 0:
            raise ConfigError(
                "eval needs timeout_s > 0, success_radius > 0 and halt_radius >= 0; got "
                f"{self.timeout_s}, {self.success_radius}, {self.halt_radius}"
            )
        if not 0 < self.success_heading <= math.pi or self.success_hold_s < 0:
            raise ConfigError(
                "eval needs 0 < success_heading (--success-heading) <= pi [rad] and "
                f"success_hold_s (--success-hold-s) >= 0 [s]; got {self.success_heading}, "
                f"{self.success_hold_s}"
            )


def get_setting(name: str) -> EvalSetting:
    """The setting called ``name``; an unknown name raises ConfigError listing the valid ones."""
    return select(SETTINGS, name, "setting")


def layout_seeds(setting: EvalSetting, cfg: EvalConfig) -> list[int]:
    """The layout seeds of ``setting`` for ``cfg.seed``: disjoint from training and settings."""
    index = list(SETTINGS).index(setting.name)
    base = EVAL_SEED_BASE + cfg.seed * 100_000 + index * 10_000
    return [base + i for i in range(cfg.layouts)]
