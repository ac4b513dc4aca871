"""Depth camera geometry and rendering against analytic scenes (both backends)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from guide.config import ConfigError
from guide.config.sensors import CameraConfig
from guide.sensors.camera import camera_pose_w, crop_pixel_dirs, yaw_rotation
from guide.sensors.renderer import DepthRenderer
from guide.sensors.scene import BoxScene, as_scene

BACKENDS = ("warp", "extrusion")
CFG = CameraConfig()


def big_floor_scene(boxes=None, floor_z=0.0):
    boxes = np.zeros((0, 6), np.float32) if boxes is None else np.asarray(boxes, np.float32)
    return BoxScene.from_boxes(boxes, tile_origins=[[-60.0, -60.0]], tile_size=120.0,
                               floor_z=floor_z)  # fmt: skip


def pose(x=0.0, y=0.0, z=0.35, yaw=0.0):
    return (torch.tensor([[x, y, z]], dtype=torch.float32),
            yaw_rotation(torch.tensor([yaw], dtype=torch.float32)),
            torch.zeros(1, dtype=torch.long))  # fmt: skip


def analytic_dirs_w(cfg: CameraConfig, yaw: float) -> np.ndarray:
    """World directions (x_c = 1) of the crop pixels, written out from the pinhole model."""
    fx = cfg.width / 2 / math.tan(math.radians(cfg.hfov_deg / 2))
    fy = cfg.height / 2 / math.tan(math.radians(cfg.vfov_deg / 2))
    i, j = np.meshgrid(np.arange(cfg.crop_height), np.arange(cfg.crop_width), indexing="ij")
    u = j + (cfg.width - cfg.crop_width) / 2 + 0.5
    v = i + (cfg.height - cfg.crop_height) / 2 + 0.5
    dc = np.stack(
        [np.ones_like(u, float), -(u - cfg.width / 2) / fx, -(v - cfg.height / 2) / fy], -1
    )
    p = math.radians(cfg.pitch_deg)
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    )
    return dc @ (rz @ ry).T


def test_config_defaults_and_errors():
    assert (CFG.out_height, CFG.out_width) == (30, 43)
    assert CFG.fx == pytest.approx(53 / math.tan(math.radians(43.5)))
    with pytest.raises(ConfigError, match="crop"):
        CameraConfig(crop_width=87)  # odd margin: not a centre crop
    with pytest.raises(ConfigError, match="pool"):
        CameraConfig(crop_width=84, crop_height=60, pool=8)
    with pytest.raises(ConfigError, match="near"):
        CameraConfig(near=6.0)


def test_camera_pose_follows_base():
    pos = torch.tensor([[1.0, 2.0, 0.3]])
    o, r = camera_pose_w(CFG, pos, yaw_rotation(torch.tensor([math.pi / 2])))
    assert torch.allclose(o, torch.tensor([[1.0, 2.28, 0.35]]), atol=1e-6)
    # optical axis: pitched 15 deg down, heading +y
    axis = r[0] @ torch.tensor([1.0, 0.0, 0.0])
    p = math.radians(15)
    assert torch.allclose(axis, torch.tensor([0.0, math.cos(p), -math.sin(p)]), atol=1e-6)
    d = crop_pixel_dirs(CFG)
    assert d.shape == (60 * 86, 3) and torch.all(d[:, 0] == 1)
    assert d[0, 1] > 0 and d[0, 2] > 0  # top-left pixel looks left (+y) and up (+z)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fronto_parallel_wall_constant_zdepth(backend):
    """Un-pitched camera facing a wall at x = 3: z-depth is 3 - 0.28 - x_base everywhere."""
    cfg = CameraConfig(pitch_deg=0.0)
    wall = [[3.0, -50, 4.0, 50, -50, 50]]
    r = DepthRenderer(cfg, big_floor_scene(wall, floor_z=-60.0), backend=backend)
    d = r.render(*pose(x=0.5))
    assert d.shape == (1, 60, 86) and d.dtype == torch.float32
    assert torch.all((d - (3.0 - 0.28 - 0.5)).abs() < 1e-3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_oblique_wall_exact_zdepth(backend):
    """Pitched camera, robot yawed 25 deg to a wall: analytic z-depth at every pixel < 1 mm."""
    yaw, wall_x, base = 0.44, 2.0, (0.1, -0.3, 0.33)
    wall = [[wall_x, -50, wall_x + 1, 50, -50, 50]]
    r = DepthRenderer(CFG, big_floor_scene(wall, floor_z=-60.0), backend=backend)
    d = r.render(*pose(*base, yaw=yaw))[0].numpy()
    dw = analytic_dirs_w(CFG, yaw)
    ox = base[0] + 0.28 * math.cos(yaw)
    expect = (wall_x - ox) / dw[..., 0]  # t along a direction with x_c = 1 is the z-depth
    assert np.abs(d - expect).max() < 1e-3
    assert expect.min() < d.mean() < expect.max()  # the wall is not fronto-parallel


@pytest.mark.parametrize("backend", BACKENDS)
def test_floor_and_miss(backend):
    """Empty floor: rows below the horizon read h / (sin p - cos p z_c), the others read far."""
    r = DepthRenderer(CFG, big_floor_scene(), backend=backend)
    d = r.render(*pose(z=0.35, yaw=1.0))[0].numpy()
    dw = analytic_dirs_w(CFG, 1.0)
    h = 0.35 + 0.05
    with np.errstate(divide="ignore"):
        expect = np.where(dw[..., 2] < 0, h / -dw[..., 2], np.inf)
    expect = np.minimum(expect, CFG.far)
    assert np.abs(d - expect).max() < 1e-3
    assert (d == CFG.far).any() and (d < 1.0).any()  # sky reads exactly far; near floor too
    # each row of the floor image has one depth: z-depth of a plane through the camera's y axis
    assert np.allclose(d, d[:, :1], atol=1e-3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_image_follows_robot_pose(backend):
    """Rotating the scene by 90 deg and translating it, with the robot, leaves the image."""
    boxes = np.array([[1.0, -0.5, 1.3, 0.7, 0, 1.5], [2.0, 0.8, 2.4, 1.2, 0, 0.4],
                      [-3, -3, 3, -2.9, 0, 1.5], [0.6, -2.0, 0.8, -1.2, 0, 1.0]], np.float32)  # fmt: skip
    # rotate by +90 deg about z: (x, y) -> (-y, x), then shift by (5, 7)
    rb = np.stack(
        [-boxes[:, 3], boxes[:, 0], -boxes[:, 1], boxes[:, 2], boxes[:, 4], boxes[:, 5]], 1
    )
    rb[:, [0, 2]] += 5.0
    rb[:, [1, 3]] += 7.0
    s0 = BoxScene.from_boxes(boxes, tile_origins=[[-10, -10]], tile_size=20.0)
    s1 = BoxScene.from_boxes(rb, tile_origins=[[-5, -3]], tile_size=20.0)
    p0 = pose(0.2, 0.1, 0.35, yaw=0.3)
    p1 = pose(5.0 - 0.1, 7.0 + 0.2, 0.35, yaw=0.3 + math.pi / 2)
    d0 = DepthRenderer(CFG, s0, backend=backend).render(*p0)
    d1 = DepthRenderer(CFG, s1, backend=backend).render(*p1)
    assert (d0 - d1).abs().max() < 1e-3
    # and moving only the robot changes the image
    d2 = DepthRenderer(CFG, s0, backend=backend).render(*pose(0.4, 0.1, 0.35, yaw=0.3))
    assert (d0 - d2).abs().max() > 0.1


@pytest.mark.parametrize("backend", BACKENDS)
def test_batch_matches_single_and_threads(backend):
    boxes = np.array([[1.0, -0.5, 1.3, 0.7, 0, 1.5], [-2, 1, -1.8, 3, 0, 1.5]], np.float32)
    scene = big_floor_scene(boxes)
    n = 7
    yaw = torch.linspace(-3, 3, n)
    pos = torch.stack([torch.linspace(-0.5, 0.5, n), torch.zeros(n), torch.full((n,), 0.35)], 1)
    tiles = torch.zeros(n, dtype=torch.long)
    d1 = DepthRenderer(CFG, scene, backend=backend, num_threads=1).render(
        pos, yaw_rotation(yaw), tiles
    )
    d3 = DepthRenderer(CFG, scene, backend=backend, num_threads=3).render(
        pos, yaw_rotation(yaw), tiles
    )
    assert torch.equal(d1, d3)
    r = DepthRenderer(CFG, scene, backend=backend)
    single = r.render(pos[3:4], yaw_rotation(yaw[3:4]), tiles[3:4])
    assert torch.equal(single[0], d1[3])
    assert r.render(pos[:0], yaw_rotation(yaw[:0]), tiles[:0]).shape == (0, 60, 86)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_input_raises(backend):
    r = DepthRenderer(CFG, big_floor_scene(), backend=backend)
    pos, rot, tiles = pose()
    with pytest.raises(ValueError, match="non-finite"):
        r.render(torch.tensor([[float("nan"), 0, 0.3]]), rot, tiles)
    with pytest.raises(ValueError, match="non-finite"):
        r.render(pos, rot * float("inf"), tiles)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        r.render(pos[0], rot, tiles)
    with pytest.raises(ValueError, match="base_rot_w"):
        r.render(pos, rot[:, :2], tiles)
    with pytest.raises(ValueError, match="tile_ids"):
        r.render(pos, rot, torch.zeros(2, dtype=torch.long))
    with pytest.raises(ValueError, match="tile_ids must be in"):
        r.render(pos, rot, torch.ones(1, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        r.render(pos, rot, torch.zeros(1))
    with pytest.raises(ValueError, match="rotation"):
        r.render(pos, rot * 2.0, tiles)


def test_bad_construction_raises():
    with pytest.raises(ValueError, match="backend"):
        DepthRenderer(CFG, big_floor_scene(), backend="embree")
    with pytest.raises(ValueError, match="cannot render"):
        DepthRenderer(CFG, object())
    with pytest.raises(ValueError, match="CameraConfig"):
        DepthRenderer({"hfov_deg": 87}, big_floor_scene())


def test_as_scene_accepts_world_like_objects():
    class WorldLike:
        boxes_w = torch.tensor([[1.0, 1.0, 2.0, 2.0, 0.0, 1.0]])
        box_tile = torch.tensor([0])
        tile_origins = torch.zeros(1, 2)
        vertices, faces = BoxScene.from_boxes(boxes_w.numpy()).mesh

    s = as_scene(WorldLike())
    assert s.boxes_w.shape == (1, 6) and s.faces.shape[1] == 3

    class LayoutLike:
        boxes = np.array([[1.0, 1.0, 2.0, 2.0, 0.0, 1.0]], np.float32)

        def mesh(self):
            return BoxScene.from_boxes(self.boxes).mesh

    s = as_scene(LayoutLike())
    assert s.num_tiles == 1 and len(s.boxes_w) == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_base_pitch_adds_to_camera_pitch(backend):
    """A base pitched 10 deg nose-down with a 15 deg camera sees what an upright base with a
    25 deg camera sees (mount at the base origin, so only the rotation composes)."""
    boxes = np.array([[1.5, -1.0, 1.7, 1.0, 0, 1.5], [2.5, 0.5, 2.9, 0.9, 0, 0.3]], np.float32)
    scene = big_floor_scene(boxes)
    a = math.radians(10)
    pitch = torch.tensor([[[math.cos(a), 0, math.sin(a)], [0, 1, 0],
                           [-math.sin(a), 0, math.cos(a)]]], dtype=torch.float32)  # fmt: skip
    pos = torch.tensor([[0.0, 0.0, 0.4]])
    tiles = torch.zeros(1, dtype=torch.long)
    c15 = CameraConfig(pos_b=(0.0, 0.0, 0.0), pitch_deg=15.0)
    c25 = CameraConfig(pos_b=(0.0, 0.0, 0.0), pitch_deg=25.0)
    d1 = DepthRenderer(c15, scene, backend=backend).render(pos, pitch, tiles)
    d2 = DepthRenderer(c25, scene, backend=backend).render(pos, torch.eye(3)[None], tiles)
    assert (d1 - d2).abs().max() < 1e-3
    d3 = DepthRenderer(c15, scene, backend=backend).render(pos, torch.eye(3)[None], tiles)
    assert (d1 - d3).abs().max() > 0.1


def test_extrusion_refuses_a_mesh_its_boxes_do_not_describe():
    s = big_floor_scene([[1.0, 1.0, 2.0, 2.0, 0.0, 1.0]])
    ramp = np.array([[3.0, 0.0, 0.0], [4.0, 0.0, 0.5], [4.0, 1.0, 0.5]], np.float32)
    faces = np.concatenate([s.faces, [[len(s.vertices), len(s.vertices) + 1, len(s.vertices) + 2]]])
    odd = BoxScene(np.concatenate([s.vertices, ramp]), faces.astype(np.int32), s.boxes_w,
                   s.box_tile, s.tile_origins)  # fmt: skip
    with pytest.raises(ValueError, match="use backend='warp'"):
        DepthRenderer(CFG, odd, backend="extrusion")
    DepthRenderer(CFG, odd, backend="warp")  # the reference renders any mesh
