"""Grid maps from obstacle boxes: rasterisation, pooling, clearance, geodesic distance.

Conventions: a grid ``(H, W)`` has rows along +y and columns along +x; cell ``(i, j)`` covers
``[j*res, (j+1)*res) x [i*res, (i+1)*res)`` in tile coordinates (origin at the tile corner).
All functions are vectorised numpy / scipy (no per-cell Python loop).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

_EPS = 1e-9


def snap(x: np.ndarray | float, resolution: float) -> np.ndarray:
    """Round lengths ``x`` [m] to the nearest multiple of ``resolution`` [m]."""
    return np.round(np.asarray(x, dtype=np.float64) / resolution) * resolution


def rasterize_boxes(boxes: np.ndarray, shape: tuple[int, int], resolution: float) -> np.ndarray:
    """Occupancy of axis-aligned boxes: a cell is occupied iff its centre lies in a box.

    Args:
        boxes: ``(K, 6)`` ``[xmin, ymin, xmax, ymax, zmin, zmax]`` [m], tile coordinates.
        shape: ``(H, W)`` of the grid [cells].
        resolution: cell side [m].

    Returns:
        ``(H, W)`` bool. For boxes whose xy edges lie on multiples of ``resolution`` (all boxes
        this package makes) the occupied cells tile the boxes' footprint exactly.
    """
    h, w = shape
    occ = np.zeros((h, w), dtype=bool)
    if len(boxes) == 0:
        return occ
    b = np.asarray(boxes, dtype=np.float64)[:, :4] / resolution
    j0 = np.clip(np.ceil(b[:, 0] - 0.5 - _EPS), 0, w).astype(np.int64)
    i0 = np.clip(np.ceil(b[:, 1] - 0.5 - _EPS), 0, h).astype(np.int64)
    j1 = np.clip(np.floor(b[:, 2] - 0.5 - _EPS) + 1, 0, w).astype(np.int64)
    i1 = np.clip(np.floor(b[:, 3] - 0.5 - _EPS) + 1, 0, h).astype(np.int64)
    # Summed-area trick: +1 / -1 at the corners, cumulative sums give the cover count.
    acc = np.zeros((h + 1, w + 1), dtype=np.int32)
    ok = (i1 > i0) & (j1 > j0)
    np.add.at(acc, (i0[ok], j0[ok]), 1)
    np.add.at(acc, (i0[ok], j1[ok]), -1)
    np.add.at(acc, (i1[ok], j0[ok]), -1)
    np.add.at(acc, (i1[ok], j1[ok]), 1)
    occ[:] = np.cumsum(np.cumsum(acc, axis=0), axis=1)[:h, :w] > 0
    return occ


def pool_any(grid: np.ndarray, factor: int) -> np.ndarray:
    """Downsample a bool ``(H, W)`` grid by an integer ``factor``: a coarse cell is set if any
    fine cell is (conservative for obstacles). ``H`` and ``W`` must be multiples of factor."""
    if factor == 1:
        return grid.copy()
    h, w = grid.shape
    if h % factor or w % factor:
        raise ValueError(f"grid shape {grid.shape} is not a multiple of factor {factor}")
    return grid.reshape(h // factor, factor, w // factor, factor).any(axis=(1, 3))


def pool_mean(grid: np.ndarray, out: int) -> np.ndarray:
    """Area-average a square ``(H, H)`` grid to ``(out, out)`` float32 (H a multiple of out)."""
    h, w = grid.shape
    if h != w or h % out:
        raise ValueError(f"grid shape {grid.shape} must be square and a multiple of {out}")
    f = h // out
    return grid.astype(np.float32).reshape(out, f, out, f).mean(axis=(1, 3))


def clearance(occupancy: np.ndarray, resolution: float) -> np.ndarray:
    """Distance from each cell centre to the nearest occupied cell's edge [m], ``(H, W)`` f32.

    Occupied cells read 0. Outside the grid counts as occupied (tiles are walled anyway).
    """
    padded = np.pad(~occupancy, 1, constant_values=False)
    d = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * resolution - 0.5 * resolution
    d[occupancy] = 0.0
    return np.maximum(d, 0.0).astype(np.float32)


class GridGraph:
    """8-connected graph over the free cells of a grid, for geodesic (octile) distances.

    Diagonal moves may not cut an occupied corner. Edge weights are metres (``res`` or
    ``sqrt(2) * res``), so distances overestimate the Euclidean path length by at most 8.2 %
    in open space and are exact along axis-aligned and 45-degree runs.

    Args:
        free: ``(H, W)`` bool, the cells the robot centre may occupy.
        resolution: cell side [m].
    """

    def __init__(self, free: np.ndarray, resolution: float) -> None:
        self.free = np.asarray(free, dtype=bool)
        self.resolution = float(resolution)
        h, w = self.free.shape
        self.shape = (h, w)
        self.node = np.full((h, w), -1, dtype=np.int64)
        ys, xs = np.nonzero(self.free)
        self.num_nodes = len(ys)
        self.node[ys, xs] = np.arange(self.num_nodes)
        self.flat_cells = ys * w + xs
        # CSR built directly: row k lists the (up to 8) free neighbours of node k in a fixed
        # offset order, so no COO sort is needed (the matrix is symmetric by construction).
        node_p = np.pad(self.node, 1, constant_values=-1)
        free_p = np.pad(self.free, 1, constant_values=False)
        nbrs, wts = [], []
        for dy, dx in ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)):
            nb = node_p[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx][ys, xs]
            if dy and dx:  # no corner cutting: both orthogonal cells must be free too
                ok = free_p[1 + dy : h + 1 + dy, 1 : w + 1][ys, xs]
                ok &= free_p[1 : h + 1, 1 + dx : w + 1 + dx][ys, xs]
                nb = np.where(ok, nb, -1)
            nbrs.append(nb)
            wts.append(np.hypot(dy, dx) * self.resolution)
        nb = np.stack(nbrs, 1)  # (num_nodes, 8)
        valid = nb >= 0
        indptr = np.concatenate([[0], np.cumsum(valid.sum(1))])
        data = np.broadcast_to(np.array(wts), nb.shape)[valid]
        self.matrix = csr_matrix(
            (data, nb[valid].astype(np.int32), indptr.astype(np.int32)),
            shape=(self.num_nodes, self.num_nodes),
        )
        # Nearest free cell of every cell (used to seed from / extend into the margin).
        if self.num_nodes:
            _, idx = ndimage.distance_transform_edt(~self.free, return_indices=True)
            self.nearest = idx  # (2, H, W)
        else:
            self.nearest = None
        self._margin: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._components: np.ndarray | None = None

    def components(self) -> np.ndarray:
        """Connected-component label ``(num_nodes,) int32`` of every free cell (node order)."""
        if self._components is None:
            self._components = connected_components(self.matrix, directed=False)[1]
        return self._components

    def distances_from_cell(self, cell: tuple[int, int], limit: float = np.inf) -> np.ndarray:
        """Geodesic distance [m] from free cell ``(i, j)`` to every cell, ``(H, W)`` float32;
        ``inf`` on non-free and unreachable cells and beyond ``limit`` [m] (the search stops
        there, which makes short ranges cheap)."""
        h, w = self.shape
        out = np.full(h * w, np.inf, dtype=np.float32)
        n = self.node[cell]
        if n < 0:
            raise ValueError(f"cell {cell} is not free")
        # The matrix is already symmetric: directed=True skips scipy's per-call symmetrising.
        out[self.flat_cells] = dijkstra(self.matrix, directed=True, indices=int(n), limit=limit)
        return out.reshape(h, w)

    def nearest_free(self, cells: np.ndarray) -> np.ndarray:
        """Nearest free cell ``(..., 2)`` (row, col) of each cell in ``cells (..., 2)``."""
        if self.nearest is None:
            raise ValueError("the grid has no free cell")
        c = np.asarray(cells, dtype=np.int64)
        return np.stack(
            [self.nearest[0][c[..., 0], c[..., 1]], self.nearest[1][c[..., 0], c[..., 1]]], -1
        )

    def extend_to_margin(self, field: np.ndarray, occupancy: np.ndarray) -> np.ndarray:
        """Fill unoccupied non-free cells (the inflation margin) with the value of their nearest
        free cell plus the straight distance to it [m]; occupied cells stay ``inf``."""
        if self.nearest is None:
            return field
        if self._margin is None:
            h, w = self.shape
            margin = (~self.free & ~np.asarray(occupancy, dtype=bool)).ravel()
            ni, nj = self.nearest[0].ravel()[margin], self.nearest[1].ravel()[margin]
            cells = np.flatnonzero(margin)
            off = np.hypot(cells // w - ni, cells % w - nj).astype(np.float32) * self.resolution
            self._margin = (cells, ni * w + nj, off)
        cells, src, off = self._margin
        out = field.copy()
        flat = out.reshape(-1)
        flat[cells] = field.reshape(-1)[src] + off
        return out
