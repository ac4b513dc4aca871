"""Env-side terrain helpers: the tile grid's layouts and the per-goal distance fields.

The "cell distance" of the progress reward is the maze-graph distance on mazes (BFS hops
between maze cells, rasterized so every grid cell reads the hop count of the maze cell it lies
in) and the geodesic distance on the footprint-inflated free space elsewhere. Either way it is
one ``(H, W)`` float32 grid per env, computed once when the env's goal is drawn, so the step
itself only gathers (no per-env Python work in the hot path).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from guide.config.terrain import TerrainConfig
from guide.terrain import Layout, generate_layout


def make_layout(kind: str, level: float, seed: int, cfg: TerrainConfig | None = None) -> Layout:
    """``generate_layout`` plus the ``"empty"`` kind (a walled tile without obstacles)."""
    cfg = TerrainConfig() if cfg is None else cfg
    if kind == "empty":
        return generate_layout(
            "cluttered", 0.0, int(seed), dataclasses.replace(cfg, clutter_count_easy=0)
        )
    return generate_layout(kind, float(level), int(seed), cfg)


def tile_seed(run_seed: int, row: int, column: int, columns: int) -> int:
    """Layout seed of tile (row, column) of a training world: distinct per run seed and tile,
    and below ``guide.config.eval.EVAL_SEED_BASE`` (1e9) so training never sees eval layouts."""
    return (int(run_seed) % 100_000) * 10_000 + row * columns + column


class FieldMaker:
    """Computes the cell-distance field of a goal on one layout (cached per-layout rasters).

    Args:
        layout: the tile.
        resolution: field grid cell [m] (a multiple of the layout's 0.05 m; 0.1 m by default).
        radius: footprint radius for the geodesic inflation [m].
    """

    def __init__(self, layout: Layout, resolution: float, radius: float) -> None:
        self.layout = layout
        self.resolution = float(resolution)
        self.radius = float(radius)
        n = int(round(layout.size / self.resolution))
        self.shape = (n, n)
        self._cells: np.ndarray | None = None
        if layout.maze_shape is not None:
            rows, cols = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            centres = layout.cell_center(np.stack([rows, cols], -1), self.resolution)
            self._cells = layout.cell_of(centres)  # (n, n) maze cell of every grid cell

    @property
    def is_maze(self) -> bool:
        return self._cells is not None

    def field(self, goal_xy: np.ndarray) -> np.ndarray:
        """``(H, W) float32`` cell distance to ``goal_xy (2,)`` (tile coordinates): maze hops
        on mazes, geodesic metres otherwise (inf where unreachable)."""
        if self._cells is not None:
            goal_cell = int(self.layout.cell_of(np.asarray(goal_xy, dtype=np.float64)))
            hops = self.layout.cell_distances()[:, goal_cell].astype(np.float32)
            hops[hops < 0] = np.inf
            return hops[self._cells]
        return self.layout.distance_field(goal_xy, self.radius, self.resolution)


def unique_layouts(
    keys: list[tuple[str, float, int]], cfg: TerrainConfig
) -> tuple[list[Layout], dict[Any, int]]:
    """Build each distinct ``(kind, level, seed)`` once; returns the layouts and key -> index."""
    index: dict[Any, int] = {}
    layouts: list[Layout] = []
    for key in keys:
        if key not in index:
            index[key] = len(layouts)
            layouts.append(make_layout(key[0], key[1], key[2], cfg))
    return layouts, index
