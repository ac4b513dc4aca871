"""``guide bench``: throughput of every hot path, at several sizes, as a table and JSON.

    from guide.bench import BenchConfig, run_benchmarks, format_table, save_results
    res = run_benchmarks(BenchConfig(sizes=(64, 256), only=("env_steps_per_s",)))
    print(format_table(res)); save_results(res, "bench.json")

Figures (:data:`FIGURES`) are measured by one module per family: ``env``, ``depth``,
``locomotion``, ``train`` (whole iterations), ``actor`` and ``update`` (PPO step, FLOPs, MFU,
feature reuse). ``docs/performance.md`` explains each figure and how to reproduce it.
"""

from guide.bench.config import BENCH_PRESETS, BenchConfig, get_bench_config
from guide.bench.harness import (
    FIGURES,
    TARGETS,
    Figure,
    Timing,
    evaluate_targets,
    format_table,
    load_results,
    machine_info,
    resolve_only,
    run_benchmarks,
    save_results,
    time_call,
    validate_results,
)

__all__ = [
    "BENCH_PRESETS",
    "FIGURES",
    "TARGETS",
    "BenchConfig",
    "Figure",
    "Timing",
    "evaluate_targets",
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
