"""``guide play``: roll out one episode and plot it over the layout with the depth frames.

    guide play --steps 300 --png play.png [--policy route|random|checkpoint] [--checkpoint CKPT]
               [--kind maze|cluttered|empty] [--level L] [--layout-seed S] [--seed S]

The policy is the scripted route follower (an oracle that sees the map and its pose; default),
random twists, or a trained checkpoint (``guide.workflows.factory.load_policy``). The PNG shows the
occupancy, the trajectory coloured by time, spawn and goal, and eight depth frames along the way.
The flags are the fields of :class:`Args` (tyro, ``guide play --help``).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from typing import Literal

import numpy as np
import torch
import tyro

from guide.config.base import ConfigError, require_device

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Args:
    """Roll out one episode and plot it over the layout with the depth frames."""

    steps: int = 300
    """Policy steps (0.1 s each) [count, >= 1]."""
    png: str = "play.png"
    """Output figure."""
    policy: Literal["route", "random", "checkpoint"] = "route"
    """Who drives: the scripted route follower, random twists, or --checkpoint."""
    checkpoint: str | None = None
    """Checkpoint for --policy checkpoint."""
    kind: Literal["maze", "cluttered", "empty"] = "maze"
    """Layout family."""
    level: float = 0.3
    """Layout difficulty in [0, 1]."""
    layout_seed: int = 0
    """Layout seed."""
    seed: int = 0
    """Episode (spawn / goal) and env seed."""
    min_dist: float = 4.0
    """Smallest spawn-goal geodesic distance [m]."""
    max_dist: float = 9.0
    """Largest spawn-goal geodesic distance [m]."""
    preset: str = "default"
    """Env preset (``guide.config.env.ENV_PRESETS``); a checkpoint brings its own env."""
    device: str = "cpu"
    """Torch device: cpu, cuda, cuda:N, mps."""

    def check(self) -> None:
        """Raise ConfigError for a bad value or combination (run after tyro, whose own
        rendering of a ``__post_init__`` error would not be the one-line message)."""
        if self.steps < 1:
            raise ConfigError(f"--steps must be >= 1, got {self.steps}")
        if self.policy == "checkpoint" and not self.checkpoint:
            raise ConfigError("--policy checkpoint needs --checkpoint CKPT")


def parse(argv: list[str] | None = None) -> Args:
    """``guide play``'s arguments; tyro exits 2 on a malformed command line (0 on --help), a
    bad value raises ConfigError."""
    args = tyro.cli(Args, args=argv, prog="guide play")
    args.check()
    return args


def rollout(args: Args) -> dict:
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
        from guide.workflows.factory import load_policy, policy_env_config

        policy, train_cfg = load_policy(args.checkpoint, args.device)
        env_cfg = policy_env_config(train_cfg)  # the env it was trained in (same observations)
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
    args = parse(argv)
    require_device(args.device)
    try:
        res = rollout(args)
    except ValueError as err:
        print(f"guide play: {err}", file=sys.stderr)
        return 2
    save_png(res, args.png)
    print(f"{res['result']} after {res['steps']} steps; wrote {args.png}")
    return 0
