"""Build the env, the model and the runner of a :class:`~guide.config.rl.TrainConfig`, and the
model of a checkpoint.

The one place that assembles the layers below: ``guide.envs`` (the env), ``guide.networks``
(the actor-critic), ``guide.rl`` (the PPO :class:`~guide.rl.runner.Runner`, the checkpoint
format). ``guide.rl`` itself sees only the env protocol and the network API.
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from guide.config.base import from_dict, to_dict
from guide.config.rl import TrainConfig
from guide.rl.checkpoint import CheckpointError, check_model, load_checkpoint
from guide.rl.distributed import DistContext
from guide.rl.runner import Runner

__all__ = [
    "build_env",
    "build_model",
    "config_from_dict",
    "default_run_dir",
    "load_policy",
    "policy_env_config",
    "make_runner",
    "set_torch_threads",
]

log = logging.getLogger(__name__)


def config_from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """Rebuild a :class:`TrainConfig` from ``to_dict`` output (strict: unknown or missing
    fields raise ConfigError naming them)."""
    return from_dict(TrainConfig, data)


def set_torch_threads(cfg: TrainConfig) -> None:
    """Apply ``cfg.runner.torch_threads`` to this process (0: leave torch's default)."""
    if cfg.runner.torch_threads > 0:
        torch.set_num_threads(cfg.runner.torch_threads)


def build_env(cfg: TrainConfig, num_envs: int, seed: int, device: str | torch.device) -> Any:
    """The navigation env of ``cfg.env`` with ``num_envs`` envs on ``device``."""
    from guide.envs import make_env

    return make_env(cfg.env, num_envs=num_envs, seed=seed, device=str(device))


def build_model(
    cfg: TrainConfig, obs_shapes: Mapping[str, Sequence[int]], reward_groups: Sequence[str]
) -> torch.nn.Module:
    """A fresh ``GuideActorCritic`` for ``cfg.network`` / ``cfg.variant`` and the env's
    observation shapes and reward groups (its critics are ``model.value_names``)."""
    from guide.networks import GuideActorCritic

    shapes = {k: tuple(int(x) for x in v) for k, v in obs_shapes.items()}
    return GuideActorCritic(cfg.network, cfg.variant, shapes, tuple(reward_groups))


def default_run_dir(cfg: TrainConfig) -> Path:
    """``<runner.out>/<runner.run_name>`` or, without a name, a fresh
    ``<out>/<preset>-<variant>-s<seed>-<UTC time>`` (``-2``, ``-3``, ... appended while one of
    that name exists). Whether a named one may be written: :mod:`guide.workflows.rundir`."""
    out = Path(cfg.runner.out)
    if cfg.runner.run_name:
        return out / cfg.runner.run_name
    stem = (
        f"{cfg.preset}-{cfg.variant}-s{cfg.seed}-"
        f"{datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%d-%H%M%S')}"
    )
    path, n = out / stem, 2
    while path.exists():
        path, n = out / f"{stem}-{n}", n + 1
    return path


def make_runner(
    cfg: TrainConfig,
    run_dir: str | Path | None = None,
    dist_ctx: DistContext | None = None,
    device: str | torch.device | None = None,
    env: Any = None,
) -> Runner:
    """Env shard (seed ``cfg.seed + rank``), model (same initial weights on every rank) and
    :class:`Runner` of one training run.

    Args:
        cfg: the resolved run config (stored in every checkpoint).
        run_dir: where rank 0 writes; None writes nothing.
        dist_ctx: distributed context; device: overrides ``cfg.runner.device`` (torchrun picks
            this rank's GPU); env: an already built env (benchmarks) instead of a new one.
    """
    ctx = dist_ctx or DistContext()
    dev = torch.device(device if device is not None else cfg.runner.device)
    if env is None:
        env = build_env(cfg, cfg.runner.num_envs, cfg.seed + ctx.rank, dev)
    # initial weights from the run seed only (then broadcast from rank 0 anyway)
    fork_devices = [dev] if dev.type == "cuda" else []
    with torch.random.fork_rng(devices=fork_devices):
        torch.manual_seed(cfg.seed)
        model = build_model(cfg, env.obs_shapes, env.reward_groups).to(dev)
    value_groups = tuple(getattr(model, "value_names", env.reward_groups))
    return Runner(
        env,
        model,
        cfg.ppo,
        cfg.runner,
        seed=cfg.seed,
        value_groups=value_groups,
        run_dir=run_dir,
        config_dict=to_dict(cfg),
        dist_ctx=ctx,
    )


def policy_env_config(cfg: TrainConfig) -> Any:
    """The env a trained policy runs in (evaluation, play): the one it was trained in, with
    a ``"mixed"`` locomotion backend (a training device) resolved to the benchmark's
    surrogate; ``guide eval --backend`` picks another."""
    if cfg.env.locomotion_backend != "mixed":
        return cfg.env
    return dataclasses.replace(cfg.env, locomotion_backend="surrogate")


def load_policy(
    path: str | os.PathLike[str], device: str | torch.device = "cpu"
) -> tuple[torch.nn.Module, TrainConfig]:
    """Load a trained actor-critic for evaluation or export (any checkpoint: a run's, a slim or
    a shipped one, a stage's).

    Returns:
        ``(model, cfg)``: the ``GuideActorCritic`` in eval mode on ``device`` with the trained
        weights, and the run's :class:`guide.config.rl.TrainConfig`.

    Raises:
        CheckpointError: unreadable checkpoint, no ``obs_shapes`` / ``value_groups`` in its
            meta, or weights of another architecture.
    """
    ckpt = load_checkpoint(path, device)
    cfg = config_from_dict(ckpt["config"])
    meta = ckpt.get("meta", {})
    if "obs_shapes" not in meta or "value_groups" not in meta:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks obs_shapes / value_groups")
    obs_shapes = {k: tuple(int(x) for x in v) for k, v in meta["obs_shapes"].items()}
    model = build_model(cfg, obs_shapes, tuple(meta["value_groups"]))
    check_model(ckpt["model"], model)
    model.load_state_dict(ckpt["model"])
    model.to(device)
    model.eval()
    return model, cfg
