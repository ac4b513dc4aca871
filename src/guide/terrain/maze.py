"""Perfect mazes by randomized depth-first search, and their wall boxes."""

from __future__ import annotations

import numpy as np

from guide.terrain.grid import snap


def dfs_maze(rows: int, cols: int, rng: np.random.Generator) -> np.ndarray:
    """Spanning tree of the ``rows x cols`` cell grid by randomized DFS (recursive backtracker).

    Cells are numbered ``i * cols + j`` (row ``i`` along +y, column ``j`` along +x).

    Returns:
        ``(rows * cols - 1, 2) int32`` open passages ``[a, b]`` with ``a < b`` (neighbouring
        cells), sorted; a tree, so the maze is perfect: one route between any two cells.
    """
    if rows < 1 or cols < 1:
        raise ValueError(f"maze needs rows, cols >= 1, got {rows} x {cols}")
    n = rows * cols
    visited = np.zeros(n, dtype=bool)
    start = int(rng.integers(n))
    visited[start] = True
    stack = [start]
    passages: list[tuple[int, int]] = []
    while stack:
        c = stack[-1]
        i, j = divmod(c, cols)
        nbrs = [
            (i + di) * cols + (j + dj)
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1))
            if 0 <= i + di < rows and 0 <= j + dj < cols and not visited[(i + di) * cols + j + dj]
        ]
        if not nbrs:
            stack.pop()
            continue
        nxt = nbrs[int(rng.integers(len(nbrs)))]
        visited[nxt] = True
        passages.append((min(c, nxt), max(c, nxt)))
        stack.append(nxt)
    out = np.array(sorted(passages), dtype=np.int32).reshape(-1, 2)
    return out


def maze_lines(cells: int, size: float, resolution: float) -> np.ndarray:
    """Wall line coordinates ``(cells + 1,)`` [m]: ``k * size / cells`` snapped to the grid."""
    return snap(np.arange(cells + 1) * (size / cells), resolution)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[start, stop)`` of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def maze_boxes(
    rows: int,
    cols: int,
    passages: np.ndarray,
    size: float,
    resolution: float,
    wall_thickness: float,
    border_thickness: float,
    height: float,
) -> np.ndarray:
    """Wall boxes of a maze: the tile border plus every closed interior wall.

    Interior walls are centred on the snapped wall lines, collinear neighbours are merged into
    one box, and each run extends half a thickness past its end lines so corners close.

    Returns:
        ``(K, 6) float32`` ``[xmin, ymin, xmax, ymax, zmin, zmax]`` [m], tile coordinates, all
        xy edges on multiples of ``resolution``.
    """
    lx, ly = maze_lines(cols, size, resolution), maze_lines(rows, size, resolution)
    ht = max(snap(wall_thickness / 2, resolution).item(), resolution)
    bt = max(snap(border_thickness, resolution).item(), resolution)
    open_v = np.zeros((rows, cols + 1), dtype=bool)  # wall between (i, j-1) and (i, j)
    open_h = np.zeros((rows + 1, cols), dtype=bool)  # wall between (i-1, j) and (i, j)
    p = np.asarray(passages, dtype=np.int64).reshape(-1, 2)
    ai, aj = np.divmod(p[:, 0], cols)
    bi, bj = np.divmod(p[:, 1], cols)
    horiz = ai == bi  # neighbours along x share a vertical wall
    open_v[ai[horiz], np.maximum(aj, bj)[horiz]] = True
    open_h[np.maximum(ai, bi)[~horiz], aj[~horiz]] = True
    boxes = [
        [0.0, 0.0, size, bt],
        [0.0, size - bt, size, size],
        [0.0, bt, bt, size - bt],
        [size - bt, bt, size, size - bt],
    ]
    for j in range(1, cols):
        for a, b in _runs(~open_v[:, j]):
            boxes.append([lx[j] - ht, max(ly[a] - ht, 0.0), lx[j] + ht, min(ly[b] + ht, size)])
    for i in range(1, rows):
        for a, b in _runs(~open_h[i, :]):
            boxes.append([max(lx[a] - ht, 0.0), ly[i] - ht, min(lx[b] + ht, size), ly[i] + ht])
    out = np.zeros((len(boxes), 6), dtype=np.float32)
    out[:, :4] = snap(np.array(boxes), resolution)
    out[:, 5] = height
    return out
