"""The benchmark harness: figure registry, timing, machine description, table and JSON.

A *figure* is one measured quantity under a fixed JSON key (:data:`FIGURES`), stored as a dict
keyed by the size it was measured at, as a string (``{"64": 1234.5, "256": ...}``); the size is
the number of parallel envs ``N`` unless the figure's ``keyed_by`` says otherwise (``batch``,
``matrix side``, ``level %``, ``tiles``). ``depth_rays_per_s`` nests one level deeper, by
backend (``{"warp": {"64": ...}, "extrusion": {...}}``), the per-tile terrain figures by tile
kind. Besides the figures a result holds ``meta`` (machine, versions, settings, notes) and
``targets`` (issue 10's goals at N = 256 and whether they were met). A figure that could not
be measured at a size (an optional backend absent, a size too small) reads ``None`` there and
says why in ``meta["notes"]`` (:meth:`RunContext.skip`).

Timing: :func:`time_call` makes ``warmup`` untimed calls, then ``repeats`` timed repeats, each
looping the call until it lasted at least ``min_repeat_s``; the figure is the median per-call
time. CUDA work is synchronised before every clock read. The families
(``guide.bench.<family>``) measure with it through :class:`RunContext`;
:mod:`guide.bench.suite` runs them. This module imports none of them.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from guide.bench.config import BenchConfig
from guide.config.base import ConfigError

SCHEMA_VERSION = 1
"""Version of the JSON layout written by :func:`save_results` (bump on incompatible changes)."""

DEPTH_BACKENDS = ("warp", "extrusion", "torch")
"""Backends of ``depth_rays_per_s`` (the nested level of that figure)."""

TERRAIN_KINDS = ("maze", "cluttered")
"""Tile kinds of the per-tile terrain figures (their nested level; ``guide.terrain.KINDS``)."""


@dataclasses.dataclass(frozen=True)
class Figure:
    """One figure of the benchmark report."""

    key: str
    """JSON key (stable)."""
    family: str
    """Measuring module ``guide.bench.<family>`` (one of :data:`FAMILIES`)."""
    unit: str
    """Unit of the stored value."""
    keyed_by: str
    """What the inner keys are: ``N`` (parallel envs), ``batch``, ``matrix side``, ``level %``
    (terrain difficulty x 100) or ``tiles``."""
    text: str
    """One-line description (table label and docs)."""
    scale: float = 1.0
    """The table prints ``value / scale`` ..."""
    table_unit: str = ""
    """... in this unit (default: ``unit``)."""
    nested: tuple[str, ...] = ()
    """Names of an extra level between the key and the sizes (depth backends, tile kinds)."""


FIGURES: dict[str, Figure] = {
    f.key: f
    for f in (
        Figure("depth_rays_per_s", "depth", "rays/s", "N",
               "depth ray casting (crop only), per backend", 1e6, "Mrays/s", DEPTH_BACKENDS),
        Figure("depth_speedup_extrusion_vs_warp", "depth", "x", "N",
               "extrusion caster speed-up over the Warp mesh reference"),
        Figure("depth_extrusion_within_1cm_pct", "depth", "%", "N",
               "extrusion pixels within 1 cm of the Warp reference"),
        Figure("depth_torch_within_1e4_pct", "depth", "%", "N",
               "torch-backend pixels within 0.1 mm of the Warp reference"),
        Figure("depth_preprocess_ms", "depth", "ms", "N",
               "preprocess_depth of the N rendered frames, no noise"),
        Figure("depth_noise_preprocess_ms", "depth", "ms", "N",
               "the env's depth noise + preprocess_depth of the N frames (what follows a render)"),
        Figure("locomotion_substeps_per_s", "locomotion", "sub-steps/s", "N",
               "surrogate locomotion, 200 Hz sub-steps x envs", 1e6, "M/s"),
        Figure("locomotion_substeps_per_s_open", "locomotion", "sub-steps/s", "N",
               "the same on an open floor (no collision map)", 1e6, "M/s"),
        Figure("env_steps_per_s", "env", "steps/s", "N",
               "NavEnv policy steps x envs per second, depth included"),
        Figure("env_steps_per_s_warp_depth", "env", "steps/s", "N",
               "the same env with the Warp mesh depth caster (reference path)"),
        Figure("env_locomotion_ms", "env", "ms", "N",
               "env step breakdown: locomotion.step, per policy step of all N envs"),
        Figure("env_depth_ms", "env", "ms", "N",
               "env step breakdown: depth render + noise + preprocessing"),
        Figure("env_resets_ms", "env", "ms", "N",
               "env step breakdown: resetting the envs that finished"),
        Figure("env_rest_ms", "env", "ms", "N",
               "env step breakdown: the rest (commands, rewards, terminations, histories)"),
        Figure("env_resets_per_step", "env", "envs/step", "N",
               "envs reset per policy step during the breakdown (0 when none ended)"),
        Figure("actor_ms_per_step", "actor", "ms", "batch",
               "actor act() per policy step (inference mode)"),
        Figure("actor_depth_cnn_ms", "actor", "ms", "batch",
               "depth CNN on the newest frame of each env (the rollout's feature cache)"),
        Figure("actor_depth_cache_speedup", "actor", "x", "batch",
               "depth CNN on all history frames over the newest one only"),
        Figure("update_samples_per_s", "update", "samples/s", "N",
               "PPO gradient step on one mini-batch (N / mini-batches envs x T steps)"),
        Figure("update_mflop_per_sample", "update", "MFLOP", "N",
               "model FLOPs per sample of that step (FlopCounterMode, fwd + bwd)"),
        Figure("update_mfu", "update", "1", "N",
               "achieved update FLOP rate / dense matmul rate of this run"),
        Figure("feature_reuse_speedup", "update", "x", "N",
               "update speed-up of reusing per-frame depth features vs re-encoding all 8"),
        Figure("matmul_gflops", "update", "GFLOP/s", "matrix side",
               "dense fp32 matmul rate (the MFU reference)"),
        Figure("train_samples_per_s", "train", "samples/s", "N",
               "whole training iteration (rollout + PPO update), samples = T x N"),
        Figure("env_fraction", "train", "1", "N", "env.step share of a whole iteration"),
        Figure("iteration_s", "train", "s", "N", "wall time of one training iteration"),
        Figure("train_rollout_s", "train", "s", "N",
               "rollout part of an iteration (T steps of actor, critic and env)"),
        Figure("train_update_s", "train", "s", "N",
               "PPO-update part of an iteration (epochs x mini-batches)"),
        Figure("peak_memory_mb", "train", "MB", "N",
               "peak memory of all work at N, training included (CPU: RSS; CUDA: allocator)"),
        Figure("runner_step_ms", "runner", "ms", "batch",
               "onboard ONNX runner, 1 thread: 20 proprio pushes + one 10 Hz step"),
        Figure("runner_graph_ms", "runner", "ms", "batch",
               "onnxruntime session.run of the exported actor alone"),
        Figure("runner_preprocess_ms", "runner", "ms", "batch",
               "the runner's preprocessing of one raw depth frame"),
        *(Figure(f"terrain_{name}_ms", "terrain", "ms", "level %", text, nested=TERRAIN_KINDS)
          for name, text in (
              ("generate", "generate_layout of one tile (boxes + 0.05 m occupancy)"),
              ("critic_map", "a fresh tile's 60 x 60 critic map"),
              ("mesh", "a tile's triangle mesh (boxes + floor)"),
              ("distance_field_first", "a fresh tile's first distance field (graph included)"),
              ("distance_field", "a further distance field (cached graph: a reset's cost)"),
              ("spawn_goal", "sample_spawn_goal of one pair 2-8 m apart (cached maps)"),
          )),
        Figure("terrain_world_s", "terrain", "s", "tiles",
               "the preset's curriculum world: generate every tile, build_world"),
        Figure("mujoco_steps_per_s", "mujoco", "steps/s", "N",
               "MuJoCo locomotion backend alone, open floor (policy steps x envs)"),
        Figure("mujoco_steps_per_s_walls", "mujoco", "steps/s", "N",
               "the same among a ring of 40 wall boxes"),
        Figure("mujoco_env_steps_per_s", "mujoco", "steps/s", "N",
               "the preset's env on the MuJoCo backend, depth included"),
    )
}  # fmt: skip
"""Every figure the harness can measure, by JSON key."""

FAMILIES = (
    "env", "depth", "locomotion", "train", "actor", "update", "runner", "terrain", "mujoco"
)  # fmt: skip
"""Measuring modules (``guide.bench.<family>``); ``--only`` takes a family name for all its
figures."""

TABLE_BLOCKS = ("N", "batch", "matrix side")
"""``keyed_by`` values sharing the table's main block; every other one gets a block of its own."""

TARGETS: dict[str, tuple[str, str, float]] = {
    "env_steps_per_s": ("256", ">=", 2000.0),
    "update_mfu": ("256", ">=", 0.30),
    "env_fraction": ("256", "<=", 0.25),
}
"""Issue 10's goals on a 2-core CPU: figure -> (N, comparison, value)."""


# ---------------------------------------------------------------------------------- selection
def resolve_only(only: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Figure keys to measure: those of ``only`` (figure keys, or family names standing for all
    their figures; an item may hold several, comma-separated), validated, in the order given;
    empty: every key of :data:`FIGURES`.

    Raises:
        ConfigError: an unknown name; the message lists the valid keys and families.
    """
    names = [k.strip() for item in only for k in item.split(",") if k.strip()]
    bad = [k for k in names if k not in FIGURES and k not in FAMILIES]
    if bad:
        raise ConfigError(
            f"unknown figure key(s) {', '.join(map(repr, bad))}; valid keys: {', '.join(FIGURES)};"
            f" or a family: {', '.join(FAMILIES)}"
        )
    keys = [k for n in names for k in ([n] if n in FIGURES else family_keys(n))]
    return tuple(dict.fromkeys(keys)) or tuple(FIGURES)


def family_keys(family: str) -> tuple[str, ...]:
    """The figure keys of ``family``, in registry order."""
    return tuple(k for k, f in FIGURES.items() if f.family == family)


# ---------------------------------------------------------------------------------- timing
@dataclasses.dataclass(frozen=True)
class Timing:
    """Result of :func:`time_call`."""

    median_s: float
    """Median over repeats of the mean per-call time [s]."""
    per_call_s: tuple[float, ...]
    """Mean per-call time of each repeat [s]."""
    calls: int
    """Timed calls in total."""

    @property
    def spread(self) -> float:
        """max / min of the repeats (1.0 = perfectly steady; > 1.2 suggests a busy machine)."""
        return max(self.per_call_s) / max(min(self.per_call_s), 1e-12)


def device_sync(device: torch.device | str) -> Callable[[], None]:
    """A function that waits for queued work on ``device`` (a no-op on CPU)."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return lambda: torch.cuda.synchronize(dev)
    return lambda: None


def time_call(
    fn: Callable[[], Any],
    repeats: int,
    warmup: int,
    min_repeat_s: float,
    sync: Callable[[], None] | None = None,
) -> Timing:
    """Median per-call wall time of ``fn()``.

    ``warmup`` untimed calls, then ``repeats`` repeats; a repeat calls ``fn`` until at least
    ``min_repeat_s`` seconds have passed (at least once) and records elapsed / calls.
    ``sync`` (e.g. :func:`device_sync`) runs before every clock read.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"time_call needs repeats >= 1 and warmup >= 0, got {repeats}, {warmup}")
    sync = sync or (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    per_call: list[float] = []
    calls = 0
    for _ in range(repeats):
        k = 0
        t0 = time.perf_counter()
        while True:
            fn()
            k += 1
            sync()
            elapsed = time.perf_counter() - t0
            if elapsed >= min_repeat_s:
                break
        per_call.append(elapsed / k)
        calls += k
    return Timing(statistics.median(per_call), tuple(per_call), calls)


# ---------------------------------------------------------------------------------- memory
class PeakMemory:
    """Peak memory over a stretch of work, in MB (2^20 bytes).

    CPU: the process's resident-set high-water mark (``VmHWM``), reset at :meth:`reset` by
    writing 5 to ``/proc/self/clear_refs`` (Linux); where that is not possible the peak is the
    process-lifetime ``ru_maxrss`` and :attr:`method` says so. CUDA: torch's allocator peak
    (``torch.cuda.max_memory_allocated``), reset with ``reset_peak_memory_stats``.
    """

    def __init__(self, device: torch.device | str) -> None:
        self.device = torch.device(device)
        if self.device.type == "cuda":
            self.method = "cuda_max_memory_allocated"
        elif _clear_refs_works():
            self.method = "cpu_vmhwm_reset"
        else:
            self.method = "cpu_ru_maxrss_lifetime"

    def reset(self) -> None:
        """Start a new measurement."""
        if self.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(self.device)
        elif self.method == "cpu_vmhwm_reset":
            _write_clear_refs()

    def peak_mb(self) -> float:
        """Peak since :meth:`reset` [MB]."""
        if self.device.type == "cuda":
            return torch.cuda.max_memory_allocated(self.device) / 2**20
        if self.method == "cpu_vmhwm_reset":
            return _proc_status_kb("VmHWM") / 1024
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _proc_status_kb(field: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return float(line.split()[1])
    raise OSError(f"/proc/self/status has no {field}")


def _write_clear_refs() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _clear_refs_works() -> bool:
    try:
        _write_clear_refs()
        _proc_status_kb("VmHWM")
        return True
    except OSError:
        return False


def rss_mb() -> float | None:
    """Current resident set of this process [MB], None where ``/proc`` is unavailable."""
    try:
        return _proc_status_kb("VmRSS") / 1024
    except OSError:
        return None


# ---------------------------------------------------------------------------------- machine
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> float | None:
    """1-minute load average (runnable processes; > cores means the figures are contended)."""
    return round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None


def _warp_version() -> str:
    import warp as wp

    return wp.config.version


def machine_info(device: torch.device | str) -> dict[str, Any]:
    """The machine and software a run measured: CPU model and cores, load, versions, threads,
    and the CUDA device (name, capability, memory) when ``device`` is CUDA."""
    import numpy as np

    import guide
    from guide.sensors.backends import warp_available

    dev = torch.device(device)
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    info: dict[str, Any] = {
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "load_average_1m": load_average(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "warp": _warp_version() if warp_available() else None,
        "numpy": np.__version__,
        "guide": guide.__version__,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "omp_num_threads_env": os.environ.get("OMP_NUM_THREADS"),
        "device": str(dev),
        "cuda_available": torch.cuda.is_available(),
    }
    if dev.type == "cuda":
        props = torch.cuda.get_device_properties(dev)
        info.update(
            cuda_device=props.name,
            cuda_capability=f"{props.major}.{props.minor}",
            cuda_memory_gb=round(props.total_memory / 2**30, 2),
            cuda_version=torch.version.cuda,
        )
    try:
        from guide.provenance import git_hash

        info["git"] = git_hash()
    except Exception:  # git metadata is a nicety, never a failure
        info["git"] = "unknown"
    return info


def describe_machine(meta: Mapping[str, Any]) -> str:
    """Two lines describing the machine of a result's ``meta``."""
    m = meta.get("machine", {})
    line1 = (
        f"machine: {m.get('cpu_model')} ({m.get('cpus_usable')}/{m.get('cpu_count')} cores usable,"
        f" 1-min load {m.get('load_average_1m')} -> {m.get('load_average_1m_end')}), "
        f"{m.get('platform')}"
    )
    dev = m.get("device")
    if m.get("cuda_device"):
        dev = f"{dev} = {m['cuda_device']} (sm {m.get('cuda_capability')}, "
        dev += f"{m.get('cuda_memory_gb')} GB, CUDA {m.get('cuda_version')})"
    line2 = (
        f"device: {dev}; torch {m.get('torch')} ({m.get('torch_threads')} threads, "
        f"OMP_NUM_THREADS={m.get('omp_num_threads_env')}), warp {m.get('warp')}, "
        f"depth threads {meta.get('depth_threads')}; preset {meta.get('preset')}"
        f"{' (quick)' if meta.get('quick') else ''}; git {m.get('git')}"
    )
    return line1 + "\n" + line2


# ---------------------------------------------------------------------------------- results
def empty_results(keys: tuple[str, ...]) -> dict[str, Any]:
    """The figure dicts of ``keys``, empty (nested ones with one empty dict per sub-key)."""
    out: dict[str, Any] = {}
    for k in keys:
        fig = FIGURES[k]
        out[k] = {sub: {} for sub in fig.nested} if fig.nested else {}
    return out


def put(results: dict[str, Any], key: str, size: int | str, value: Any, sub: str = "") -> None:
    """Store ``value`` of figure ``key`` at ``size`` (under ``sub`` for nested figures) if the
    figure was requested; ``NaN`` / inf become None."""
    if key not in results:
        return
    if isinstance(value, float) and not math.isfinite(value):
        value = None
    target = results[key][sub] if sub else results[key]
    target[str(size)] = None if value is None else float(value)


def evaluate_targets(results: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Each :data:`TARGETS` entry with the measured value and ``met`` (None: not measured)."""
    out = {}
    for key, (n, op, goal) in TARGETS.items():
        value = results.get(key, {}).get(n) if isinstance(results.get(key), dict) else None
        met = None
        if value is not None:
            met = bool(value >= goal) if op == ">=" else bool(value <= goal)
        out[key] = {"n": n, "op": op, "target": goal, "value": value, "met": met}
    return out


def validate_results(results: Mapping[str, Any]) -> None:
    """Check the documented structure of a result (as written by :func:`save_results`).

    Raises:
        ValueError: naming the first key whose structure is wrong.
    """
    if not isinstance(results.get("meta"), dict):
        raise ValueError("result lacks the 'meta' dict")
    if not isinstance(results.get("targets"), dict):
        raise ValueError("result lacks the 'targets' dict")
    for key, value in results.items():
        if key in ("meta", "targets"):
            continue
        if key not in FIGURES:
            raise ValueError(f"unknown figure key {key!r}; valid keys: {', '.join(FIGURES)}")
        fig = FIGURES[key]
        leaves = [value]
        if fig.nested:
            if not isinstance(value, dict) or set(value) != set(fig.nested):
                raise ValueError(f"{key} must be a dict keyed by {fig.nested}, got {value!r}")
            leaves = list(value.values())
        for leaf in leaves:
            if not isinstance(leaf, dict):
                raise ValueError(f"{key} must map sizes to numbers, got {leaf!r}")
            for size, v in leaf.items():
                if not (isinstance(size, str) and size.isdigit()):
                    raise ValueError(f"{key}: size keys must be integer strings, got {size!r}")
                if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v)):
                    raise ValueError(f"{key}[{size}] must be a finite number or null, got {v!r}")


def save_results(results: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Validate and write ``results`` as JSON (indent 2, no NaN); returns the path."""
    validate_results(results)
    p = Path(path)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    return p


def load_results(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a JSON result written by :func:`save_results`."""
    data = json.loads(Path(path).read_text())
    validate_results(data)
    return data


# ---------------------------------------------------------------------------------- table
def _fmt(v: float | None, scale: float) -> str:
    if v is None:
        return "-"
    x = v / scale
    if x == 0:
        return "0"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    if abs(x) >= 100:
        return f"{x:.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    if abs(x) >= 1:
        return f"{x:.2f}"
    return f"{x:.3f}"


def _rows(results: Mapping[str, Any]) -> list[tuple[str, str, str, dict[str, Any]]]:
    """``(block, row name, unit, {size: value})`` of every figure / sub-figure in ``results``."""
    rows = []
    for key, fig in FIGURES.items():
        if key not in results:
            continue
        block = "N" if fig.keyed_by in TABLE_BLOCKS else fig.keyed_by
        unit = fig.table_unit or fig.unit
        if fig.nested:
            for sub in fig.nested:
                rows.append((block, f"{key}.{sub}", unit, results[key].get(sub, {})))
        else:
            rows.append((block, key, unit, results[key]))
    return rows


def _block(rows: list[tuple[str, str, str, dict[str, Any]]], caption: str) -> list[str]:
    """One table block: a caption, a header with one column per size, one line per row."""
    sizes = sorted({int(s) for *_, d in rows for s in d})
    name_w = max([len("figure")] + [len(r[1]) for r in rows])
    unit_w = max([len("unit")] + [len(r[2]) for r in rows])
    head = f"{'figure':<{name_w}}  {'unit':<{unit_w}}" + "".join(f"{s:>11}" for s in sizes)
    lines = ["", caption, head, "-" * len(head)]
    for _, name, unit, d in rows:
        scale = FIGURES[name.split(".")[0]].scale
        cells = "".join(f"{_fmt(d.get(str(s)), scale):>11}" for s in sizes)
        lines.append(f"{name:<{name_w}}  {unit:<{unit_w}}{cells}")
    return lines


def format_table(results: Mapping[str, Any]) -> str:
    """The figures of ``results`` as a text table (one row per figure / sub-figure, one column
    per size; a block per kind of size), preceded by the machine description and followed by
    the targets and notes."""
    rows = _rows(results)
    lines = [describe_machine(results["meta"])] if "meta" in results else []
    blocks = list(dict.fromkeys(r[0] for r in rows))
    for block in blocks:
        caption = (
            "columns: N parallel envs (actor, runner: batch; matmul: matrix side)"
            if block == "N" else f"columns: {block}"
        )  # fmt: skip
        lines += _block([r for r in rows if r[0] == block], caption)
    targets = results.get("targets") or {}
    if targets:
        lines.append("")
        lines.append("targets (issue 10, 2-core CPU):")
        for key, t in targets.items():
            status = {True: "met", False: "MISSED", None: "not measured"}[t["met"]]
            val = "-" if t["value"] is None else f"{t['value']:.3g}"
            lines.append(
                f"  {key} @ N={t['n']}: {val} (target {t['op']} {t['target']:g}) -> {status}"
            )
    notes = results.get("meta", {}).get("notes") or []
    if notes:
        lines.append("")
        lines += [f"note: {n}" for n in notes]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- context
@dataclasses.dataclass
class RunContext:
    """What the figure modules share during one run (built by :func:`guide.bench.suite.run`)."""

    cfg: BenchConfig
    """The harness settings."""
    train_cfg: Any
    """The resolved ``guide.config.rl.TrainConfig`` (env, network, PPO) being measured."""
    device: torch.device
    """Torch device."""
    results: dict[str, Any]
    """Figure dicts being filled (only the requested keys)."""
    notes: list[str]
    """Human-readable notes (skipped figures, fallbacks) copied to ``meta["notes"]``."""
    obs_shapes: dict[str, tuple[int, ...]] | None = None
    """The env's observation shapes (set by the first env built)."""
    reward_groups: tuple[str, ...] = ("sparse", "dense")
    """The env's reward groups."""
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Entries the figure modules add to ``meta`` (e.g. the depth threads actually used)."""

    def timing(self, fn: Callable[[], Any], warmup: int | None = None) -> Timing:
        """:func:`time_call` with this run's repeats / warm-up (or ``warmup``) / device sync."""
        c = self.cfg
        w = c.warmup if warmup is None else warmup
        return time_call(fn, c.repeats, w, c.min_repeat_s, device_sync(self.device))

    def wants(self, family: str) -> bool:
        """True when a requested figure belongs to ``family``."""
        return any(FIGURES[k].family == family for k in self.results)

    def skip(self, keys: tuple[str, ...] | list[str], sizes: Any, reason: str) -> None:
        """Store None for the requested ``keys`` at every size of ``sizes`` (every sub-figure
        of a nested one) and note ``reason`` once."""
        wanted = [k for k in keys if k in self.results]
        if not wanted:
            return
        for key in wanted:
            for size in sizes:
                for sub in FIGURES[key].nested or ("",):
                    put(self.results, key, size, None, sub=sub)
        note = f"{', '.join(wanted)}: {reason}"
        if note not in self.notes:
            self.notes.append(note)


def backend_missing(module: str) -> str | None:
    """None when the optional backend ``module`` (e.g. ``mujoco``, ``onnxruntime``) imports,
    else why not (the figures that need it then read None with this note)."""
    try:
        importlib.import_module(module)
    except ImportError as err:  # absent, or installed without its native library
        return f"{module} does not import ({err})"
    return None
