"""Throughput of the MuJoCo locomotion backend: env policy-steps/s at N = 16 and 64.

One policy step = 20 ticks at 200 Hz = 20 MuJoCo steps (dt 5 ms) + 5 controller updates.
Two figures per N:

* ``backend``: ``MujocoLocomotion.step`` alone, smooth random twists within the env's limits,
  on an open floor or (``--walls``) among a ring of 40 boxes;
* ``env``: the whole ``make_env("default", locomotion_backend="mujoco")`` step (physics, depth
  rendering, observations, rewards, resets) under random actions.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_mujoco.py [--sizes 16 64] [--steps 50]
"""

from __future__ import annotations

import argparse
import json
import time
import types

import numpy as np
import torch

from guide.robot.mujoco_backend import MujocoLocomotion


def _ring_world(n_boxes: int = 40) -> types.SimpleNamespace:
    ang = np.linspace(0, 2 * np.pi, n_boxes, endpoint=False)
    cx, cy = 4.0 * np.cos(ang), 4.0 * np.sin(ang)
    boxes = np.stack([cx - 0.1, cy - 0.1, cx + 0.1, cy + 0.1, 0 * cx, 0 * cx + 1.5], 1)
    return types.SimpleNamespace(
        boxes_w=boxes.astype(np.float32), box_tile=np.zeros(n_boxes, np.int64), num_tiles=1
    )


def bench(n: int, steps: int, walls: bool) -> dict[str, float]:
    backend = MujocoLocomotion(None, n, "cpu", seed=0, world=_ring_world() if walls else None)
    gen = torch.Generator().manual_seed(0)
    lim = torch.tensor([1.2, 0.6, 0.8])
    cmd = torch.zeros(n, 3)
    t = torch.zeros(n)
    backend.step(cmd, t)  # warm-up
    t0 = time.perf_counter()
    for k in range(steps):
        if k % 20 == 0:
            target = (2 * torch.rand(n, 3, generator=gen) - 1) * lim
        cmd = cmd + 0.2 * (target - cmd)
        out = backend.step(cmd, t)
        t = t + 0.1
    wall = time.perf_counter() - t0
    return {
        "policy_steps_per_s": n * steps / wall,
        "sim_seconds_per_s": n * steps * 0.1 / wall,
        "falls": int(out.fell.sum()),
    }


def bench_env(n: int, steps: int) -> dict[str, float]:
    from guide.envs import make_env

    env = make_env("default", num_envs=n, seed=0, locomotion_backend="mujoco")
    env.reset()
    gen = torch.Generator().manual_seed(0)
    lim = torch.tensor([1.2, 0.6, 0.8])
    env.step(torch.zeros(n, 3))  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step((2 * torch.rand(n, 3, generator=gen) - 1) * lim)
    wall = time.perf_counter() - t0
    return {"policy_steps_per_s": n * steps / wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--steps", type=int, default=50, help="policy steps per size")
    ap.add_argument("--walls", action="store_true", help="40 static boxes around the robots")
    ap.add_argument("--no-env", action="store_true", help="skip the whole-env figure")
    ap.add_argument("--json", type=str, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    res: dict[str, dict[str, dict[str, float]]] = {"backend": {}, "env": {}}
    for n in args.sizes:
        r = bench(n, args.steps, args.walls)
        res["backend"][str(n)] = r
        print(
            f"backend N={n:4d}  {r['policy_steps_per_s']:8.1f} env policy-steps/s  "
            f"({r['sim_seconds_per_s']:.1f} simulated s per wall s, falls {r['falls']})"
        )
        if not args.no_env:
            e = bench_env(n, max(10, args.steps // 2))
            res["env"][str(n)] = e
            print(f"env     N={n:4d}  {e['policy_steps_per_s']:8.1f} env policy-steps/s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"mujoco_policy_steps_per_s": res}, f, indent=2)


if __name__ == "__main__":
    main()
