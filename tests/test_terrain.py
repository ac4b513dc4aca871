"""Terrain: perfect mazes, determinism, maps, distances, mesh vs occupancy, spawn/goal, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from guide.config.base import ConfigError
from guide.config.terrain import TerrainConfig
from guide.terrain import (
    generate_layout,
    layout_from_boxes,
    maze_cells_for_level,
    maze_from_passages,
)

LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)


def _segment_blocked(layout, a, b, steps=200):
    """Occupancy along the straight segment a -> b (tile xy) contains an obstacle cell."""
    t = np.linspace(0, 1, steps)[:, None]
    pts = a[None] * (1 - t) + b[None] * t
    return bool(layout.lookup(layout.occupancy, pts).any())


def _cell_centres(layout):
    lx, ly = layout.maze_lines
    cx, cy = (lx[:-1] + lx[1:]) / 2, (ly[:-1] + ly[1:]) / 2
    return cx, cy


@pytest.mark.parametrize("level", LEVELS)
def test_every_maze_is_perfect(level):
    for seed in range(8):
        lay = generate_layout("maze", level, seed)
        r, c = lay.maze_shape
        assert r == c == maze_cells_for_level(level, lay.config)
        assert len(lay.maze_passages) == r * c - 1
        # Connected on the cell graph: every BFS distance is finite -> a spanning tree.
        d = lay.cell_distances()
        assert (d >= 0).all() and (np.diag(d) == 0).all()
        # The geometry agrees with the graph: between neighbouring cell centres the straight
        # line is free iff there is a passage; count the open pairs from occupancy alone.
        cx, cy = _cell_centres(lay)
        passages = {tuple(p) for p in lay.maze_passages.tolist()}
        open_pairs = 0
        for i in range(r):
            for j in range(c):
                for di, dj in ((0, 1), (1, 0)):
                    if i + di >= r or j + dj >= c:
                        continue
                    a = np.array([cx[j], cy[i]])
                    b = np.array([cx[j + dj], cy[i + di]])
                    blocked = _segment_blocked(lay, a, b)
                    is_open = (i * c + j, (i + di) * c + j + dj) in passages
                    assert blocked != is_open, (level, seed, i, j, di, dj)
                    open_pairs += not blocked
        assert open_pairs == r * c - 1
        # And the free space with the footprint is one connected region.
        _, n = ndimage.label(lay.free_mask())
        assert n == 1


def test_maze_sizes_span_easy_to_hard():
    assert generate_layout("maze", 0.0, 0).maze_shape == (4, 4)
    assert generate_layout("maze", 1.0, 0).maze_shape == (8, 8)
    hard = generate_layout("maze", 1.0, 0)
    assert hard.cell_size == pytest.approx(1.5)
    # Walls: 0.1 m thick, 1.5 m tall by default.
    inner = hard.boxes[4:]
    thick = np.minimum(inner[:, 2] - inner[:, 0], inner[:, 3] - inner[:, 1])
    np.testing.assert_allclose(thick, 0.1, atol=1e-6)
    np.testing.assert_allclose(hard.boxes[:, 5], 1.5)
    np.testing.assert_allclose(hard.boxes[:, 4], 0.0)


@pytest.mark.parametrize("kind", ["maze", "cluttered"])
def test_same_seed_identical_different_seeds_differ(kind):
    a = generate_layout(kind, 0.6, 11)
    b = generate_layout(kind, 0.6, 11)
    assert a.same_as(b)
    assert np.array_equal(a.occupancy, b.occupancy) and np.array_equal(a.boxes, b.boxes)
    others = [generate_layout(kind, 0.6, s) for s in range(12, 16)]
    assert not any(a.same_as(o) for o in others)
    assert not a.same_as(generate_layout(kind, 0.9, 11))


@pytest.mark.parametrize("level", [0.0, 0.5, 1.0])
def test_cluttered_walled_connected_density_rises(level):
    lay = generate_layout("cluttered", level, 5)
    occ = lay.occupancy
    assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
    for seed in range(5):
        _, n = ndimage.label(generate_layout("cluttered", level, seed).free_mask())
        assert n == 1


def test_cluttered_density_rises_with_level():
    dens = [
        np.mean([generate_layout("cluttered", lv, s).occupancy.mean() for s in range(4)])
        for lv in (0.0, 0.5, 1.0)
    ]
    assert dens[0] < dens[1] < dens[2]


@pytest.mark.parametrize("kind", ["maze", "cluttered"])
def test_occupancy_is_exactly_the_boxes(kind):
    lay = generate_layout(kind, 0.8, 2)
    res = lay.resolution
    # Every box edge lies on the grid, so the boxes' area equals the occupied area (boxes may
    # overlap: compare the union by rasterising each box separately).
    assert np.allclose(np.round(lay.boxes[:, :4] / res) * res, lay.boxes[:, :4], atol=1e-5)
    union = np.zeros_like(lay.occupancy)
    for x0, y0, x1, y1, _, _ in lay.boxes:
        i0, i1, j0, j1 = (round(v / res) for v in (y0, y1, x0, x1))
        union[i0:i1, j0:j1] = True
    assert np.array_equal(union, lay.occupancy)


def test_critic_map_hand_case():
    lay = layout_from_boxes([[6.0, 0.0, 6.2, 12.0, 0.0, 1.5]])
    cm = lay.critic_map()
    assert cm.shape == (60, 60) and cm.dtype == np.float32
    # 0.2 m wide wall at x in [6.0, 6.2): critic cells are 0.2 m, so column 30 is full.
    np.testing.assert_allclose(cm[:, 30], 1.0)
    assert cm[:, :30].sum() == 0 and cm[:, 31:].sum() == 0
    # A 0.05 m wall at x in [3.0, 3.05) is any-pooled to 0.1 m then averaged: 0.5 per cell.
    cm2 = layout_from_boxes([[3.0, 0.0, 3.05, 12.0, 0.0, 1.5]]).critic_map()
    np.testing.assert_allclose(cm2[:, 15], 0.5)


def test_cell_graph_bfs_hand_built():
    # 3 x 3 maze, cells i*3 + j. A serpentine: row 0 left->right, down, row 1 right->left, ...
    #   6 - 7 - 8
    #   |
    #   3 - 4 - 5
    #           |
    #   0 - 1 - 2
    passages = [(0, 1), (1, 2), (2, 5), (4, 5), (3, 4), (3, 6), (6, 7), (7, 8)]
    lay = maze_from_passages(3, 3, passages)
    d = lay.cell_distances()
    order = [0, 1, 2, 5, 4, 3, 6, 7, 8]
    for a in range(9):
        for b in range(9):
            assert d[order[a], order[b]] == abs(a - b)
    cx, cy = _cell_centres(lay)
    assert lay.cell_of(np.array([cx[0], cy[0]])) == 0
    assert lay.cell_of(np.array([[cx[2], cy[2]], [cx[1], cy[1]]])).tolist() == [8, 4]
    assert lay.cell_of(np.array([-1.0, 3.0])) == -1
    assert lay.cell_distance(np.array([cx[0], cy[0]]), np.array([cx[2], cy[2]])) == 8
    # Geodesic distance from the middle of cell 0 to cell 2 (straight corridor along row 0):
    # 2 cell widths = 8 m exactly (axis-aligned run).
    f = lay.distance_field(np.array([cx[0], cy[0]]))
    assert lay.lookup(f, np.array([cx[2], cy[0]])) == pytest.approx(cx[2] - cx[0], abs=1e-4)
    # Cell 0 -> cell 3 (its neighbour across a wall) must round the wall tip at x = 8.05 + r
    # (the 2-5 opening): two legs of dx = 6.35, dy = 2; octile per leg: dx + (sqrt2 - 1) dy.
    got = float(lay.lookup(f, np.array([cx[0], cy[1]])))
    legs = (8.05 + 0.3 - cx[0], 4.0 - cy[0])
    assert 2 * math.hypot(*legs) < got < 2 * (legs[0] + (math.sqrt(2) - 1) * legs[1]) + 0.3
    with pytest.raises(ValueError, match="4-neighbouring"):
        maze_from_passages(3, 3, [(0, 4)])
    with pytest.raises(ValueError, match="needs a maze"):
        generate_layout("cluttered", 0.5, 0).cell_distances()


def test_geodesic_distance_open_tile_is_exact_on_axes_and_diagonals():
    lay = layout_from_boxes(np.zeros((0, 6)))  # empty tile, no border
    g = np.array([6.025, 6.025])  # a cell centre
    f = lay.distance_field(g, radius=0.3)
    assert lay.lookup(f, g + [2.0, 0.0]) == pytest.approx(2.0, abs=1e-4)
    assert lay.lookup(f, g + [0.0, -3.5]) == pytest.approx(3.5, abs=1e-4)
    assert lay.lookup(f, g + [2.0, 2.0]) == pytest.approx(2.0 * math.sqrt(2), abs=1e-4)
    # Octile: dx = 3, dy = 1 -> 3 - 1 + sqrt(2) = 2 + 1.414.
    assert lay.lookup(f, g + [3.0, 1.0]) == pytest.approx(2 + math.sqrt(2), abs=1e-4)
    # 0.1 m grid gives the same on-axis distance.
    f10 = lay.distance_field(np.array([6.05, 6.05]), resolution=0.1)
    assert f10.shape == (120, 120)
    assert lay.lookup(f10, np.array([9.05, 6.05])) == pytest.approx(3.0, abs=1e-4)


def test_geodesic_detour_around_a_wall():
    # Wall x in [5.95, 6.05], from the floor edge up to y = 8; robot radius 0.3.
    lay = layout_from_boxes([[5.95, 0.0, 6.05, 8.0, 0.0, 1.5]])
    r = 0.3
    a, b = np.array([4.025, 4.025]), np.array([8.025, 4.025])
    f = lay.distance_field(b, radius=r)
    got = float(lay.lookup(f, a))
    # Shortest path for the robot centre (Euclidean): tangent from a to the inflated wall's
    # rounded corner (circle of radius r about (5.95, 8)), arc to its top, 0.1 m across the
    # wall top, then the mirror image to b. The octile grid path is at most 8.24 % longer.
    c = np.array([5.95, 8.0])
    dist = float(np.hypot(*(a - c)))
    phi_a = math.atan2(a[1] - c[1], a[0] - c[0])
    phi_t = phi_a - math.acos(r / dist) + 2 * math.pi  # left tangent point, in (pi/2, pi)
    euclid = 2 * (math.sqrt(dist**2 - r**2) + r * (phi_t - math.pi / 2)) + 0.1
    assert euclid - 1e-3 < got < euclid * 1.0824 + 0.15
    # Straight line is blocked, so line of sight is False; above the wall it is clear.
    assert not lay.line_of_sight(a, b)
    assert lay.line_of_sight(a + [0, 5], b + [0, 5])
    # Free mask: radius keeps the robot centre >= r from the wall.
    free = lay.free_mask(r)
    assert not lay.lookup(free, np.array([6.0 + 0.3, 4.0]))  # 0.25 m from the wall face
    assert lay.lookup(free, np.array([6.05 + 0.33, 4.0]))
    # The same wall in the occupancy blocks geodesic at radius 0 only through its thickness.
    assert lay.lookup(lay.distance_field(b, radius=0.0), a) < got


def test_line_of_sight_hand_cases():
    lay = layout_from_boxes([[5.0, 5.0, 6.0, 6.0, 0.0, 1.5]])
    p = np.array([[1.0, 5.5], [1.0, 4.9], [5.5, 1.0], [1.0, 4.9]])
    q = np.array([[9.0, 5.5], [9.0, 4.9], [5.5, 9.0], [4.7, 4.9]])
    assert lay.line_of_sight(p, q).tolist() == [False, True, False, True]
    # Growing the box by 0.2 blocks the pass at y = 4.9 (0.1 m below the box).
    assert lay.line_of_sight(p, q, radius=0.2).tolist() == [False, False, False, True]
    # Broadcasting: one p to many q.
    assert lay.line_of_sight(np.array([1.0, 1.0]), q).shape == (4,)


def test_distance_field_margin_and_unreachable():
    # A closed box room [2, 4] x [2, 4] (walls 0.1 m): the inside is unreachable from outside.
    walls = [
        [2.0, 2.0, 4.0, 2.1, 0, 1.5],
        [2.0, 3.9, 4.0, 4.0, 0, 1.5],
        [2.0, 2.1, 2.1, 3.9, 0, 1.5],
        [3.9, 2.1, 4.0, 3.9, 0, 1.5],
    ]
    lay = layout_from_boxes(walls)
    f = lay.distance_field(np.array([8.0, 8.0]))
    assert np.isinf(lay.lookup(f, np.array([3.0, 3.0])))
    assert np.isinf(f[lay.occupancy]).all()
    # Margin cell (0.1 m from the wall, inside the 0.3 m inflation) still reads finite.
    near = np.array([4.15, 3.0])
    assert not lay.lookup(lay.free_mask(), near)
    assert np.isfinite(lay.lookup(f, near))
    assert np.isinf(lay.lookup(lay.distance_field(np.array([8.0, 8.0]), extend=False), near))


@pytest.mark.parametrize("kind", ["maze", "cluttered"])
def test_spawn_goal_free_reachable_in_range(kind):
    cfg = TerrainConfig()
    for seed in (0, 1):
        lay = generate_layout(kind, 1.0, seed)
        sg = lay.sample_spawn_goal(np.random.default_rng(seed), 6, 3.0, 7.0)
        assert sg.spawn.shape == sg.goal.shape == (6, 2)
        clear = lay.clearance()
        assert (lay.lookup(clear, sg.spawn) >= cfg.spawn_clearance - 1e-6).all()
        assert (lay.lookup(clear, sg.goal) >= cfg.spawn_clearance - 1e-6).all()
        assert ((sg.distance >= 3.0) & (sg.distance <= 7.0)).all()
        for s, g, d in zip(sg.spawn, sg.goal, sg.distance):
            f = lay.distance_field(g)
            assert lay.lookup(f, s) == pytest.approx(d, abs=1e-4)
            assert lay.lookup(lay.free_mask(), s)
        again = lay.sample_spawn_goal(np.random.default_rng(seed), 6, 3.0, 7.0)
        assert np.array_equal(again.spawn, sg.spawn) and np.array_equal(again.goal, sg.goal)


def test_bad_input_errors():
    for level in (-0.1, 1.01, float("nan"), "hard"):
        with pytest.raises(ValueError, match="level"):
            generate_layout("maze", level, 0)
    with pytest.raises(ValueError, match="valid kinds: maze, cluttered"):
        generate_layout("forest", 0.5, 0)
    with pytest.raises(ValueError, match="seed"):
        generate_layout("maze", 0.5, -3)
    lay = generate_layout("maze", 0.0, 0)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"cannot sample spawn/goal.*\[100.0, 200.0\]"):
        lay.sample_spawn_goal(rng, 1, 100.0, 200.0)
    with pytest.raises(ValueError, match="min_dist <= max_dist"):
        lay.sample_spawn_goal(rng, 1, 5.0, 2.0)
    with pytest.raises(ValueError, match="Generator"):
        lay.sample_spawn_goal(0, 1, 1.0, 2.0)
    with pytest.raises(ValueError, match="resolution"):
        lay.distance_field(np.array([6.0, 6.0]), resolution=0.07)
    with pytest.raises(ValueError, match="goal_xy must be one tile point"):
        lay.distance_field(np.array([13.0, 6.0]))
    with pytest.raises(ValueError, match="goal_xy must be one tile point"):
        lay.distance_field(np.array([np.nan, 6.0]))
    with pytest.raises(ValueError, match="radius must be >= 0"):
        lay.free_mask(-0.1)
    with pytest.raises(ValueError, match="non-negative integer"):
        lay.sample_spawn_goal(rng, 2.5, 1.0, 2.0)
    with pytest.raises(ConfigError, match="min_passage"):
        TerrainConfig(robot_radius=0.5)
    with pytest.raises(ConfigError, match="multiple of resolution"):
        TerrainConfig(size=12.01)


def test_geodesic_path_follows_the_field():
    lay = generate_layout("maze", 1.0, 3)
    sg = lay.sample_spawn_goal(np.random.default_rng(1), 1, 6.0, 12.0)
    path = lay.geodesic_path(sg.spawn[0], sg.goal[0])
    np.testing.assert_allclose(path[0], sg.spawn[0])
    np.testing.assert_allclose(path[-1], sg.goal[0])
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= lay.resolution * math.sqrt(2) + 1e-9
    # Its length is the geodesic distance, and it never crosses a wall or leaves the free space.
    assert steps.sum() == pytest.approx(float(sg.distance[0]), abs=1e-3)
    assert lay.line_of_sight(path[:-1], path[1:]).all()
    assert lay.lookup(lay.free_mask(), path).all()
    walled = layout_from_boxes([[5.95, 0.0, 6.05, 12.0, 0.0, 1.5]])
    with pytest.raises(ValueError, match="not reachable"):
        walled.geodesic_path(np.array([3.0, 6.0]), np.array([9.0, 6.0]))


def test_config_round_trips_and_overrides():
    from guide.config.base import from_dict, override, to_dict

    cfg = TerrainConfig()
    assert from_dict(TerrainConfig, to_dict(cfg)) == cfg
    tall = override(cfg, {"wall_height": 2.0, "maze_cells_hard": 6})
    lay = generate_layout("maze", 1.0, 0, tall)
    assert lay.maze_shape == (6, 6) and np.allclose(lay.boxes[:, 5], 2.0)
    with pytest.raises(ConfigError, match="valid fields"):
        override(cfg, {"wall_hieght": 2.0})
