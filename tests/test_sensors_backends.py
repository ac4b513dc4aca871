"""The fast extrusion backend against the Warp mesh reference on maze and clutter scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from guide.config.sensors import CameraConfig
from guide.sensors.renderer import DepthRenderer, build_tile_grids
from guide.sensors.testing import clutter_boxes, maze_boxes, random_poses, tiled_scene

CFG = CameraConfig()


def discontinuity(ref: torch.Tensor, jump: float = 0.05) -> torch.Tensor:
    """(N, H, W) bool: a pixel whose 8-neighbourhood in ``ref`` spans more than ``jump`` [m]."""
    x = ref[:, None]
    mx = torch.nn.functional.max_pool2d(x, 3, 1, 1)
    mn = -torch.nn.functional.max_pool2d(-x, 3, 1, 1)
    return (mx - mn)[:, 0] > jump


def compare(scene, n, seed, tilt=0.05, cols=2):
    pos, rot, tiles = (
        torch.as_tensor(a) for a in random_poses(n, scene.num_tiles, seed, cols=cols, tilt=tilt)
    )
    ref = DepthRenderer(CFG, scene, backend="warp").render(pos, rot, tiles)
    fast = DepthRenderer(CFG, scene, backend="extrusion").render(pos, rot, tiles)
    err = (fast - ref).abs()
    bad = err > 0.01
    return ref, err, bad


@pytest.mark.parametrize("kind", ["maze", "clutter"])
def test_extrusion_matches_warp(kind):
    if kind == "maze":
        tiles = [maze_boxes(c, s) for c, s in ((4, 0), (8, 1), (6, 2))]
    else:
        tiles = [clutter_boxes(c, s) for c, s in ((6, 0), (26, 1), (40, 2))]
    scene = tiled_scene(tiles, cols=2)
    ref, err, bad = compare(scene, 48, seed=7)
    assert float(bad.float().mean()) <= 0.005
    assert not bool((bad & ~discontinuity(ref)).any())
    assert (ref < CFG.far).float().mean() > 0.5  # the scene is actually seen
    assert float(torch.median(err)) < 1e-4


def test_extrusion_matches_warp_on_terrain_world():
    terrain = pytest.importorskip("guide.terrain")
    if not hasattr(terrain, "generate_layout"):
        pytest.skip("guide.terrain.generate_layout not available yet")
    layouts = [
        terrain.generate_layout(kind, 1.0, seed)
        for kind, seed in (("maze", 3), ("cluttered", 4), ("maze", 5), ("cluttered", 6))
    ]
    world = terrain.build_world(layouts, device="cpu", grid_shape=(2, 2))
    n = 32
    rng = np.random.default_rng(0)
    tiles = torch.as_tensor(rng.integers(0, 4, n))
    # free spawn points of each env's tile, moved to world coordinates
    xy = []
    for t in tiles.tolist():
        free = np.argwhere(~layouts[t].occupancy)
        i, j = free[rng.integers(len(free))]
        xy.append((np.array([j, i]) + 0.5) * layouts[t].resolution + world.tile_origins_np[t])
    _, rot, _ = random_poses(n, 1, seed=1, tilt=0.03)
    pos = torch.as_tensor(
        np.concatenate([np.array(xy), np.full((n, 1), 0.35)], 1), dtype=torch.float32
    )
    rot = torch.as_tensor(rot)
    ref = DepthRenderer(CFG, world, backend="warp").render(pos, rot, tiles)
    fast = DepthRenderer(CFG, world, backend="extrusion").render(pos, rot, tiles)
    bad = (fast - ref).abs() > 0.01
    assert float(bad.float().mean()) <= 0.005
    assert not bool((bad & ~discontinuity(ref)).any())
    # a single Layout renders too (tile coordinates, one tile)
    one = DepthRenderer(CFG, layouts[0], backend="extrusion")
    assert one.num_tiles == 1


def test_tile_grid_lists_every_overlapped_cell():
    scene = tiled_scene([maze_boxes(4, 0), clutter_boxes(10, 1)], cols=2)
    g = build_tile_grids(scene, 0.5)
    for b, t in enumerate(scene.box_tile):
        x0, y0, x1, y1 = scene.boxes_w[b, :4]
        ox, oy = g["origin"][t]
        nx = g["nx"][t]
        for cx in range(int((x0 - ox) // 0.5), int((x1 - ox) // 0.5) + 1):
            for cy in range(int((y0 - oy) // 0.5), int((y1 - oy) // 0.5) + 1):
                c = g["cell0"][t] + cy * nx + cx
                assert b in g["cell_boxes"][g["cell_start"][c] : g["cell_start"][c + 1]]
    assert g["cell_start"][-1] == len(g["cell_boxes"])
