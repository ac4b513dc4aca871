"""The depth pipeline figure: every stage of one frame, written as a PNG."""

from __future__ import annotations

import numpy as np
import pytest

from guide.config.sensors import CameraConfig, DepthNoiseConfig
from guide.sensors.scene import BoxScene
from guide.sensors.viz import depth_pipeline_stages, save_depth_pipeline

SCENE = BoxScene.from_boxes(np.array([[3.0, 0.0, 3.1, 12.0, 0.0, 1.5]], np.float32))


def test_stages_are_the_pipeline_of_one_draw():
    cam = CameraConfig()
    noise = DepthNoiseConfig(dropout_prob=1.0)
    st = depth_pipeline_stages(SCENE, [1.0, 6.0, 0.0], cam, noise, seed=2)
    assert st["raw"].shape == (60, 86) and st["final"].shape == (30, 43)
    assert not np.array_equal(st["raw"], st["gaussian"])
    drop = st["dropout"] != st["gaussian"]
    assert drop.any() and np.all(st["dropout"][drop] == cam.far)
    k = st["quantized"] / 0.01
    assert np.abs(k - np.round(k)).max() < 1e-3
    # the final frame is clip/normalize/pool of the quantized one
    q = np.clip(st["quantized"], cam.near, cam.far)
    pooled = q.reshape(30, 2, 43, 2).mean(axis=(1, 3))
    assert np.allclose(st["final"], (pooled - cam.near) / (cam.far - cam.near) - 0.5, atol=1e-5)
    with pytest.raises(ValueError, match="pose_xyyaw"):
        depth_pipeline_stages(SCENE, [1.0, float("nan"), 0.0])


def test_save_depth_pipeline_writes_png(tmp_path):
    out = save_depth_pipeline(SCENE, np.array([1.0, 6.0, 0.2]), tmp_path / "d.png", seed=1)
    data = open(out, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
