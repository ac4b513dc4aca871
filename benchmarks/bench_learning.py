"""Learning curves: SR and target MTE against training wall time and samples, for any preset.

Not a test. Trains a preset's recipe (``cpu``: estimator -> DAgger -> PPO; ``cpu-ppo``: plain
PPO) stage by stage and, before training and every ``--eval-every`` minutes of training wall
time, evaluates the current policy on fixed benchmark episodes (``--settings``, goal only at
t = 0, deterministic actions, the paper's SR). Evaluation time is not training time. Writes
``<out>/learning_curve.json`` (one row per evaluation) and ``<out>/learning_curve.png``; the
run directory ``<out>/run`` holds TensorBoard logs and the stage checkpoints, and ``--resume``
continues an interrupted benchmark (stages, budgets and the curve). Two or more curves on one
figure: ``--compare a/learning_curve.json b/learning_curve.json --out fig.png``. Examples
(2 CPU cores)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_learning.py --preset cpu --out bl-cpu
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_learning.py --preset cpu-ppo \\
        --stage-minutes ppo=120 --out bl-ppo

Row columns: stage, training minutes and env samples so far (all stages), per setting the SR
[%], CR [%] and the MTE of the target / spawn / velocity anchors [m, m, m/s].
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import torch

from guide.config.base import ConfigError, override, parse_overrides
from guide.config.eval import EvalConfig
from guide.config.rl import get_train_config
from guide.workflows.recipe import STAGE_BUDGETS

log = logging.getLogger("bench_learning")



def evaluate(model, env_cfg, settings, episodes: int, layouts: int, seed: int) -> dict:
    """Per setting: SR, CR and anchor MTE of ``model`` driving itself (deterministic, no
    deployment pass), and ``probe_*``: the MTE of its estimator with the oracle driving the
    same episodes (meaningful before the policy can drive)."""
    from guide.eval.controllers import DrivenEstimator, OracleController, PolicyController
    from guide.eval.runner import evaluate_setting

    model.eval()
    cfg = EvalConfig(
        layouts=layouts, episodes=episodes, num_envs=episodes, seed=seed, deployment_mode=False
    )
    device = next(model.parameters()).device

    def factory(env):
        return PolicyController(model, env.num_envs, device, deterministic=True)

    def probe(env):
        return DrivenEstimator(factory(env), OracleController(env))

    keys = ("sr", "cr", "mte_target_m", "mte_spawn_m", "mte_velocity_mps", "at_s")
    out = {}
    with torch.no_grad():
        for name in settings:
            m, _, _ = evaluate_setting(factory, name, env_cfg, cfg, device)
            out[name] = {k: m[k] for k in keys}
            if getattr(model, "anchor_names", ()):
                m, _, _ = evaluate_setting(probe, name, env_cfg, cfg, device)
                for k in ("mte_target_m", "mte_spawn_m", "mte_velocity_mps"):
                    out[name][f"probe_{k}"] = m[k]
    return out


def _samples(trainer, cfg) -> int:
    """Env samples this trainer has consumed (a PPO stage counts from its start)."""
    if hasattr(trainer, "samples"):
        return int(trainer.samples)
    return int(trainer.iteration) * cfg.ppo.num_steps * cfg.runner.num_envs


def plot(curves: dict[str, list[dict]], settings: list[str], path: Path) -> Path:
    """SR and target MTE per setting against training minutes and samples, one line per curve."""
    from guide.eval.plots import _plt

    plt = _plt()
    rows = [("sr", "SR [%]"), ("mte_target_m", "target MTE [m]"),
            ("probe_mte_target_m", "target MTE, oracle driving [m]")]  # fmt: skip
    fig, axes = plt.subplots(len(rows) * len(settings), 2, figsize=(10, 2.4 * len(rows) * len(settings)),
                             squeeze=False)  # fmt: skip
    for label, curve in curves.items():
        for i, setting in enumerate(settings):
            for j, (key, name) in enumerate(rows):
                ax_row = axes[i * len(rows) + j]
                ys = [r["eval"].get(setting, {}).get(key) for r in curve]
                for ax, xkey, xlabel in ((ax_row[0], "train_min", "training wall time [min]"),
                                         (ax_row[1], "samples", "env samples")):  # fmt: skip
                    xs = [r[xkey] for r in curve]
                    pts = [(x, y) for x, y in zip(xs, ys) if y is not None]
                    if pts:
                        ax.plot(*zip(*pts), marker="o", ms=3, lw=1.2, label=label)
                    ax.set_ylabel(f"{setting}\n{name}", fontsize=8)
                    ax.set_xlabel(xlabel, fontsize=8)
                    ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_LEGACY = {"sr": "eval_sr", "cr": "eval_cr", "mte_target_m": "eval_mte_target_m",
           "mte_spawn_m": "eval_mte_spawn_m", "mte_velocity_mps": "eval_mte_velocity_mps"}  # fmt: skip


def _upgrade(data: dict) -> dict:
    """A curve in this benchmark's format; files of its first version (one plain-PPO stage,
    cluttered-easy only, flat ``eval_*`` keys) are converted."""
    if "settings" in data:
        return data
    rows = [{"stage": "ppo", "train_min": r["train_min"], "samples": r["samples"],
             "eval": {"cluttered-easy": {k: r.get(v) for k, v in _LEGACY.items()}}}
            for r in data["curve"]]  # fmt: skip
    return {**data, "label": data.get("label", f"plain PPO ({data['preset']} preset of that run)"),
            "settings": ["cluttered-easy"], "curve": rows}  # fmt: skip


def compare(paths: list[str], out: Path) -> None:
    """One figure of several benchmark runs (their ``learning_curve.json``)."""
    curves, settings = {}, []
    for p in paths:
        data = _upgrade(json.loads(Path(p).read_text()))
        curves[data.get("label", data["preset"])] = data["curve"]
        settings = settings or data["settings"]
    plot(curves, settings, out)
    print(f"wrote {out}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--label", default=None, help="curve name in plots (default: the preset)")
    p.add_argument("--stage-minutes", default="", help="stage budgets, e.g. dagger=60,ppo=30")
    p.add_argument("--eval-every", type=float, default=10.0, help="evaluate every ... [min]")
    p.add_argument("--settings", default="cluttered-easy,maze-easy")
    p.add_argument("--eval-episodes", type=int, default=64)
    p.add_argument("--eval-layouts", type=int, default=8)
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="bench_learning")
    p.add_argument("--resume", action="store_true", help="continue the benchmark in --out")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="dotted config override, VALUE a Python literal (repeatable)")  # fmt: skip
    p.add_argument("--compare", nargs="+", help="plot these learning_curve.json files together")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = Path(args.out)
    if args.compare:
        compare(args.compare, out)
        return
    torch.set_num_threads(max(1, args.threads))
    from guide.workflows.recipe import stage_trainers

    over = {"seed": args.seed, "runner.progress": False}
    for item in filter(None, args.stage_minutes.split(",")):
        stage, _, minutes = item.partition("=")
        if stage not in STAGE_BUDGETS:
            p.error(f"--stage-minutes: unknown stage {stage!r} (valid: {', '.join(STAGE_BUDGETS)})")
        over[STAGE_BUDGETS[stage]] = float(minutes) * 60.0
    try:
        over.update(parse_overrides(args.set))
    except ConfigError as e:
        p.error(f"--set: {e}")
    cfg = override(get_train_config(args.preset), over)
    settings = [s for s in args.settings.split(",") if s]
    curve_path = out / "learning_curve.json"
    curve: list[dict] = []
    done_min, done_samples = 0.0, 0
    if args.resume and curve_path.is_file():
        prev = json.loads(curve_path.read_text())
        curve = prev["curve"]
        done_min, done_samples = prev.get("finished_min", 0.0), prev.get("finished_samples", 0)
    elif out.exists() and any(out.iterdir()):
        p.error(f"{out} exists and is not empty; --resume continues it, or choose another --out")
    load = os.getloadavg()[0]

    def record(stage: str, trainer) -> None:
        t0 = time.perf_counter()
        ev = evaluate(trainer.model, cfg.env, settings, args.eval_episodes, args.eval_layouts,
                      args.eval_seed)  # fmt: skip
        row = {
            "stage": stage,
            "train_min": done_min + trainer.elapsed_s / 60.0,
            "samples": done_samples + _samples(trainer, cfg),
            "eval": ev,
            "eval_s": time.perf_counter() - t0,
            "load_1min": os.getloadavg()[0],
        }
        curve.append(row)
        def f(v):
            return "-" if v is None else f"{v:.2f}"

        cells = "  ".join(
            f"{s}: SR {m['sr']:.1f} % CR {m['cr']:.0f} % MTE {f(m['mte_target_m'])} m "
            f"(oracle-driven {f(m.get('probe_mte_target_m'))} m)"
            for s, m in ev.items()
        )
        print(f"[{stage}] {row['train_min']:6.1f} min {row['samples'] / 1e6:6.2f} M  {cells}",
              flush=True)  # fmt: skip
        write()

    def write() -> None:
        out.mkdir(parents=True, exist_ok=True)
        payload = {
            "preset": args.preset,
            "label": args.label or args.preset,
            "settings": settings,
            "protocol": {"episodes": args.eval_episodes, "layouts": args.eval_layouts,
                         "seed": args.eval_seed},  # fmt: skip
            "overrides": over,
            "load_1min_at_start": load,
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "finished_min": done_min,
            "finished_samples": done_samples,
            "curve": curve,
        }
        curve_path.write_text(json.dumps(payload, indent=2, default=str))

    stopped = False
    for stage, trainer in stage_trainers(cfg, out / "run", resume=args.resume):
        budget = float(cfg.runner.max_time_s if stage == "ppo" else getattr(cfg, stage).max_time_s)
        if budget <= 0:
            p.error(f"stage {stage} needs a time budget (--stage-minutes {stage}=M)")
        if not curve:
            record(stage, trainer)
        try:
            while trainer.elapsed_s < budget and not stopped:
                trainer.learn(until_s=min(budget, trainer.elapsed_s + args.eval_every * 60.0))
                record(stage, trainer)
                stopped = trainer.stop_requested
        finally:
            trainer.close()
        done_min += trainer.elapsed_s / 60.0
        done_samples += _samples(trainer, cfg)
        write()
        if stopped:
            break
    plot({args.label or args.preset: curve}, settings, out / "learning_curve.png")


if __name__ == "__main__":
    main()
