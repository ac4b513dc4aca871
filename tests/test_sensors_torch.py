"""The pure-torch depth backend: Warp parity of depth and noise, and a guide without Warp."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from guide.config.sensors import CameraConfig, DepthNoiseConfig
from guide.config.terrain import TerrainConfig
from guide.sensors.backends import resolve_backend
from guide.sensors.camera import yaw_rotation
from guide.sensors.torch_noise import TorchDepthNoise
from guide.sensors.torch_renderer import TorchBoxRenderer
from guide.terrain import build_world, generate_layout


def _poses(layouts, world, n, seed):
    rng = np.random.default_rng(seed)
    tiles = torch.tensor(rng.integers(0, len(layouts), n))
    xy = []
    for t in tiles.tolist():
        free = np.argwhere(layouts[t].free_mask(0.3))
        xy.append(layouts[t].cell_center(free[rng.integers(len(free))][None])[0])
    xy = world.to_world(tiles, torch.tensor(np.array(xy), dtype=torch.float32))
    pos = torch.cat([xy, torch.full((n, 1), 0.3)], 1)
    yaw = torch.tensor(rng.uniform(-np.pi, np.pi, n), dtype=torch.float32)
    rot = yaw_rotation(yaw)
    # a little roll and pitch, as a trotting body has
    tilt = torch.tensor(rng.uniform(-0.05, 0.05, (n, 2)), dtype=torch.float32)
    c, s = torch.cos(tilt[:, 0]), torch.sin(tilt[:, 0])
    rx = torch.zeros(n, 3, 3)
    rx[:, 0, 0], rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = 1, c, -s, s, c
    return pos, rot @ rx, tiles


@pytest.mark.parametrize("kind", ["maze", "cluttered"])
def test_torch_depth_equals_the_warp_mesh_reference(kind):
    from guide.sensors.renderer import DepthRenderer

    layouts = [generate_layout(kind, level, seed) for level, seed in ((0.3, 1), (1.0, 2))]
    world = build_world(layouts, TerrainConfig(), "cpu")
    cam = CameraConfig()
    pos, rot, tiles = _poses(layouts, world, 24, seed=3)
    ref = DepthRenderer(cam, world, backend="warp").render(pos, rot, tiles)
    got = TorchBoxRenderer(cam, world, max_elements=2**22).render(pos, rot, tiles)  # chunked
    close = (got - ref).abs() <= 1e-4
    assert float(close.float().mean()) >= 0.999
    assert float(ref.std()) > 0.3  # walls at many depths, not an empty view


def test_torch_noise_draws_what_the_warp_kernels_draw():
    from guide.sensors.noise import DepthNoise

    cfg = DepthNoiseConfig()
    x = torch.rand(5, 60, 86) * 6.0
    x[0, 0, :4] = float("nan")
    x[1, 3, 3] = -1.0
    warp_noise, torch_noise = DepthNoise(cfg, 5, seed=11), TorchDepthNoise(cfg, 5, seed=11)
    for _ in range(3):  # the counters advance alike
        assert torch.equal(warp_noise.dropout_rects(60, 86), torch_noise.dropout_rects(60, 86))
        a = warp_noise(x, far=5.0, clip=(0.1, 5.0))
        b = torch_noise(x, far=5.0, clip=(0.1, 5.0))
        assert torch.equal(a, b)


def test_torch_noise_is_independent_of_the_batch():
    cfg = DepthNoiseConfig()
    x = torch.rand(6, 30, 43) * 4.0
    full = TorchDepthNoise(cfg, 6, seed=2)(x)
    part = TorchDepthNoise(cfg, 6, seed=2)
    part.env_seed = part.env_seed[2:4].clone()
    part.counter = part.counter[2:4].clone()
    part.num_envs = 2
    assert torch.equal(full[2:4], part(x[2:4]))


def test_auto_backend():
    assert resolve_backend("auto", "cuda") == "torch"
    assert resolve_backend("auto", "cpu") in ("extrusion", "torch")
    with pytest.raises(ValueError, match="valid: auto, extrusion, warp, torch"):
        resolve_backend("embree", "cpu")


def test_guide_runs_without_warp_or_mujoco(tmp_path):
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["warp"] = None
        sys.modules["mujoco"] = None
        import torch
        from guide.envs import make_env
        env = make_env("smoke", num_envs=2, seed=0, device="cpu", depth_backend="torch")
        assert type(env.renderer).__name__ == "TorchBoxRenderer"
        obs = env.reset()
        for _ in range(3):
            obs, *_ = env.step(torch.zeros(2, 3))
        assert obs["depth"].std() > 0
        # an env config asking for a Warp backend falls back to torch
        env = make_env("smoke", num_envs=1, seed=0, depth_backend="extrusion")
        assert type(env.renderer).__name__ == "TorchBoxRenderer"
        from guide.cli.train import main
        assert main(["--preset", "smoke", "--out", r"{tmp_path}", "--iterations", "1",
                     "--env.depth-backend", "torch", "--runner.no-progress"]) == 0
        from guide.cli.eval import main as ev
        assert ev(["--baseline", "oracle", "--setting", "maze-easy", "--layouts", "1",
                   "--episodes", "2", "--no-deployment-mode"]) == 0
        assert "warp" not in [m for m in sys.modules if sys.modules[m] is not None]
        print("OK")
        """
    )
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=600)  # fmt: skip
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-3000:]
