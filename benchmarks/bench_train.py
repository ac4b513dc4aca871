"""Whole-iteration training throughput (rollout + PPO update) and the env's share of it.

Not a test: prints figures (and optionally writes JSON). Example (2 CPU cores)::

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/bench_train.py --num-envs 256 --iterations 3

samples/s = num_steps x num_envs / wall time of one iteration (after one warm-up iteration);
env fraction = time inside ``env.step`` / iteration time.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import torch

from guide.config.base import override
from guide.config.rl import get_train_config
from guide.workflows.factory import make_runner


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", default="cpu", help="training preset (default: cpu)")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256])
    p.add_argument("--iterations", type=int, default=3, help="timed iterations per size")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    p.add_argument("--epochs", type=int, default=0, help="PPO epochs (0: the preset's)")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.threads:
        torch.set_num_threads(args.threads)
    results: dict[str, dict[str, float]] = {}
    for n in args.num_envs:
        cfg = override(
            get_train_config(args.preset),
            {"runner.num_envs": n, "runner.device": args.device, "runner.progress": False},
        )
        if args.epochs:
            cfg = override(cfg, {"ppo.num_epochs": args.epochs})
        t0 = time.perf_counter()
        runner = make_runner(cfg)
        build_s = time.perf_counter() - t0
        runner.iterate()  # warm-up (kernel compiles, allocator)
        rows = [runner.iterate() for _ in range(args.iterations)]
        mean = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0] if k.startswith("perf/")}
        samples = cfg.ppo.num_steps * n
        res = {
            "num_envs": n,
            "num_epochs": cfg.ppo.num_epochs,
            "samples_per_iteration": samples,
            "build_s": build_s,
            "iteration_s": mean["perf/iteration_s"],
            "samples_per_s": samples / mean["perf/iteration_s"],
            "collect_s": mean["perf/collect_s"],
            "env_s": mean["perf/env_s"],
            "update_s": mean["perf/update_s"],
            "env_fraction": mean["perf/env_s"] / mean["perf/iteration_s"],
            "rollout_samples_per_s": samples / mean["perf/collect_s"],
            "update_samples_per_s": samples / mean["perf/update_s"],
        }
        results[str(n)] = res
        print(
            f"{args.preset} N={n:5d} epochs={cfg.ppo.num_epochs} threads={torch.get_num_threads()}: "
            f"{res['samples_per_s']:8.1f} samples/s whole iteration "
            f"({res['iteration_s']:.2f} s = collect {res['collect_s']:.2f} s "
            f"[env {res['env_s']:.2f} s] + update {res['update_s']:.2f} s); "
            f"env fraction {res['env_fraction']:.2f}; rollout {res['rollout_samples_per_s']:.0f}/s, "
            f"update {res['update_samples_per_s']:.0f}/s",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"train_samples_per_s": results, "device": args.device}, f, indent=2)


if __name__ == "__main__":
    main()
