"""SurrogateLocomotion throughput: policy-step time and env sub-steps/s (200 Hz) on this machine.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_locomotion.py [--sizes 256 2048]
        [--threads 1] [--seconds 2] [--device cpu] [--json FILE]

Two scenes: an open floor (no collision map) and a 1 x 4 curriculum world of maze / cluttered
tiles at level 1 (the collision path: clearance screening plus the sub-step re-simulation of the
envs that touch a wall). Envs spawn on free cells with random yaw and walk random commands in
the Lite3 range, re-drawn every ~1 s. Each figure is the best of repeated timed loops of at least
``--seconds`` (shared machines are noisy): ``sub-steps/s = N * 20 * policy steps/s`` from the
wall-clock time; ``cpu ms`` is the process CPU time per step (less sensitive to other jobs on a
shared machine when ``--threads 1``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from guide.robot.collision import CollisionMap
from guide.robot.lite3 import COMMAND_LIMITS
from guide.robot.surrogate import SurrogateLocomotion


def _maze_world(n: int, device: str, seed: int = 0):
    from guide.terrain import build_world, curriculum_layouts

    layouts = curriculum_layouts(1, 4, seed=seed, level_range=(1.0, 1.0))
    world = build_world(layouts, device=device)
    rng = np.random.default_rng(seed)
    tiles = rng.integers(0, len(layouts), n)
    poses = np.zeros((n, 3), np.float32)
    for t, lay in enumerate(layouts):
        rows, cols = np.nonzero(lay.free_mask(0.4))
        idx = np.nonzero(tiles == t)[0]
        pick = rng.integers(0, len(rows), len(idx))
        poses[idx, 0] = (cols[pick] + 0.5) * lay.resolution + world.tile_origins_np[t, 0]
        poses[idx, 1] = (rows[pick] + 0.5) * lay.resolution + world.tile_origins_np[t, 1]
    poses[:, 2] = rng.uniform(-np.pi, np.pi, n)
    cmap = CollisionMap.from_world(world, torch.as_tensor(tiles, device=device))
    return cmap, torch.as_tensor(poses, device=device)


def bench(n: int, scene: str, device: str, seconds: float) -> dict[str, float]:
    """Best policy-step time [ms] of ``n`` envs in ``scene`` ('open' or 'maze')."""
    if scene == "maze":
        cmap, poses = _maze_world(n, device)
    else:
        cmap, poses = None, torch.zeros(n, 3, device=device)
    loco = SurrogateLocomotion(None, n, device, 0, collision=cmap)
    loco.reset(torch.arange(n, device=device), poses)
    g = torch.Generator(device="cpu").manual_seed(1)
    limits = torch.tensor(COMMAND_LIMITS)
    cmd = torch.zeros(n, 3)
    t_ep = torch.zeros(n, device=device)

    def one() -> None:
        nonlocal cmd
        change = torch.rand(n, generator=g) < 0.1
        cmd = torch.where(change[:, None], (torch.rand(n, 3, generator=g) * 2 - 1) * limits, cmd)
        loco.step(cmd.to(device), t_ep)

    for _ in range(5):
        one()
    best, best_cpu, steps = float("inf"), float("inf"), 0
    end = time.perf_counter() + seconds
    while time.perf_counter() < end or steps < 3:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0, c0 = time.perf_counter(), time.process_time()
        reps = 5
        for _ in range(reps):
            one()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        best = min(best, (time.perf_counter() - t0) / reps)
        best_cpu = min(best_cpu, (time.process_time() - c0) / reps)
        steps += reps
    out = loco.step(cmd.to(device), t_ep)
    collided = int(out.collided.sum())
    return {
        "policy_step_ms": best * 1e3,
        "policy_step_cpu_ms": best_cpu * 1e3,
        "substeps_per_s": n * loco.substeps / best,
        "collided_envs_last_step": collided,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[256, 2048])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--scenes", nargs="+", default=["open", "maze"], choices=["open", "maze"])
    p.add_argument("--json", default=None)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    results: dict[str, dict[str, dict[str, float]]] = {}
    print(f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{args.threads} thread(s), device {args.device}")  # fmt: skip
    print(f"{'scene':>6} {'N':>6} {'step ms':>9} {'cpu ms':>8} {'sub-steps/s':>13} {'collided':>9}")
    for scene in args.scenes:
        for n in args.sizes:
            r = bench(n, scene, args.device, args.seconds)
            results.setdefault(scene, {})[str(n)] = r
            print(
                f"{scene:>6} {n:>6} {r['policy_step_ms']:>9.2f} {r['policy_step_cpu_ms']:>8.2f} "
                f"{r['substeps_per_s']:>13.3g} "
                f"{r['collided_envs_last_step']:>9d}"
            )
    if args.json:
        payload = {
            "locomotion_substeps_per_s": {
                scene: {n: r["substeps_per_s"] for n, r in res.items()}
                for scene, res in results.items()
            },
            "locomotion_policy_step_ms": {
                scene: {n: r["policy_step_ms"] for n, r in res.items()}
                for scene, res in results.items()
            },
            "threads": args.threads,
            "device": args.device,
        }
        with open(args.json, "w") as f:
            json.dump(payload, f, indent=2)


if __name__ == "__main__":
    main()
