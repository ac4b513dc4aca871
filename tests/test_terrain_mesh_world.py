"""Terrain mesh vs occupancy vs boxes, and worlds tiled from many layouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from guide.config.terrain import TerrainConfig
from guide.terrain import (
    boxes_to_mesh,
    build_world,
    curriculum_layouts,
    generate_layout,
    layout_from_boxes,
)


def _ray_mesh(orig, dirs, verts, faces):
    """First-hit distance of rays ``orig + t * dirs`` on a triangle mesh (Moller-Trumbore),
    ``(R,)``, inf on a miss. Plain numpy reference, independent of the package."""
    v0, v1, v2 = (verts[faces[:, k]].astype(np.float64) for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(dirs[:, None], e2[None])
    det = np.einsum("rfk,fk->rf", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = orig[:, None] - v0[None]
    u = np.einsum("rfk,rfk->rf", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("rk,rfk->rf", dirs, q) * inv
    t = np.einsum("fk,rfk->rf", e2, q) * inv
    hit = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9) & (t > 1e-9)
    return np.where(hit, t, np.inf).min(axis=1)


def _ray_occupancy(layout, orig, dirs):
    """Exact first distance along horizontal rays to an occupied grid cell (slab test of each
    ray against every occupied cell's square), ``(R,)``, inf on a miss."""
    res = layout.resolution
    ij = np.argwhere(layout.occupancy).astype(np.float64)
    lo = np.stack([ij[:, 1], ij[:, 0]], 1) * res
    hi = lo + res
    o, d = orig[:, None, :2], dirs[:, None, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo[None] - o) / d, (hi[None] - o) / d
    par = d == 0
    inside = (o >= lo[None]) & (o <= hi[None])
    tmin = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(-1)
    tmax = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(-1)
    hit = (tmax - tmin > 1e-12) & (tmax > 0)
    return np.where(hit, np.maximum(tmin, 0.0), np.inf).min(axis=1)


def test_box_mesh_counts_and_outward_normals():
    boxes = np.array([[1.0, 2.0, 1.5, 4.0, 0.0, 1.5], [3.0, 3.0, 3.2, 3.2, 0.0, 1.0]])
    v, f = boxes_to_mesh(boxes, floor=(0, 0, 12, 12))
    assert v.shape == (8 * 2 + 4, 3) and f.shape == (10 * 2 + 2, 3)
    assert v.dtype == np.float32 and f.dtype == np.int32
    tri = v[f].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(1)
    box_of = np.repeat([0, 1], 10)
    box_c = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2,
                      (boxes[:, 4] + boxes[:, 5]) / 2], 1)  # fmt: skip
    # Every box face points away from its box centre; the floor points up.
    assert (np.einsum("fk,fk->f", n[:20], centre[:20] - box_c[box_of]) > 0).all()
    assert (n[20:, 2] > 0).all()
    # Surface area: 2 sides of each orientation + top.
    area = 0.5 * np.linalg.norm(n[:10], axis=1).sum()
    assert area == pytest.approx(2 * (0.5 * 1.5) + 2 * (2.0 * 1.5) + 0.5 * 2.0)


@pytest.mark.parametrize("kind", ["maze", "cluttered"])
def test_mesh_walls_coincide_with_occupancy(kind):
    lay = generate_layout(kind, 1.0, 4)
    v, f = lay.mesh(floor=False)
    res = lay.resolution
    tri = v[f].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    side = np.abs(n[:, 2]) < 0.5
    # Random points on every side face, pushed a quarter cell inwards, lie in occupied cells;
    # a point on a top face lies over an occupied cell.
    rng = np.random.default_rng(0)
    uv = rng.random((len(f), 20, 2))
    uv = np.where(uv.sum(-1, keepdims=True) > 1, 1 - uv, uv)
    pts = tri[:, None, 0] + uv[..., :1] * (tri[:, None, 1] - tri[:, None, 0])
    pts = pts + uv[..., 1:] * (tri[:, None, 2] - tri[:, None, 0])
    inward = pts - 0.25 * res * n[:, None]
    assert lay.lookup(lay.occupancy, inward[side][..., :2].reshape(-1, 2)).all()
    assert lay.lookup(lay.occupancy, pts[~side][..., :2].reshape(-1, 2)).all()
    # Horizontal rays from free points: the mesh's first hit equals the occupancy's first hit.
    free = np.argwhere(lay.free_mask(0.1))
    start = lay.cell_center(free[rng.choice(len(free), 150, replace=False)])
    ang = rng.uniform(0, 2 * np.pi, 150)
    dirs = np.stack([np.cos(ang), np.sin(ang), np.zeros(150)], 1)
    orig = np.concatenate([start, np.full((150, 1), 0.7)], 1)
    t_mesh = _ray_mesh(orig, dirs, v, f)
    t_occ = _ray_occupancy(lay, orig, dirs)
    assert np.isfinite(t_mesh).all()
    np.testing.assert_allclose(t_mesh, t_occ, atol=1e-4)
    # Rays above the walls miss everything but the floor.
    v2, f2 = lay.mesh(floor=True)
    up = np.concatenate([start, np.full((150, 1), lay.config.wall_height + 0.2)], 1)
    assert np.isinf(_ray_mesh(up, dirs, v, f)).all()
    down = np.tile([0.0, 0.0, -1.0], (150, 1))
    np.testing.assert_allclose(_ray_mesh(orig, down, v2, f2), 0.7, atol=1e-5)


def test_world_tiles_boxes_mesh_and_tensors():
    cfg = TerrainConfig(tile_gap=1.0)
    lays = curriculum_layouts(3, 2, kinds=("maze", "cluttered"), seed=7, cfg=cfg)
    assert [lay.kind for lay in lays] == ["maze", "cluttered"] * 3
    assert [lay.level for lay in lays] == [0.0, 0.0, 0.5, 0.5, 1.0, 1.0]
    # Deterministic in the seed; tiles of one row differ.
    again = curriculum_layouts(3, 2, kinds=("maze", "cluttered"), seed=7, cfg=cfg)
    assert all(a.same_as(b) for a, b in zip(lays, again))
    w = build_world(lays, cfg, "cpu", grid_shape=(3, 2))
    assert w.num_tiles == 6 and w.grid_shape == (3, 2)
    np.testing.assert_allclose(w.tile_origins_np, [[0, 0], [0, 13], [13, 0], [13, 13],
                                                   [26, 0], [26, 13]])  # fmt: skip
    assert w.tile_origins.dtype == torch.float32 and w.tile_origins.shape == (6, 2)
    assert w.world_extent == (38.0, 25.0)
    assert w.occupancy.shape == (6, 240, 240) and w.occupancy.dtype == torch.bool
    assert w.critic_maps.shape == (6, 60, 60) and w.critic_maps.dtype == torch.float32
    for k, lay in enumerate(lays):
        assert np.array_equal(w.occupancy[k].numpy(), lay.occupancy)
        np.testing.assert_allclose(w.critic_maps[k].numpy(), lay.critic_map())
        mine = w.boxes_w[w.box_tile == k]
        np.testing.assert_allclose(mine[:, [0, 2]] - w.tile_origins_np[k, 0], lay.boxes[:, [0, 2]],
                                   atol=1e-5)  # fmt: skip
        np.testing.assert_allclose(mine[:, [1, 3]] - w.tile_origins_np[k, 1], lay.boxes[:, [1, 3]],
                                   atol=1e-5)  # fmt: skip
    k_boxes = sum(len(lay.boxes) for lay in lays)
    assert w.vertices.shape == (8 * k_boxes + 4, 3) and w.faces.shape == (10 * k_boxes + 2, 3)
    # The floor quad covers the world.
    np.testing.assert_allclose(w.vertices[-4:, :2].max(0), [38.0, 25.0])
    assert w.tile_index(2, 1) == 5
    ids = w.tile_index(torch.tensor([0, 1, 5]), torch.tensor([1, 0, 9]))
    assert ids.tolist() == [1, 2, 5]  # clamped to the grid
    xy = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    tiles = torch.tensor([3, 4])
    back = w.to_tile(tiles, w.to_world(tiles, xy))
    torch.testing.assert_close(back, xy)
    assert w.tile_levels.tolist() == [0.0, 0.0, 0.5, 0.5, 1.0, 1.0]
    assert w.tile_is_maze.tolist() == [True, False] * 3


def test_world_errors():
    lays = [generate_layout("maze", 0.0, 0), generate_layout("cluttered", 0.0, 0)]
    with pytest.raises(ValueError, match="does not hold 2 layouts"):
        build_world(lays, grid_shape=(2, 2))
    with pytest.raises(ValueError, match="at least one layout"):
        build_world([])
    odd = layout_from_boxes(np.zeros((0, 6)), TerrainConfig(size=6.0, critic_map_size=30))
    with pytest.raises(ValueError, match="must match layout 0"):
        build_world([lays[0], odd])
    with pytest.raises(ValueError, match="outside the 1 x 2 grid"):
        build_world(lays).tile_index(1, 0)
    with pytest.raises(ValueError, match="valid kinds"):
        curriculum_layouts(2, 2, kinds=("maze", "cave"))
