"""Env-side terrain helpers: the tile grid's layouts and the per-goal distance fields.

The "cell distance" of the progress reward is the maze-graph distance on mazes (BFS hops
between maze cells, rasterized so every grid cell reads the hop count of the maze cell it lies
in) and the geodesic distance on the footprint-inflated free space elsewhere. Either way it is
one ``(H, W)`` float32 grid per env, computed once when the env's goal is drawn, so the step
itself only gathers (no per-env Python work in the hot path).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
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


def _candidates(lay: Layout, radius: float, clearance: float, resolution: float) -> np.ndarray:
    """``(H, W) bool`` cells free for the footprint (``radius``) with ``clearance`` [m] from
    every obstacle (and at least the terrain's own ``spawn_clearance``)."""
    need = max(lay.config.spawn_clearance, clearance, radius)
    free = lay.free_mask(radius, resolution)
    return free & (lay.clearance(resolution) >= need - 1e-6)


def with_clearance(layout: Layout, clearance: float) -> Layout:
    """The same layout (shared maps and caches) whose spawn/goal sampling keeps ``clearance``
    [m] from obstacles (``Layout.sample_spawn_goal`` reads ``config.spawn_clearance``)."""
    if clearance <= layout.config.spawn_clearance:
        return layout
    cfg = dataclasses.replace(layout.config, spawn_clearance=float(clearance))
    return dataclasses.replace(layout, config=cfg)


#: Spawns are drawn on every SPAWN_STRIDE-th cell of the field grid (0.2 m apart at 0.1 m).
SPAWN_STRIDE = 2


class GoalFields:
    """Goals with precomputed distance fields, and vectorized spawn sampling around them.

    Every goal ``g`` lives on a tile ``goal_tile[g]`` and owns the geodesic distance field to it
    on the footprint-inflated free space (``Layout.distance_field``, ``(H, W)`` at
    ``resolution``, stored as float16 on the device). The *cell distance* of the progress reward
    is read from it on clutter, and from the maze cell graph (BFS hops between the maze cell of
    a point and the goal's cell) on mazes. Both reads are gathers over all envs, so neither a
    step nor a reset runs a per-env Dijkstra or Python loop.

    Training builds ``goals_per_tile`` random goals on every tile (:meth:`for_tiles`) and draws
    each reset's goal among them and its spawn uniformly among the free cells (with footprint
    clearance) whose geodesic distance is in the curriculum's range (:meth:`sample`); fixed
    episodes get one goal per episode (:meth:`for_goals`).

    Args:
        layouts: the world's tiles (tile-local).
        goal_tile: (G,) tile of each goal.
        goal_xy: (G, 2) tile-local goal positions [m].
        resolution: field cell [m] (a multiple of the layouts' 0.05 m).
        radius: footprint radius of the geodesic inflation [m].
        device: torch device of the tensors.
        clearance: spawn (and training goal) clearance from obstacles [m] (>= ``radius``).
    """

    def __init__(
        self,
        layouts: Sequence[Layout],
        goal_tile: np.ndarray,
        goal_xy: np.ndarray,
        resolution: float,
        radius: float,
        device: Any,
        clearance: float = 0.0,
    ) -> None:
        import torch

        self.resolution = float(resolution)
        self.radius = float(radius)
        self.clearance = max(float(clearance), self.radius)
        self.device = torch.device(device)
        goal_tile = np.asarray(goal_tile, dtype=np.int64)
        goal_xy = np.asarray(goal_xy, dtype=np.float64).reshape(-1, 2)
        n = int(round(layouts[0].size / self.resolution))
        self.shape = (n, n)
        fields = np.stack(
            [
                layouts[t].distance_field(xy, self.radius, self.resolution)
                for t, xy in zip(goal_tile.tolist(), goal_xy)
            ]
        )
        self.geo = torch.from_numpy(fields).to(device=self.device, dtype=torch.float16)
        self.goal_tile = torch.as_tensor(goal_tile, device=self.device)
        self.goal_xy = torch.as_tensor(goal_xy, dtype=torch.float32, device=self.device)
        # spawn candidates: free for the footprint with spawn clearance
        cand = [_candidates(lay, self.radius, self.clearance, self.resolution) for lay in layouts]
        self.candidates = torch.from_numpy(np.stack(cand)).to(self.device)
        # spawn lattice: every SPAWN_STRIDE-th cell (0.2 m at 0.1 m fields); per goal, the lattice
        # cells that are spawn candidates of its tile and reach the goal, and their distances
        st = SPAWN_STRIDE
        self._lattice_geo = self.geo[:, ::st, ::st].contiguous()
        self._lattice_ok = (
            self.candidates[self.goal_tile][:, ::st, ::st] & torch.isfinite(self._lattice_geo)
        ).contiguous()
        # maze cell graph: raster of maze cells and hop counts (padded to the largest maze)
        cells = max(
            (lay.maze_shape[0] * lay.maze_shape[1] for lay in layouts if lay.maze_shape), default=1
        )
        raster = np.zeros((len(layouts), n, n), dtype=np.int64)
        hops = np.zeros((len(layouts), cells, cells), dtype=np.float32)
        is_maze = np.zeros(len(layouts), dtype=bool)
        rows, cols = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        for t, lay in enumerate(layouts):
            if lay.maze_shape is None:
                continue
            is_maze[t] = True
            centres = lay.cell_center(np.stack([rows, cols], -1), self.resolution)
            raster[t] = lay.cell_of(centres)
            d = lay.cell_distances().astype(np.float32)
            d[d < 0] = np.inf
            hops[t, : d.shape[0], : d.shape[1]] = d
        goal_cell = np.zeros(len(goal_tile), dtype=np.int64)
        for g, (t, xy) in enumerate(zip(goal_tile.tolist(), goal_xy)):
            if is_maze[t]:
                goal_cell[g] = int(layouts[t].cell_of(xy))
        self.raster = torch.from_numpy(raster).to(self.device)
        self.hops = torch.from_numpy(hops).to(self.device)
        self.tile_is_maze = torch.from_numpy(is_maze).to(self.device)
        self.goal_cell = torch.from_numpy(goal_cell).to(self.device)
        self.goals_per_tile = 0

    @classmethod
    def for_tiles(
        cls,
        layouts: Sequence[Layout],
        goals_per_tile: int,
        rng: np.random.Generator,
        resolution: float,
        radius: float,
        device: Any,
        clearance: float = 0.0,
    ) -> GoalFields:
        """``goals_per_tile`` goals drawn uniformly among each tile's spawn candidates;
        goal ``t * goals_per_tile + k`` is the ``k``-th goal of tile ``t``."""
        if goals_per_tile < 1:
            raise ValueError(f"goals_per_tile must be >= 1, got {goals_per_tile}")
        tiles, xys = [], []
        for t, lay in enumerate(layouts):
            cells = np.argwhere(_candidates(lay, radius, max(clearance, radius), resolution))
            if len(cells) == 0:
                raise ValueError(f"tile {t} ({lay.kind}, seed {lay.seed}) has no free goal cell")
            pick = cells[rng.integers(len(cells), size=goals_per_tile)]
            xys.append(lay.cell_center(pick, resolution))
            tiles.append(np.full(goals_per_tile, t))
        out = cls(
            layouts,
            np.concatenate(tiles),
            np.concatenate(xys),
            resolution,
            radius,
            device,
            clearance,
        )
        out.goals_per_tile = int(goals_per_tile)
        return out

    @classmethod
    def for_goals(
        cls,
        layouts: Sequence[Layout],
        goal_tile: Sequence[int],
        goal_xy: np.ndarray,
        resolution: float,
        radius: float,
        device: Any,
        clearance: float = 0.0,
    ) -> GoalFields:
        """One goal per given (tile, xy), in order (fixed episodes: goal id = episode index)."""
        return cls(
            layouts,
            np.asarray(goal_tile),
            np.asarray(goal_xy),
            resolution,
            radius,
            device,
            clearance,
        )

    @property
    def num_goals(self) -> int:
        """G."""
        return int(self.goal_tile.shape[0])

    def distance(self, goal_ids: Any, xy_l: Any) -> Any:
        """Cell distance ``(M,)`` from tile-local points ``xy_l (M, 2)`` [m] to goals
        ``goal_ids (M,)``: maze hops on maze tiles, geodesic metres elsewhere (inf where
        unreachable or inside an obstacle)."""
        import torch

        n = self.shape[0]
        col = torch.floor(xy_l[:, 0] / self.resolution).long().clamp_(0, n - 1)
        row = torch.floor(xy_l[:, 1] / self.resolution).long().clamp_(0, n - 1)
        geo = self.geo[goal_ids, row, col].float()
        tile = self.goal_tile[goal_ids]
        hop = self.hops[tile, self.raster[tile, row, col], self.goal_cell[goal_ids]]
        return torch.where(self.tile_is_maze[tile], hop, geo)

    def sample(
        self,
        tiles: Any,
        low: float,
        high: float,
        generator: Any,
        tries: int = 8,
        chunk: int = 256,
    ) -> tuple[Any, Any]:
        """Draw a goal of each env's tile and a spawn at geodesic distance in ``[low, high]``.

        Args:
            tiles: (M,) long tile of each env (the goals of :meth:`for_tiles`).
            low, high: geodesic spawn-goal distance range [m].
            generator: ``torch.Generator`` on the device.
            tries: goals tried per env before relaxing the range.
            chunk: envs processed at once (bounds the (chunk, H, W) temporaries).

        Returns:
            ``(goal_ids (M,) long, spawn_xy (M, 2) float32)``, the spawn a cell centre of the
            ``SPAWN_STRIDE`` lattice; envs whose tile has no spawn in
            range after ``tries`` goals take any reachable spawn at least 0.5 m from the goal
            (and, failing that, any reachable one).
        """
        import torch

        if self.goals_per_tile < 1:
            raise ValueError("sample() needs goals built with GoalFields.for_tiles")
        m = int(tiles.shape[0])
        dev = self.device
        goal_ids = torch.zeros(m, dtype=torch.long, device=dev)
        spawn_cell = torch.zeros(m, dtype=torch.long, device=dev)
        for s in range(0, m, chunk):
            idx = torch.arange(s, min(s + chunk, m), device=dev)
            todo = idx
            for attempt in range(tries + 2):
                if todo.numel() == 0:
                    break
                k = torch.randint(
                    0, self.goals_per_tile, (todo.numel(),), generator=generator, device=dev
                )
                g = tiles[todo] * self.goals_per_tile + k
                f = self._lattice_geo[g].float()
                ok_cell = self._lattice_ok[g].clone()
                if attempt < tries:
                    ok_cell &= (f >= low) & (f <= high)
                elif attempt == tries:
                    ok_cell &= f >= min(low, 0.5)
                flat = ok_cell.flatten(1)
                found = flat.any(dim=1)
                score = torch.rand(flat.shape, generator=generator, device=dev) * flat
                cell = score.argmax(dim=1)
                # unmasked writes (the others keep their values): one host sync per attempt,
                # the size of what is left
                goal_ids[todo] = torch.where(found, g, goal_ids[todo])
                spawn_cell[todo] = torch.where(found, cell, spawn_cell[todo])
                todo = todo[~found]
            if todo.numel():
                raise ValueError(
                    f"no reachable spawn on tiles {torch.unique(tiles[todo]).tolist()} for any "
                    "of their goals"
                )
        n = self._lattice_geo.shape[2]
        row, col = (spawn_cell // n) * SPAWN_STRIDE, (spawn_cell % n) * SPAWN_STRIDE
        spawn_xy = torch.stack([col, row], dim=-1).float().add_(0.5).mul_(self.resolution)
        return goal_ids, spawn_xy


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
