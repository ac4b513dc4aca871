"""Figure of the depth pipeline for one camera pose (the paper's pipeline figure)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from guide.config.sensors import CameraConfig, DepthNoiseConfig
from guide.sensors.camera import yaw_rotation
from guide.sensors.noise import DepthNoise
from guide.sensors.preprocess import preprocess_depth
from guide.sensors.renderer import DepthRenderer

STAGE_TITLES = ("(a) raw", "(b) + Gaussian noise", "(c) + dropout", "(d) quantized",
                "(e) policy input")  # fmt: skip


def depth_pipeline_stages(
    world: Any,
    pose_xyyaw: Any,
    camera: CameraConfig | None = None,
    noise: DepthNoiseConfig | None = None,
    seed: int = 0,
    base_height: float = 0.33,
    tile_id: int = 0,
    backend: str = "warp",
) -> dict[str, np.ndarray]:
    """Every stage of one depth frame.

    Args:
        world: a ``Layout``, ``TerrainWorld`` or :class:`~guide.sensors.scene.BoxScene`.
        pose_xyyaw: ``(3,)`` base ``[x, y, yaw]`` [m, m, rad] in the world's frame (tile
            coordinates for a Layout); the base is upright at ``base_height`` [m].
        camera, noise: models (defaults: ``CameraConfig()``, ``DepthNoiseConfig()``).
        seed: noise seed.
        tile_id: tile the pose is in (TerrainWorld).
        backend: renderer backend.

    Returns:
        ``{"raw", "gaussian", "dropout", "quantized"}`` each ``(crop_height, crop_width)`` [m],
        and ``"final"`` ``(out_height, out_width)`` in [-0.5, 0.5].
    """
    cam = camera or CameraConfig()
    ncfg = noise or DepthNoiseConfig()
    p = np.asarray(pose_xyyaw, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"pose_xyyaw must be 3 finite numbers [x, y, yaw], got {pose_xyyaw!r}")
    renderer = DepthRenderer(cam, world, "cpu", backend=backend, num_threads=1)
    pos = torch.tensor([[p[0], p[1], base_height]], dtype=torch.float32)
    rot = yaw_rotation(torch.tensor([p[2]], dtype=torch.float32))
    raw = renderer.render(pos, rot, torch.tensor([tile_id]))
    dn = DepthNoise(ncfg, 1, seed, far=cam.far, num_threads=1)
    g = dn.apply(raw, stages=("gaussian",), advance=False)
    gd = dn.apply(raw, stages=("gaussian", "dropout"), advance=False)
    gdq = dn.apply(raw, advance=False)
    final = preprocess_depth(raw, cam, dn)  # the same draw as the stages above
    return {
        "raw": raw[0].numpy(),
        "gaussian": g[0].numpy(),
        "dropout": gd[0].numpy(),
        "quantized": gdq[0].numpy(),
        "final": final[0].numpy(),
    }


def save_depth_pipeline(
    layout: Any,
    pose_xyyaw: Any,
    path: str | os.PathLike[str],
    camera: CameraConfig | None = None,
    noise: DepthNoiseConfig | None = None,
    seed: int = 0,
    base_height: float = 0.33,
) -> str:
    """Write one PNG with the frame at each stage: raw, + noise, dropout, quantized, final.

    Args:
        layout: a ``guide.terrain.Layout`` (or anything :class:`DepthRenderer` accepts).
        pose_xyyaw: ``(3,)`` base ``[x, y, yaw]`` in tile coordinates [m, m, rad].
        path: output PNG file.
        camera, noise, seed, base_height: see :func:`depth_pipeline_stages`.

    Returns:
        the path written.
    """
    from matplotlib.figure import Figure

    cam = camera or CameraConfig()
    st = depth_pipeline_stages(layout, pose_xyyaw, cam, noise, seed, base_height)
    fig = Figure(figsize=(16, 3.2), dpi=110)
    axes = fig.subplots(1, 5)
    keys = ("raw", "gaussian", "dropout", "quantized", "final")
    for ax, key, title in zip(axes, keys, STAGE_TITLES):
        img = st[key]
        lo, hi = (-0.5, 0.5) if key == "final" else (cam.near, cam.far)
        im = ax.imshow(img, cmap="viridis_r" if key != "final" else "gray_r", vmin=lo, vmax=hi,
                       interpolation="nearest")  # fmt: skip
        ax.set_title(f"{title}\n{img.shape[0]}x{img.shape[1]}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02, label="m" if key != "final" else "")
    x, y, yaw = np.asarray(pose_xyyaw, dtype=float).reshape(3)
    fig.suptitle(f"depth pipeline at x={x:.2f} m, y={y:.2f} m, yaw={np.degrees(yaw):.0f} deg",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(os.fspath(path))
    return os.fspath(path)
