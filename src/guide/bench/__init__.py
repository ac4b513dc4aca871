"""``guide bench``: throughput of every hot path, at several sizes, as a table and JSON.

    from guide.bench import BenchConfig, run_benchmarks, format_table, save_results
    res = run_benchmarks(BenchConfig(sizes=(64, 256), only=("env_steps_per_s",)))
    print(format_table(res)); save_results(res, "bench.json")

Figures (:data:`FIGURES`) are measured by one module per family (:data:`FAMILIES`): ``env``
(steps/s and the locomotion / depth / resets / rest breakdown), ``depth`` (casters, agreement,
preprocessing), ``locomotion`` (with and without walls), ``train`` (whole iterations),
``actor`` (act, depth CNN), ``update`` (PPO step, FLOPs, MFU, feature reuse), ``runner``
(onboard ONNX latency), ``terrain`` (per-tile maps, world build) and ``mujoco``. ``harness``
holds the registry, timing, machine description, table and JSON; ``suite`` runs them.
``docs/performance.md`` explains each figure and how to reproduce it.
"""

from guide.bench.config import BENCH_PRESETS, BenchConfig, get_bench_config
from guide.bench.harness import (
    FAMILIES,
    FIGURES,
    TARGETS,
    Figure,
    Timing,
    evaluate_targets,
    family_keys,
    format_table,
    load_results,
    machine_info,
    resolve_only,
    save_results,
    time_call,
    validate_results,
)
from guide.bench.suite import run_benchmarks

__all__ = [
    "BENCH_PRESETS",
    "FAMILIES",
    "FIGURES",
    "TARGETS",
    "BenchConfig",
    "Figure",
    "Timing",
    "evaluate_targets",
    "family_keys",
    "format_table",
    "get_bench_config",
    "load_results",
    "machine_info",
    "resolve_only",
    "run_benchmarks",
    "save_results",
    "time_call",
    "validate_results",
]
