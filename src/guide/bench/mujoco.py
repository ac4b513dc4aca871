"""MuJoCo figures: the rigid-body locomotion backend alone, and the env on it.

At each ``N`` of ``cfg.mujoco_sizes`` (a CPU physics step per env is far slower than the
batched surrogate, so the sizes are smaller), in policy steps x envs per second [steps/s]:

- ``mujoco_steps_per_s``: ``MujocoLocomotion.step`` alone (20 ticks at 200 Hz = 20 MuJoCo
  steps + 5 controller updates per env) on an open floor, under smooth random twists within
  1.2 m/s, 0.6 m/s, 0.8 rad/s (a target re-drawn every 20 steps, approached 20 % per step);
- ``mujoco_steps_per_s_walls``: the same among a ring of 40 static boxes 4 m around the robots;
- ``mujoco_env_steps_per_s``: the preset's env with ``locomotion_backend="mujoco"`` (physics,
  depth, observations, rewards, resets) under random actions.

``N / median call time``. Needs the ``mujoco`` package (optional): without it every figure reads
None with a note.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from guide.bench.harness import FIGURES, RunContext, backend_missing, put

KEYS = tuple(k for k, f in FIGURES.items() if f.family == "mujoco")
"""The MuJoCo figures."""

TWIST = (1.2, 0.6, 0.8)
"""Bound of the random twists of the backend figures [m/s, m/s, rad/s]."""


def ring_world(n_boxes: int = 40, radius: float = 4.0) -> types.SimpleNamespace:
    """A one-tile world of ``n_boxes`` 0.2 x 0.2 x 1.5 m boxes on a circle of ``radius`` [m]
    (what ``MujocoLocomotion(world=...)`` reads: ``boxes_w``, ``box_tile``, ``num_tiles``)."""
    ang = np.linspace(0, 2 * np.pi, n_boxes, endpoint=False)
    cx, cy = radius * np.cos(ang), radius * np.sin(ang)
    zero = np.zeros_like(cx)
    boxes = np.stack([cx - 0.1, cy - 0.1, cx + 0.1, cy + 0.1, zero, zero + 1.5], 1)
    return types.SimpleNamespace(
        boxes_w=boxes.astype(np.float32), box_tile=np.zeros(n_boxes, np.int64), num_tiles=1
    )


def backend_step(ctx: RunContext, n: int, walls: bool) -> Callable[[], None]:
    """One policy step of a fresh ``MujocoLocomotion`` of ``n`` envs under smooth twists."""
    from guide.robot.mujoco_backend import MujocoLocomotion

    world = ring_world() if walls else None
    loco = MujocoLocomotion(ctx.train_cfg.env.mujoco, n, ctx.device, ctx.cfg.seed, world=world)
    gen = torch.Generator(device="cpu").manual_seed(ctx.cfg.seed + 9)
    bound = torch.tensor(TWIST)
    state = {"k": 0, "cmd": torch.zeros(n, 3), "target": torch.zeros(n, 3)}
    t_ep = torch.zeros(n, device=ctx.device)

    def one() -> None:
        if state["k"] % 20 == 0:
            state["target"] = (2 * torch.rand(n, 3, generator=gen) - 1) * bound
        state["cmd"] = state["cmd"] + 0.2 * (state["target"] - state["cmd"])
        state["k"] += 1
        loco.step(state["cmd"].to(ctx.device), t_ep)

    return one


def env_step(ctx: RunContext, n: int) -> Callable[[], Any]:
    """One step of the preset's env on the MuJoCo backend under random actions."""
    import dataclasses

    from guide.bench.env import random_actions
    from guide.envs import make_env

    cfg = dataclasses.replace(ctx.train_cfg.env, locomotion_backend="mujoco")
    env = make_env(cfg, num_envs=n, seed=ctx.cfg.seed, device=str(ctx.device))
    draw = random_actions(n, ctx.device, ctx.cfg.seed + 10)
    return lambda: env.step(draw())


def measure(ctx: RunContext) -> None:
    """Fill ``mujoco_steps_per_s``, ``mujoco_steps_per_s_walls`` and
    ``mujoco_env_steps_per_s`` at every ``cfg.mujoco_sizes``."""
    missing = backend_missing("mujoco")
    if missing:
        ctx.skip(KEYS, ctx.cfg.mujoco_sizes, missing)
        return
    for n in ctx.cfg.mujoco_sizes:
        calls = {
            "mujoco_steps_per_s": lambda n=n: backend_step(ctx, n, walls=False),
            "mujoco_steps_per_s_walls": lambda n=n: backend_step(ctx, n, walls=True),
            "mujoco_env_steps_per_s": lambda n=n: env_step(ctx, n),
        }
        for key, build in calls.items():
            if key in ctx.results:
                put(ctx.results, key, n, n / ctx.timing(build()).median_s)
