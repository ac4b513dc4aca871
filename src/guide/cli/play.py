"""``guide play``: roll out one episode and plot it over the layout with the depth frames.

    guide play --steps 300 --png play.png [--policy route|random|checkpoint] [--checkpoint CKPT]
               [--kind maze|cluttered|empty] [--level L] [--layout-seed S] [--seed S]

The policy is the scripted route follower (an oracle that sees the map and its pose; default),
random twists, or a trained checkpoint (``guide.workflows.factory.load_policy``). The PNG shows the
occupancy, the trajectory coloured by time, spawn and goal, and eight depth frames along the way.
"""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np
import torch

from guide.config.base import require_device

log = logging.getLogger(__name__)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guide play", description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300, help="policy steps (0.1 s each)")
    p.add_argument("--png", default="play.png", help="output figure")
    p.add_argument("--policy", choices=("route", "random", "checkpoint"), default="route")
    p.add_argument("--checkpoint", default=None, help="checkpoint for --policy checkpoint")
    p.add_argument("--kind", choices=("maze", "cluttered", "empty"), default="maze")
    p.add_argument("--level", type=float, default=0.3, help="layout difficulty in [0, 1]")
    p.add_argument("--layout-seed", type=int, default=0, help="layout seed")
    p.add_argument("--seed", type=int, default=0, help="episode (spawn/goal) and env seed")
    p.add_argument("--min-dist", type=float, default=4.0, help="min geodesic distance [m]")
    p.add_argument("--max-dist", type=float, default=9.0, help="max geodesic distance [m]")
    p.add_argument("--preset", default="default", help="env preset (ENV_PRESETS)")
    p.add_argument("--device", default="cpu")
    return p


def rollout(args: argparse.Namespace) -> dict:
    """Run the episode; returns the trajectory, depth frames and summary."""
    from guide.envs import make_env, sample_episodes
    from guide.envs.scripted import RouteFollower, random_actions

    episodes = sample_episodes(
        args.kind, args.level, [args.layout_seed], 1, (args.min_dist, args.max_dist), args.seed
    )
    policy = None
    state = None
    env_cfg = args.preset
    if args.policy == "checkpoint":
        if not args.checkpoint:
            raise ValueError("--policy checkpoint needs --checkpoint CKPT")
        from guide.workflows.factory import load_policy

        policy, train_cfg = load_policy(args.checkpoint, args.device)
        env_cfg = train_cfg.env  # the env the policy was trained in (same observations)
    env = make_env(env_cfg, num_envs=1, seed=args.seed, device=args.device, episodes=episodes)
    obs = env.observations()
    if policy is not None:
        state = policy.initial_state(1, env.device)
    follower = RouteFollower(env) if args.policy == "route" else None
    gen = torch.Generator().manual_seed(args.seed)
    traj = [env.world.to_tile(env.tile, env.base_pos_w[:, :2])[0].cpu().numpy()]
    depth = [obs["depth"][0, -1].cpu().numpy()]
    collisions = []
    result = "running"
    with torch.no_grad():
        for _ in range(args.steps):
            if follower is not None:
                action = follower()
            elif policy is not None:
                out = policy.act(obs, state, deterministic=True)
                action, state = out.action, out.state
            else:
                action = random_actions(1, gen)
            obs, rew, term, trunc, extras = env.step(action)
            if bool(term[0] | trunc[0]):
                ep = extras["episode"]
                result = (
                    "success"
                    if float(ep["success"][0])
                    else ("fell" if float(ep["fell"][0]) else "timeout")
                )
                break  # the env has already reset: the last pose of the episode is traj[-1]
            traj.append(env.world.to_tile(env.tile, env.base_pos_w[:, :2])[0].cpu().numpy())
            depth.append(obs["depth"][0, -1].cpu().numpy())
            if float(extras["terms"]["collision"][0]) < 0:
                collisions.append(traj[-1])
    traj_a = np.array(traj)
    return {
        "layout": env.world.layouts[int(env.tile[0])],
        "episode": episodes[0],
        "traj": traj_a,
        "depth": depth,
        "collisions": np.array(collisions).reshape(-1, 2),
        "result": result,
        "steps": len(traj_a) - 1,
    }


def save_png(res: dict, path: str) -> None:
    """The trajectory over the layout (left) and eight depth frames along it (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lay, ep, traj = res["layout"], res["episode"], res["traj"]
    fig = plt.figure(figsize=(13, 6), dpi=110)
    ax = fig.add_axes((0.04, 0.08, 0.45, 0.84))
    s = lay.size
    ax.imshow(
        lay.occupancy, origin="lower", extent=(0, s, 0, s), cmap="Greys", interpolation="nearest"
    )
    sc = ax.scatter(traj[:, 0], traj[:, 1], c=np.arange(len(traj)) * 0.1, cmap="viridis", s=6)
    fig.colorbar(sc, ax=ax, fraction=0.04, label="t [s]")
    if len(res["collisions"]):
        ax.plot(
            res["collisions"][:, 0],
            res["collisions"][:, 1],
            "x",
            color="tab:orange",
            label="collision",
        )
    for pose, mark, color, name in (
        (ep.spawn, "o", "tab:green", "spawn"),
        (ep.goal, "*", "tab:red", "goal"),
    ):
        ax.plot(pose[0], pose[1], mark, color=color, ms=12, label=name)
        ax.arrow(
            pose[0], pose[1], 0.5 * np.cos(pose[2]), 0.5 * np.sin(pose[2]), color=color, width=0.03
        )
    ax.set_xlim(0, s)
    ax.set_ylim(0, s)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(
        f"{lay.kind} level {lay.level:g} seed {lay.seed}: {res['result']} after {res['steps'] * 0.1:.1f} s"
    )
    frames = res["depth"]
    picks = np.linspace(0, len(frames) - 1, 8).round().astype(int)
    for k, i in enumerate(picks):
        axd = fig.add_axes((0.53 + 0.23 * (k % 2), 0.76 - 0.22 * (k // 2), 0.21, 0.19))
        axd.imshow(frames[i], cmap="magma", vmin=-0.5, vmax=0.5, interpolation="nearest")
        axd.set_title(f"depth t = {i * 0.1:.1f} s", fontsize=8)
        axd.axis("off")
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Run ``guide play``; returns the exit status."""
    args = _parser().parse_args(argv)
    if args.steps < 1:
        print(f"guide play: --steps must be >= 1, got {args.steps}", file=sys.stderr)
        return 2
    require_device(args.device)
    try:
        res = rollout(args)
    except ValueError as err:
        print(f"guide play: {err}", file=sys.stderr)
        return 2
    save_png(res, args.png)
    print(f"{res['result']} after {res['steps']} steps; wrote {args.png}")
    return 0
