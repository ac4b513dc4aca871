"""Whole-iteration figures: ``train_samples_per_s``, ``env_fraction``, ``iteration_s`` and its
rollout / update split.

A :class:`guide.rl.runner.Runner` of the bench preset (its network, PPO settings and env, the
env being the one the other figures at this ``N`` used) runs one warm-up rollout
(``Runner.collect``), then ``train_iterations`` timed ``Runner.iterate()`` calls: a rollout of
``T`` policy steps (actor, critic values, ``env.step``) plus the full PPO update
(``epochs x mini-batches`` gradient steps). From the runner's own timers:

- ``iteration_s`` = median wall time of an iteration [s];
- ``train_samples_per_s`` = ``T * N / iteration_s``;
- ``env_fraction`` = median of ``time inside env.step / iteration time``;
- ``train_rollout_s`` / ``train_update_s`` = median rollout (``Runner.collect``) and PPO
  update times of an iteration [s].

``peak_memory_mb`` (set by the harness) is the peak over everything done at this ``N``: the env
build, the env / depth / locomotion figures and these iterations.
"""

from __future__ import annotations

import statistics
from typing import Any

from guide.bench.harness import RunContext, put

TIMED = ("train_samples_per_s", "env_fraction", "iteration_s", "train_rollout_s",
         "train_update_s")  # fmt: skip
"""The figures taken from the runner's timers."""


def measure(ctx: RunContext, env: Any, n: int) -> None:
    """Fill ``train_samples_per_s[n]``, ``env_fraction[n]``, ``iteration_s[n]``,
    ``train_rollout_s[n]`` and ``train_update_s[n]``."""
    from guide.config.base import override
    from guide.workflows.factory import make_runner

    ppo = ctx.train_cfg.ppo
    if ppo.num_mini_batches > n:
        ctx.notes.append(
            f"train figures skipped at N={n}: fewer envs than PPO mini-batches "
            f"({ppo.num_mini_batches})"
        )
        for key in TIMED:
            put(ctx.results, key, n, None)
        return
    cfg = override(
        ctx.train_cfg,
        {
            "runner.num_envs": n,
            "runner.device": str(ctx.device),
            "runner.progress": False,
            "runner.tensorboard": False,
            "seed": ctx.cfg.seed,
        },
    )
    runner = make_runner(cfg, run_dir=None, device=ctx.device, env=env)
    try:
        runner.collect()  # warm-up: caches, allocator, first resets
        rows = [runner.iterate() for _ in range(ctx.cfg.train_iterations)]
    finally:
        runner.close()
    it = statistics.median(r["perf/iteration_s"] for r in rows)
    frac = statistics.median(r["perf/env_s"] / r["perf/iteration_s"] for r in rows)
    put(ctx.results, "iteration_s", n, it)
    put(ctx.results, "train_samples_per_s", n, ppo.num_steps * n / it)
    put(ctx.results, "env_fraction", n, frac)
    put(ctx.results, "train_rollout_s", n, statistics.median(r["perf/collect_s"] for r in rows))
    put(ctx.results, "train_update_s", n, statistics.median(r["perf/update_s"] for r in rows))
