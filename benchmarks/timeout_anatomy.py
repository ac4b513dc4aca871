"""How a checkpoint's failed benchmark episodes spend their time, against its successes.

The policy drives fixed benchmark episodes (as ``guide eval`` does, deterministic). Every
active step records the base's position and heading, whether it is in contact, the true goal
and the policy's goal estimate, and whether the privileged field teacher's route leads away
from the goal there (``FieldTeacher.detour``: its carrot more than 90 deg from the goal's
direction, the route out of a dead end or round a wall). Episodes fall in three groups:
successes, failures that never touched a wall (they ran out of time) and failures with a
contact. Per group it prints the 10th / 50th / 90th percentile of the episode's duration,
closest and final true distance to the goal, final goal-estimate error, path length, grid
cells visited, and the share of its steps that are fast (> 0.4 m/s), turning in place
(< 0.1 m/s and > 0.2 rad/s), standing (< 0.1 m/s and < 0.2 rad/s) and on a detour.

A failure that knows where the goal is (a small estimate error), moves slowly over a few
cells and spends most of its steps where the route leads away from the goal is a student
pulled toward a goal behind a wall: what ``dagger.detour_weight`` weighs.

Example::

    python benchmarks/timeout_anatomy.py --checkpoint models/cpu-full.pt \\
        --setting maze-hard --episodes 200 --layouts 20 --seed 3
"""

from __future__ import annotations

import numpy as np
import torch

from guide.contracts import ANCHOR_KEYS
from guide.envs.teachers import FieldTeacher
from recorded_episodes import Recorder, episode_parser, per_episode, run_recorded

CELL_M = 0.7
"""Grid cell of the visited-cells count [m] (half a maze-hard corridor's pitch)."""

FIELDS = ("duration_s", "closest_m", "final_m", "estimate_error_m", "path_m", "cells",
          "fast", "spin", "stand", "detour")  # fmt: skip


class DetourRecorder(Recorder):
    """Keeps each step's pose, contact, true and estimated goal and the teacher's detour flag."""

    def __init__(self, policy, env, rows: list) -> None:
        super().__init__(policy, env, rows)
        self.teacher = FieldTeacher(env)

    def record(self, obs: dict[str, torch.Tensor], anchors: dict[str, torch.Tensor]) -> dict:
        if "goal" not in anchors:
            raise SystemExit("this checkpoint does not estimate the goal")
        env = self.env
        self.teacher()  # sets .detour for this state; its action is not used
        return {
            "xy": env.world.to_tile(env.tile, env.base_pos_w[:, :2]),
            "yaw": env.base_yaw.clone(),
            "contact": env.last_collided.clone(),
            "goal": obs[ANCHOR_KEYS["goal"]][:, :2].clone(),
            "goal_hat": anchors["goal"][:, :2].clone(),
            "detour": self.teacher.detour.clone(),
            "active": env.active.clone(),
            "episode": env.episode_index.clone(),
        }


def episode_summary(ep: dict[str, np.ndarray], dt: float) -> dict:
    """The :data:`FIELDS` of one episode's recorded steps ``ep`` (:class:`DetourRecorder`'s
    keys, one array each over the episode's steps)."""
    xy, goal = ep["xy"], ep["goal"]
    dist = np.linalg.norm(goal, axis=-1)
    speed = np.linalg.norm(np.diff(xy, axis=0), axis=-1) / dt
    turn = np.abs(np.diff(np.unwrap(ep["yaw"]))) / dt
    slow = speed < 0.1
    return {
        "duration_s": len(xy) * dt,
        "closest_m": dist.min(),
        "final_m": dist[-1],
        "estimate_error_m": np.linalg.norm(goal[-1] - ep["goal_hat"][-1]),
        "path_m": speed.sum() * dt,
        "cells": len({tuple(c) for c in np.floor(xy / CELL_M).astype(int)}),
        "fast": (speed > 0.4).mean(),
        "spin": (slow & (turn > 0.2)).mean(),
        "stand": (slow & (turn <= 0.2)).mean(),
        "detour": ep["detour"].mean(),
    }


def summaries(rows: list, dt: float) -> dict[int, dict]:
    """``{episode: summary}`` of every recorded episode (see :func:`episode_summary`), with
    ``contact``: whether it ever touched a wall."""
    return {e: {**episode_summary(ep, dt), "contact": ep["contact"].any()}
            for e, ep in per_episode(rows)}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    args = episode_parser(__doc__, episodes=200, layouts=20).parse_args(argv)
    metrics, log, rows, dt = run_recorded(args, DetourRecorder, num_envs=100)
    eps = summaries(rows, dt)
    ok = {e: bool(log["success"][e]) for e in eps}
    groups = {
        "successes": [e for e in eps if ok[e]],
        "failures without contact": [e for e in eps if not ok[e] and not eps[e]["contact"]],
        "failures with contact": [e for e in eps if not ok[e] and eps[e]["contact"]],
    }
    print(f"{args.setting} (eval seed {args.seed}): SR {metrics['sr']:.1f} %, "
          f"CR {metrics['cr']:.1f} %; 10th / 50th / 90th percentile per episode")  # fmt: skip
    for name, members in groups.items():
        print(f"{name}: {len(members)} ({100 * len(members) / max(1, len(eps)):.1f} %)")
        for key in FIELDS if members else ():
            q = np.quantile([eps[e][key] for e in members], (0.1, 0.5, 0.9))
            print(f"  {key:17s}" + " / ".join(f"{v:.2f}" for v in q))


if __name__ == "__main__":
    main()
