"""Stage ``estimator``: supervised pretraining of the spatial-anchor estimator.

The anchors (body velocity, the goal and the spawn in the current body frame) are a function
of the proprioceptive history and ``goal0`` alone, so they can be learned without depth, an
actor or a critic, from any driver that moves the robot the way a policy would. The stage runs
the env without depth rendering, driven by :class:`guide.envs.teachers.ExcitationDriver`
(teacher segments at random speeds, pauses, turns in place, random twists into walls), over
whole evaluation-length episodes; each iteration restarts every env, collects ``num_steps``
steps (60 s: one evaluation-length window, in which an episode ends 2 s after success and the
next starts) and fits the proprio encoder, its GRU and the three heads on those sequences,
each replayed from its episode start (backpropagation through the whole episode). Only those
modules are updated.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from guide.config.rl import EstimatorConfig
from guide.contracts import ANCHOR_KEYS, ESTIMATOR_INPUTS, TARGET_KEYS
from guide.rl.stage import StageTrainer

__all__ = ["ESTIMATOR_KEYS", "EstimatorTrainer", "anchor_errors", "estimator_parameters"]

ESTIMATOR_KEYS = ESTIMATOR_INPUTS + TARGET_KEYS
"""Observation keys the estimator reads or is fitted to (``prop_low, prop_high, goal0, vel_b,
goal_b, spawn_b``)."""


def estimator_parameters(model: nn.Module) -> list[nn.Parameter]:
    """Parameters of the estimator: proprio encoder, proprio GRU, anchor heads."""
    mods = (model.prop, model.prop_gru, model.anchor_heads)
    return [p for m in mods for p in m.parameters()]


def anchor_errors(anchors: Mapping[str, torch.Tensor], obs: Mapping[str, torch.Tensor]) -> dict:
    """Mean anchor errors of the heads present, named as the PPO runner logs them: velocity L2
    ``anchor/vel_error`` [m/s], goal / spawn xy L2 ``anchor/goal_error_m`` [m] ..."""
    out = {}
    for name, key in ANCHOR_KEYS.items():
        if name in anchors:
            dims = 3 if name == "vel" else 2
            err = torch.linalg.vector_norm(anchors[name][..., :dims] - obs[key][..., :dims], dim=-1)
            out["anchor/vel_error" if name == "vel" else f"anchor/{name}_error_m"] = float(
                err.mean()
            )
    return out


class EstimatorTrainer(StageTrainer):
    """Fit the estimator on chunks of driven rollouts (see the module docstring).

    Args:
        env: a ``NavEnv`` (built with ``render_depth=False`` and the stage's episode length).
        model: a ``GuideActorCritic`` with at least one anchor head.
        cfg: the stage config.
        seed: stage seed (driver and mini-batch generators).
        **kwargs: :class:`guide.rl.stage.StageTrainer` options.
    """

    name = "estimator"

    def __init__(self, env: Any, model: nn.Module, cfg: EstimatorConfig, seed: int, **kwargs):
        super().__init__(env, model, seed=seed, iterations=cfg.iterations,
                         max_time_s=cfg.max_time_s, **kwargs)  # fmt: skip
        from guide.envs.teachers import ExcitationDriver

        if not getattr(model, "anchor_names", ()):
            raise ValueError(f"variant {model.variant!r} has no anchor heads to pretrain")
        self.cfg = cfg
        self.params = estimator_parameters(model)
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.learning_rate)
        self.batch_gen = torch.Generator().manual_seed(self.seed * 1000 + 41)
        self.drive_gen = torch.Generator(device=self.device).manual_seed(self.seed * 1000 + 43)
        self.generators = {"minibatch": self.batch_gen, "driver": self.drive_gen}
        self.driver = ExcitationDriver(env, self.drive_gen)
        self.obs = env.reset()
        n = env.num_envs
        self.h = model.estimator_state(n, self.device)
        self.last_done = torch.ones(n, dtype=torch.bool, device=self.device)

    def carried_state(self) -> dict[str, Any]:
        driver = {k: getattr(self.driver, k) for k in ("mode", "left", "scale", "twist")}
        return {"obs": self.obs, "h": self.h, "last_done": self.last_done, "driver": driver}

    def load_carried_state(self, state: Mapping[str, Any]) -> None:
        self.obs, self.h, self.last_done = state["obs"], state["h"], state["last_done"]
        for k, v in state["driver"].items():
            setattr(self.driver, k, v)

    @torch.no_grad()
    def collect(self) -> tuple[dict[str, torch.Tensor], torch.Tensor, dict, dict]:
        """One collection: ``(obs {key: (T, N, ...)}, done_prev (T, N), state0 {name: (N,
        ...)}, stats)``.

        With ``cfg.restart`` every env starts a fresh episode first (``h0`` is zero): every
        sequence then begins at an episode start, so the replay never starts from a GRU state
        that an older network wrote (with carried states, the estimate of position, which the
        GRU holds for the whole episode, is decoded by weights that changed since)."""
        self.model.eval()
        t_len, n = self.cfg.num_steps, self.env.num_envs
        if self.cfg.restart:
            self.obs = self.env.reset()
            self.h = self.model.estimator_state(n, self.device)
            self.last_done = torch.ones_like(self.last_done)
        obs_seq = {
            k: torch.empty((t_len, *self.obs[k].shape), device=self.device) for k in ESTIMATOR_KEYS
        }
        done_prev = torch.empty((t_len, n), dtype=torch.bool, device=self.device)
        h0 = {k: v.clone() for k, v in self.h.items()}
        err_sum: dict[str, float] = {}
        for t in range(t_len):
            for k in ESTIMATOR_KEYS:
                obs_seq[k][t].copy_(self.obs[k])
            done_prev[t] = self.last_done
            one = {k: self.obs[k][None] for k in ESTIMATOR_KEYS}
            anchors, self.h = self.model.estimate_sequence(one, self.h, self.last_done[None])
            for k, v in anchor_errors(anchors, one).items():
                err_sum[k] = err_sum.get(k, 0.0) + v / t_len
            self.obs, _, term, trunc, _ = self.env.step(self.driver())
            self.last_done = term | trunc
        return obs_seq, done_prev, h0, err_sum

    def iterate(self) -> dict[str, float]:
        t0 = time.perf_counter()
        obs_seq, done_prev, h0, stats = self.collect()
        t1 = time.perf_counter()
        self.model.train()
        c = self.cfg
        sums: dict[str, float] = {}
        count = 0
        for _ in range(c.num_epochs):
            perm = torch.randperm(self.env.num_envs, generator=self.batch_gen).to(self.device)
            for ids in perm.tensor_split(min(c.num_mini_batches, self.env.num_envs)):
                sub = {k: v.index_select(1, ids) for k, v in obs_seq.items()}
                state0 = {k: v.index_select(0, ids) for k, v in h0.items()}
                anchors, _ = self.model.estimate_sequence(sub, state0, done_prev[:, ids])
                terms = self.model.estimation_terms(anchors, sub)
                loss = torch.stack(list(terms.values())).sum()
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"non-finite estimator loss at iteration {self.iteration}")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.params, c.max_grad_norm)
                self.optimizer.step()
                for k, v in terms.items():
                    sums[f"loss/{k}"] = sums.get(f"loss/{k}", 0.0) + float(v.detach())
                count += 1
        t2 = time.perf_counter()
        samples = c.num_steps * self.env.num_envs
        self.samples += samples
        stats.update({k: v / count for k, v in sums.items()})
        stats["perf/samples_per_s"] = samples / max(t2 - t0, 1e-9)
        stats["perf/collect_s"] = t1 - t0
        stats["perf/update_s"] = t2 - t1
        stats["samples"] = float(self.samples)
        return stats

    def postfix(self, stats: Mapping[str, float]) -> dict[str, str]:
        return {
            "it": str(self.iteration),
            "goal_m": f"{stats.get('anchor/goal_error_m', float('nan')):.2f}",
            "sps": f"{stats['perf/samples_per_s']:.0f}",
        }
