"""Terrain-level and goal-distance curricula (paper, Appendix D "Training Curriculum").

The terrain curriculum works like legged_gym's: the world is a grid of tiles, one row per
difficulty level, and every env keeps its column (layout variant; maze or clutter) while moving
between rows — up one row after a success, down one row after a failed episode that made little
progress. An env promoted past the top row is sent to a random row (so hard levels keep being
revisited without the population collapsing onto them). The goal curriculum widens the range of
spawn-goal geodesic distances while the recent success rate is high.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any

import torch

from guide.config.env import CurriculumConfig, EnvConfig


def maze_columns(cfg: CurriculumConfig) -> list[bool]:
    """Per column of the tile grid: True for a maze column, False for clutter."""
    n_maze = int(round(cfg.maze_fraction * cfg.terrain_columns))
    return [c < n_maze for c in range(cfg.terrain_columns)]


def level_of_row(row: int, rows: int) -> float:
    """Terrain difficulty in [0, 1] of a tile row (0 for a single row)."""
    return 0.0 if rows <= 1 else row / (rows - 1)


class TerrainCurriculum:
    """Per-env (row, column) position on the tile grid; ``tile = row * columns + column``.

    Args:
        cfg: curriculum settings.
        num_envs: N.
        device: torch device of the index tensors.
        generator: ``torch.Generator`` (on ``device``) for the initial rows and the wrap-around.
    """

    def __init__(
        self,
        cfg: CurriculumConfig,
        num_envs: int,
        device: torch.device | str,
        generator: torch.Generator,
    ) -> None:
        if cfg.terrain_levels < 1 or cfg.terrain_columns < 1:
            raise ValueError("terrain_levels and terrain_columns must be >= 1")
        self.cfg = cfg
        self.rows = cfg.terrain_levels
        self.columns = cfg.terrain_columns
        self.generator = generator
        top = min(max(cfg.max_init_level, 0), self.rows - 1)
        self.row = torch.randint(0, top + 1, (num_envs,), generator=generator, device=device)
        # spread envs evenly over the columns so both kinds are always present
        self.column = torch.arange(num_envs, device=device) % self.columns
        self.column_is_maze = torch.tensor(maze_columns(cfg), device=device)

    @property
    def tile(self) -> torch.Tensor:
        """(N,) long tile index of each env."""
        return self.row * self.columns + self.column

    @property
    def is_maze(self) -> torch.Tensor:
        """(N,) bool: the env's column is a maze."""
        return self.column_is_maze[self.column]

    def update(
        self, env_ids: torch.Tensor, succeeded: torch.Tensor, progress: torch.Tensor
    ) -> None:
        """Move the envs whose episodes ended.

        Args:
            env_ids: (M,) long envs that ended an episode.
            succeeded: (M,) bool success of those episodes.
            progress: (M,) best fraction of the initial distance covered, in [0, 1].
        """
        if not self.cfg.terrain or env_ids.numel() == 0:
            return
        row = self.row[env_ids]
        demote = ~succeeded & (progress < self.cfg.demote_progress)
        row = row + succeeded.long() - demote.long()
        over = row >= self.rows
        if bool(over.any()):
            rand = torch.randint(
                0, self.rows, (env_ids.numel(),), generator=self.generator, device=row.device
            )
            row = torch.where(over, rand, row)
        self.row[env_ids] = row.clamp(0, self.rows - 1)

    def mean_level(self) -> float:
        """Mean difficulty in [0, 1] over envs."""
        if self.rows <= 1:
            return 0.0
        return float(self.row.float().mean()) / (self.rows - 1)


class GoalCurriculum:
    """The spawn-goal geodesic distance range ``[low, high]`` [m], widened with success.

    Every ``window`` ended episodes, if their success rate exceeds ``goal_success_rate``,
    ``high`` grows by ``goal_distance_step`` up to ``goal_distance_max``. The window scales
    with the number of envs, ``max(goal_window, goal_window_per_env * num_envs)``: episodes
    end about ``num_envs`` times as often with more envs, and a fixed count of 200 would let
    2,048 envs widen the range every few steps, before the policy has caught up.
    """

    def __init__(self, cfg: CurriculumConfig, num_envs: int = 1) -> None:
        low, high = cfg.goal_distance_init
        if not 0.0 <= low < high:
            raise ValueError(f"goal_distance_init must satisfy 0 <= low < high, got {(low, high)}")
        self.cfg = cfg
        self.window = max(int(cfg.goal_window), int(round(cfg.goal_window_per_env * num_envs)))
        self.low = float(low)
        self.high = float(high)
        self._count = 0
        self._successes = 0
        self._pending: torch.Tensor | None = None
        """Successes not yet read from the device (summed there; read when a window is full)."""
        self.last_rate = 0.0

    def update(self, succeeded: torch.Tensor) -> None:
        """Account for ended episodes (``succeeded`` (M,) bool) and widen the range if due.

        The count is the tensor's size (known on the host); the successes are summed on the
        device and read only when a window is full (no host sync in the other calls)."""
        if not self.cfg.goal:
            return
        self._count += int(succeeded.numel())
        if succeeded.numel():
            total = succeeded.sum()
            self._pending = total if self._pending is None else self._pending + total
        if self._count >= self.window:
            successes = self._successes_total()
            self.last_rate = successes / self._count
            if self.last_rate > self.cfg.goal_success_rate:
                self.high = min(self.high + self.cfg.goal_distance_step, self.cfg.goal_distance_max)
            self._count = 0
            self._successes = 0
            self._pending = None

    def _successes_total(self) -> int:
        """Successes of the current window (reads the device's pending sum)."""
        pending = 0 if self._pending is None else int(self._pending)
        return self._successes + pending

    def range(self) -> tuple[float, float]:
        """Current ``(low, high)`` [m]."""
        return self.low, self.high

    def state_dict(self) -> dict[str, float]:
        """Plain state for checkpoints."""
        return {
            "low": self.low,
            "high": self.high,
            "count": self._count,
            "successes": self._successes_total(),
            "last_rate": self.last_rate,
        }

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Restore :meth:`state_dict`."""
        self.low = float(state["low"])
        self.high = float(state["high"])
        self._count = int(state["count"])
        self._successes = int(state["successes"])
        self._pending = None
        self.last_rate = float(state["last_rate"])


def curriculum_layouts(cfg: EnvConfig, seed: int) -> list[Any]:
    """The layouts of the curriculum's tile grid, row-major (row = level, column = kind and
    variant): ``terrain_levels * terrain_columns`` tiles from the run ``seed``."""
    from guide.envs.world import make_layout, tile_seed

    c = cfg.curriculum
    kinds = ["maze" if m else "cluttered" for m in maze_columns(c)]
    return [
        make_layout(
            kinds[col],
            level_of_row(row, c.terrain_levels),
            tile_seed(seed, row, col, c.terrain_columns),
            cfg.terrain,
        )
        for row in range(c.terrain_levels)
        for col in range(c.terrain_columns)
    ]


class LazyLog(Mapping[str, float]):
    """A read-only ``{name: float}`` computed by ``compute()`` when first read (reading it
    syncs the device; an env step that nobody logs costs no host sync)."""

    def __init__(self, compute: Callable[[], dict[str, float]]) -> None:
        self._compute: Callable[[], dict[str, float]] | None = compute
        self._values: dict[str, float] = {}

    def _get(self) -> dict[str, float]:
        if self._compute is not None:
            self._values, self._compute = self._compute(), None
        return self._values

    def __getitem__(self, key: str) -> float:
        return self._get()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())

    def __repr__(self) -> str:
        return f"LazyLog({self._get()!r})"


def curriculum_log(
    levels: torch.Tensor, maze: torch.Tensor, goal_high: float, goal_rate: float, **extra: float
) -> dict[str, float]:
    """Logger scalars of the curricula: the mean terrain level of the envs' tiles
    (``levels (N,)`` in [0, 1]) overall and per kind (``maze (N,)`` bool), the goal range's
    upper end ``goal_high`` [m] and last success rate ``goal_rate``; ``extra`` scalars come
    after the goal's."""
    out = {
        "curriculum/terrain_level": float(levels.mean()),
        "curriculum/goal_distance_max": goal_high,
        "curriculum/goal_success_rate": goal_rate,
        **extra,
    }
    for name, mask in (("maze", maze), ("cluttered", ~maze)):
        if bool(mask.any()):
            out[f"curriculum/terrain_level_{name}"] = float(levels[mask].mean())
    return out
