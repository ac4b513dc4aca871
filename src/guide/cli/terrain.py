"""``guide terrain``: generate one maze / cluttered layout, print its summary, render PNGs.

    guide terrain --kind maze --level 1 --seed 3 --png out.png [--depth-png depth.png]

The PNG shows the occupancy, a sampled spawn / goal pair and the geodesic path between them;
``--depth-png`` renders the depth pipeline seen from the spawn, facing along the path. The
flags are the fields of :class:`Args` (tyro); ``--terrain.<field>`` sets any field of
:class:`guide.config.terrain.TerrainConfig`.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Literal

import numpy as np
import tyro

from guide.config.terrain import TerrainConfig
from guide.terrain import KINDS, Layout, generate_layout

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Args:
    """Generate one maze / cluttered layout, print its summary, render PNGs."""

    kind: Literal[KINDS]  # type: ignore[valid-type]
    """Layout family."""
    level: float
    """Difficulty in [0, 1]."""
    seed: int = 0
    """Layout seed (non-negative)."""
    png: str | None = None
    """Write the occupancy, a spawn / goal pair and the geodesic path here."""
    depth_png: str | None = None
    """Write the depth pipeline seen from the spawn here."""
    min_dist: float = 5.0
    """Smallest spawn-goal geodesic distance [m]."""
    max_dist: float = 12.0
    """Largest spawn-goal geodesic distance [m]."""
    episode_seed: int = 0
    """Seed of the spawn / goal draw."""
    terrain: TerrainConfig = dataclasses.field(default_factory=TerrainConfig)
    """Tile geometry and generation (``--terrain.maze-cells-hard 6``, ...)."""


def parse(argv: list[str] | None = None) -> Args:
    """``guide terrain``'s arguments; tyro exits 2 on a malformed command line (0 on --help)."""
    return tyro.cli(Args, args=argv, prog="guide terrain")


def save_layout_png(
    layout: Layout, path: str, spawn: np.ndarray, goal: np.ndarray, route: np.ndarray
) -> None:
    """Write a PNG of the occupancy (black), the spawn (green), goal (red) and ``route (P, 2)``
    (tile xy [m]) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6), dpi=120)
    s = layout.size
    ax.imshow(layout.occupancy, origin="lower", extent=(0, s, 0, s), cmap="Greys",
              interpolation="nearest")  # fmt: skip
    ax.plot(route[:, 0], route[:, 1], "-", color="tab:blue", lw=2, label="geodesic path")
    ax.plot(*spawn, "o", color="tab:green", ms=9, label="spawn")
    ax.plot(*goal, "*", color="tab:red", ms=14, label="goal")
    title = f"{layout.kind} level {layout.level:g} seed {layout.seed}"
    if layout.maze_shape is not None:
        title += f" ({layout.maze_shape[0]}x{layout.maze_shape[1]} cells)"
    ax.set_title(title)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_xlim(0, s)
    ax.set_ylim(0, s)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Run ``guide terrain``; returns the exit status."""
    args = parse(argv)
    try:
        layout = generate_layout(args.kind, args.level, args.seed, args.terrain)
        rng = np.random.default_rng(args.episode_seed)
        sg = layout.sample_spawn_goal(rng, 1, args.min_dist, args.max_dist)
    except ValueError as err:
        print(f"guide terrain: {err}")
        return 2
    spawn, goal = sg.spawn[0], sg.goal[0]
    route = layout.geodesic_path(spawn, goal)
    extra = f", maze {layout.maze_shape[0]}x{layout.maze_shape[1]}" if layout.maze_shape else ""
    print(
        f"{layout.kind} level {layout.level:g} seed {layout.seed}{extra}: {len(layout.boxes)} "
        f"boxes, {layout.occupancy.mean() * 100:.1f} % occupied; spawn ({spawn[0]:.2f}, "
        f"{spawn[1]:.2f}) goal ({goal[0]:.2f}, {goal[1]:.2f}) geodesic {sg.distance[0]:.2f} m"
    )
    if args.png:
        save_layout_png(layout, args.png, spawn, goal, route)
        print(f"wrote {args.png}")
    if args.depth_png:
        try:
            from guide.sensors.viz import save_depth_pipeline
        except ImportError as err:
            print(f"guide terrain: --depth-png needs guide.sensors.viz.save_depth_pipeline ({err})")
            return 1
        # Face along the first metre of the path.
        ahead = route[min(len(route) - 1, max(1, int(1.0 / layout.resolution)))]
        yaw = float(np.arctan2(ahead[1] - spawn[1], ahead[0] - spawn[0]))
        save_depth_pipeline(layout, np.array([spawn[0], spawn[1], yaw]), args.depth_png)
        print(f"wrote {args.depth_png}")
    return 0
