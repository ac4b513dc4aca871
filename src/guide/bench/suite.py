"""One benchmark run: every requested figure at every size, dispatched to the family modules.

The env families (``env``, ``depth``, ``locomotion``) and ``train`` share one env of the preset
per size ``N``; ``actor``, ``update``, ``runner``, ``terrain`` and ``mujoco`` run once, after
the sizes (``update`` loops over ``sizes`` itself, ``mujoco`` over ``mujoco_sizes``). The
harness (registry, timing, machine, table, JSON) imports none of the families.
"""

from __future__ import annotations

import contextlib
import datetime
import gc
import logging
import time
from collections.abc import Callable, Iterator
from typing import Any

import torch

from guide.bench import actor, depth, env, locomotion, mujoco, runner, terrain, train, update
from guide.bench.config import BenchConfig
from guide.bench.harness import (
    SCHEMA_VERSION,
    PeakMemory,
    RunContext,
    empty_results,
    evaluate_targets,
    load_average,
    machine_info,
    put,
    resolve_only,
    rss_mb,
    validate_results,
)
from guide.config.base import ConfigError, to_dict

log = logging.getLogger(__name__)

PER_SIZE: dict[str, Callable[[RunContext, Any, int], None]] = {
    "env": env.measure,
    "depth": depth.measure,
    "locomotion": locomotion.measure,
}
"""Families measured on the shared env at each size ``N``, in this order."""

ONCE: dict[str, Callable[[RunContext], None]] = {
    "actor": actor.measure,
    "update": update.measure,
    "runner": runner.measure,
    "terrain": terrain.measure,
    "mujoco": mujoco.measure,
}
"""Families measured once per run, after the sizes, in this order."""

NEEDS_SHAPES = ("actor", "update", "runner")
"""Families whose model is sized by the env's observation shapes."""


def run_benchmarks(cfg: BenchConfig) -> dict[str, Any]:
    """Measure every requested figure at every size; returns the result dict (see
    :mod:`guide.bench.harness`).

    Raises:
        ConfigError: unknown figure keys in ``cfg.only``, an unknown preset, or CUDA requested
            where it is not available.
    """
    from guide.config.base import override
    from guide.config.rl import get_train_config

    keys = resolve_only(cfg.only)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device cuda requested but torch.cuda.is_available() is False")
    train_cfg = get_train_config(cfg.preset)
    train_cfg = override(train_cfg, {"runner.device": str(device)})
    threads_before = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        return _run(cfg, keys, device, train_cfg)
    finally:
        torch.set_num_threads(threads_before)


def _meta(cfg: BenchConfig, device: torch.device, train_cfg: Any) -> dict[str, Any]:
    """The settings and machine part of a result's ``meta``."""
    return {
        "schema": SCHEMA_VERSION,
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "preset": cfg.preset,
        "quick": cfg.quick,
        "sizes": list(cfg.sizes),
        "train_sizes": list(cfg.resolved_train_sizes),
        "actor_batches": list(cfg.actor_batches),
        "mujoco_sizes": list(cfg.mujoco_sizes),
        "terrain_levels": list(cfg.terrain_levels),
        "terrain_layouts": cfg.terrain_layouts,
        "runner_depth_scale": cfg.runner_depth_scale,
        "repeats": cfg.repeats,
        "warmup": cfg.warmup,
        "min_repeat_s": cfg.min_repeat_s,
        "train_iterations": cfg.train_iterations,
        "depth_threads": cfg.depth_threads or None,
        "rollout_steps": train_cfg.ppo.num_steps,
        "mini_batches": train_cfg.ppo.num_mini_batches,
        "epochs": train_cfg.ppo.num_epochs,
        "network": to_dict(train_cfg.network),
        "variant": train_cfg.variant,
        "machine": machine_info(device),
    }


def _run(
    cfg: BenchConfig, keys: tuple[str, ...], device: torch.device, train_cfg: Any
) -> dict[str, Any]:
    started = time.perf_counter()
    meta = _meta(cfg, device, train_cfg)
    ctx = RunContext(cfg, train_cfg, device, empty_results(keys), [])
    memory = PeakMemory(device)
    meta.update(memory_method=memory.method, rss_before_mb={}, section_s={})

    @contextlib.contextmanager
    def clock(name: str) -> Iterator[None]:
        log.info("bench %s ...", name)
        t0 = time.perf_counter()
        yield
        meta["section_s"][name] = round(time.perf_counter() - t0, 2)
        log.info("bench %s done in %.1f s", name, meta["section_s"][name])

    families = [f for f in PER_SIZE if ctx.wants(f)]
    env_sizes = cfg.sizes if families else ()
    train_sizes = cfg.resolved_train_sizes if ctx.wants("train") else ()
    for n in sorted(set(env_sizes) | set(train_sizes)):
        gc.collect()
        meta["rss_before_mb"][str(n)] = rss_mb()
        memory.reset()
        with clock(f"build_env/{n}"):
            shared = env.build_env(ctx, n)
        for fam in families if n in env_sizes else ():
            with clock(f"{fam}/{n}"):
                PER_SIZE[fam](ctx, shared, n)
        if n in train_sizes:
            with clock(f"train/{n}"):
                train.measure(ctx, shared, n)
            put(ctx.results, "peak_memory_mb", n, memory.peak_mb())
        del shared
    if any(ctx.wants(f) for f in NEEDS_SHAPES) and ctx.obs_shapes is None:
        env.build_env(ctx, 1)  # the observation shapes of this preset's env
    for fam, measure in ONCE.items():
        if ctx.wants(fam):
            with clock(fam):
                measure(ctx)

    meta["machine"]["load_average_1m_end"] = load_average()
    meta["duration_s"] = round(time.perf_counter() - started, 2)
    meta["notes"] = ctx.notes
    meta.update(ctx.meta)
    out: dict[str, Any] = {"meta": meta, **ctx.results, "targets": evaluate_targets(ctx.results)}
    validate_results(out)
    return out
