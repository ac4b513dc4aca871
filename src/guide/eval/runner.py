"""Benchmark runner: plays a setting's fixed episodes with a controller and scores them.

A setting's episodes (``EvalConfig.layouts`` layouts x ``episodes / layouts`` spawn/goal pairs)
are a pure function of ``(setting, EvalConfig.seed)``; the env runs them in fixed-episode mode
(curricula off), ``num_envs`` at a time. Two passes per setting:

1. the benchmark pass (goal only at t = 0, success = the base within ``success_radius`` of the
   goal, the paper's SR; ``success_heading`` / ``success_hold_s`` can add the training pose
   criterion; 60 s timeout) gives SR, AT, CR and the anchors' MTE;
2. with ``deployment_mode``, the same episodes again, the robot halting as soon as its own
   estimate ``|g_hat_xy| < halt_radius``: FD is the true distance to the goal then (or at the
   timeout when it never halts).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from guide.config.eval import SETTINGS, EvalConfig, EvalSetting, get_setting, layout_seeds
from guide.contracts import ANCHOR_KEYS
from guide.eval.metrics import summarize

log = logging.getLogger(__name__)

ControllerFactory = Callable[[Any], Any]
"""``factory(env) -> controller`` (see :mod:`guide.eval.controllers`)."""


def setting_episodes(setting: EvalSetting, cfg: EvalConfig, terrain_cfg=None) -> list:
    """The fixed :class:`guide.envs.EpisodeSpec` list of ``setting`` for ``cfg.seed``."""
    from guide.envs.episodes import sample_episodes

    if cfg.layouts < 1 or cfg.episodes < cfg.layouts:
        raise ValueError(
            f"need layouts >= 1 and episodes >= layouts, got {cfg.layouts} / {cfg.episodes}"
        )
    per_layout = -(-cfg.episodes // cfg.layouts)
    eps = sample_episodes(
        setting.kind,
        setting.level,
        layout_seeds(setting, cfg),
        per_layout,
        setting.goal_distance,
        seed=cfg.seed,
        terrain_cfg=terrain_cfg,
    )
    return eps[: cfg.episodes]


def run_episodes(
    env,
    controller,
    record: int = 0,
    record_depth: bool = False,
    deployment: bool = False,
    halt_radius: float = 0.2,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[dict[str, np.ndarray], list[dict]]:
    """Play every fixed episode of ``env`` with ``controller``.

    Args:
        env: a :class:`guide.envs.NavEnv` in fixed-episode mode, freshly reset.
        controller: see :mod:`guide.eval.controllers`.
        record: keep the trajectories of the first ``record`` episodes (for plots).
        record_depth: also keep episode 0's depth frames (for the animation).
        deployment: halt on the controller's own goal estimate and measure FD.
        halt_radius: halt when ``|g_hat_xy|`` is below this [m].
        progress: ``progress(done, total)`` callback after each step with finished episodes.

    Returns:
        ``(log, samples)``: the episode log of :mod:`guide.eval.metrics` (ordered by episode
        index) and the recorded episodes (dicts for :func:`guide.eval.plots.save_trajectory_grid`).
    """
    if not env.fixed_episodes:
        raise ValueError("run_episodes needs an env in fixed-episode mode (NavEnv.set_episodes)")
    n, dev = env.num_envs, env.device
    total = env.num_fixed_episodes
    obs = env.observations()
    err = torch.zeros((n, 3), device=dev)  # target, spawn, velocity error sums
    has = {"goal": False, "spawn": False, "vel": False}
    halted = torch.zeros(n, dtype=torch.bool, device=dev)
    fd = torch.full((n,), float("nan"), device=dev)
    rows: list[dict[str, np.ndarray]] = []
    traj: dict[int, dict[str, list]] = {}
    finished = 0
    if progress is not None:
        progress(0, total)
    for _ in range(total * env.max_episode_steps + 1):
        if env.episodes_finished:
            break
        action, anchors = controller.act(obs)
        active = env.active.clone()
        ep_idx = env.episode_index.clone()
        if anchors:
            for k, (key, dims) in enumerate((("goal", 2), ("spawn", 2), ("vel", 3))):
                if key in anchors:
                    has[key] = True
                    target = obs[ANCHOR_KEYS[key]]
                    e = torch.linalg.vector_norm(anchors[key][:, :dims] - target[:, :dims], dim=-1)
                    err[:, k] += torch.where(active, e, torch.zeros_like(e))
        if deployment:
            if not anchors or "goal" not in anchors:
                raise ValueError("deployment mode needs a controller that estimates the goal")
            newly = (
                active
                & ~halted
                & (torch.linalg.vector_norm(anchors["goal"][:, :2], dim=-1) < halt_radius)
            )
            d_true = torch.linalg.vector_norm(obs[ANCHOR_KEYS["goal"]][:, :2], dim=-1)
            fd = torch.where(newly, d_true, fd)
            halted |= newly
            action = torch.where(halted[:, None], torch.zeros_like(action), action)
            if bool(newly.any()):
                env.truncate_next_step(newly)  # the halted robot times out at the next step
        rec = (active & (ep_idx >= 0) & (ep_idx < record)).nonzero().flatten().tolist()
        for i in rec:
            e = int(ep_idx[i])
            t = traj.setdefault(
                e, {"xy": [], "yaw": [], "coll": [], "depth": [], "tile": int(env.tile[i])}
            )
            t["xy"].append(
                env.world.to_tile(env.tile[i : i + 1], env.base_pos_w[i : i + 1, :2])[0]
                .cpu()
                .numpy()
            )
            t["yaw"].append(float(env.base_yaw[i]))
            if record_depth and e == 0:
                t["depth"].append(obs["depth"][i, -1].cpu().numpy())
        obs, _rew, terminated, truncated, extras = env.step(action)
        coll = extras["terms"].get("collision")
        for i in rec:
            e = int(ep_idx[i])
            traj[e]["coll"].append(bool(coll[i] != 0) if coll is not None else False)
        done = terminated | truncated
        ids = done.nonzero().flatten()
        if ids.numel():
            ep = extras["episode"]
            env_steps = ep["duration_s"] / env.step_dt
            out = {
                "index": ep["episode_index"].long(),
                "success": ep["success"] > 0.5,
                "duration_s": ep["arrival_time_s"] if not deployment else ep["duration_s"],
                "collided": ep["collided"] > 0.5,
                "final_distance": ep["final_distance"],
                "path_length": ep["path_length"],
                "steps": env_steps.round().long(),
            }
            if has["goal"]:
                out["err_target_sum"] = err[ids, 0]
            if has["spawn"]:
                out["err_spawn_sum"] = err[ids, 1]
            if has["vel"]:
                out["err_vel_sum"] = err[ids, 2]
            if deployment:
                never = ~halted[ids]
                out["fd"] = torch.where(never, ep["final_distance"], fd[ids])
            rows.append({k: v.detach().cpu().numpy() for k, v in out.items()})
            err[ids] = 0.0
            halted[ids] = False
            fd[ids] = float("nan")
            controller.reset(done)
            finished += ids.numel()
            if progress is not None:
                progress(finished, total)
    else:
        raise RuntimeError("episodes did not finish within their time limits (env bug?)")
    log_ = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    order = np.argsort(log_.pop("index"), kind="stable")
    log_ = {k: v[order] for k, v in log_.items()}
    episodes = env.episode_specs
    keys = {k: j for j, k in enumerate(dict.fromkeys(ep.layout_key for ep in episodes))}
    log_["layout"] = np.array([keys[episodes[i].layout_key] for i in range(total)])
    samples = []
    for e in sorted(traj):
        t = traj[e]
        spec = episodes[e]
        samples.append(
            {
                "layout": env.world.layouts[t["tile"]],
                "path_xy": np.stack(t["xy"]),
                "yaw": np.asarray(t["yaw"]),
                "collisions": np.asarray(t["coll"]),
                "depth": np.stack(t["depth"]) if t["depth"] else None,
                "spawn_xy": spec.spawn[:2],
                "goal_xy": spec.goal[:2],
                "success": bool(log_["success"][e]),
                "title": f"episode {e}: {'success' if log_['success'][e] else 'failure'}",
            }
        )
    return log_, samples


def make_eval_env(env_cfg, episodes: list, cfg: EvalConfig, device: str | torch.device, seed: int):
    """A fixed-episode :class:`NavEnv` for ``episodes`` (noise per ``cfg.depth_noise``)."""
    from guide.envs.nav_env import NavEnv

    env_cfg = dataclasses.replace(
        env_cfg,
        episode_length_s=cfg.timeout_s,
        success_distance=cfg.success_radius,
        # yaw errors are wrapped to [-pi, pi]: a limit of pi (plus float slack) is "any heading"
        success_heading=cfg.success_heading + (1e-6 if cfg.success_heading >= math.pi else 0.0),
        success_hold_s=cfg.success_hold_s,
        invalid_action="raise",
    )
    if not cfg.depth_noise:
        noise = dataclasses.replace(
            env_cfg.depth_noise, gaussian=False, dropout=False, quantize=False
        )
        env_cfg = dataclasses.replace(env_cfg, depth_noise=noise)
    n = max(1, min(cfg.num_envs, len(episodes)))
    return NavEnv(env_cfg, num_envs=n, seed=seed, device=device, episodes=episodes)


def evaluate_setting(
    factory: ControllerFactory,
    setting_name: str,
    env_cfg,
    cfg: EvalConfig,
    device: str | torch.device = "cpu",
    record: int = 0,
    record_depth: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray], list[dict]]:
    """Run one setting (benchmark pass, then the deployment pass when enabled).

    Returns ``(metrics, episode_log, samples)``; ``metrics`` as :func:`summarize` plus
    ``wall_s`` (seconds this took).
    """
    setting = get_setting(setting_name)
    t0 = time.perf_counter()
    episodes = setting_episodes(setting, cfg, env_cfg.terrain)
    seed = cfg.seed + 7919 * (1 + list(SETTINGS).index(setting.name))
    # the benchmark pass ends an episode at success (AT = arrival time), whatever the
    # training config did; the deployment pass runs on until the halt rule or the time limit
    bench_cfg = dataclasses.replace(env_cfg, terminate_on_success=True)
    dep_cfg = dataclasses.replace(env_cfg, terminate_on_success=False, success_truncate_s=0.0)
    env = make_eval_env(bench_cfg, episodes, cfg, device, seed)

    def cb(suffix: str):
        return (lambda d, t: progress(setting.name + suffix, d, t)) if progress else None

    ep_log, samples = run_episodes(
        env, factory(env), record=record, record_depth=record_depth, progress=cb("")
    )
    # FD needs the controller's own goal estimate (absent for the oracle and no-target)
    if cfg.deployment_mode and "err_target_sum" in ep_log:
        env = make_eval_env(dep_cfg, episodes, cfg, device, seed)
        dep_log, _ = run_episodes(
            env,
            factory(env),
            deployment=True,
            halt_radius=cfg.halt_radius,
            progress=cb(" (deployment)"),
        )
        ep_log["fd"] = dep_log["fd"]
    metrics = summarize(ep_log, cfg.timeout_s)
    metrics["layouts"] = cfg.layouts
    metrics["wall_s"] = time.perf_counter() - t0
    return metrics, ep_log, samples
