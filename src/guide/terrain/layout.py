"""``Layout``: one 12 m x 12 m tile (maze or cluttered) and every map and query derived from it.

Tile coordinates: x, y in [0, size] [m] from the tile corner; ``origin`` is the world xy of that
corner ((0, 0) for a tile-local layout). Grids have rows along +y and columns along +x.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from guide.config.terrain import TerrainConfig
from guide.terrain import grid as _grid
from guide.terrain.mesh import boxes_to_mesh


class SpawnGoal(NamedTuple):
    """Sampled episode endpoints (tile coordinates)."""

    spawn: np.ndarray
    """``(n, 2) float64`` spawn xy [m]."""
    goal: np.ndarray
    """``(n, 2) float64`` goal xy [m]."""
    distance: np.ndarray
    """``(n,) float32`` geodesic spawn-goal distance on the footprint-inflated free space [m]."""


@dataclass(frozen=True, eq=False)
class Layout:
    """One generated tile. Immutable; derived maps are computed lazily and cached.

    Build with :func:`guide.terrain.generate_layout`. Compare with :meth:`same_as`.
    """

    kind: str
    """``"maze"`` or ``"cluttered"``."""
    level: float
    """Difficulty in [0, 1]."""
    seed: int
    """Generation seed; (kind, level, seed, config) determine the layout."""
    occupancy: np.ndarray
    """``(H, W) bool`` at ``resolution``; rows = y, cols = x; True = obstacle."""
    resolution: float
    """Occupancy cell side [m] (0.05)."""
    origin: np.ndarray
    """``(2,) float64`` world xy [m] of cell (0, 0)'s corner."""
    size: float
    """Tile side [m] (12.0)."""
    boxes: np.ndarray
    """``(K, 6) float32`` ``[xmin, ymin, xmax, ymax, zmin, zmax]`` [m], tile coordinates: every
    obstacle (walls, pillars, border) as an axis-aligned box on the floor (z = 0)."""
    maze_shape: tuple[int, int] | None = None
    """``(R, C)`` maze cells (rows along y, cols along x); None for cluttered."""
    cell_size: float | None = None
    """Nominal maze cell side ``size / C`` [m]; None for cluttered."""
    maze_passages: np.ndarray | None = None
    """``(R*C - 1, 2) int32`` open passages between cells ``i*C + j``; None for cluttered."""
    maze_lines: tuple[np.ndarray, np.ndarray] | None = None
    """Wall line coordinates ``(x (C+1,), y (R+1,))`` [m] (cell borders, grid-snapped)."""
    config: TerrainConfig = field(default_factory=TerrainConfig)
    """The config the layout was generated with (robot radius, clearances, critic map)."""
    _cache: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)

    def __repr__(self) -> str:
        maze = f", maze_shape={self.maze_shape}" if self.maze_shape is not None else ""
        return (
            f"Layout(kind={self.kind!r}, level={self.level:g}, seed={self.seed}{maze}, "
            f"boxes={len(self.boxes)}, grid={self.shape[0]}x{self.shape[1]}@{self.resolution} m)"
        )

    # ------------------------------------------------------------------ basic maps
    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the occupancy grid [cells]."""
        return self.occupancy.shape  # type: ignore[return-value]

    def same_as(self, other: Layout) -> bool:
        """True when both layouts have identical geometry (boxes, occupancy, maze graph)."""
        same = (
            self.kind == other.kind
            and self.resolution == other.resolution
            and self.maze_shape == other.maze_shape
            and np.array_equal(self.boxes, other.boxes)
            and np.array_equal(self.occupancy, other.occupancy)
        )
        if same and self.maze_passages is not None:
            same = np.array_equal(self.maze_passages, other.maze_passages)
        return bool(same)

    def _res_factor(self, resolution: float | None) -> tuple[float, int]:
        res = self.resolution if resolution is None else float(resolution)
        f = res / self.resolution
        if f < 1 - 1e-9 or abs(f - round(f)) > 1e-6 or self.shape[0] % round(f):
            raise ValueError(
                f"resolution {res} m must be an integer multiple of the layout's "
                f"{self.resolution} m dividing the grid (e.g. {self.resolution} or "
                f"{2 * self.resolution})"
            )
        return res, int(round(f))

    def occupancy_at(self, resolution: float | None = None) -> np.ndarray:
        """Occupancy ``(H/f, W/f) bool`` at a coarser ``resolution`` [m] = f * 0.05 m; a coarse
        cell is occupied if any fine cell is (conservative)."""
        res, f = self._res_factor(resolution)
        key = ("occ", f)
        if key not in self._cache:
            self._cache[key] = _grid.pool_any(self.occupancy, f)
        return self._cache[key]

    def critic_map(self) -> np.ndarray:
        """Critic occupancy map ``(S, S) float32`` in [0, 1], S = ``critic_map_size`` (60):
        the 0.1 m occupancy (any-pooled) area-averaged to S x S over the tile; row = y."""
        key = "critic"
        if key not in self._cache:
            occ = self.occupancy_at(self.config.critic_resolution)
            self._cache[key] = _grid.pool_mean(occ, self.config.critic_map_size)
        return self._cache[key]

    def mesh(self, floor: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of the boxes (and the tile floor at z = 0), tile coordinates.

        Returns ``vertices (V, 3) float32`` [m] and ``faces (F, 3) int32`` (outward CCW).
        """
        rect = (0.0, 0.0, self.size, self.size) if floor else None
        return boxes_to_mesh(self.boxes, floor=rect)

    def clearance(self, resolution: float | None = None) -> np.ndarray:
        """Distance from each cell centre to the nearest obstacle [m], ``(H, W) float32``."""
        res, f = self._res_factor(resolution)
        key = ("clear", f)
        if key not in self._cache:
            self._cache[key] = _grid.clearance(self.occupancy_at(res), res)
        return self._cache[key]

    def free_mask(self, radius: float | None = None, resolution: float | None = None) -> np.ndarray:
        """Cells where a disc of ``radius`` [m] (default: footprint ``robot_radius``) centred on
        the cell centre touches no obstacle, ``(H, W) bool``."""
        r = self.config.robot_radius if radius is None else float(radius)
        if r < 0:
            raise ValueError(f"radius must be >= 0 m, got {r}")
        res, f = self._res_factor(resolution)
        key = ("free", f, r)
        if key not in self._cache:
            occ = self.occupancy_at(res)
            self._cache[key] = ~occ & (self.clearance(res) >= r - 1e-6)
        return self._cache[key]

    def graph(
        self, radius: float | None = None, resolution: float | None = None
    ) -> _grid.GridGraph:
        """The cached 8-connected :class:`~guide.terrain.grid.GridGraph` of ``free_mask``."""
        r = self.config.robot_radius if radius is None else float(radius)
        res, f = self._res_factor(resolution)
        key = ("graph", f, r)
        if key not in self._cache:
            self._cache[key] = _grid.GridGraph(self.free_mask(r, res), res)
        return self._cache[key]

    # ------------------------------------------------------------------ coordinates
    def xy_to_cell(self, xy: np.ndarray, resolution: float | None = None) -> np.ndarray:
        """Grid cell ``(..., 2) int64`` (row, col) holding tile points ``xy (..., 2)`` [m],
        clipped to the grid."""
        res, f = self._res_factor(resolution)
        n = self.shape[0] // f
        p = np.asarray(xy, dtype=np.float64)
        if p.shape[-1:] != (2,):
            raise ValueError(f"xy must have shape (..., 2), got {p.shape}")
        ij = np.floor(p[..., ::-1] / res).astype(np.int64)
        return np.clip(ij, 0, n - 1)

    def _point(self, xy: np.ndarray, name: str) -> np.ndarray:
        p = np.asarray(xy, dtype=np.float64)
        if p.shape != (2,) or not np.all(np.isfinite(p)) or np.any((p < 0) | (p > self.size)):
            raise ValueError(
                f"{name} must be one tile point (x, y) in [0, {self.size}] m, got {p.tolist()}"
            )
        return np.minimum(p, np.nextafter(self.size, 0))

    def cell_center(self, cells: np.ndarray, resolution: float | None = None) -> np.ndarray:
        """Tile xy ``(..., 2)`` [m] of the centres of grid cells ``(..., 2)`` (row, col)."""
        res, _ = self._res_factor(resolution)
        c = np.asarray(cells, dtype=np.float64)
        return (c[..., ::-1] + 0.5) * res

    def lookup(self, grid: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Values of a grid map (any of this layout's resolutions) at tile points ``xy (..., 2)``
        [m], nearest cell; points outside the tile read ``inf`` for float maps."""
        grid = np.asarray(grid)
        res = self.size / grid.shape[0]
        p = np.asarray(xy, dtype=np.float64)
        ij = self.xy_to_cell(p, res)
        vals = grid[ij[..., 0], ij[..., 1]]
        outside = np.any((p < 0) | (p >= self.size), axis=-1)
        if np.issubdtype(vals.dtype, np.floating) and np.any(outside):
            vals = np.where(outside, np.inf, vals).astype(grid.dtype)
        return vals

    # ------------------------------------------------------------------ geodesic distance
    def distance_field(
        self,
        goal_xy: np.ndarray,
        radius: float | None = None,
        resolution: float | None = None,
        extend: bool = True,
    ) -> np.ndarray:
        """Geodesic distance [m] to ``goal_xy (2,)`` (tile coordinates) over the free space
        inflated by ``radius`` (default ``robot_radius``), ``(H, W) float32``; inf where
        unreachable and on obstacles.

        8-connected Dijkstra (octile metric, within 8.2 % of Euclidean in the open, exact along
        axes). A goal inside the inflation margin is seeded from its nearest free cell. With
        ``extend`` the margin cells (free of obstacles but closer than ``radius``) read their
        nearest free cell's value plus the straight offset, so a robot brushing a wall still
        has a finite distance. ~5 ms at 0.05 m (240 x 240), ~1 ms at 0.1 m.
        """
        g = self.graph(radius, resolution)
        res = g.resolution
        cell = self.xy_to_cell(self._point(goal_xy, "goal_xy"), res)
        if g.num_nodes == 0:
            return np.full(g.shape, np.inf, dtype=np.float32)
        seed = g.nearest_free(cell)
        field_ = g.distances_from_cell((int(seed[0]), int(seed[1])))
        offset = float(np.hypot(*(cell - seed))) * res
        if offset:
            field_ = field_ + np.float32(offset)
        if extend:
            field_ = g.extend_to_margin(field_, self.occupancy_at(res))
        return field_

    def geodesic_distance(
        self, a_xy: np.ndarray, b_xy: np.ndarray, radius: float | None = None
    ) -> float:
        """Geodesic distance [m] between two tile points (``inf`` if unreachable)."""
        return float(self.lookup(self.distance_field(b_xy, radius), np.asarray(a_xy)))

    def geodesic_path(
        self,
        start_xy: np.ndarray,
        goal_xy: np.ndarray,
        radius: float | None = None,
        resolution: float | None = None,
    ) -> np.ndarray:
        """Shortest grid path ``(P, 2)`` tile xy [m] from ``start_xy`` to ``goal_xy`` on the free
        space inflated by ``radius``: steepest descent on :meth:`distance_field` over the graph's
        moves (8 neighbours, no corner cutting), through cell centres, starting and ending
        exactly at the given points; a start or goal in the inflation margin joins its nearest
        free cell. Raises ValueError when the goal is unreachable from the start."""
        g = self.graph(radius, resolution)
        res = g.resolution
        start = self._point(start_xy, "start_xy")
        goal = self._point(goal_xy, "goal_xy")
        f = self.distance_field(goal, radius, res, extend=False)
        cell = self.xy_to_cell(start, res)
        if g.num_nodes:
            cell = g.nearest_free(cell)
        if not np.isfinite(f[cell[0], cell[1]]):
            raise ValueError(f"goal {goal.tolist()} is not reachable from {start.tolist()}")
        padded = np.pad(f, 1, constant_values=np.inf)
        steps = np.array([(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj])
        cells = [cell]
        for _ in range(f.size):
            c = cells[-1] + 1  # padded coordinates
            vals = padded[c[0] + steps[:, 0], c[1] + steps[:, 1]]
            # A diagonal move needs both orthogonal cells free (as in the graph).
            corner = np.isfinite(padded[c[0] + steps[:, 0], c[1]]) & np.isfinite(
                padded[c[0], c[1] + steps[:, 1]]
            )
            vals = np.where(corner, vals, np.inf)
            k = int(np.argmin(vals))
            if not vals[k] < padded[c[0], c[1]]:
                break
            cells.append(cells[-1] + steps[k])
        pts = self.cell_center(np.array(cells), res)
        return np.concatenate([start[None], pts, goal[None]])

    # ------------------------------------------------------------------ maze cell graph
    def _require_maze(self, what: str) -> tuple[int, int]:
        if self.maze_shape is None:
            raise ValueError(
                f"{what} needs a maze layout; this one is {self.kind!r} (use distance_field for "
                "geodesic distance on cluttered layouts)"
            )
        return self.maze_shape

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Maze cell index ``i * C + j`` ``(...,) int64`` of tile points ``xy (..., 2)`` [m]
        (cell borders = wall centre lines); -1 outside the tile. Mazes only."""
        r, c = self._require_maze("cell_of")
        lx, ly = self.maze_lines  # type: ignore[misc]
        p = np.asarray(xy, dtype=np.float64)
        j = np.clip(np.searchsorted(lx, p[..., 0], side="right") - 1, 0, c - 1)
        i = np.clip(np.searchsorted(ly, p[..., 1], side="right") - 1, 0, r - 1)
        inside = np.all((p >= 0) & (p < self.size), axis=-1)
        return np.where(inside, i * c + j, -1).astype(np.int64)

    def cell_graph(self) -> csr_matrix:
        """Symmetric ``(R*C, R*C)`` adjacency (1 = open passage) of the maze cells."""
        r, c = self._require_maze("cell_graph")
        p = self.maze_passages
        n = r * c
        ones = np.ones(2 * len(p), dtype=np.int8)
        rows = np.concatenate([p[:, 0], p[:, 1]])
        cols = np.concatenate([p[:, 1], p[:, 0]])
        return csr_matrix((ones, (rows, cols)), shape=(n, n))

    def cell_distances(self) -> np.ndarray:
        """All-pairs BFS hop counts ``(R*C, R*C) int32`` on the maze cell graph."""
        self._require_maze("cell_distances")
        if "cell_dist" not in self._cache:
            d = shortest_path(self.cell_graph(), method="D", directed=False, unweighted=True)
            d[~np.isfinite(d)] = -1
            self._cache["cell_dist"] = d.astype(np.int32)
        return self._cache["cell_dist"]

    def cell_distance(self, a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
        """Maze-cell BFS distance ``(...,) int32`` [cells] between tile points ``a_xy, b_xy
        (..., 2)`` [m]; -1 where either point is outside the tile. Mazes only."""
        a, b = self.cell_of(a_xy), self.cell_of(b_xy)
        d = self.cell_distances()[np.maximum(a, 0), np.maximum(b, 0)]
        return np.where((a >= 0) & (b >= 0), d, -1).astype(np.int32)

    # ------------------------------------------------------------------ line of sight
    def line_of_sight(self, p: np.ndarray, q: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """Whether the segments ``p -> q`` (tile xy ``(..., 2)`` [m]) miss every obstacle box,
        ``(...,) bool``. Exact slab test against the boxes; with ``radius`` > 0 the boxes are
        grown by ``radius`` in x and y (a conservative test for a disc of that radius).
        Grazing contact (zero-length overlap) does not block."""
        if not radius >= 0:
            raise ValueError(f"radius must be >= 0 m, got {radius}")
        p = np.asarray(p, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        shape = np.broadcast_shapes(p.shape, q.shape)
        if shape[-1:] != (2,):
            raise ValueError(f"p and q must have shape (..., 2), got {p.shape} and {q.shape}")
        p = np.broadcast_to(p, shape).reshape(-1, 1, 2)
        d = np.broadcast_to(q, shape).reshape(-1, 1, 2) - p
        lo = self.boxes[None, :, 0:2].astype(np.float64) - radius
        hi = self.boxes[None, :, 2:4].astype(np.float64) + radius
        out = np.empty(p.shape[0], dtype=bool)
        chunk = max(1, 2**20 // max(len(self.boxes), 1))
        with np.errstate(divide="ignore", invalid="ignore"):
            for s in range(0, p.shape[0], chunk):
                ps, ds = p[s : s + chunk], d[s : s + chunk]
                inv = 1.0 / ds
                t1, t2 = (lo - ps) * inv, (hi - ps) * inv
                par = ds == 0  # parallel to a slab: inside it for all t or never
                inside = (ps > lo) & (ps < hi)
                tmin = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
                tmax = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
                enter = np.maximum(np.maximum(tmin[..., 0], tmin[..., 1]), 0.0)
                leave = np.minimum(np.minimum(tmax[..., 0], tmax[..., 1]), 1.0)
                out[s : s + chunk] = ~np.any(leave - enter > 1e-9, axis=1)
        return out.reshape(shape[:-1])

    # ------------------------------------------------------------------ spawn / goal
    def sample_spawn_goal(
        self,
        rng: np.random.Generator,
        n: int,
        min_dist: float,
        max_dist: float,
        radius: float | None = None,
        resolution: float | None = None,
    ) -> SpawnGoal:
        """Sample ``n`` (spawn, goal) pairs: both with clearance >= ``spawn_clearance`` (and
        >= ``radius``), mutually reachable on the free space inflated by ``radius`` (default
        ``robot_radius``), geodesic distance in ``[min_dist, max_dist]`` [m].

        Points are grid-cell centres. ``resolution`` (default 0.05 m; 0.1 m is ~4x faster)
        sets the grid used for the distance. Raises ValueError when a range is invalid or no
        pair in range is found after ``spawn_goal_tries`` goal candidates per pair.
        """
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        if not (0 <= min_dist <= max_dist) or not np.isfinite(min_dist):
            raise ValueError(
                f"need 0 <= min_dist <= max_dist, got min_dist={min_dist}, max_dist={max_dist}"
            )
        r = self.config.robot_radius if radius is None else float(radius)
        res, _ = self._res_factor(resolution)
        g = self.graph(r, res)
        need = max(self.config.spawn_clearance, r)
        cand = g.free & (self.clearance(res) >= need - 1e-6)
        cells = np.argwhere(cand)
        if len(cells) == 0:
            raise ValueError(
                f"{self.kind} layout (seed {self.seed}) has no cell with {need} m clearance"
            )
        # Upper bound per connected component on any candidate pair's distance: 2 x the
        # largest distance seen from one of its cells (triangle inequality). Cached, so an
        # impossible range fails fast and goals are only drawn where the range can fit.
        comp = g.components()[g.node[cells[:, 0], cells[:, 1]]]
        key = ("span", res, r, need)
        if key not in self._cache:
            self._cache[key] = np.full(int(comp.max()) + 1, np.inf)
        bound = self._cache[key]
        spawn = np.zeros((n, 2))
        goal = np.zeros((n, 2))
        dist = np.zeros(n, dtype=np.float32)
        longest = 0.0
        for k in range(n):
            found = False
            for _ in range(self.config.spawn_goal_tries):
                usable = np.flatnonzero(bound[comp] >= min_dist)
                if len(usable) == 0:  # no component can hold a pair this far apart
                    longest = max(longest, float(bound.max()) / 2)
                    break
                gi = usable[rng.integers(len(usable))]
                gc = cells[gi]
                d = g.distances_from_cell((int(gc[0]), int(gc[1])), limit=float(max_dist) + res)
                dc = d[cells[:, 0], cells[:, 1]]
                reach = float(dc[np.isfinite(dc)].max())
                longest = max(longest, reach)
                if np.isfinite(dc[comp == comp[gi]]).all():  # whole component searched
                    bound[comp[gi]] = min(bound[comp[gi]], 2.0 * reach)
                ok = np.flatnonzero((dc >= min_dist) & (dc <= max_dist))
                if len(ok):
                    sc = cells[ok[rng.integers(len(ok))]]
                    spawn[k], goal[k] = self.cell_center(sc, res), self.cell_center(gc, res)
                    dist[k] = d[sc[0], sc[1]]
                    found = True
                    break
            if not found:
                self._raise_range(min_dist, max_dist, longest, r)
        return SpawnGoal(spawn, goal, dist)

    def _raise_range(self, min_dist: float, max_dist: float, longest: float, r: float) -> None:
        raise ValueError(
            f"cannot sample spawn/goal with geodesic distance in [{min_dist}, {max_dist}] m on "
            f"{self.kind} level {self.level} seed {self.seed}: the longest distance found is "
            f"{longest:.2f} m (footprint radius {r} m); choose a range that fits the tile"
        )
