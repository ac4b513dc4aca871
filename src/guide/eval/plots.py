"""Trajectory plots and episode animations for benchmark reports (matplotlib, Agg backend).

Coordinates are tile-local metres: ``x`` along occupancy columns, ``y`` along rows, with the
layout's ``origin`` the corner of cell (0, 0).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _extent(layout) -> tuple[float, float, float, float]:
    h, w = layout.occupancy.shape
    ox, oy = float(layout.origin[0]), float(layout.origin[1])
    return (ox, ox + w * layout.resolution, oy, oy + h * layout.resolution)


def draw_layout(ax, layout) -> None:
    """Occupied cells in dark grey, free space white."""
    ax.imshow(
        layout.occupancy.astype(np.float32),
        origin="lower",
        extent=_extent(layout),
        cmap="Greys",
        vmin=0.0,
        vmax=1.3,
        interpolation="nearest",
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_trajectory(
    ax,
    path_xy: np.ndarray,
    dt: float,
    spawn_xy: Sequence[float],
    goal_xy: Sequence[float],
    collisions: np.ndarray | None = None,
    success: bool | None = None,
) -> None:
    """Path ``(T, 2)`` coloured by time, spawn (green), goal (red star), collisions (red x)."""
    path_xy = np.asarray(path_xy, dtype=np.float64)
    if path_xy.ndim != 2 or path_xy.shape[1] != 2:
        raise ValueError(f"path_xy must be (T, 2), got {path_xy.shape}")
    t = np.arange(len(path_xy)) * dt
    sc = ax.scatter(path_xy[:, 0], path_xy[:, 1], c=t, cmap="viridis", s=4, zorder=3)
    ax.plot(path_xy[:, 0], path_xy[:, 1], color="tab:blue", lw=0.6, alpha=0.5, zorder=2)
    ax.scatter([spawn_xy[0]], [spawn_xy[1]], c="tab:green", s=60, marker="o", zorder=4)
    ax.scatter([goal_xy[0]], [goal_xy[1]], c="tab:red", s=120, marker="*", zorder=4)
    if collisions is not None and np.any(collisions):
        hit = path_xy[np.asarray(collisions, dtype=bool)]
        ax.scatter(hit[:, 0], hit[:, 1], c="red", marker="x", s=25, zorder=5)
    if success is not None:
        ax.set_title(("success" if success else "failure") + f", {t[-1]:.1f} s", fontsize=9)
    return sc


def save_trajectory_grid(episodes: list[dict], path: str | Path, dt: float, cols: int = 4) -> Path:
    """One panel per episode. Each episode dict: ``layout``, ``path_xy``, ``spawn_xy``,
    ``goal_xy`` and optionally ``collisions``, ``success``, ``title``."""
    if not episodes:
        raise ValueError("no episodes to plot")
    plt = _plt()
    rows = (len(episodes) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.flat[len(episodes) :]:
        ax.axis("off")
    for ax, ep in zip(axes.flat, episodes):
        draw_layout(ax, ep["layout"])
        draw_trajectory(
            ax,
            ep["path_xy"],
            dt,
            ep["spawn_xy"],
            ep["goal_xy"],
            ep.get("collisions"),
            ep.get("success"),
        )
        if "title" in ep:
            ax.set_title(ep["title"], fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_episode_animation(
    layout,
    path_xy: np.ndarray,
    yaw: np.ndarray,
    depth: np.ndarray,
    dt: float,
    spawn_xy: Sequence[float],
    goal_xy: Sequence[float],
    path: str | Path,
    every: int = 2,
    max_frames: int = 80,
) -> Path:
    """GIF of one episode: top-down view with the robot's heading beside its depth frame.

    ``depth`` is ``(T, 30, 43)`` normalized policy input in [-0.5, 0.5]. Every ``every``-th
    step is drawn, at most ``max_frames`` frames.
    """
    from PIL import Image

    plt = _plt()
    path_xy = np.asarray(path_xy)
    depth = np.asarray(depth)
    if len(path_xy) != len(depth) or len(yaw) != len(depth):
        raise ValueError("path_xy, yaw and depth must have the same length")
    frames = []
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(8, 3.6), gridspec_kw={"width_ratios": [1, 1.2]})
    draw_layout(ax0, layout)
    ax0.scatter([spawn_xy[0]], [spawn_xy[1]], c="tab:green", s=60, marker="o", zorder=4)
    ax0.scatter([goal_xy[0]], [goal_xy[1]], c="tab:red", s=120, marker="*", zorder=4)
    (trail,) = ax0.plot([], [], color="tab:blue", lw=1.2, zorder=3)
    (heading,) = ax0.plot([], [], color="orange", lw=2.5, zorder=5)
    image = ax1.imshow(depth[0], cmap="viridis_r", vmin=-0.5, vmax=0.5)
    ax1.set_title("depth input (30 x 43)", fontsize=9)
    ax1.axis("off")
    fig.tight_layout()
    every = max(every, len(path_xy) // max_frames + 1)
    for k in range(0, len(path_xy), every):
        x, y = path_xy[k]
        trail.set_data(path_xy[: k + 1, 0], path_xy[: k + 1, 1])
        heading.set_data([x, x + 0.6 * np.cos(yaw[k])], [y, y + 0.6 * np.sin(yaw[k])])
        image.set_data(depth[k])
        ax0.set_title(f"t = {k * dt:.1f} s", fontsize=9)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=70)
        buf.seek(0)
        frames.append(Image.open(buf).convert("P", palette=Image.ADAPTIVE))
    plt.close(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(
        path, save_all=True, append_images=frames[1:], duration=int(1000 * dt * every), loop=0
    )
    return path


def save_learning_curve(history: dict[str, Sequence[float]], path: str | Path, x_key: str) -> Path:
    """Plot every series in ``history`` (except ``x_key``) against ``history[x_key]``."""
    plt = _plt()
    keys = [k for k in history if k != x_key]
    if not keys:
        raise ValueError("history has no series to plot")
    fig, axes = plt.subplots(len(keys), 1, figsize=(6, 2.2 * len(keys)), sharex=True, squeeze=False)
    x = np.asarray(history[x_key])
    for ax, key in zip(axes[:, 0], keys):
        ax.plot(x, np.asarray(history[key]), lw=1.2)
        ax.set_ylabel(key, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(x_key)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
