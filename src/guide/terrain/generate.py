"""``generate_layout``: seeded maze / cluttered tiles."""

from __future__ import annotations

import math
import numbers

import numpy as np

from guide.config.terrain import TerrainConfig
from guide.terrain.clutter import clutter_boxes
from guide.terrain.grid import rasterize_boxes
from guide.terrain.layout import Layout
from guide.terrain.maze import dfs_maze, maze_boxes, maze_lines

KINDS = ("maze", "cluttered")


def maze_cells_for_level(level: float, cfg: TerrainConfig) -> int:
    """Maze grid side R = C at ``level``: linear from ``maze_cells_easy`` to ``_hard``."""
    return int(round(cfg.maze_cells_easy + level * (cfg.maze_cells_hard - cfg.maze_cells_easy)))


def layout_rng(kind: str, level: float, seed: int) -> np.random.Generator:
    """The generator of a layout: derived from (seed, kind, level) only, no global state."""
    return np.random.default_rng(
        np.random.SeedSequence([int(seed), KINDS.index(kind), int(round(level * 1_000_000))])
    )


def check_layout_args(kind: str, level: float, seed: int) -> None:
    """Raise ValueError naming the bad argument and the valid values."""
    if kind not in KINDS:
        raise ValueError(f"unknown terrain kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    if isinstance(level, bool) or not isinstance(level, numbers.Real) or not math.isfinite(level):
        raise ValueError(f"level must be a finite number in [0, 1], got {level!r}")
    if not 0.0 <= float(level) <= 1.0:
        raise ValueError(f"level must be in [0, 1], got {level}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


def generate_layout(kind: str, level: float, seed: int, cfg: TerrainConfig | None = None) -> Layout:
    """Generate one tile.

    Args:
        kind: ``"maze"`` (perfect maze by randomized DFS, R = C from 4 at level 0 to 8 at
            level 1 in the 12 m tile) or ``"cluttered"`` (alleys, L-corners, pillars; the count
            rises with level; walled border).
        level: difficulty in [0, 1].
        seed: non-negative integer; the same (kind, level, seed, cfg) gives the same layout.
        cfg: terrain config (default ``TerrainConfig()``).

    Returns:
        A tile-local :class:`Layout` (origin (0, 0)) whose occupancy is exactly the boxes'
        footprint at ``cfg.resolution``.
    """
    check_layout_args(kind, level, seed)
    cfg = TerrainConfig() if cfg is None else cfg
    level = float(level)
    rng = layout_rng(kind, level, seed)
    if kind == "maze":
        cells = maze_cells_for_level(level, cfg)
        return maze_from_passages(cells, cells, dfs_maze(cells, cells, rng), cfg, level, seed)
    return layout_from_boxes(clutter_boxes(level, cfg, rng), cfg, "cluttered", level, seed)


def maze_from_passages(
    rows: int,
    cols: int,
    passages: np.ndarray,
    cfg: TerrainConfig | None = None,
    level: float = 0.0,
    seed: int = 0,
) -> Layout:
    """A maze layout from a given passage list ``(P, 2)`` of neighbouring cells ``i*cols + j``
    (hand-built mazes for tests and fixed benchmark scenes). Passages need not form a tree."""
    cfg = TerrainConfig() if cfg is None else cfg
    p = np.asarray(passages, dtype=np.int64).reshape(-1, 2)
    if len(p):
        if p.min() < 0 or p.max() >= rows * cols:
            raise ValueError(f"passage cell ids must be in [0, {rows * cols}), got {p.tolist()}")
        (ai, aj), (bi, bj) = np.divmod(p[:, 0], cols), np.divmod(p[:, 1], cols)
        if np.any(np.abs(ai - bi) + np.abs(aj - bj) != 1):
            raise ValueError("every passage must join two 4-neighbouring cells")
    p = np.sort(p, axis=1).astype(np.int32)
    p = p[np.lexsort((p[:, 1], p[:, 0]))]
    boxes = maze_boxes(
        rows,
        cols,
        p,
        cfg.size,
        cfg.resolution,
        cfg.wall_thickness,
        cfg.border_thickness,
        cfg.wall_height,
    )
    extra = dict(
        maze_shape=(rows, cols),
        cell_size=cfg.size / cols,
        maze_passages=p,
        maze_lines=(
            maze_lines(cols, cfg.size, cfg.resolution),
            maze_lines(rows, cfg.size, cfg.resolution),
        ),
    )
    return layout_from_boxes(boxes, cfg, "maze", level, seed, **extra)


def layout_from_boxes(
    boxes: np.ndarray,
    cfg: TerrainConfig | None = None,
    kind: str = "cluttered",
    level: float = 0.0,
    seed: int = 0,
    **maze: object,
) -> Layout:
    """A layout from explicit obstacle boxes ``(K, 6)`` [m] (tile coordinates); xy edges are
    snapped to ``cfg.resolution`` so occupancy, mesh and boxes agree exactly. ``maze`` passes
    the maze fields of :class:`Layout` through."""
    cfg = TerrainConfig() if cfg is None else cfg
    b = np.array(boxes, dtype=np.float64).reshape(-1, 6)
    if np.any(b[:, 2] < b[:, 0]) or np.any(b[:, 3] < b[:, 1]) or np.any(b[:, 5] < b[:, 4]):
        raise ValueError("boxes must be [xmin, ymin, xmax, ymax, zmin, zmax] with min <= max")
    b[:, :4] = np.clip(np.round(b[:, :4] / cfg.resolution) * cfg.resolution, 0.0, cfg.size)
    boxes = b.astype(np.float32)
    n = cfg.grid_cells
    occupancy = rasterize_boxes(boxes, (n, n), cfg.resolution)
    for arr in (occupancy, boxes):
        arr.setflags(write=False)
    return Layout(
        kind=kind,
        level=level,
        seed=int(seed),
        occupancy=occupancy,
        resolution=cfg.resolution,
        origin=np.zeros(2),
        size=cfg.size,
        boxes=boxes,
        config=cfg,
        **maze,  # type: ignore[arg-type]
    )
