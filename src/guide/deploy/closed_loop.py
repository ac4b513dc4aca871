"""Closed-loop check: the ONNX runner driving the simulated robot reproduces the torch policy.

:func:`run_closed_loop` plays one episode twice in two identically seeded envs (batch 1):

1. torch: ``model.act(obs, state, deterministic=True)``; its mean twist drives the env;
2. onboard: :class:`~guide.deploy.runner.GuidePolicyRunner` gets only what a robot has — the
   goal once (``goal0``), the 200 Hz proprio frames the env produced, and the *raw* metre
   depth frame of the camera at the current pose (re-rendered with ``env.renderer``, so it is
   the frame the env preprocessed) — and its raw twist drives the env.

Per step it records the two action sequences, the runner's filtered command against the env's
(with the env's own per-env ``a_max`` / ``da_max``, while not halted), and the runner's
buffers against the env's observation (``prop_low``, ``prop_high``, ``depth``). Use an env
without depth noise (the runner applies none): see ``tests/test_deploy_closed_loop.py``.

This module does not import ``guide.envs`` (deploy sits beside it); the caller passes a
factory, e.g. ``lambda: make_env("smoke", num_envs=1, seed=3, **no_depth_noise)``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from guide.config.deploy import PolicyRunnerConfig
from guide.contracts import HISTORY_KEYS
from guide.deploy.runner import GuidePolicyRunner


@dataclasses.dataclass(frozen=True)
class ClosedLoopResult:
    """Outcome of :func:`run_closed_loop` (``T`` = steps compared)."""

    steps: int
    """Policy steps compared (the episode may end earlier than requested), count."""
    torch_actions: np.ndarray
    """(T, 3) raw twist of the torch policy (m/s, m/s, rad/s)."""
    runner_actions: np.ndarray
    """(T, 3) raw twist of the ONNX runner."""
    max_action_diff: float
    """max |runner - torch| over all steps and axes."""
    max_cmd_diff: float
    """max |runner cmd - env filtered cmd| over the steps before a halt."""
    max_obs_diff: dict[str, float]
    """Per observation group: max |runner buffer - env observation|."""
    halted_at: int | None
    """First step at which the runner's halt rule fired, or None."""
    faults: int
    """Runner steps that reported a fault (should be 0)."""
    ended_early: bool
    """True if the torch episode terminated / truncated before ``steps``."""


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def raw_depth(env: Any) -> np.ndarray:
    """The camera's raw z-depth ``(H, W)`` in metres at env 0's current pose (batch-1 env)."""
    d = env.renderer.render(env.base_pos_w, env.base_rot_w, env.tile)
    return _np(d[0]).astype(np.float32)


def run_closed_loop(
    model: Any,
    onnx_path: str | os.PathLike[str],
    make_env: Callable[[], Any],
    steps: int = 60,
    config: PolicyRunnerConfig | None = None,
    num_threads: int = 1,
) -> ClosedLoopResult:
    """Play ``steps`` policy steps with the torch policy and with the runner; compare.

    Args:
        model: the ``GuideActorCritic`` that ``onnx_path`` was exported from.
        onnx_path: its exported graph.
        make_env: zero-argument factory of a fresh, identically seeded env with
            ``num_envs == 1`` and no depth noise (called twice).
        steps: policy steps to play (stops earlier if the torch episode ends).
        config: runner config (halt rule, fault handling).
        num_threads: onnxruntime threads.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    env = make_env()
    if env.num_envs != 1:
        raise ValueError(f"run_closed_loop needs a batch-1 env, got num_envs={env.num_envs}")
    obs = env.reset()
    state = model.initial_state(1, env.device)
    ref: list[np.ndarray] = []
    ended = False
    with torch.no_grad():
        for _ in range(steps):
            out = model.act(obs, state, deterministic=True)
            state = out.state
            ref.append(_np(out.mean[0]))
            obs, _, term, trunc, _ = env.step(out.mean)
            if bool(term[0] or trunc[0]):
                ended = True
                break

    env = make_env()
    obs = env.reset()
    alpha = float(env.cfg.command.alpha)
    runner = GuidePolicyRunner(
        onnx_path,
        num_threads=num_threads,
        config=config,
        command_filter={"alpha": alpha, "da_max": _np(env.da_max[0]), "a_max": _np(env.a_max[0])},
    )
    # the env's reset frame is the robot standing still (what rest_frames' mean stands for)
    runner.reset(_np(obs["goal0"][0]), rest_frames=_np(obs["prop_high"][0, -1:]))
    acts: list[np.ndarray] = []
    obs_diff = dict.fromkeys(HISTORY_KEYS, 0.0)
    cmd_diff = 0.0
    halted_at: int | None = None
    faults = 0
    for t in range(len(ref)):
        res = runner.step(raw_depth(env))
        faults += int(not res.ok)
        mine = runner.observation()
        for k in HISTORY_KEYS:
            obs_diff[k] = max(obs_diff[k], float(np.abs(mine[k] - _np(obs[k])).max()))
        acts.append(res.raw.copy())
        obs, _, term, trunc, _ = env.step(torch.as_tensor(res.raw)[None])
        if res.halt and halted_at is None:
            halted_at = t
        if halted_at is None:
            cmd_diff = max(cmd_diff, float(np.abs(res.cmd - _np(env.cmd[0])).max()))
        if bool(term[0] or trunc[0]):
            break
        runner.push_proprio(_np(obs["prop_high"][0]))
    n = min(len(acts), len(ref))
    t_act, r_act = np.stack(ref[:n]), np.stack(acts[:n])
    return ClosedLoopResult(
        steps=n,
        torch_actions=t_act,
        runner_actions=r_act,
        max_action_diff=float(np.abs(t_act - r_act).max()),
        max_cmd_diff=cmd_diff,
        max_obs_diff=obs_diff,
        halted_at=halted_at,
        faults=faults,
        ended_early=ended,
    )
