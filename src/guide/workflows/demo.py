"""The quick-start job: train a small policy on CPU for a bounded time (the preset's staged
recipe), evaluate it on a reduced benchmark suite beside the shipped model and the baselines,
and write a report folder.

``out/`` receives ``run/`` (checkpoints, TensorBoard events, resolved config),
``history.json`` and ``learning_curve.png``, ``results.json`` and ``results.md`` (the paper's
tables for the policy, the shipped model and the oracle, explorer and classical baselines),
per-setting trajectory plots,
an episode GIF, and ``report.md`` tying them together.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from guide.config.eval import EvalConfig
from guide.eval.plots import save_learning_curve
from guide.eval.report import run_benchmark, write_results
from guide.provenance import git_hash
from guide.workflows.evaluate import controller_factory

log = logging.getLogger(__name__)

CURVE_KEYS = (
    "episode/success",
    "episode/progress",
    "anchor/goal_error_m",
    "anchor/spawn_error_m",
    "anchor/vel_error",
    "env/curriculum/terrain_level",
    "env/curriculum/goal_distance_max",
)


SHORT_BUDGET = {
    "dagger.updates_per_iteration": 32,
    "dagger.num_mini_batches": 16,
    "dagger.teacher_hold_radius": 0.0,
    "dagger.teacher_behind": 4.0,
    "network.odometry_velocity": "command",
    "dagger.ema_decay": 0.9,
    "dagger.teacher_escape": 0.55,
    "dagger.collision_weight": 1.0,
    "env.curriculum.terrain": False,
    "env.curriculum.max_init_level": 2,
}
"""What the demo's own run changes in a recipe with a ``dagger`` stage (``DemoConfig.
short_budget``), each measured on its 12 minutes (docs/training.md): four times as many
gradient steps on mini-batches of a quarter the size (8 envs), the field teacher without its
two rules (the position-first approach and the turn commitment: labels a student learns
later), the odometry prior integrating the executed command (the velocity head is barely
trained after one estimator collection), DAgger handing on the average of its weights
over about its last 10 iterations instead of the last ones, the lineage's two collision rules
(the teacher steps away from obstacles nearer than 0.55 m, the steps before a contact weigh
twice), and the terrain rows fixed at the three easiest (difficulty 0, 0.25, 0.5, around the
reduced suite's 0.25 and 0.3) instead of promoted by the teacher's successes."""


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """The quick-start job."""

    out: str = "report"
    """Report folder (created)."""
    minutes: float = 12.0
    """Training wall time [min], over the preset's stages in the proportions of their budgets."""
    preset: str = "cpu"
    """Training preset (``guide.config.rl.TRAIN_PRESETS``)."""
    variant: str = "full"
    """Ablation variant."""
    num_envs: int = 0
    """Parallel training envs; 0 = the preset's."""
    seed: int = 0
    """Training seed (the evaluation uses its own, disjoint layout seeds)."""
    settings: tuple[str, ...] = ("cluttered-easy", "maze-easy")
    """Benchmark settings of the reduced suite."""
    layouts: int = 10
    """Layouts per setting."""
    episodes: int = 50
    """Episodes per setting (50: an SR within about +-13 points)."""
    timeout_s: float = 60.0
    """Episode time limit of the evaluation [s] (the benchmark's 60 s)."""
    baselines: bool = True
    """Also evaluate the oracle, explorer and classical baselines on the same suite."""
    shipped: str = "auto"
    """Also evaluate this shipped checkpoint (``models/``, see ``guide.workflows.accumulate``)
    on the same suite, as the reference of what longer training reaches; ``"auto"`` =
    ``models/<preset>-<variant>.pt`` of this checkout when it exists, ``""`` = none."""
    threads: int = 0
    """torch threads; 0 = torch's default (all cores)."""
    beta_time_fraction: float = 0.5
    """DAgger's teacher share decays over this fraction of the stage's (short) budget: the
    preset's 150 iterations (about 12 of its 75 minutes) are more than a short demo runs."""
    stages: tuple[str, ...] = ()
    """The preset's stages the demo runs (those of them it has; () or none of them: all).
    Leaving out the ``cpu`` preset's ``ppo`` stage (``--stages estimator dagger``) gives its
    share to the others: at 12 minutes that share (3) ends inside the stage's 20-iteration
    critic warm-up and leaves the actor as DAgger left it, but the one demo measured so
    (15 % SR on cluttered-easy) did not beat the default (docs/training.md)."""
    short_budget: bool = True
    """Train with the short-budget settings (``guide.workflows.demo.SHORT_BUDGET``: four
    times the DAgger gradient steps on 8-env mini-batches, the field teacher without its two
    rules, the odometry prior on the executed command, the average of DAgger's last weights,
    the two collision rules, the three easiest terrain rows) when the recipe has a ``dagger``
    stage; off: the preset as it is."""
    set: tuple[str, ...] = ()
    """``KEY=VALUE`` overrides of the training config (``--set dagger.learning_rate=1e-3``),
    applied last (``stages`` among them before the time budget is split over them)."""


def train_config(cfg: DemoConfig, out: Path):
    """The ``TrainConfig`` of the demo's own run: the preset with ``cfg.stages``,
    ``cfg.minutes`` split over them
    (:func:`~guide.workflows.recipe.with_time_budget`) and :data:`SHORT_BUDGET`, writing into
    ``out / "run"``; ``cfg.set`` comes last."""
    from guide.config.base import override, parse_overrides
    from guide.config.rl import get_train_config
    from guide.workflows.recipe import with_time_budget

    tcfg = get_train_config(cfg.preset)
    stages = tuple(s for s in tcfg.stages if s in cfg.stages) or tcfg.stages
    sets = parse_overrides(cfg.set)
    tcfg = with_time_budget(override(tcfg, {"stages": stages, **sets}), cfg.minutes)
    overrides: dict[str, Any] = {
        "variant": cfg.variant,
        "seed": cfg.seed,
        "runner.iterations": max(tcfg.runner.iterations, 100_000),
        "runner.out": str(out),
        "runner.run_name": "run",
        "runner.save_interval": 10,
    }
    if cfg.num_envs:
        overrides["runner.num_envs"] = cfg.num_envs
    if "dagger" in tcfg.stages:
        overrides["dagger.beta_time_fraction"] = cfg.beta_time_fraction
        if cfg.short_budget:
            overrides.update(SHORT_BUDGET)
    return override(tcfg, {**overrides, **sets})


def train(cfg: DemoConfig, out: Path) -> tuple[Path, list[dict[str, float]]]:
    """Train :func:`train_config` for ``cfg.minutes`` in total; returns the final checkpoint
    and the per-iteration statistics of every stage (each row tagged with its ``stage``)."""
    from guide.workflows.recipe import run_recipe

    tcfg = train_config(cfg, out)
    device = torch.device(tcfg.runner.device if torch.cuda.is_available() else "cpu")
    result = run_recipe(tcfg, out / "run", device)
    if result.stopped:
        log.warning("training interrupted: evaluating the policy as it stands (a second "
                    "signal ends the demo)")  # fmt: skip
    history = [{**row, "stage": stage} for stage, rows in result.history.items() for row in rows]
    return Path(result.checkpoint), history


def shipped_checkpoint(cfg: DemoConfig) -> Path | None:
    """The shipped checkpoint the demo compares against (see :attr:`DemoConfig.shipped`)."""
    if not cfg.shipped:
        return None
    if cfg.shipped != "auto":
        path = Path(cfg.shipped)
        if not path.is_file():
            raise FileNotFoundError(f"shipped checkpoint {cfg.shipped!r} does not exist")
        return path
    root = Path(__file__).resolve().parents[3]  # src/guide/workflows/demo.py -> the checkout
    path = root / "models" / f"{cfg.preset}-{cfg.variant}.pt"
    return path if path.is_file() else None


def _curve(history: list[dict[str, float]]) -> dict[str, list[float]]:
    curve: dict[str, list[float]] = {"iteration": [float(i + 1) for i in range(len(history))]}
    for key in CURVE_KEYS:
        if any(key in h for h in history):
            last = float("nan")
            vals = []
            for h in history:
                last = float(h.get(key, last))
                vals.append(last)
            curve[key] = vals
    return curve


def run_demo(cfg: DemoConfig) -> Path:
    """Train, evaluate and write the report; returns the path of ``report.md``."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    log.info("training %s/%s for %.1f min -> %s", cfg.preset, cfg.variant, cfg.minutes, out / "run")
    ckpt, history = train(cfg, out)
    train_s = time.perf_counter() - t0
    curve = _curve(history)
    (out / "history.json").write_text(json.dumps(history, indent=1))
    if len(curve) > 1:
        save_learning_curve(curve, out / "learning_curve.png", "iteration")

    from tqdm import tqdm

    bars: dict[str, Any] = {}

    def progress(name: str, done: int, total: int) -> None:
        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = tqdm(total=total, desc=f"eval {name}", unit="ep")
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()

    ecfg = EvalConfig(
        layouts=cfg.layouts, episodes=cfg.episodes, num_envs=cfg.episodes, timeout_s=cfg.timeout_s
    )
    results: dict[str, dict[str, Any]] = {}
    # (checkpoint, baseline, plot folder, row name; None = the controller's own name)
    rows: list[tuple[str | None, str | None, Path | None, str | None]] = [
        (str(ckpt), None, out / "policy", None)
    ]
    shipped = shipped_checkpoint(cfg)
    if shipped is not None:
        rows.append((str(shipped), None, None, f"GUIDE ({cfg.variant}, shipped {shipped.name})"))
    if cfg.baselines:
        rows += [
            (None, "oracle", out / "oracle", None),
            (None, "explorer", None, None),
            (None, "classical", None, None),
        ]
    t1 = time.perf_counter()
    for checkpoint, baseline, plots, label in rows:
        factory, env_cfg, name = controller_factory(checkpoint, baseline, "cpu")
        name = label or name
        results[name] = run_benchmark(
            factory, env_cfg, cfg.settings, ecfg, "cpu", plots, progress=progress
        )
    eval_s = time.perf_counter() - t1
    meta = {
        "git": git_hash(short=True),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
        "torch": torch.__version__,
        "train_minutes": train_s / 60.0,
        "iterations": len(history),
        "eval_minutes": eval_s / 60.0,
        "checkpoint": str(ckpt),
        "shipped": str(shipped) if shipped is not None else None,
        "demo": dataclasses.asdict(cfg),
    }
    md = write_results(results, out / "results.json", out / "results.md", extra=meta)
    report = out / "report.md"
    report.write_text(_report_text(cfg, meta, history, md, out))
    log.info("report: %s", report)
    return report


def _report_text(
    cfg: DemoConfig, meta: dict[str, Any], history: Sequence[dict[str, float]], md: str, out: Path
) -> str:
    stages = list(dict.fromkeys(h.get("stage", "ppo") for h in history))
    ends = {st: [h for h in history if h.get("stage", "ppo") == st][-1] for st in stages}

    def fmt(h: dict[str, float], key: str) -> str:
        return f"{h[key]:.3f}" if key in h else "n/a"

    lines = [
        "# guide demo report",
        "",
        f"Trained `{cfg.preset}`/`{cfg.variant}` for {meta['train_minutes']:.1f} min "
        f"({meta['iterations']} iterations) on {meta['machine']} (git {meta['git']}, "
        f"torch {meta['torch']}); evaluated on {cfg.episodes} episodes x {len(cfg.settings)} "
        f"settings over {cfg.layouts} layouts each ({meta['eval_minutes']:.1f} min).",
        "",
        "## Learning",
        "",
        "At the end of each stage (rollout statistics of its last iteration):",
        "",
        "| | " + " | ".join(stages) + " |",
        "|---|" + "---|" * len(stages),
    ]
    for key in CURVE_KEYS:
        if any(key in h for h in ends.values()):
            lines.append(f"| {key} | " + " | ".join(fmt(ends[st], key) for st in stages) + " |")
    lines += [
        "",
        "![learning curve](learning_curve.png)",
        "",
        "## Benchmark (reduced suite)",
        "",
    ]
    if meta.get("shipped"):
        lines += [
            f"The shipped row is `{meta['shipped']}`, the best checkpoint of longer, accumulated "
            "training (its record and figures sit beside it; `scripts/accumulate.py`).",
            "",
        ]
    lines += [
        md,
        "",
    ]
    for name in cfg.settings:
        for folder in ("policy", "oracle"):
            if (out / folder / f"{name}_trajectories.png").exists():
                lines.append(f"![{folder} {name}]({folder}/{name}_trajectories.png)")
    gif = (
        [p for p in sorted((out / "policy").glob("*_episode.gif"))]
        if (out / "policy").exists()
        else []
    )
    if gif:
        lines += ["", f"![episode]({gif[0].relative_to(out)})"]
    lines += [
        "",
        f"Checkpoint: `{meta['checkpoint']}`; TensorBoard: `tensorboard --logdir {out / 'run'}`.",
        "",
    ]
    return "\n".join(lines)
