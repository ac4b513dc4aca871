"""Configuration of the benchmark harness (``guide bench``).

Only ``guide.config.base`` is imported, so this module can move to ``guide/config/bench.py``
verbatim. ``BENCH_PRESETS`` holds ``full`` (the figures the lead reports) and ``quick`` (a few
minutes on 2 cores; smaller sizes, fewer repeats).
"""

from __future__ import annotations

import dataclasses

from guide.config.base import ConfigError, select


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """What ``guide.bench.run_benchmarks`` measures, at which sizes, and how carefully."""

    sizes: tuple[int, ...] = (64, 256, 1024)
    """Numbers of parallel envs ``N`` at which every N-keyed figure is measured [envs]."""
    train_sizes: tuple[int, ...] | None = None
    """``N`` for the whole-iteration figures (``train_samples_per_s``, ``env_fraction``,
    ``peak_memory_mb``), which cost a full PPO iteration each; None: the same as ``sizes``."""
    actor_batches: tuple[int, ...] = (1, 2048)
    """Batch sizes of ``actor_ms_per_step`` (1 = the robot, 2048 = a GPU-scale rollout) [envs]."""
    mujoco_sizes: tuple[int, ...] = (16, 64)
    """``N`` of the MuJoCo figures (a CPU physics step per env: far slower than the surrogate)."""
    terrain_levels: tuple[float, ...] = (0.0, 1.0)
    """Difficulty levels in [0, 1] of the per-tile terrain figures (keyed by level x 100)."""
    terrain_layouts: int = 8
    """Distinct tiles (seeds) a per-tile terrain figure cycles through [count]."""
    runner_depth_scale: int = 4
    """Raw depth frames of ``runner_preprocess_ms`` / ``runner_step_ms`` are this many times the
    camera model's resolution (4: a 240 x 424 D435i stream) [factor]."""
    preset: str = "cpu"
    """``guide.config.rl.TRAIN_PRESETS`` entry whose env, network and PPO settings are measured."""
    device: str = "cpu"
    """Torch device, ``"cpu"`` or ``"cuda"`` / ``"cuda:i"``."""
    repeats: int = 5
    """Timed repeats per figure; the figure is their median [count]."""
    warmup: int = 2
    """Untimed calls before timing (kernel compiles, allocator, caches) [count]."""
    min_repeat_s: float = 0.2
    """Each repeat loops the measured call until it has lasted at least this long [s]."""
    train_iterations: int = 2
    """Timed training iterations (rollout + PPO update) per size, after one warm-up rollout."""
    matmul_size: int = 2048
    """Side of the square fp32 matmul that gives the machine's dense rate for ``update_mfu``."""
    threads: int = 0
    """``torch.set_num_threads`` for the run; 0 leaves torch's default [threads]."""
    depth_threads: int = 0
    """CPU threads a depth render launch is split over; 0: the renderer's default [threads]."""
    seed: int = 0
    """Seed of the envs, models and random inputs (figures do not depend on it beyond noise)."""
    only: tuple[str, ...] = ()
    """Figure keys or family names to measure (``guide.bench.FIGURES`` / ``FAMILIES``; ``guide
    bench --list``); empty: all of them."""
    quick: bool = False
    """Label only: True when the ``quick`` preset (or ``--quick``) produced this config."""

    def __post_init__(self) -> None:
        for name in ("sizes", "actor_batches", "mujoco_sizes"):
            vals = getattr(self, name)
            if not vals or any(not isinstance(v, int) or v < 1 for v in vals):
                raise ConfigError(f"BenchConfig.{name} must be positive ints, got {vals!r}")
        if self.train_sizes is not None and (
            not self.train_sizes or any(not isinstance(v, int) or v < 1 for v in self.train_sizes)
        ):
            raise ConfigError(
                f"BenchConfig.train_sizes must be positive ints or None, got {self.train_sizes!r}"
            )
        if self.repeats < 1 or self.warmup < 0 or self.train_iterations < 1:
            raise ConfigError(
                "BenchConfig needs repeats >= 1, warmup >= 0 and train_iterations >= 1, got "
                f"{self.repeats}, {self.warmup}, {self.train_iterations}"
            )
        if not self.min_repeat_s >= 0:
            raise ConfigError(f"BenchConfig.min_repeat_s must be >= 0 [s], got {self.min_repeat_s}")
        if not self.terrain_levels or any(not 0.0 <= v <= 1.0 for v in self.terrain_levels):
            raise ConfigError(
                f"BenchConfig.terrain_levels must be levels in [0, 1], got {self.terrain_levels!r}"
            )
        if self.terrain_layouts < 1 or self.runner_depth_scale < 1:
            raise ConfigError(
                "BenchConfig.terrain_layouts and runner_depth_scale must be >= 1, got "
                f"{self.terrain_layouts}, {self.runner_depth_scale}"
            )
        if self.matmul_size < 16:
            raise ConfigError(f"BenchConfig.matmul_size must be >= 16, got {self.matmul_size}")
        if self.threads < 0 or self.depth_threads < 0:
            raise ConfigError("BenchConfig.threads and depth_threads must be >= 0")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError(f"BenchConfig.device must be cpu or cuda[:i], got {self.device!r}")

    @property
    def resolved_train_sizes(self) -> tuple[int, ...]:
        """``train_sizes`` or, when None, ``sizes``."""
        return self.sizes if self.train_sizes is None else self.train_sizes


BENCH_PRESETS: dict[str, BenchConfig] = {
    "full": BenchConfig(),
    "quick": BenchConfig(
        sizes=(64, 256),
        train_sizes=(64,),
        mujoco_sizes=(16,),
        terrain_layouts=3,
        repeats=3,
        warmup=1,
        min_repeat_s=0.05,
        train_iterations=1,
        quick=True,
    ),
}
"""Named harness settings; ``select(BENCH_PRESETS, name, "bench preset")``."""


def get_bench_config(name: str) -> BenchConfig:
    """The preset ``name``; an unknown name raises ConfigError listing the valid ones."""
    return select(BENCH_PRESETS, name, "bench preset")
