"""The fast extrusion backend against the Warp mesh reference on maze and clutter scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from guide.config.sensors import CameraConfig
from guide.sensors.renderer import DepthRenderer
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


def test_candidate_lists_hold_every_box_a_ray_hits():
    """Pass 1 of the extrusion backend only drops boxes no ray can reach, and sorts by distance.

    The reference's hit faces name the boxes hit (BoxScene meshes: 2 floor triangles per tile,
    then 10 per box)."""
    import warp as wp

    from guide.sensors.camera import camera_pose_w

    scene = tiled_scene([maze_boxes(8, 3), clutter_boxes(30, 4)], cols=2)
    pos, rot, tiles = (torch.as_tensor(a) for a in random_poses(64, 2, seed=9, cols=2))
    r = DepthRenderer(CFG, scene, backend="extrusion")
    o, rwc = camera_pose_w(CFG, pos, rot)
    cand, cand_d, count = r._candidates(
        wp.from_torch(o.contiguous(), dtype=wp.vec3),
        wp.from_torch(rwc.contiguous(), dtype=wp.mat33),
        tiles.to(torch.int32),
    )
    order = np.argsort(scene.box_tile, kind="stable")  # candidate ids index tile-sorted boxes

    @wp.kernel
    def hit_faces(mesh: wp.uint64, cam_o: wp.array(dtype=wp.vec3), cam_r: wp.array(dtype=wp.mat33),
                  dirs: wp.array(dtype=wp.vec3), out: wp.array2d(dtype=wp.int32)):  # fmt: skip
        n, p = wp.tid()
        q = wp.mesh_query_ray(mesh, cam_o[n], cam_r[n] * dirs[p], 5.0)
        out[n, p] = wp.where(q.result, q.face, -1)

    ref = DepthRenderer(CFG, scene, backend="warp")
    faces = torch.empty((64, 60 * 86), dtype=torch.int32)
    wp.launch(hit_faces, dim=(64, 60 * 86), device="cpu",
              inputs=[ref._mesh.id, wp.from_torch(o.contiguous(), dtype=wp.vec3),
                      wp.from_torch(rwc.contiguous(), dtype=wp.mat33), ref._dirs],
              outputs=[wp.from_torch(faces)])  # fmt: skip
    floor_faces = 2 * scene.num_tiles
    total_hit = 0
    for i in range(64):
        f = faces[i]
        hit = set(((f[f >= floor_faces] - floor_faces) // 10).tolist())
        listed = set(order[cand[i, : count[i]].numpy()].tolist())
        assert hit <= listed, (i, hit - listed)
        d = cand_d[i, : count[i]]
        assert torch.all(d[1:] >= d[:-1])
        total_hit += len(hit)
    assert total_hit > 64  # most cameras see boxes
    assert float(count.float().mean()) < 0.6 * len(scene.boxes_w) / 2  # and culling culls


def test_per_pixel_layout_equals_per_row():
    """The GPU thread layout (one thread per ray), run on CPU, gives the CPU layout's values."""
    scene = tiled_scene([maze_boxes(8, 5), clutter_boxes(26, 6)], cols=2)
    pos, rot, tiles = (torch.as_tensor(a) for a in random_poses(16, 2, seed=4, cols=2))
    row = DepthRenderer(CFG, scene, backend="extrusion", per_pixel=False).render(pos, rot, tiles)
    pix = DepthRenderer(CFG, scene, backend="extrusion", per_pixel=True).render(pos, rot, tiles)
    assert torch.equal(row, pix)
