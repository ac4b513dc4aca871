"""Training accumulates: resume from the shipped checkpoint, train, evaluate, ship only if better.

``models/`` holds, per ``<preset>-<variant>``:

- ``<name>.pt``: the shipped checkpoint (:func:`guide.rl.checkpoint.ship_checkpoint`, float16
  weights; ``guide eval --checkpoint`` and ``guide export`` read it);
- ``<name>.json``: its record. This holds the evaluation protocol and the metrics per setting,
  and the score (:meth:`Protocol.score`: the mean SR over the protocol's settings, less the
  collision rate above the benchmark's 15 % and, with :attr:`Protocol.physics_gap`, the SR
  lost through MuJoCo beyond that gap). It also holds the lineage
  (every run that improved it: iterations, samples, minutes, git hash, score, seed and, for a
  round trained here, its config overrides) and the accumulated training curve;
- ``<name>-curve.png``, ``<name>-eval.md`` and ``<name>-<setting>_trajectories.png``: its
  figures.

:func:`accumulate` runs one round:
1. Resume from ``<name>.pt`` when it exists (weights, value normaliser and iteration; fresh
   Adam and envs, their curricula over the whole range: :func:`continuing_overrides`), or
   start from scratch.
2. Train for a wall-time budget.
3. Ship the result to a candidate file and evaluate *that file* (so the record describes the
   float16 weights that ship) under the protocol.
4. Evaluate the previous checkpoint too, under the same protocol, unless its record already
   holds that protocol.
5. Replace ``<name>.pt`` only when the candidate scores higher; with a ``confirm`` protocol
   (episodes the rounds were not selected on), when it scores higher than the shipped
   checkpoint under that one, both evaluated on it.

A lineage that started from scratch in another models folder (``--models models/lineage-2``)
replaces the shipped one through :func:`promote` once its record scores higher under the same
protocol; until then the two accumulate side by side. :func:`rescore` moves a record to
another protocol without training. With ``commit``, the new files are
committed with git. ``scripts/accumulate.py`` is the command line; a GPU session runs
``python scripts/accumulate.py --preset paper --device cuda --minutes 50 --commit``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from guide.provenance import git

log = logging.getLogger(__name__)

CURVE_KEYS = (
    "episode/success",
    "episode/final_distance",
    "anchor/goal_error_m",
    "anchor/spawn_error_m",
    "anchor/vel_error",
    "perf/samples_per_s",
)
"""Training statistics kept in the accumulated curve (per logged iteration)."""


@dataclasses.dataclass(frozen=True)
class Protocol:
    """How a candidate is scored: the benchmark settings and episode counts (``guide.eval``).

    The default covers the four settings the benchmark's targets name, 200 episodes over 20
    layouts each (until 2026-12-22: the two easy settings, 100 episodes over 10 layouts; that
    ranked two models that the full benchmark finds alike or the other way round)."""

    settings: tuple[str, ...] = ("cluttered-easy", "cluttered-hard", "maze-easy", "maze-hard")
    episodes: int = 200
    layouts: int = 20
    seed: int = 0
    timeout_s: float = 60.0
    """Episode time limit [s] (the benchmark's 60 s; shorter only for tests)."""
    cr_limit: float | None = 15.0
    """Collision rate [%] above which every point of a setting's CR costs its SR a point (the
    benchmark's CR target); None: the score is the mean SR alone (records before 2026-12-24)."""
    physics_gap: float | None = None
    """SR points [%] that a ``physics_settings`` setting may lose through MuJoCo against the
    surrogate on the same episodes (the benchmark's 10); every point beyond costs the score a
    point, spread over the settings as a CR excess is. None: nothing runs through MuJoCo
    (as in records before the check)."""
    physics_settings: tuple[str, ...] = ("cluttered-easy", "maze-easy")
    """The settings played through MuJoCo as well (the benchmark's physics check)."""
    physics_episodes: int = 200
    """... episodes each, over ``layouts`` layouts of ``seed`` (the surrogate's of the same
    episodes are the protocol's own where the counts agree, else evaluated beside them)."""

    #: Scoring-only fields: two protocols that differ only in them play the same episodes.
    _SCORING = ("cr_limit", "physics_gap")

    def as_dict(self) -> dict[str, Any]:
        d = {**dataclasses.asdict(self), "settings": list(self.settings)}
        d["physics_settings"] = list(self.physics_settings)
        if self.timeout_s == Protocol.timeout_s:  # records written before the field match
            del d["timeout_s"]
        if self.cr_limit is None:
            del d["cr_limit"]
        if self.physics_gap is None:
            for k in ("physics_gap", "physics_settings", "physics_episodes"):
                del d[k]
        return d

    def physics_keys(self, setting: str) -> tuple[str, str]:
        """The metrics keys of ``setting`` through MuJoCo and of the surrogate on the same
        episodes: ``<setting>@mujoco`` and the setting's own or ``<setting>@surrogate``."""
        same = self.physics_episodes == self.episodes and setting in self.settings
        return f"{setting}@mujoco", setting if same else f"{setting}@surrogate"

    def physics_losses(self, metrics: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
        """SR points [%] each physics setting loses through MuJoCo (empty without physics)."""
        if self.physics_gap is None:
            return {}
        out = {}
        for s in self.physics_settings:
            mujoco, surrogate = self.physics_keys(s)
            out[s] = float(metrics[surrogate]["sr"]) - float(metrics[mujoco]["sr"])
        return out

    def score(self, metrics: Mapping[str, Mapping[str, Any]]) -> float:
        """The mean over ``metrics``' settings (keys without ``@``) of SR [%] less the CR above
        ``cr_limit``, less the physics losses above ``physics_gap`` over as many settings."""
        def one(m: Mapping[str, Any]) -> float:
            excess = 0.0 if self.cr_limit is None else max(0.0, m["cr"] - self.cr_limit)
            return m["sr"] - excess

        own = [one(m) for k, m in metrics.items() if "@" not in k]
        gap = self.physics_gap or 0.0
        beyond = sum(max(0.0, loss - gap) for loss in self.physics_losses(metrics).values())
        return float((sum(own) - beyond) / max(len(own), 1))

    def same_episodes(self, record_protocol: Mapping[str, Any] | None) -> bool:
        """Whether a record scored under ``record_protocol`` ran these very episodes (its
        metrics then score under this protocol without evaluating again)."""
        if record_protocol is None:
            return False
        mine = {k: v for k, v in self.as_dict().items() if k not in self._SCORING}
        return mine == {k: v for k, v in record_protocol.items() if k not in self._SCORING}


SHIPPING_PROTOCOL = Protocol(physics_gap=5.0)
"""The protocol rounds ship under (``scripts/accumulate.py``'s defaults, since 2026-12-24): the
four settings and, through MuJoCo, the two easy ones, with half the benchmark's 10 points of
gap allowed: a gap measured on 200 episodes per backend carries about 3 points of standard
deviation (binomial, at SR 85-95 %), so a model measured at 10 would pass on other episodes
about half the time, one at 5 about 19 times in 20 (``docs/training.md``, *Through physics*)."""


@dataclasses.dataclass
class RoundResult:
    """What one :func:`accumulate` round did."""

    shipped: bool
    """True when the candidate replaced (or became) ``<name>.pt``."""
    score: float
    """The candidate's :meth:`Protocol.score`."""
    previous: float | None
    """The shipped checkpoint's score before this round (None: there was none)."""
    metrics: dict[str, dict[str, Any]]
    """The candidate's metrics per setting."""
    files: list[Path]
    """Files written under ``models/`` (empty when nothing shipped)."""
    run_dir: Path | None
    """The training run's directory (None with a given candidate)."""
    confirmed: dict[str, Any] | None = None
    """With a ``confirm`` protocol: both checkpoints' scores under it (``score``,
    ``replaced_score``), the one that decided."""


def _evaluate(
    path: Path,
    protocol: Protocol,
    device: str,
    plots: Path | None = None,
    known: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict:
    """``path``'s metrics under ``protocol`` (the physics check's included), those of
    ``known`` (the same checkpoint on the same episodes) taken as they are."""
    from guide.config.eval import EvalConfig
    from guide.eval.report import run_benchmark
    from guide.workflows.evaluate import controller_factory

    cfg = EvalConfig(
        layouts=protocol.layouts,
        episodes=protocol.episodes,
        num_envs=min(protocol.episodes, 128),
        seed=protocol.seed,
        deployment_mode=False,
        timeout_s=protocol.timeout_s,
    )
    factory, env_cfg, _ = controller_factory(str(path), None, device, True, protocol.seed)
    metrics = {k: dict(v) for k, v in (known or {}).items()}
    with torch.no_grad():
        todo = [s for s in protocol.settings if s not in metrics]
        metrics.update(run_benchmark(factory, env_cfg, todo, cfg, device, plots, samples=6))
        if protocol.physics_gap is not None:
            n = protocol.physics_episodes
            cfg = dataclasses.replace(cfg, episodes=n, num_envs=min(n, 128))
            keys = {s: protocol.physics_keys(s) for s in protocol.physics_settings}
            # (mujoco key, surrogate key) per setting: each backend plays what is missing
            for i, backend in enumerate(("mujoco", "surrogate")):
                todo = [s for s, k in keys.items() if k[i] not in metrics]
                done = run_benchmark(factory, env_cfg, todo, cfg, device, backend=backend)
                metrics.update({keys[s][i]: m for s, m in done.items()})
    return metrics


def _score_text(score: float | None) -> str:
    return "none" if score is None else f"{score:.2f}"


def _curve_points(
    history: Sequence[Mapping[str, float]], samples_per_it: int, base_samples: int, every: int
) -> list[dict[str, float]]:
    points = []
    for i, h in enumerate(history):
        if i % every and i != len(history) - 1:
            continue
        p = {"samples": float(base_samples + int(h.get("iteration", i + 1)) * samples_per_it)}
        p.update({k: float(h[k]) for k in CURVE_KEYS if k in h})
        points.append(p)
    return points


def _save_curve(curve: Sequence[Mapping[str, float]], path: Path) -> Path | None:
    from guide.eval.plots import save_learning_curve

    keys = [k for k in CURVE_KEYS if any(k in p for p in curve)]
    if len(curve) < 2 or not keys:
        return None
    hist = {"samples": [p["samples"] for p in curve]}
    for k in keys:
        hist[k] = [p.get(k, float("nan")) for p in curve]
    return save_learning_curve(hist, path, "samples")


def _train_ppo(cfg, shipped_pt: Path, device: str) -> tuple[Path, list[dict], Path]:
    """A PPO-only round: resume the shipped checkpoint (weights, value normaliser, iteration;
    fresh Adam and envs) or start from scratch."""
    from guide.rl.checkpoint import load_checkpoint
    from guide.workflows.factory import default_run_dir, make_runner

    runner = make_runner(cfg, default_run_dir(cfg))
    if shipped_pt.is_file():
        log.info("resuming from the shipped %s", shipped_pt)
        runner.load(load_checkpoint(shipped_pt, device), strict_config=False)
    else:
        log.info("no %s yet: training from scratch", shipped_pt)
    start_iteration = runner.iteration
    runner.learn()
    runner.close()
    if runner.stop_requested:
        raise RoundInterrupted(runner.run_dir)
    history = [h for h in runner.history if h.get("iteration", 0) > start_iteration]
    if runner.last_checkpoint is None:
        raise RuntimeError(f"the training run {runner.run_dir} wrote no checkpoint")
    return runner.last_checkpoint, history, runner.run_dir


def _train_stages(
    cfg, shipped_pt: Path, device: str, minutes: float, stages: Sequence[str] | None
) -> tuple[Path, list[dict], Path]:
    """A staged round: from the shipped weights, the preset's stages after ``estimator`` (the
    estimator is trained already) unless ``stages`` names them; from scratch, all of them.
    ``minutes`` is split over the stages (:func:`guide.workflows.recipe.with_time_budget`)."""
    from guide.rl.checkpoint import load_checkpoint
    from guide.workflows.factory import default_run_dir
    from guide.workflows.recipe import run_recipe, with_time_budget

    init = None
    if shipped_pt.is_file():
        log.info("continuing the shipped %s", shipped_pt)
        init = load_checkpoint(shipped_pt, device)["model"]
        stages = stages or tuple(s for s in cfg.stages if s != "estimator") or cfg.stages
    cfg = with_time_budget(dataclasses.replace(cfg, stages=tuple(stages or cfg.stages)), minutes)
    run_dir = default_run_dir(cfg)
    result = run_recipe(cfg, run_dir, device, init_weights=init)
    if result.stopped:
        raise RoundInterrupted(run_dir)
    if result.checkpoint is None:
        raise RuntimeError(f"the training run {run_dir} wrote no checkpoint")
    history = [{**h, "stage": st} for st, rows in result.history.items() for h in rows]
    return Path(result.checkpoint), history, run_dir


class RoundInterrupted(KeyboardInterrupt):
    """A signal stopped a round's training: nothing is scored or shipped. The run directory
    holds the stage's last atomic checkpoint (``guide train --resume`` continues it, then
    ``--candidate`` scores it)."""

    def __init__(self, run_dir: Path) -> None:
        super().__init__(f"interrupted; nothing scored or shipped; the run is in {run_dir}")
        self.run_dir = run_dir


@dataclasses.dataclass
class _Round:
    """What a round's training produced (:func:`_train_round`)."""

    checkpoint: Path
    history: list[dict[str, float]]
    run_dir: Path
    samples: int | None
    """Samples of a staged run (None: a PPO run, counted from its iterations)."""
    overrides: dict[str, Any]
    """The round's config overrides as it ran (:func:`continuing_overrides` included)."""


def continuing_overrides(cfg) -> dict[str, Any]:
    """Curricula of a round that continues a shipped model: over their whole range.

    The env's curricula are not part of a checkpoint's weights, so without these a round
    restarts them at the preset's first goal range and rows, which a 14-minute CPU round of a
    model that has passed them does not get back out of (measured in ``docs/training.md``,
    "Rounds restarted the curricula"). Overrides given to the round take precedence."""
    cur = cfg.env.curriculum
    return {
        "env.curriculum.goal_distance_init": (cur.goal_distance_init[0], cur.goal_distance_max),
        "env.curriculum.max_init_level": cur.terrain_levels - 1,
    }


def _train_round(
    preset: str,
    variant: str,
    name: str,
    shipped_pt: Path,
    minutes: float,
    device: str,
    out: str | os.PathLike,
    overrides: Mapping[str, Any] | None,
    seed: int,
    progress: bool,
    stages: Sequence[str] | None,
) -> _Round:
    """Train one round of ``preset`` for ``minutes``, from ``shipped_pt`` when it exists (then
    with :func:`continuing_overrides` under ``overrides``)."""
    from guide.config.base import override
    from guide.config.rl import get_train_config
    from guide.workflows.factory import set_torch_threads
    from guide.workflows.recipe import run_totals, with_time_budget

    cfg = get_train_config(preset)
    over: dict[str, Any] = {
        "variant": variant,
        "seed": seed,
        "runner.device": device,
        "runner.iterations": 10**9,
        "runner.progress": progress,
        "runner.run_name": f"{name}-accumulate-{_dt.datetime.now(_dt.timezone.utc):%Y%m%d-%H%M%S}",
        "runner.out": str(out),
    }
    if tuple(cfg.stages) == ("ppo",):
        cfg = with_time_budget(cfg, minutes)  # staged rounds split it in _train_stages
    overrides = dict(overrides or {})
    if shipped_pt.is_file():
        overrides = {**continuing_overrides(override(cfg, overrides)), **overrides}
    cfg = override(cfg, {**over, **overrides})
    set_torch_threads(cfg)
    if tuple(cfg.stages) == ("ppo",):
        return _Round(*_train_ppo(cfg, shipped_pt, device), samples=None, overrides=overrides)
    checkpoint, history, run_dir = _train_stages(cfg, shipped_pt, device, minutes, stages)
    return _Round(checkpoint, history, run_dir, run_totals(run_dir)[0], overrides)


def _previous_score(
    shipped_pt: Path, record: Mapping[str, Any], protocol: Protocol, device: str
) -> float | None:
    """The shipped checkpoint's score under ``protocol``: from its record when that holds the
    same protocol (or the metrics of the same episodes), else evaluated; None when nothing is
    shipped."""
    if not shipped_pt.is_file():
        return None
    if record.get("protocol") == protocol.as_dict() and "score" in record:
        return float(record["score"])
    return protocol.score(_shipped_metrics(shipped_pt, record, protocol, device))


def _shipped_metrics(
    shipped_pt: Path,
    record: Mapping[str, Any],
    protocol: Protocol,
    device: str,
    plots: Path | None = None,
) -> dict:
    """The shipped checkpoint's metrics under ``protocol``'s episodes: its record's when they
    are of the same episodes, else evaluated (``plots``: where the evaluation draws)."""
    if protocol.same_episodes(record.get("protocol")) and record.get("metrics"):
        return dict(record["metrics"])
    plain = dataclasses.replace(protocol, physics_gap=None)
    if protocol.physics_gap is not None and plain.same_episodes(record.get("protocol")):
        # the record played these episodes on the surrogate: only the physics check is new
        return _evaluate(shipped_pt, protocol, device, known=record.get("metrics"))
    return _evaluate(shipped_pt, protocol, device, plots)


def _lineage_entry(
    cand: Mapping[str, Any],
    candidate: Path,
    base_samples: int,
    base_iteration: int,
    trained: _Round | None,
    minutes: float,
    device: str,
    score: float,
    seed: int,
) -> dict[str, Any]:
    """The lineage row of a candidate that ships: what trained it and what it scored."""
    from guide.workflows.recipe import run_totals

    ccfg = cand["config"]
    samples, run_minutes = (trained.samples if trained else None), None
    if samples is None and tuple(ccfg.get("stages", ["ppo"])) != ("ppo",):
        # a finished staged run: count its stages up to the candidate's
        samples, run_minutes = run_totals(candidate.parent, cand.get("stage", "ppo"))
    if samples is None:  # plain PPO resumed from the shipped iteration
        its = int(cand["iteration"]) - base_iteration
        samples = max(its, 0) * _samples_per_iteration(cand)
    return {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "git": cand.get("git_hash", ""),
        "run_dir": str(trained.run_dir) if trained else str(candidate),
        "iteration": int(cand["iteration"]),
        "samples_total": base_samples + samples,
        "stages": list(ccfg.get("stages", ["ppo"])),
        "minutes": minutes if trained and trained.history else run_minutes,
        "device": device,
        "score": score,
        "seed": int(ccfg.get("seed", seed)),
        **({"overrides": trained.overrides} if trained else {}),
    }


def _samples_per_iteration(cand: Mapping[str, Any]) -> int:
    return (
        int(cand["config"]["ppo"]["num_steps"])
        * int(cand["meta"].get("num_envs", 1))
        * int(cand["meta"].get("world_size", 1))
    )


def _write_figures(models: Path, name: str, record: Mapping[str, Any], plots: Path) -> list[Path]:
    """``<name>-curve.png``, ``<name>-eval.md`` (the record's metrics under its protocol) and
    the trajectory plots; the files written."""
    from guide.eval.report import write_results

    files = []
    curve_png = _save_curve(record.get("curve", []), models / f"{name}-curve.png")
    if curve_png:
        files.append(curve_png)
    eval_md = models / f"{name}-eval.md"
    write_results(
        {f"GUIDE ({name})": record["metrics"]}, None, eval_md,
        extra={"protocol": record["protocol"]},
    )  # fmt: skip
    files.append(eval_md)
    for png in sorted(plots.glob("*_trajectories.png")):
        dst = models / f"{name}-{png.name}"
        shutil.copyfile(png, dst)
        files.append(dst)
    return files


def _publish(
    models: Path, name: str, record: dict[str, Any], plots: Path, message: str | None
) -> list[Path]:
    """Write ``<name>.json`` (atomically) and the figures of ``record`` (its curve, metrics
    and protocol); with a commit ``message``, commit them and the shipped checkpoint. Returns
    the files written."""
    record_path = models / f"{name}.json"
    part = record_path.with_name(f".{record_path.name}.tmp")
    part.write_text(json.dumps(record, indent=1, default=float))
    os.replace(part, record_path)
    figures = _write_figures(models, name, record, plots)
    files = [record_path, *figures]
    if message:
        _commit(models, [models / f"{name}.pt", *files], message)
    return files


def _commit(models: Path, files: Sequence[Path], message: str) -> None:
    root = Path(git("rev-parse", "--show-toplevel", cwd=models))
    rel = [str(f.resolve().relative_to(root)) for f in files]
    git("add", *rel, cwd=root)
    git("commit", "-m", message, "--", *rel, cwd=root)


def accumulate(
    preset: str,
    variant: str = "full",
    models_dir: str | os.PathLike = "models",
    minutes: float = 60.0,
    candidate: str | os.PathLike | None = None,
    protocol: Protocol | None = None,
    device: str = "cpu",
    out: str | os.PathLike = "runs",
    overrides: Mapping[str, Any] | None = None,
    seed: int = 0,
    commit: bool = False,
    progress: bool = True,
    stages: Sequence[str] | None = None,
    fresh: bool = False,
    max_minutes: float | None = None,
    confirm: Protocol | None = None,
) -> RoundResult:
    """One accumulation round (see the module docstring).

    Args:
        preset, variant: the training preset and ablation variant; ``models/<preset>-<variant>``.
        models_dir: where shipped checkpoints and their records live.
        minutes: training wall-time budget of this round.
        candidate: skip training and consider this checkpoint instead (e.g. a finished run).
        protocol: the scoring protocol (default :class:`Protocol`).
        device: torch device for training and evaluation.
        out: parent folder of the training run directory.
        overrides: extra dotted config overrides for the training run.
        seed: run seed (envs, noise, mini-batch order).
        commit: ``git add`` + ``git commit`` the shipped files (the models folder must lie in a
            git work tree).
        progress: show the training progress bar.
        stages: a staged preset's stages for this round (default: all from scratch, all but
            ``estimator`` when continuing a shipped model).
        fresh: the ``candidate`` was trained from scratch, not from the shipped model: if it
            ships, its run starts a new lineage (and record) instead of extending the old one.
        max_minutes: a training budget [min] for the whole lineage (the benchmark's 240): a
            round that would take the shipped lineage past it is refused before it trains.
        confirm: a second protocol, on episodes no round was selected on, that decides instead
            of ``protocol``: the shipped record's score is the best of its lineage's rounds on
            ``protocol``'s episodes, which a candidate of the same quality beats less often
            than half the time. Both checkpoints are evaluated under it (the shipped one's
            metrics come from its record's ``confirmed`` when that holds this protocol); the
            record still holds the candidate's ``protocol`` score, and ``confirmed`` notes the
            comparison. A protocol that decided a round holds a shipped model chosen on it:
            give the next one other episodes (another seed).
    """
    from guide.rl.checkpoint import load_checkpoint, ship_checkpoint

    protocol = protocol or Protocol()
    if confirm is not None and confirm.same_episodes(protocol.as_dict()):
        raise ValueError("the confirm protocol plays the protocol's own episodes: give another seed")
    models = Path(models_dir)
    models.mkdir(parents=True, exist_ok=True)
    name = f"{preset}-{variant}"
    shipped_pt, record_path = models / f"{name}.pt", models / f"{name}.json"
    record: dict[str, Any] = json.loads(record_path.read_text()) if record_path.is_file() else {}

    trained = None
    if candidate is None:
        _check_round_budget({} if fresh else record, minutes, max_minutes)
        trained = _train_round(preset, variant, name, shipped_pt, minutes, device, out,
                               overrides, seed, progress, stages)  # fmt: skip
        candidate = trained.checkpoint
    candidate = Path(candidate)
    cand = load_checkpoint(candidate)
    if fresh:
        record = {}

    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=models))
    try:
        cand_pt = ship_checkpoint(cand, tmp / f"{name}.pt")
        plots = tmp / "plots"
        metrics = _evaluate(cand_pt, protocol, device, plots)
        score = protocol.score(metrics)
        previous = _previous_score(shipped_pt, record, protocol, device)
        was = _score_text(previous)
        log.info("candidate %s: score %.2f (previous %s)", candidate, score, was)
        run_dir = trained.run_dir if trained else None
        confirmed = None
        if confirm is not None and previous is not None:
            confirmed = _confirm(cand_pt, shipped_pt, record, confirm, device)
            better = confirmed["score"] > confirmed["replaced_score"]
        else:
            better = previous is None or score > previous
        if not better:
            return RoundResult(False, score, previous, metrics, [], run_dir, confirmed)

        os.replace(cand_pt, shipped_pt)
        lineage = list(record.get("lineage", []))
        base_samples = int(lineage[-1]["samples_total"]) if lineage else 0
        base_iteration = int(lineage[-1]["iteration"]) if lineage else 0
        lineage.append(_lineage_entry(cand, candidate, base_samples, base_iteration, trained,
                                      minutes, device, score, seed))  # fmt: skip
        if confirmed is not None:
            lineage[-1]["confirmed_score"] = confirmed["score"]
        curve = list(record.get("curve", []))
        if trained and trained.history:
            every = max(1, len(trained.history) // 200)
            per_it = _samples_per_iteration(cand)
            curve += _curve_points(trained.history, per_it, base_samples, every)
        new_record = {
            **record,  # keys this code does not write (notes, eval curves) carry over
            "name": name,
            "preset": preset,
            "variant": variant,
            "protocol": protocol.as_dict(),
            "score": score,
            "metrics": metrics,
            "lineage": lineage,
            "curve": curve,
        }
        new_record.pop("confirmed", None)  # it described the model this one replaces
        if confirmed is not None:
            new_record["confirmed"] = confirmed
        if record.get("wall_minutes") is not None:  # measured until now, plus this round's
            added = float(lineage[-1]["minutes"] or 0.0)
            new_record["wall_minutes"] = float(record["wall_minutes"]) + added
        message = (
            f"models: {name} scores {score:.2f} (was {was}), "
            f"iteration {int(cand['iteration'])}"
        )
        if confirmed is not None:
            c = confirmed["protocol"]
            message += (
                f"; decided on {c['episodes']} episodes per setting of seed {c['seed']}: "
                f"{confirmed['score']:.2f} against {confirmed['replaced_score']:.2f}"
            )
        files = _publish(models, name, new_record, plots, message if commit else None)
        return RoundResult(True, score, previous, metrics, [shipped_pt, *files], run_dir,
                           confirmed)  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _confirm(
    cand_pt: Path, shipped_pt: Path, record: Mapping[str, Any], confirm: Protocol, device: str
) -> dict[str, Any]:
    """Both checkpoints under ``confirm``: the record's ``confirmed`` entry of the candidate
    (``protocol``, ``score``, ``metrics``, ``replaced_score``). The shipped checkpoint's
    metrics come from its record when it was confirmed on these very episodes."""
    metrics = _evaluate(cand_pt, confirm, device)
    shipped_metrics = _shipped_metrics(shipped_pt, record.get("confirmed") or {}, confirm, device)
    score, previous = confirm.score(metrics), confirm.score(shipped_metrics)
    log.info("under %s: candidate %.2f, shipped %.2f", confirm.as_dict(), score, previous)
    return {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "protocol": confirm.as_dict(), "score": score, "metrics": metrics,
        "replaced_score": previous,
    }  # fmt: skip


def rescore(
    preset: str,
    variant: str = "full",
    models_dir: str | os.PathLike = "models",
    protocol: Protocol | None = None,
    device: str = "cpu",
    commit: bool = False,
) -> RoundResult:
    """Score the shipped ``models_dir/<name>.pt`` under ``protocol`` and make that its
    record's protocol, score and metrics (so that rounds and :func:`promote` compare under it);
    the protocol and score it replaces are kept under ``rescored``. Nothing is trained and the
    lineage stays as it was; the evaluation table and trajectory plots are rewritten. A
    protocol that differs only in how it scores (``cr_limit``) reuses the record's metrics and
    plots instead of evaluating. In the result, ``shipped`` means the record was rewritten and
    ``previous`` is its old score."""
    protocol = protocol or Protocol()
    name = f"{preset}-{variant}"
    models = Path(models_dir)
    shipped_pt, record_path = models / f"{name}.pt", models / f"{name}.json"
    if not shipped_pt.is_file() or not record_path.is_file():
        raise FileNotFoundError(f"{models} holds no {name}.pt and {name}.json to rescore")
    record = json.loads(record_path.read_text())
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=models))
    try:
        plots = tmp / "plots"
        metrics = _shipped_metrics(shipped_pt, record, protocol, device, plots)
        score, previous = protocol.score(metrics), record.get("score")
        rescored = list(record.get("rescored", []))
        rescored.append({
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "protocol": record.get("protocol"),
            "score": previous,
        })  # fmt: skip
        record.update(protocol=protocol.as_dict(), score=score, metrics=metrics,
                      rescored=rescored)  # fmt: skip
        message = (
            f"models: {name} rescored: {score:.2f} under {protocol.as_dict()} "
            f"(was {_score_text(previous)})"
        )
        files = _publish(models, name, record, plots, message if commit else None)
        return RoundResult(True, score, previous, metrics, files, None)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def promote(
    source_dir: str | os.PathLike,
    preset: str,
    variant: str = "full",
    models_dir: str | os.PathLike = "models",
    commit: bool = False,
    protocol: Protocol | None = None,
    device: str = "cpu",
    max_minutes: float | None = None,
) -> RoundResult:
    """Ship another lineage's model: ``source_dir/<name>.*`` (a models folder that
    :func:`accumulate` rounds built up from scratch) replaces ``models_dir/<name>.*`` when its
    record scores higher under the same protocol. Its files are copied as they are (record,
    figures), the record gaining ``replaced``: the score, minutes and samples of the lineage
    it replaced (which stays in git history). Nothing is evaluated again.

    With ``protocol``, both checkpoints are evaluated under it instead (a record of the very
    same episodes serves as it is) and those scores decide: each record's score is the best of
    its lineage's rounds on the protocol they were selected on, so two lineages compare fairly
    only on episodes neither was chosen on. The shipped record keeps its own protocol and score
    (later rounds compare with them) and notes the comparison under ``promoted``.

    With ``max_minutes`` (a training budget, e.g. the benchmark's 4 hours), a source lineage
    that trained longer is refused, and a shipped one that did is replaced whatever the scores
    (the comparison is still made and recorded): a model over the budget does not count."""
    name = f"{preset}-{variant}"
    src, models = Path(source_dir), Path(models_dir)
    source_record = src / f"{name}.json"
    if not source_record.is_file() or not (src / f"{name}.pt").is_file():
        raise FileNotFoundError(f"{src} holds no {name}.pt and {name}.json to promote")
    record = json.loads(source_record.read_text())
    target = models / f"{name}.json"
    old: dict[str, Any] = json.loads(target.read_text()) if target.is_file() else {}
    over = _over_budget(record, old, max_minutes, source_record)
    if protocol is not None:
        score, previous, metrics = _compare(src / f"{name}.pt", record, models / f"{name}.pt",
                                            old, protocol, device)  # fmt: skip
        record["promoted"] = {
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "protocol": protocol.as_dict(), "score": score, "replaced_score": previous,
            "metrics": metrics,
        }  # fmt: skip
    elif old and old.get("protocol") != record.get("protocol"):
        raise ValueError(
            f"{source_record} was scored under {record.get('protocol')}, {target} under "
            f"{old.get('protocol')}: score one under the other's protocol first "
            "(accumulate --candidate), or compare both under a third (promote's protocol)"
        )
    else:
        score, previous = float(record["score"]), (float(old["score"]) if old else None)
        metrics = record.get("metrics", {})
    log.info("%s scores %.2f (shipped: %s)", src / name, score, _score_text(previous))
    if previous is not None and score <= previous and not over:
        return RoundResult(False, score, previous, metrics, [], None)
    if old:
        lineage = old.get("lineage", [])
        record["replaced"] = {
            "score": previous,
            "minutes": _lineage_minutes(old),
            "samples_total": int(lineage[-1]["samples_total"]) if lineage else 0,
        }
        if over:
            record["replaced"]["over_budget_minutes"] = max_minutes
    models.mkdir(parents=True, exist_ok=True)
    files = []
    for path in sorted(src.glob(f"{name}[.-]*")):
        if path.suffix not in (".pt", ".json", ".png", ".md") or path == source_record:
            continue
        dst, part = models / path.name, models / f".{path.name}.tmp"
        shutil.copyfile(path, part)
        os.replace(part, dst)
        files.append(dst)
    tmp = target.with_name(f".{target.name}.tmp")
    tmp.write_text(json.dumps(record, indent=1, default=float))
    os.replace(tmp, target)
    files.append(target)
    if commit:
        was = _score_text(previous)
        if over:
            minutes = record["replaced"]["minutes"]
            was += f", a lineage of {minutes:.1f} min, over the {max_minutes:g}-min budget"
        _commit(models, files, f"models: {name} from {src} scores {score:.2f} (was {was})")
    return RoundResult(True, score, previous, metrics, files, None)


def _lineage_minutes(record: Mapping[str, Any]) -> float:
    """The training time [min] of a record's lineage, all its rounds together: its measured
    ``wall_minutes`` where the record has them (rounds whose budgets left time out, before
    2026-12-24), else its rounds' budgets."""
    if record.get("wall_minutes") is not None:
        return float(record["wall_minutes"])
    return sum(float(r.get("minutes") or 0.0) for r in record.get("lineage", []))


def _check_round_budget(
    record: Mapping[str, Any], minutes: float, max_minutes: float | None
) -> None:
    """Refuse a round of ``minutes`` that would take ``record``'s lineage past the budget."""
    if max_minutes is None:
        return
    spent = _lineage_minutes(record)
    if spent + minutes > max_minutes:
        raise ValueError(
            f"the lineage has trained {spent:.1f} min: a {minutes:g}-min round would take it past "
            f"the {max_minutes:g}-min budget ({max_minutes - spent:.1f} min left)"
        )


def _over_budget(
    source: Mapping[str, Any],
    shipped: Mapping[str, Any],
    max_minutes: float | None,
    source_record: Path,
) -> bool:
    """Whether the shipped lineage trained longer than ``max_minutes`` (then any source within
    it replaces it); a source over it is refused."""
    if max_minutes is None:
        return False
    minutes = _lineage_minutes(source)
    if minutes > max_minutes:
        raise ValueError(
            f"{source_record}'s lineage trained {minutes:.1f} min, over the {max_minutes:g}-min "
            "budget: it cannot ship"
        )
    shipped_minutes = _lineage_minutes(shipped)
    if shipped_minutes > max_minutes:
        log.info("the shipped lineage trained %.1f min, over the %g-min budget: it is replaced",
                 shipped_minutes, max_minutes)  # fmt: skip
        return True
    return False


def _compare(
    source_pt: Path,
    source: Mapping[str, Any],
    shipped_pt: Path,
    shipped: Mapping[str, Any],
    protocol: Protocol,
    device: str,
) -> tuple[float, float | None, dict]:
    """Both checkpoints' scores under ``protocol`` (the shipped one's None when there is
    none) and the source's metrics."""
    metrics = _shipped_metrics(source_pt, source, protocol, device)
    score = protocol.score(metrics)
    log.info("%s under %s: %.2f", source_pt, protocol.as_dict(), score)
    if not shipped or not shipped_pt.is_file():
        return score, None, metrics
    previous = protocol.score(_shipped_metrics(shipped_pt, shipped, protocol, device))
    log.info("%s under the same: %.2f", shipped_pt, previous)
    return score, previous, metrics
