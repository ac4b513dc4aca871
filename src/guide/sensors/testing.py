"""Synthetic box scenes for the sensor tests and benchmarks (independent of guide.terrain).

``maze_boxes`` builds a perfect maze (randomised DFS) of thin walls; ``clutter_boxes`` scatters
walls and pillars of random size. Both return tile-coordinate boxes ``(K, 6)`` =
[xmin, ymin, xmax, ymax, zmin, zmax] [m] inside a ``size`` x ``size`` tile with a border wall.
:func:`tiled_scene` lays several of them out as one :class:`~guide.sensors.scene.BoxScene`.
"""

from __future__ import annotations

import numpy as np

from guide.sensors.scene import BoxScene


def border_boxes(size: float, thick: float = 0.1, height: float = 1.5) -> np.ndarray:
    """Four walls of thickness ``thick`` [m] just inside the tile ``[0, size]^2``."""
    s, t = size, thick
    return np.array(
        [
            [0, 0, s, t, 0, height],
            [0, s - t, s, s, 0, height],
            [0, 0, t, s, 0, height],
            [s - t, 0, s, s, 0, height],
        ],
        dtype=np.float32,
    )


def maze_boxes(
    cells: int, seed: int, size: float = 12.0, thick: float = 0.1, height: float = 1.5
) -> np.ndarray:
    """Walls of a ``cells x cells`` perfect maze (randomised DFS) plus the border."""
    rng = np.random.default_rng(seed)
    c = size / cells
    # Walls between horizontally / vertically adjacent cells; True = wall present.
    wall_e = np.ones((cells, cells - 1), dtype=bool)  # between (r, k) and (r, k+1)
    wall_n = np.ones((cells - 1, cells), dtype=bool)  # between (r, k) and (r+1, k)
    seen = np.zeros((cells, cells), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        r, k = stack[-1]
        nbrs = [
            (r + dr, k + dk)
            for dr, dk in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= r + dr < cells and 0 <= k + dk < cells and not seen[r + dr, k + dk]
        ]
        if not nbrs:
            stack.pop()
            continue
        r2, k2 = nbrs[rng.integers(len(nbrs))]
        if r2 == r:
            wall_e[r, min(k, k2)] = False
        else:
            wall_n[min(r, r2), k] = False
        seen[r2, k2] = True
        stack.append((r2, k2))
    h = thick / 2
    out = [border_boxes(size, thick, height)]
    for r, k in zip(*np.nonzero(wall_e)):
        x = (k + 1) * c
        out.append(np.array([[x - h, r * c, x + h, (r + 1) * c, 0, height]], dtype=np.float32))
    for r, k in zip(*np.nonzero(wall_n)):
        y = (r + 1) * c
        out.append(np.array([[k * c, y - h, (k + 1) * c, y + h, 0, height]], dtype=np.float32))
    return np.concatenate(out).astype(np.float32)


def clutter_boxes(
    count: int, seed: int, size: float = 12.0, height: float = 1.5, low_fraction: float = 0.2
) -> np.ndarray:
    """``count`` random walls and pillars (a fraction ``low_fraction`` of them only 0.2-0.6 m
    tall, so box tops are seen too) plus the border."""
    rng = np.random.default_rng(seed)
    out = [border_boxes(size, 0.1, height)]
    for _ in range(count):
        kind = rng.integers(3)
        if kind == 0:  # pillar
            w = h = rng.uniform(0.2, 0.6)
        elif kind == 1:  # wall along x
            w, h = rng.uniform(1.0, 4.0), 0.1
        else:  # wall along y
            w, h = 0.1, rng.uniform(1.0, 4.0)
        x = rng.uniform(0.5, size - 0.5 - w)
        y = rng.uniform(0.5, size - 0.5 - h)
        top = rng.uniform(0.2, 0.6) if rng.random() < low_fraction else height
        out.append(np.array([[x, y, x + w, y + h, 0.0, top]], dtype=np.float32))
    return np.concatenate(out).astype(np.float32)


def tiled_scene(tile_boxes: list[np.ndarray], size: float = 12.0, cols: int = 4) -> BoxScene:
    """Place tile-coordinate box sets on a grid of ``cols`` columns of ``size`` [m] tiles."""
    origins = np.array(
        [[(i % cols) * size, (i // cols) * size] for i in range(len(tile_boxes))],
        dtype=np.float32,
    )
    boxes = np.concatenate(
        [
            b + np.array([o[0], o[1], o[0], o[1], 0, 0], dtype=np.float32)
            for b, o in zip(tile_boxes, origins)
        ]
    )
    tiles = np.concatenate([np.full(len(b), i) for i, b in enumerate(tile_boxes)])
    return BoxScene.from_boxes(boxes, tiles, origins, tile_size=size)


def random_poses(
    n: int, num_tiles: int, seed: int, size: float = 12.0, cols: int = 4, tilt: float = 0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random base poses inside tiles: positions ``(n, 3)`` [m] at 0.3-0.4 m height,
    rotations ``(n, 3, 3)`` (uniform yaw, roll/pitch up to ``tilt`` rad), tile ids ``(n,)``."""
    rng = np.random.default_rng(seed)
    tiles = rng.integers(num_tiles, size=n)
    ox = (tiles % cols) * size
    oy = (tiles // cols) * size
    pos = np.stack(
        [ox + rng.uniform(0.6, size - 0.6, n), oy + rng.uniform(0.6, size - 0.6, n),
         rng.uniform(0.3, 0.4, n)], axis=1,
    )  # fmt: skip
    yaw = rng.uniform(-np.pi, np.pi, n)
    roll = rng.uniform(-tilt, tilt, n)
    pitch = rng.uniform(-tilt, tilt, n)
    cy, sy, cp, sp, cr, sr = (
        np.cos(yaw),
        np.sin(yaw),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(roll),
        np.sin(roll),
    )
    rot = np.empty((n, 3, 3))
    rot[:, 0] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], 1)
    rot[:, 1] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], 1)
    rot[:, 2] = np.stack([-sp, cp * sr, cp * cr], 1)
    return pos.astype(np.float32), rot.astype(np.float32), tiles.astype(np.int64)
