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


def test_extrusion_matches_warp_on_terrain_layouts():
    terrain = pytest.importorskip("guide.terrain")
    if not hasattr(terrain, "generate_layout"):
        pytest.skip("guide.terrain.generate_layout not available yet")
    from guide.sensors.scene import BoxScene

    for kind, level, seed in (("maze", 1.0, 3), ("cluttered", 1.0, 4)):
        layout = terrain.generate_layout(kind, level, seed)
        v, f = layout.mesh()
        scene = BoxScene(np.asarray(v, np.float32), np.asarray(f, np.int32),
                         np.asarray(layout.boxes, np.float32),
                         np.zeros(len(layout.boxes), np.int64), np.zeros((1, 2), np.float32))  # fmt: skip
        ref, err, bad = compare(scene, 32, seed=seed, tilt=0.03)
        assert float(bad.float().mean()) <= 0.005, kind
        assert not bool((bad & ~discontinuity(ref)).any()), kind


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
