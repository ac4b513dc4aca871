"""Controllers of a checkpoint or a baseline for the benchmark (``guide eval``, the demo,
accumulate): :func:`controller_factory` loads a checkpoint's policy
(:func:`guide.workflows.factory.load_policy`) and wraps it in ``guide.eval`` controllers."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from guide.eval.controllers import DrivenEstimator, PolicyController
from guide.eval.report import BASELINE_ROWS, baseline_factory

__all__ = ["controller_factory"]


def controller_factory(
    checkpoint: str | None,
    baseline: str | None,
    device: str | torch.device,
    deterministic: bool = True,
    seed: int = 0,
    drive: str | None = None,
) -> tuple[Callable[[Any], Any], Any, str]:
    """``(factory, env_cfg, row_name)`` for a checkpoint or a baseline.

    Baselines run in the default env config; a checkpoint in the env config it was trained in.
    ``drive`` (a baseline name, with a checkpoint): the baseline acts and the checkpoint only
    estimates its anchors (:class:`DrivenEstimator`), which measures the estimator's MTE along
    the baseline's trajectories.
    """
    if (checkpoint is None) == (baseline is None):
        raise ValueError("give exactly one of --checkpoint or --baseline")
    if baseline is not None:
        from guide.config.env import get_env_config

        return baseline_factory(baseline), get_env_config("default"), BASELINE_ROWS[baseline]
    from guide.workflows.factory import load_policy, policy_env_config

    driver = baseline_factory(drive) if drive is not None else None
    model, train_cfg = load_policy(checkpoint, device)

    def factory(env):
        gen = None if deterministic else torch.Generator(device=env.device).manual_seed(seed)
        # env=: a stochastic policy's noise keyed by episode and step (not by env slot)
        policy = PolicyController(
            model, env.num_envs, env.device, deterministic, gen, env=env, seed=seed
        )
        return policy if driver is None else DrivenEstimator(policy, driver(env))

    row = f"GUIDE ({train_cfg.variant})"
    return factory, policy_env_config(train_cfg), row if drive is None else f"{row} estimator, {drive} driving"
