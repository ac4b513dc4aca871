"""Cluttered layouts: narrow alleys, L-shaped corners and pillars inside a walled tile."""

from __future__ import annotations

import logging

import numpy as np

from guide.config.terrain import TerrainConfig
from guide.terrain.grid import snap

log = logging.getLogger(__name__)

PIECES = ("alley", "corner", "pillar")


def border_boxes(size: float, thickness: float, height: float) -> np.ndarray:
    """The four walls around a ``size x size`` tile, ``(4, 6) float32`` [m]."""
    t = thickness
    b = np.array(
        [
            [0, 0, size, t],
            [0, size - t, size, size],
            [0, t, t, size - t],
            [size - t, t, size, size - t],
        ],
        dtype=np.float32,
    )
    return np.concatenate([b, np.tile(np.array([[0.0, height]], np.float32), (4, 1))], 1)


def _piece(kind: str, cfg: TerrainConfig, rng: np.random.Generator) -> np.ndarray:
    """Boxes ``(P, 4)`` xy [m] of one piece with its bounding box's lower-left corner at 0."""
    res = cfg.resolution
    t = max(float(snap(cfg.wall_thickness, res)), res)
    if kind == "pillar":
        s = max(float(snap(rng.uniform(*cfg.pillar_side), res)), 2 * res)
        return np.array([[0.0, 0.0, s, s]])
    if kind == "alley":
        length = float(snap(rng.uniform(*cfg.alley_length), res))
        w = float(np.ceil(rng.uniform(*cfg.alley_width) / res - 1e-9) * res)  # never below range
        b = np.array([[0.0, 0.0, length, t], [0.0, t + w, length, 2 * t + w]])
        return b[:, [1, 0, 3, 2]] if rng.random() < 0.5 else b  # along x or along y
    a1, a2 = (float(snap(rng.uniform(*cfg.corner_arm), res)) for _ in range(2))
    # Corner square at (0, 0); arm 1 along x, arm 2 along y; then mirror at random.
    b = np.array([[0.0, 0.0, a1, t], [0.0, 0.0, t, a2]])
    if rng.random() < 0.5:  # mirror in x
        b[:, [0, 2]] = a1 - b[:, [2, 0]]
    if rng.random() < 0.5:  # mirror in y
        b[:, [1, 3]] = a2 - b[:, [3, 1]]
    return b


def clutter_boxes(level: float, cfg: TerrainConfig, rng: np.random.Generator) -> np.ndarray:
    """Boxes of a cluttered tile: walled border plus pieces whose count rises with ``level``.

    Every piece is placed at least ``cfg.min_passage`` (L-infinity) from every other piece and
    from the border, so the free space inflated by ``robot_radius < min_passage / 2`` stays
    connected; a piece that finds no room in ``clutter_attempts`` tries is dropped.

    Returns:
        ``(K, 6) float32`` ``[xmin, ymin, xmax, ymax, zmin, zmax]`` [m], tile coordinates, xy
        edges on multiples of ``cfg.resolution``.
    """
    res, size = cfg.resolution, cfg.size
    n = cfg.grid_cells
    bt = max(float(snap(cfg.border_thickness, res)), res)
    boxes = [border_boxes(size, bt, cfg.wall_height)[:, :4].astype(np.float64)]
    occ = np.zeros((n, n), dtype=bool)
    bw = int(round(bt / res))
    occ[:bw], occ[-bw:], occ[:, :bw], occ[:, -bw:] = True, True, True, True
    gap = int(np.ceil(cfg.min_passage / res - 1e-9))
    count = int(
        round(cfg.clutter_count_easy + level * (cfg.clutter_count_hard - cfg.clutter_count_easy))
    )
    weights = np.asarray(cfg.clutter_weights, dtype=np.float64)
    weights = weights / weights.sum()
    placed = 0
    for _ in range(count):
        kind = PIECES[int(rng.choice(3, p=weights))]
        shape = _piece(kind, cfg, rng)
        ext = shape[:, 2:].max(0)
        lo, hi = bt + cfg.min_passage, size - bt - cfg.min_passage - ext
        if np.any(hi < lo):
            continue
        for _ in range(cfg.clutter_attempts):
            off = snap(rng.uniform(lo, hi), res)
            cand = shape + np.concatenate([off, off])
            idx = np.round(cand / res).astype(np.int64)
            if any(
                occ[max(i0 - gap, 0) : i1 + gap, max(j0 - gap, 0) : j1 + gap].any()
                for j0, i0, j1, i1 in idx
            ):
                continue
            for j0, i0, j1, i1 in idx:
                occ[i0:i1, j0:j1] = True
            boxes.append(cand)
            placed += 1
            break
    log.debug("cluttered level %.2f: placed %d of %d pieces", level, placed, count)
    xy = snap(np.concatenate(boxes), res)
    out = np.zeros((len(xy), 6), dtype=np.float32)
    out[:, :4] = xy
    out[:, 5] = cfg.wall_height
    return out
