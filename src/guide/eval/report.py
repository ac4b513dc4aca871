"""Evaluate a controller on benchmark settings and write JSON, tables and plots.

The controllers come as ``factory(env) -> controller``: the baselines' from
:func:`baseline_factory`; a checkpoint's from :func:`guide.workflows.evaluate.controller_factory`
(rebuilding a checkpoint's model is a workflow, a floor above ``guide.eval``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from guide.config.eval import SETTINGS, EvalConfig
from guide.eval.controllers import (
    ClassicalController,
    ExplorerController,
    OracleController,
)
from guide.eval.plots import save_episode_animation, save_trajectory_grid
from guide.eval.runner import evaluate_setting
from guide.eval.tables import anchor_table, main_table, sr_ci_table

log = logging.getLogger(__name__)

BASELINES = ("oracle", "classical", "explorer")
BASELINE_ROWS = {
    "oracle": "Oracle (shortest path)",
    "classical": "Classical (dead reckoning + wall following)",
    "explorer": "Explorer (depth mapping + planning, true pose)",
}

#: Keys of each setting's entry in the JSON (docs/modules.md, Eval) - absent metrics are null.
JSON_KEYS = ("sr", "at_s", "cr", "mte_target_m", "mte_spawn_m", "mte_velocity_mps", "fd_m",
             "episodes", "layouts")  # fmt: skip


def resolve_settings(setting: str | Sequence[str]) -> list[str]:
    """``"all"`` -> the four settings; a name or list of names is checked."""
    from guide.config.eval import get_setting

    names = (
        list(SETTINGS)
        if setting == "all"
        else ([setting] if isinstance(setting, str) else list(setting))
    )
    for name in names:
        get_setting(name)
    return names


def baseline_factory(name: str) -> Callable[[Any], Any]:
    """``factory(env) -> controller`` of the baseline ``name`` (:data:`BASELINES`)."""
    if name == "oracle":
        return lambda env: OracleController(env)
    if name == "classical":
        return lambda env: ClassicalController(env.cfg.camera, env.num_envs, env.device)
    if name == "explorer":
        return lambda env: ExplorerController(env)
    raise ValueError(f"unknown baseline {name!r}; valid baselines: {', '.join(BASELINES)}")


def run_benchmark(
    factory: Callable[[Any], Any],
    env_cfg,
    settings: Sequence[str],
    cfg: EvalConfig,
    device: str | torch.device = "cpu",
    plots: str | Path | None = None,
    samples: int = 8,
    backend: str | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Evaluate every setting; returns ``{setting: metrics}``. With ``plots``, writes
    ``<setting>_trajectories.png`` (``samples`` episodes) and ``<setting>_episode.gif``."""
    import dataclasses

    if backend is not None:
        env_cfg = dataclasses.replace(env_cfg, locomotion_backend=backend)
    results: dict[str, dict[str, Any]] = {}
    for name in settings:
        metrics, _log, eps = evaluate_setting(
            factory,
            name,
            env_cfg,
            cfg,
            device,
            record=samples if plots else 0,
            record_depth=bool(plots),
            progress=progress,
        )
        results[name] = metrics
        log.info(
            "%s: SR %.1f %%  AT %.2f s  CR %.1f %%",
            name,
            metrics["sr"],
            metrics["at_s"],
            metrics["cr"],
        )
        if plots and eps:
            out = Path(plots)
            save_trajectory_grid(eps, out / f"{name}_trajectories.png", env_cfg.step_dt)
            first = eps[0]
            if first.get("depth") is not None and len(first["depth"]) > 1:
                save_episode_animation(
                    first["layout"],
                    first["path_xy"],
                    first["yaw"],
                    first["depth"],
                    env_cfg.step_dt,
                    first["spawn_xy"],
                    first["goal_xy"],
                    out / f"{name}_episode.gif",
                )
    return results


def write_results(
    results: dict[str, dict[str, dict[str, Any]]],
    json_path: str | Path | None = None,
    markdown_path: str | Path | None = None,
    extra: dict[str, Any] | None = None,
) -> str:
    """Write ``{row: {setting: metrics}}`` as JSON (per row and setting the keys of docs/modules.md plus
    ``sr_ci``, ``wall_s``) and as markdown tables; returns the markdown."""
    md = "\n\n".join(
        [
            "### Navigation (SR / AT / CR)\n\n" + main_table(results),
            "### Spatial-anchor error (MTE)\n\n" + anchor_table(results),
            "### SR with 95 % interval, FD in deployment mode\n\n" + sr_ci_table(results),
        ]
    )
    if json_path:
        payload: dict[str, Any] = {
            row: {s: {k: m.get(k) for k in (*JSON_KEYS, "sr_ci", "wall_s")} for s, m in per.items()}
            for row, per in results.items()
        }
        if len(results) == 1:  # a single policy: the settings at the top level
            payload = {**next(iter(payload.values())), "policy": next(iter(results))}
        if extra:
            payload["meta"] = extra
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(payload, indent=2))
    if markdown_path:
        Path(markdown_path).parent.mkdir(parents=True, exist_ok=True)
        Path(markdown_path).write_text(md + "\n")
    return md
