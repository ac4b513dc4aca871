"""A training recipe: the stages of ``TrainConfig.stages`` run end to end in one run directory.

``estimator`` -> ``dagger`` -> ``ppo`` (the ``cpu`` preset) or ``ppo`` alone (``paper``,
``cpu-ppo``). Each stage starts from the weights the previous one ended with and writes its
own checkpoint into the run directory (``estimator.pt``, ``dagger.pt``; the PPO stage
``last.pt``), each with its own progress bar; all write TensorBoard scalars into the same
directory (the supervised stages under ``estimator/`` and ``dagger/``). Resuming a run
(:func:`run_recipe` with ``resume=True``) skips the stages whose checkpoint is complete and
continues the interrupted one exactly where it stopped.

The PPO stage after a warm start begins with the policy's standard deviation set to
``ppo.warm_start_std`` and with ``ppo.critic_warmup_iterations`` iterations that train only
the critics (actor frozen), so the first policy updates see fitted values instead of wrecking
the imitation policy.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from guide.config.base import override, to_dict
from guide.config.rl import TrainConfig

__all__ = [
    "STAGE_BUDGETS",
    "RecipeResult",
    "run_totals",
    "stage_budgets",
    "run_recipe",
    "stage_checkpoint_names",
    "stage_env_config",
    "stage_trainers",
    "with_time_budget",
]

log = logging.getLogger(__name__)


@dataclasses.dataclass
class RecipeResult:
    """What :func:`run_recipe` did."""

    checkpoint: Path | None
    """The last checkpoint written (the final stage's)."""
    history: dict[str, list[dict[str, float]]]
    """Per stage, the statistics of the iterations run in this call."""
    stopped: bool
    """True when a signal stopped the run before its end."""
    model: Any = None
    """The trained actor-critic."""


STAGE_BUDGETS = {
    "estimator": "estimator.max_time_s",
    "dagger": "dagger.max_time_s",
    "ppo": "runner.max_time_s",
}
"""The config field holding each stage's wall-time budget."""


def stage_budgets(cfg: TrainConfig, minutes: float) -> dict[str, float]:
    """``cfg.stages``' budgets [s] scaled to ``minutes`` in total, keeping the preset's
    proportions (equal shares when a stage has none)."""
    flat = to_dict(cfg)
    own = {}
    for stage in cfg.stages:
        group, key = STAGE_BUDGETS[stage].split(".")
        own[stage] = float(flat[group][key])
    if not all(v > 0 for v in own.values()):
        own = {s: 1.0 for s in own}
    total = sum(own.values())
    return {s: minutes * 60.0 * v / total for s, v in own.items()}


def with_time_budget(cfg: TrainConfig, minutes: float) -> TrainConfig:
    """``cfg`` training for ``minutes`` of wall time in all: each stage's budget field
    (:data:`STAGE_BUDGETS`) set to its share (:func:`stage_budgets`); a PPO-only config gets
    ``runner.max_time_s = 60 * minutes``."""
    return override(cfg, {STAGE_BUDGETS[s]: v for s, v in stage_budgets(cfg, minutes).items()})


def run_totals(run_dir: str | Path, upto: str | None = None) -> tuple[int, float]:
    """``(samples, training minutes)`` of a recipe run over its stages up to and including
    ``upto`` (``"estimator"``, ``"dagger"``, ``"ppo"``; default: all), from the stage
    checkpoints in ``run_dir``."""
    from guide.rl.checkpoint import load_checkpoint

    names = {"estimator": "estimator.pt", "dagger": "dagger.pt", "ppo": "last.pt"}
    if upto is not None and upto not in names:
        raise ValueError(f"unknown stage {upto!r}; valid stages: {', '.join(names)}")
    samples, seconds = 0, 0.0
    for stage, name in names.items():
        path = Path(run_dir) / name
        if path.is_file():
            ck = load_checkpoint(path)
            seconds += float(ck.get("elapsed_s", 0.0))
            if "stage" in ck:
                samples += int(ck.get("samples", 0))
            else:
                per_it = int(ck["config"]["ppo"]["num_steps"]) * int(ck["meta"].get("num_envs", 1))
                samples += int(ck["iteration"]) * per_it * int(ck["meta"].get("world_size", 1))
        if stage == upto:
            break
    return samples, seconds / 60.0


def stage_env_config(cfg: TrainConfig, stage: str, backend: str = ""):
    """The env config a stage trains in: the estimator's renders depth only for a policy
    driver (``estimator.driver="policy"``) and has the stage's
    episode length (an episode still ends shortly after success, as the benchmark's do, so
    the estimator sees as many starts as late states) and, given, the locomotion ``backend``
    (one of ``estimator.backends``) and height bob; the others use ``cfg.env``."""
    if stage != "estimator":
        return cfg.env
    est = cfg.estimator
    locomotion = dataclasses.replace(
        cfg.env.locomotion,
        height_amplitude_scale=est.height_amplitude_scale,
        height_phase_jitter=est.height_phase_jitter,
    )
    return dataclasses.replace(
        cfg.env,
        render_depth=est.driver == "policy",
        episode_length_s=est.episode_length_s,
        randomize_first_time_limit=not est.restart,
        locomotion_backend=backend or cfg.env.locomotion_backend,
        locomotion=locomotion,
    )


def _stage_checkpoint(run_dir: Path, stage: str) -> Path:
    return run_dir / ("last.pt" if stage == "ppo" else f"{stage}.pt")


def stage_checkpoint_names(cfg: TrainConfig) -> tuple[str, ...]:
    """File names of the stage checkpoints a run of ``cfg`` writes into its directory."""
    return tuple(_stage_checkpoint(Path("."), s).name for s in cfg.stages)


def _fresh_model(cfg: TrainConfig, env: Any, device: torch.device):
    from guide.workflows.factory import build_model

    fork = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=fork):
        torch.manual_seed(cfg.seed)
        return build_model(cfg, env.obs_shapes, env.reward_groups).to(device)


def _supervised_stage(
    cfg: TrainConfig, stage: str, env: Any, model, run_dir: Path | None, build_env
) -> Any:
    from guide.rl.dagger import DaggerTrainer
    from guide.rl.estimator import EstimatorTrainer

    common = {
        "run_dir": run_dir,
        "config_dict": to_dict(cfg),
        "save_interval": cfg.runner.save_interval,
        "progress": cfg.runner.progress,
        "tensorboard": cfg.runner.tensorboard,
        "value_groups": tuple(model.value_names),
    }
    if stage == "estimator":
        more = [build_env_for(cfg, stage, torch.device(env.device), build_env, b)
                for b in cfg.estimator.backends[1:]]  # fmt: skip
        return EstimatorTrainer(env, model, cfg.estimator, cfg.seed, more_envs=more, **common)
    return DaggerTrainer(env, model, cfg.dagger, cfg.seed, **common)


def _warm_start_ppo(runner, cfg: TrainConfig, weights: dict[str, torch.Tensor]) -> None:
    runner.model.load_state_dict(weights)
    with torch.no_grad():
        runner.model.log_std.fill_(math.log(cfg.ppo.warm_start_std))
    runner.ppo.reset_optimizer()
    runner.critic_warmup_until = runner.iteration + cfg.ppo.critic_warmup_iterations


def stage_trainers(
    cfg: TrainConfig,
    run_dir: str | Path | None,
    device: str | torch.device | None = None,
    resume: bool = False,
    init_weights: dict[str, torch.Tensor] | None = None,
) -> Iterator[tuple[str, Any]]:
    """The recipe's stages, one trainer at a time, ready to ``learn()``.

    Yields ``(stage, trainer)``: a :class:`guide.rl.stage.StageTrainer` or, for ``ppo``, a
    :class:`guide.rl.runner.Runner`, built on the weights the previous stage ended with (or
    ``init_weights``, or a fresh initialisation) and, with ``resume``, loaded from its own
    checkpoint in ``run_dir``. When the caller asks for the next stage, the trainer's weights
    are handed on. Stages whose checkpoint is complete are skipped (their weights handed on).

    Args: as :func:`run_recipe`.
    """
    from guide.rl.checkpoint import CheckpointError, check_config, load_checkpoint
    from guide.workflows.factory import build_env, make_runner

    dev = torch.device(device if device is not None else cfg.runner.device)
    run_dir = Path(run_dir) if run_dir is not None else None
    weights = dict(init_weights) if init_weights is not None else None
    for stage in cfg.stages:
        path = _stage_checkpoint(run_dir, stage) if run_dir is not None else None
        ckpt = None
        if resume and path is not None and path.is_file():
            ckpt = load_checkpoint(path, dev)
            check_config(ckpt["config"], to_dict(cfg), ignore=("runner", "preset"))
        if stage == "ppo":
            runner = make_runner(cfg, run_dir, device=dev)
            if ckpt is not None:
                runner.load(ckpt, strict_config=False)
            elif weights is not None:
                _warm_start_ppo(runner, cfg, weights)
            yield stage, runner
            weights = runner.model.state_dict()
            continue
        if ckpt is not None and ckpt.get("complete"):
            log.info("stage %s: complete in %s, skipped", stage, path)
            weights = ckpt["model"]
            continue
        env = build_env_for(cfg, stage, dev, build_env)
        model = _fresh_model(cfg, env, dev)
        if weights is not None:
            model.load_state_dict(weights)
        trainer = _supervised_stage(cfg, stage, env, model, run_dir, build_env)
        if ckpt is not None:
            if ckpt.get("stage") != stage:
                raise CheckpointError(f"{path} is not a {stage} checkpoint")
            trainer.load(ckpt)
        yield stage, trainer
        weights = model.state_dict()


def run_recipe(
    cfg: TrainConfig,
    run_dir: str | Path | None,
    device: str | torch.device | None = None,
    resume: bool = False,
    init_weights: dict[str, torch.Tensor] | None = None,
) -> RecipeResult:
    """Run ``cfg.stages`` in order (see the module docstring).

    Args:
        cfg: the resolved run config.
        run_dir: the run directory (checkpoints, TensorBoard); None writes nothing (tests).
        device: overrides ``cfg.runner.device``.
        resume: continue from the stage checkpoints already in ``run_dir``.
        init_weights: start the first stage from these weights (``accumulate`` continues a
            shipped model) instead of a fresh initialisation.
    """
    history: dict[str, list[dict[str, float]]] = {}
    last = None
    if resume and run_dir is not None:  # a run whose stages are all complete
        done = [Path(run_dir) / n for n in stage_checkpoint_names(cfg)]
        last = next((p for p in reversed(done) if p.is_file()), None)
    model = None
    for stage, trainer in stage_trainers(cfg, run_dir, device, resume, init_weights):
        try:
            history[stage] = trainer.learn()
        finally:
            trainer.close()
        model, last = trainer.model, trainer.last_checkpoint or last
        if trainer.stop_requested:
            return RecipeResult(last, history, True, model)
    return RecipeResult(last, history, False, model)


def build_env_for(
    cfg: TrainConfig, stage: str, device: torch.device, build_env, backend: str = ""
) -> Any:
    """The env of ``stage`` (see :func:`stage_env_config`); the estimator's has its own size
    and, unless ``backend`` is given, the first of ``estimator.backends``."""
    if stage == "estimator" and not backend and cfg.estimator.backends:
        backend = cfg.estimator.backends[0]
    stage_cfg = dataclasses.replace(cfg, env=stage_env_config(cfg, stage, backend))
    n = cfg.estimator.num_envs if stage == "estimator" else cfg.runner.num_envs
    return build_env(stage_cfg, n, cfg.seed, device)
