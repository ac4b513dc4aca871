"""``guide terrain``: generate one maze / cluttered layout, print its summary, render PNGs.

    guide terrain --kind maze --level 1 --seed 3 --png out.png [--depth-png depth.png]

The PNG shows the occupancy, a sampled spawn / goal pair and the geodesic path between them;
``--depth-png`` renders the depth pipeline seen from the spawn, facing along the path.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from guide.terrain import KINDS, Layout, generate_layout

log = logging.getLogger(__name__)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guide terrain", description=__doc__.splitlines()[0])
    p.add_argument("--kind", choices=KINDS, required=True, help="layout family")
    p.add_argument("--level", type=float, required=True, help="difficulty in [0, 1]")
    p.add_argument("--seed", type=int, default=0, help="layout seed (non-negative)")
    p.add_argument("--png", default=None, help="write occupancy + spawn/goal + path here")
    p.add_argument("--depth-png", default=None, help="write the depth pipeline from the spawn")
    p.add_argument("--min-dist", type=float, default=5.0, help="min spawn-goal geodesic [m]")
    p.add_argument("--max-dist", type=float, default=12.0, help="max spawn-goal geodesic [m]")
    p.add_argument("--episode-seed", type=int, default=0, help="seed of the spawn/goal draw")
    return p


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
    args = _parser().parse_args(argv)
    try:
        layout = generate_layout(args.kind, args.level, args.seed)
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
