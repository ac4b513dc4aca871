"""Profile of one whole training iteration: top operators, phase shares and host syncs.

Not a test: builds the preset's runner (``guide.workflows.factory.make_runner``) at a small N
and runs ``Runner.iterate()`` (rollout of ``ppo.num_steps`` steps, GAE, the full PPO update)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/profile_iteration.py --preset paper \
        --num-envs 64 --iterations 1 --out /tmp/profile.json
    .venv/bin/python benchmarks/profile_iteration.py --device cuda --num-envs 2048 --warmup 1

Three views of the iteration, each optional:

- **phases** (every timed iteration): wall time, exclusive of nested phases, of
  ``collect/policy_act`` (``ppo.act``: actor + critic), ``collect/env_step`` (``env.step``),
  ``collect/storage`` (``add_obs`` / ``add``), ``collect/process_env_step`` (the recurrent
  state reset), ``collect/start_rollout`` (depth-cache refresh), ``collect/runner`` (the
  runner's own bookkeeping: anchor errors, statistics), ``gae`` (``compute_returns``: last
  values, reward check, per-group GAE), ``update/storage`` (mini-batch gathers),
  ``update/forward`` (``batch_loss``), ``update/backward`` (``_backward_synced``: backward,
  all-reduce, NaN guard), ``update/step`` (clip + Adam), ``update/stats``, ``update/other``
  (value normaliser, summary), grouped into env step / policy act / storage / GAE / update.
  On CUDA each phase boundary synchronises (so the shares are right; the total is then an
  upper bound of an unprofiled iteration).
- **operators** (``--profile``, default on): ``torch.profiler`` (``record_shapes=False``) over
  the timed iterations; the top ``--top`` operators by self CPU time (and self CUDA time on a
  GPU). ``--trace FILE`` also writes a Chrome trace.
- **host syncs** (``--count-syncs``, default on): one more iteration with ``torch.Tensor``'s
  ``item`` / ``__bool__`` / ``__float__`` / ``__int__`` / ``__index__`` / ``tolist`` / ``cpu`` /
  ``numpy``, ``nonzero`` / ``argwhere`` / ``masked_select`` / ``unique``, boolean-mask
  indexing (``x[mask]``, ``x[mask] = tensor``: a nonzero inside) and host data copied to the
  device (``torch.tensor`` / ``torch.as_tensor`` of Python data with a ``device``,
  ``new_tensor``, ``x[list]``: a blocking copy, i.e. a stream sync, on CUDA; ``.to(device)``
  of a CPU tensor is not seen) wrapped by a counter, each call
  attributed to its phase and to its call site in ``guide``. On a CPU these are cheap; on a GPU
  each one stalls the host until the device has caught up. Calls that ``torch.optim`` makes on
  its CPU step counters (``Adam``'s ``step.item()``, host tensors on CUDA too) are listed apart
  as ``host_only``. On CUDA ``torch.cuda.set_sync_debug_mode("warn")`` also counts the syncs the
  driver actually sees (``cuda_sync_warnings``).

``--out FILE`` writes everything as JSON (``.json``) or as the printed tables (any other
suffix). Per step = collect phases / ``num_steps``; per mini-batch = ``update/*`` phases /
mini-batches; per iteration = the rest (GAE, logging, summaries).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import json
import logging
import os
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import torch

from guide.config.base import override
from guide.config.rl import get_train_config

PHASE_GROUPS = {
    "env step": ("collect/env_step",),
    "policy act": ("collect/policy_act", "collect/start_rollout", "collect/process_env_step"),
    "storage": ("collect/storage", "update/storage"),
    "GAE": ("gae",),
    "update": (
        "update/forward",
        "update/backward",
        "update/step",
        "update/stats",
        "update/other",
    ),  # fmt: skip
    "runner bookkeeping": ("collect/runner",),
}
"""The shares the report gives (every phase belongs to exactly one group)."""

_THIS = os.path.abspath(__file__)
_GUIDE_SRC = os.sep + "guide" + os.sep
_TORCH_DIR = os.path.dirname(torch.__file__) + os.sep


class Phases:
    """Exclusive wall time per named phase (a stack: a nested phase pauses its parent)."""

    def __init__(self, cuda_sync: bool = False, record: bool = False) -> None:
        self.cuda_sync = cuda_sync
        self.record = record
        self.seconds: dict[str, float] = collections.defaultdict(float)
        self.calls: dict[str, int] = collections.defaultdict(int)
        self.stack: list[str] = []
        self._t = time.perf_counter()

    @property
    def current(self) -> str:
        return self.stack[-1] if self.stack else "outside"

    def _tick(self) -> None:
        if self.cuda_sync:
            torch.cuda.synchronize()
        now = time.perf_counter()
        self.seconds[self.current] += now - self._t
        self._t = now

    @contextlib.contextmanager
    def __call__(self, name: str):
        self._tick()
        self.stack.append(name)
        self.calls[name] += 1
        rf = torch.profiler.record_function(f"phase:{name}") if self.record else None
        if rf is not None:
            rf.__enter__()
        try:
            yield
        finally:
            if rf is not None:
                rf.__exit__(None, None, None)
            self._tick()
            self.stack.pop()

    def reset(self) -> None:
        self.seconds.clear()
        self.calls.clear()
        self._t = time.perf_counter()


def instrument(runner: Any, phases: Phases) -> None:
    """Wrap the runner's algorithm, env and storage methods (on the instances) in phases."""

    def wrap(obj: Any, attr: str, name: str) -> None:
        fn = getattr(obj, attr, None)
        if fn is None:
            return

        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            with phases(name):
                return fn(*args, **kwargs)

        setattr(obj, attr, wrapped)

    ppo, st = runner.ppo, runner.storage
    wrap(runner, "collect", "collect/runner")
    wrap(runner.env, "step", "collect/env_step")
    wrap(ppo, "start_rollout", "collect/start_rollout")
    wrap(ppo, "act", "collect/policy_act")
    wrap(ppo, "process_env_step", "collect/process_env_step")
    wrap(st, "add_obs", "collect/storage")
    wrap(st, "add", "collect/storage")
    wrap(ppo, "compute_returns", "gae")
    wrap(ppo, "update", "update/other")
    wrap(ppo, "batch_loss", "update/forward")
    wrap(ppo, "_backward_synced", "update/backward")
    wrap(ppo, "_clip_and_step", "update/step")
    wrap(ppo, "_batch_stats", "update/stats")
    mini_batches = st.mini_batches

    @functools.wraps(mini_batches)
    def timed_batches(*args, **kwargs):
        it = mini_batches(*args, **kwargs)
        while True:
            with phases("update/storage"):
                try:
                    mb = next(it)
                except StopIteration:
                    return
            yield mb

    st.mini_batches = timed_batches


# ------------------------------------------------------------------------------ host syncs


def _site() -> tuple[str, str]:
    """``(guide call site, innermost torch frame or '')`` of the current sync call."""
    f = sys._getframe(2)
    torch_site = ""
    while f is not None:
        fn = f.f_code.co_filename
        if fn == _THIS or fn == __file__:
            f = f.f_back
            continue
        if fn.startswith(_TORCH_DIR):
            if not torch_site:
                rel = fn[len(_TORCH_DIR) :]
                torch_site = f"torch/{rel}:{f.f_lineno}"
            f = f.f_back
            continue
        if _GUIDE_SRC in fn:
            rel = fn[fn.rindex(_GUIDE_SRC) + 1 :]
            return f"{rel}:{f.f_lineno} ({f.f_code.co_name})", torch_site
        f = f.f_back
    return "?", torch_site


def _has_bool_mask(index: Any) -> bool:
    items = index if isinstance(index, tuple) else (index,)
    return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool and i.dim() > 0 for i in items)


def _getitem_sync(self_: Any, index: Any) -> str | None:
    """The kind of sync an index implies: a boolean mask (a nonzero) or a Python list (an index
    tensor copied to the device)."""
    if _has_bool_mask(index):
        return "x[mask]"
    items = index if isinstance(index, tuple) else (index,)
    if any(isinstance(i, list) for i in items):
        return "h2d x[list]"
    return None


class SyncCounter:
    """Counts host-sync calls while installed, by (phase, kind, call site)."""

    METHODS = ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__",
               "__index__", "nonzero", "masked_select", "unique")  # fmt: skip
    FUNCTIONS = ("nonzero", "argwhere", "masked_select", "unique")

    def __init__(self, phases: Phases) -> None:
        self.phases = phases
        self.counts: collections.Counter = collections.Counter()
        self._saved: list[tuple[Any, str, Any]] = []
        self._local = threading.local()

    def _count(self, kind: str) -> None:
        site, torch_site = _site()
        if site == "?" and not torch_site:
            return  # not from the iteration (this script, the interpreter)
        self.counts[(self.phases.current, kind, site, torch_site)] += 1

    def _wrap(self, fn: Any, kind: str, when=None):
        counter = self

        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            local = counter._local
            if getattr(local, "busy", False):
                return fn(*args, **kwargs)
            hit = True if when is None else when(*args, **kwargs)
            if hit:
                counter._count(hit if isinstance(hit, str) else kind)
            local.busy = True
            try:
                return fn(*args, **kwargs)
            finally:
                local.busy = False

        return wrapped

    def install(self) -> None:
        T = torch.Tensor
        for name in self.METHODS:
            self._patch(T, name, self._wrap(getattr(T, name), name))
        for name in self.FUNCTIONS:
            self._patch(torch, name, self._wrap(getattr(torch, name), f"torch.{name}"))
        self._patch(
            torch,
            "where",
            self._wrap(torch.where, "torch.where(cond)", lambda *a, **k: len(a) == 1),
        )
        self._patch(T, "__getitem__", self._wrap(T.__getitem__, "x[mask]", _getitem_sync))

        def setitem_syncs(self_, index, value):  # a scalar value takes masked_fill_ (no sync)
            tensor_value = isinstance(value, torch.Tensor) and value.dim() > 0
            return tensor_value and _has_bool_mask(index)

        self._patch(T, "__setitem__", self._wrap(T.__setitem__, "x[mask] = t", setitem_syncs))

        # host data copied to the device: a blocking copy (stream sync) on CUDA
        def h2d(data, *args, **kwargs):
            return not isinstance(data, torch.Tensor) and kwargs.get("device") is not None

        for name in ("tensor", "as_tensor"):
            self._patch(torch, name, self._wrap(getattr(torch, name), f"h2d torch.{name}", h2d))
        self._patch(T, "new_tensor", self._wrap(
            T.new_tensor, "h2d new_tensor", lambda self_, data, *a, **k: not isinstance(
                data, torch.Tensor)
        ))  # fmt: skip

    def _patch(self, owner: Any, name: str, new: Any) -> None:
        self._saved.append((owner, name, owner.__dict__.get(name, None)))
        setattr(owner, name, new)

    def uninstall(self) -> None:
        for owner, name, old in reversed(self._saved):
            if old is None:
                delattr(owner, name)
            else:
                setattr(owner, name, old)
        self._saved.clear()

    @contextlib.contextmanager
    def active(self):
        self.install()
        try:
            yield self
        finally:
            self.uninstall()


def host_only(torch_site: str) -> bool:
    """Syncs of ``torch.optim`` on its step counters (CPU tensors, also on CUDA)."""
    return torch_site.startswith("torch/optim/")


def per_unit(phase: str) -> str:
    if phase.startswith("collect/") and phase not in ("collect/start_rollout", "collect/runner"):
        return "step"
    if phase in ("update/forward", "update/backward", "update/step", "update/stats",
                 "update/storage"):  # fmt: skip
        return "mini-batch"
    return "iteration"


def summarise_syncs(counter: SyncCounter, num_steps: int, batches: int) -> dict[str, Any]:
    """Counts per phase, per unit (step / mini-batch / iteration) and per call site."""
    by_phase: dict[str, int] = collections.Counter()
    sites: dict[tuple[str, str, str, str], int] = collections.Counter()
    host = 0
    for (phase, kind, site, torch_site), n in counter.counts.items():
        if host_only(torch_site):
            host += n
            continue
        by_phase[phase] += n
        sites[(phase, kind, site, torch_site)] += n
    units = {"step": 0, "mini-batch": 0, "iteration": 0}
    for phase, n in by_phase.items():
        units[per_unit(phase)] += n
    total = sum(by_phase.values())
    rows = [
        {"phase": p, "kind": k, "site": s, "torch": t, "count": n,
         "per": per_unit(p),
         "per_unit": n / (num_steps if per_unit(p) == "step" else
                          batches if per_unit(p) == "mini-batch" else 1)}
        for (p, k, s, t), n in sorted(sites.items(), key=lambda kv: -kv[1])
    ]  # fmt: skip
    return {
        "total_per_iteration": total,
        "per_step": units["step"] / num_steps,
        "per_mini_batch": units["mini-batch"] / max(batches, 1),
        "per_iteration_other": units["iteration"],
        "by_phase": dict(sorted(by_phase.items())),
        "host_only_optimizer": host,
        "sites": rows,
    }


# ------------------------------------------------------------------------------ report


def phase_report(phases: Phases, iterations: int) -> dict[str, Any]:
    sec = {k: v / iterations for k, v in phases.seconds.items() if k != "outside"}
    total = sum(sec.values())
    groups = {g: sum(sec.get(p, 0.0) for p in ps) for g, ps in PHASE_GROUPS.items()}
    known = {p for ps in PHASE_GROUPS.values() for p in ps}
    other = sum(v for k, v in sec.items() if k not in known)
    if other:
        groups["other"] = other
    return {
        "iteration_s": total,
        "phases_s": dict(sorted(sec.items())),
        "phase_calls": {k: v // iterations for k, v in sorted(phases.calls.items())},
        "groups_s": groups,
        "groups_share": {g: v / total if total else 0.0 for g, v in groups.items()},
    }


def top_ops(prof: Any, top: int, cuda: bool) -> list[dict[str, Any]]:
    events = [e for e in prof.key_averages() if not e.key.startswith("phase:")]
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    events.sort(key=lambda e: -e.self_cpu_time_total)
    rows = []
    for e in events[:top]:
        row = {
            "op": e.key,
            "self_cpu_ms": e.self_cpu_time_total / 1e3,
            "self_cpu_share": e.self_cpu_time_total / total,
            "calls": e.count,
        }
        if cuda:
            row["self_cuda_ms"] = getattr(e, "self_device_time_total", 0.0) / 1e3
        rows.append(row)
    return rows


def format_report(res: dict[str, Any]) -> str:
    m = res["meta"]
    out = [
        f"preset {m['preset']}, N = {m['num_envs']}, device {m['device']}, depth "
        f"{m['depth_backend']}, T = {m['num_steps']}, {m['num_epochs']} epochs x "
        f"{m['num_mini_batches']} mini-batches, torch {m['torch']} ({m['threads']} threads)",
    ]
    if "phases" in res:
        p = res["phases"]
        out += ["", f"iteration {p['iteration_s']:.2f} s (phases, exclusive wall time)",
                f"{'group':<22}{'s':>9}{'share':>8}"]  # fmt: skip
        for g, s in p["groups_s"].items():
            out.append(f"{g:<22}{s:9.3f}{p['groups_share'][g]:8.1%}")
        out += ["", f"{'phase':<28}{'s':>9}{'calls':>7}"]
        for k, s in p["phases_s"].items():
            out.append(f"{k:<28}{s:9.3f}{p['phase_calls'].get(k, 0):7d}")
    if "top_ops" in res:
        out += ["", f"{'operator (top by self CPU time)':<58}{'ms':>10}{'share':>8}{'calls':>8}"]
        for r in res["top_ops"]:
            extra = f"{r['self_cuda_ms']:10.1f}" if "self_cuda_ms" in r else ""
            out.append(f"{r['op'][:57]:<58}{r['self_cpu_ms']:10.1f}{r['self_cpu_share']:8.1%}"
                       f"{r['calls']:8d}{extra}")  # fmt: skip
    if "syncs" in res:
        s = res["syncs"]
        out += [
            "",
            f"host syncs per iteration: {s['total_per_iteration']} = {s['per_step']:.2f} per "
            f"step x {m['num_steps']} + {s['per_mini_batch']:.2f} per mini-batch x "
            f"{m['mini_batches']} + {s['per_iteration_other']} once "
            f"(+ {s['host_only_optimizer']} torch.optim step-counter reads, host tensors)",
            f"{'per':<11}{'n/unit':>7}  {'kind':<20}site",
        ]
        for r in s["sites"]:
            t = f"  [{r['torch']}]" if r["torch"] else ""
            out.append(f"{r['per']:<11}{r['per_unit']:7.2f}  {r['kind']:<20}{r['site']}{t}")
        if "cuda_sync_warnings" in s:
            out.append(f"CUDA sync-debug warnings: {s['cuda_sync_warnings']}")
    return "\n".join(out)


# ------------------------------------------------------------------------------ main


def build(args: argparse.Namespace) -> Any:
    from guide.workflows.factory import make_runner

    cfg = override(
        get_train_config(args.preset),
        {"runner.num_envs": args.num_envs, "runner.device": args.device,
         "runner.progress": False, "runner.tensorboard": False},
    )  # fmt: skip
    if args.depth_backend:
        cfg = override(cfg, {"env.depth_backend": args.depth_backend})
    if args.epochs:
        cfg = override(cfg, {"ppo.num_epochs": args.epochs})
    return cfg, make_runner(cfg)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", default="paper", help="training preset (default: paper)")
    p.add_argument("--num-envs", type=int, default=64, help="parallel envs (default: 64)")
    p.add_argument("--iterations", type=int, default=1, help="timed (and profiled) iterations")
    p.add_argument("--warmup", type=int, default=0, help="untimed iterations first")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument(
        "--depth-backend",
        default="",
        help="override env.depth_backend (auto, torch, extrusion, warp)",
    )
    p.add_argument("--epochs", type=int, default=0, help="PPO epochs (0: the preset's)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    p.add_argument("--top", type=int, default=25, help="operators listed (default: 25)")
    p.add_argument(
        "--no-profile",
        dest="profile",
        action="store_false",
        help="no torch.profiler (phase timers only)",
    )
    p.add_argument(
        "--no-count-syncs",
        dest="count_syncs",
        action="store_false",
        help="skip the sync-counting iteration",
    )
    p.add_argument(
        "--count-only",
        action="store_true",
        help="only the sync-counting iteration (no timed iterations)",
    )
    p.add_argument("--trace", help="write a Chrome trace of the profiled iterations here")
    p.add_argument("--out", help="write the report: .json = JSON, else the printed tables")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)
    cuda = torch.device(args.device).type == "cuda"
    t0 = time.perf_counter()
    cfg, runner = build(args)
    build_s = time.perf_counter() - t0
    c = cfg.ppo
    from guide.provenance import git_hash

    res: dict[str, Any] = {"meta": {
        "preset": args.preset, "num_envs": args.num_envs, "device": args.device,
        "depth_backend": type(getattr(runner.env, "renderer", None)).__name__ + " ("
        + str(getattr(getattr(runner.env, "renderer", None), "backend", "?")) + ")",
        "num_steps": c.num_steps, "num_epochs": c.num_epochs,
        "num_mini_batches": c.num_mini_batches, "mini_batches": c.num_epochs * c.num_mini_batches,
        "torch": torch.__version__, "threads": torch.get_num_threads(),
        "build_s": build_s, "git": git_hash(), "load_average": os.getloadavg(),
        "cuda_device": torch.cuda.get_device_name() if cuda else None,
    }}  # fmt: skip
    for _ in range(args.warmup):
        runner.iterate()
    phases = Phases(cuda_sync=cuda, record=args.profile)
    instrument(runner, phases)
    if not args.count_only and args.iterations > 0:
        prof = None
        if args.profile:
            acts = [torch.profiler.ProfilerActivity.CPU]
            if cuda:
                acts.append(torch.profiler.ProfilerActivity.CUDA)
            prof = torch.profiler.profile(activities=acts, record_shapes=False)
            prof.__enter__()
        phases.reset()
        wall = []
        for _ in range(args.iterations):
            t = time.perf_counter()
            runner.iterate()
            if cuda:
                torch.cuda.synchronize()
            wall.append(time.perf_counter() - t)
        if prof is not None:
            prof.__exit__(None, None, None)
            res["top_ops"] = top_ops(prof, args.top, cuda)
            if args.trace:
                prof.export_chrome_trace(args.trace)
        res["phases"] = phase_report(phases, args.iterations)
        res["phases"]["wall_s"] = wall
    if args.count_syncs or args.count_only:
        phases.cuda_sync = False
        phases.record = False
        counter = SyncCounter(phases)
        cuda_warn = None
        with contextlib.ExitStack() as stack:
            if cuda:
                caught = stack.enter_context(warnings.catch_warnings(record=True))
                warnings.simplefilter("always")
                torch.cuda.set_sync_debug_mode("warn")
            stack.enter_context(counter.active())
            runner.iterate()
        if cuda:
            torch.cuda.set_sync_debug_mode("default")
            cuda_warn = sum(1 for w in caught if "synchroniz" in str(w.message))
        res["syncs"] = summarise_syncs(counter, c.num_steps, c.num_epochs * c.num_mini_batches)
        if cuda_warn is not None:
            res["syncs"]["cuda_sync_warnings"] = cuda_warn
    text = format_report(res)
    print(text)
    if args.out:
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".json":
            path.write_text(json.dumps(res, indent=2, default=str))
        else:
            path.write_text(text + "\n")
    return res


if __name__ == "__main__":
    main()
