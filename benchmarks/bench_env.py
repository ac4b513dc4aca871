"""NavEnv throughput: policy steps/s (depth included) for several N on this machine, with a
breakdown into locomotion, depth (render + noise + preprocess), resets and the rest.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/bench_env.py --sizes 64 256 1024 --steps 30

Prints a table and, with ``--json FILE``, writes ``{"env_steps_per_s": {"64": ...}, ...}``.
Random actions (a fresh episode mix: resets happen as episodes end).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import defaultdict

import torch

import guide.sensors.preprocess as preprocess_mod
from guide.envs import make_env


def _timed(fn, bucket, key):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        bucket[key] += time.perf_counter() - t0
        return out

    return wrapper


def bench(
    preset: str, n: int, steps: int, warmup: int, device: str, seed: int, episode_s: float
) -> dict:
    t0 = time.perf_counter()
    extra = {"episode_length_s": episode_s} if episode_s > 0 else {}
    env = make_env(preset, num_envs=n, seed=seed, device=device, **extra)
    build_s = time.perf_counter() - t0
    times: dict[str, float] = defaultdict(float)
    env.locomotion.step = _timed(env.locomotion.step, times, "locomotion")
    env.renderer.render = _timed(env.renderer.render, times, "depth")
    original_pre = preprocess_mod.preprocess_depth
    preprocess_mod.preprocess_depth = _timed(original_pre, times, "depth")
    env._reset_envs = _timed(env._reset_envs, times, "resets")
    gen = torch.Generator().manual_seed(seed)
    try:
        env.reset()
        for _ in range(warmup):
            env.step(torch.randn(n, 3, generator=gen))
        times.clear()
        t0 = time.perf_counter()
        resets = 0
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(torch.randn(n, 3, generator=gen))
            resets += int((term | trunc).sum())
        total = time.perf_counter() - t0
    finally:
        preprocess_mod.preprocess_depth = original_pre
    rest = total - sum(times.values())
    return {
        "num_envs": n,
        "build_s": build_s,
        "steps_per_s": steps * n / total,
        "step_ms": 1e3 * total / steps,
        "locomotion_ms": 1e3 * times["locomotion"] / steps,
        "depth_ms": 1e3 * times["depth"] / steps,
        "resets_ms": 1e3 * times["resets"] / steps,
        "rest_ms": 1e3 * rest / steps,
        "resets_per_step": resets / steps,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024])
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--preset", default="default")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0 = default)")
    p.add_argument(
        "--episode-length",
        type=float,
        default=0.0,
        help="override episode_length_s [s] (short episodes measure the reset cost); 0 = preset",
    )
    p.add_argument("--json", default="")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = [
        bench(args.preset, n, args.steps, args.warmup, args.device, args.seed, args.episode_length)
        for n in args.sizes
    ]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"preset={args.preset} device={args.device} torch_threads={torch.get_num_threads()} "
        f"load_avg_1min={load:.1f} (other processes share the CPU when this is > cores)"
    )
    head = (
        "N",
        "steps/s",
        "step ms",
        "loco ms",
        "depth ms",
        "resets ms",
        "rest ms",
        "resets/step",
        "build s",
    )
    print(" | ".join(f"{h:>11}" for h in head))
    for r in rows:
        vals = (
            r["num_envs"], r["steps_per_s"], r["step_ms"], r["locomotion_ms"], r["depth_ms"],
            r["resets_ms"], r["rest_ms"], r["resets_per_step"], r["build_s"],
        )  # fmt: skip
        print(" | ".join(f"{v:>11.1f}" if isinstance(v, float) else f"{v:>11}" for v in vals))
    if args.json:
        out = {
            "env_steps_per_s": {str(r["num_envs"]): r["steps_per_s"] for r in rows},
            "env_breakdown_ms": {str(r["num_envs"]): r for r in rows},
            "device": args.device,
            "preset": args.preset,
            "load_avg_1min": load,
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
