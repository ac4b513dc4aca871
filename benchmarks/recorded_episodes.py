"""What the diagnostics here share: a checkpoint drives fixed benchmark episodes (as ``guide
eval`` does, deterministic) through a recording wrapper of its controller.

``episode_parser`` gives the common command line (checkpoint, setting, episodes, layouts,
seed, device, locomotion backend); ``run_recorded`` plays the episodes with ``wrap(policy, env, rows)`` around the
checkpoint's controller, the wrapper appending what it records to ``rows``; ``Recorder`` is
such a wrapper around the policy, for a diagnostic that only watches; ``per_episode`` cuts the
recorded rows into episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch

from guide.config.eval import EvalConfig
from guide.eval.runner import evaluate_setting
from guide.workflows.evaluate import controller_factory


class Recorder:
    """Wraps a :class:`guide.eval.controllers.PolicyController` and appends what
    :meth:`record` keeps of each step to ``rows``; the policy acts as it would."""

    def __init__(self, policy, env, rows: list) -> None:
        self.policy, self.env, self.rows = policy, env, rows

    def reset(self, done) -> None:
        self.policy.reset(done)

    def act(self, obs: dict):
        action, anchors = self.policy.act(obs)
        self.rows.append(self.record(obs, anchors))
        return action, anchors

    def record(self, obs: dict, anchors: dict) -> dict:
        """The row of this step (tensors of the env's batch), before it is taken."""
        raise NotImplementedError


def episode_parser(doc: str, episodes: int, layouts: int) -> argparse.ArgumentParser:
    """The shared arguments, the description from ``doc``'s first paragraph."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--setting", default="cluttered-easy")
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--layouts", type=int, default=layouts)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--backend", default=None, help="locomotion backend (default: the checkpoint's)")
    return p


def run_recorded(
    args: argparse.Namespace, wrap: Callable[[Any, Any, list], Any], num_envs: int
) -> tuple[dict, dict, list, float]:
    """``(metrics, episode log, rows, step_dt)`` of the setting's episodes, ``num_envs`` at a
    time, driven by ``wrap(policy, env, rows)``."""
    factory, env_cfg, _ = controller_factory(args.checkpoint, None, args.device, True, args.seed)
    if getattr(args, "backend", None):
        env_cfg = dataclasses.replace(env_cfg, locomotion_backend=args.backend)
    rows: list = []
    dt: dict[str, float] = {}

    def recording(env):
        dt["step"] = env.step_dt
        return wrap(factory(env), env, rows)

    cfg = EvalConfig(episodes=args.episodes, layouts=args.layouts, seed=args.seed,
                     num_envs=min(args.episodes, num_envs), deployment_mode=False)  # fmt: skip
    metrics, log, _ = evaluate_setting(recording, args.setting, env_cfg, cfg, args.device)
    return metrics, log, rows, dt["step"]


def per_episode(rows: list) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """``(episode, {key: array over its steps})`` of every episode recorded in ``rows`` (each
    row a dict of ``(N, ...)`` tensors with ``episode`` and ``active``), over its active steps;
    episodes with fewer than two are left out."""
    r = {k: torch.stack([row[k] for row in rows]).cpu().numpy() for k in rows[0]}
    for i in range(r["episode"].shape[1]):
        for e in np.unique(r["episode"][:, i]):
            idx = np.nonzero((r["episode"][:, i] == e) & r["active"][:, i])[0]
            if e >= 0 and len(idx) >= 2:
                yield int(e), {k: v[idx, i] for k, v in r.items()}
