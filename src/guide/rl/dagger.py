"""Stage ``dagger``: imitation of a privileged teacher at the states the student reaches.

Each iteration rolls out ``num_steps`` steps of every env. At every step the student (the
GUIDE actor, deterministic, plus a little Gaussian noise) and the teacher both act; the env
executes the teacher's action with probability ``beta`` (decayed linearly to ``beta_end``)
and the student's otherwise, and the teacher's action is stored as the label either way
(DAgger: the teacher labels the student's state distribution). The update replays whole
recurrent sequences as PPO does, from the stored initial recurrent state, with the depth kept
compact (one frame per step) and in float16, and minimises the weighted squared error of the
student's mean action to the label (steps that lead into a collision weighted up by
``collision_weight``, :func:`collision_weights`, and the steps where the teacher's route
leads away from the goal by ``detour_weight``; yaw-rate labels at the limit optionally
past it, :func:`overshoot_turns`) plus ``estimation_coef`` times the anchor
loss. The env's curricula move only once ``beta`` is at most ``curriculum_beta`` (the
teacher's successes are not the student's). The last ``buffer_rollouts`` rollouts form the
aggregated data set; each iteration takes ``updates_per_iteration`` gradient steps on
mini-batches drawn from it. With ``ema_decay`` the stage hands on a moving average of the
weights instead of the last ones (the student acts with the current weights). The critics
are not touched.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from guide.config.rl import DaggerConfig
from guide.contracts import ACTOR_KEYS, TARGET_KEYS
from guide.rl.checkpoint import CheckpointError
from guide.rl.estimator import anchor_errors, freeze_estimator, read_sums, sum_into
from guide.rl.stage import StageTrainer

__all__ = [
    "DAGGER_KEYS",
    "DaggerTrainer",
    "actor_parameters",
    "collision_weights",
    "make_teacher",
    "overshoot_turns",
]

DAGGER_KEYS = tuple(k for k in ACTOR_KEYS if k != "depth") + TARGET_KEYS
"""Observation keys stored per step: the actor's inputs but depth (stored apart, compact) and
the anchors' ground truth (``prop_low, prop_high, goal0, vel_b, goal_b, spawn_b``)."""


def actor_parameters(model: nn.Module) -> list[nn.Parameter]:
    """Every parameter outside the critic (encoders, anchor heads, GRUs, actor, log_std)."""
    critic = {id(p) for p in model.critic.parameters()}
    return [p for p in model.parameters() if id(p) not in critic]


def collision_weights(
    collided: torch.Tensor, done: torch.Tensor, horizon: int, weight: float
) -> torch.Tensor:
    """``(T, N)`` imitation weights of a rollout: ``1 + weight`` at the steps whose env collides
    within ``horizon`` steps (the step itself included) before its episode ends, else 1.

    ``collided[t]``: step ``t`` ended in contact; ``done[t]``: the episode ended with step
    ``t`` (step ``t + 1`` is another episode's). Contacts after the rollout's last step are
    unknown: the last steps count only the contacts inside the rollout."""
    t_len = collided.shape[0]
    inf = torch.full_like(collided[0], t_len + horizon, dtype=torch.long)
    ahead = torch.empty(collided.shape, dtype=torch.long, device=collided.device)
    nxt = inf
    for t in range(t_len - 1, -1, -1):
        later = torch.where(done[t], inf, nxt + 1)
        ahead[t] = torch.where(collided[t], torch.zeros_like(later), later)
        nxt = ahead[t]
    return 1.0 + weight * (ahead < horizon).float()


def overshoot_turns(label: torch.Tensor, a_max: torch.Tensor, factor: float) -> torch.Tensor:
    """``label (N, 3)`` with the yaw rates at their env's limit ``a_max[:, 2]`` multiplied by
    ``factor`` (``DaggerConfig.turn_overshoot``); every other entry as it is."""
    if factor == 1.0:
        return label
    wz = label[:, 2]
    at_limit = wz.abs() >= a_max[:, 2] * (1.0 - 1e-4)
    return torch.cat([label[:, :2], torch.where(at_limit, factor * wz, wz)[:, None]], -1)


def make_teacher(name: str, env: Any, cfg: DaggerConfig | None = None):
    """The teacher ``name`` (``"field"`` or ``"explorer"``) for ``env``: a callable giving
    ``(N, 3)`` raw twists, with ``reset(done)`` where it keeps per-episode state. The field
    teacher's final-approach, turn and escape rules come from ``cfg`` (``teacher_hold_radius``,
    ``teacher_behind``, ``teacher_contact_behind``, ``teacher_escape``; default: a default
    ``DaggerConfig``)."""
    if name == "field":
        from guide.envs.teachers import FieldTeacher

        c = cfg or DaggerConfig()
        inner = env.cfg.locomotion.footprint_half_width
        return FieldTeacher(
            env, hold_radius=c.teacher_hold_radius or None, behind=c.teacher_behind,
            contact_behind=c.teacher_contact_behind or None,
            escape=(inner, c.teacher_escape) if c.teacher_escape else None,
        )  # fmt: skip
    if name == "explorer":
        from guide.envs.explorer import ExplorerPlanner

        return ExplorerPlanner(env)
    raise ValueError(f"unknown teacher {name!r}; valid teachers: field, explorer")


class DaggerTrainer(StageTrainer):
    """DAgger with recurrent sequence replay (see the module docstring).

    Args:
        env: a ``NavEnv`` with depth (the student's inputs).
        model: the ``GuideActorCritic`` student.
        cfg: the stage config.
        seed: stage seed (mixing, noise and mini-batch generators).
        **kwargs: :class:`guide.rl.stage.StageTrainer` options.
    """

    name = "dagger"

    def __init__(self, env: Any, model: nn.Module, cfg: DaggerConfig, seed: int, **kwargs):
        super().__init__(env, model, seed=seed, iterations=cfg.iterations,
                         max_time_s=cfg.max_time_s, **kwargs)  # fmt: skip
        self.cfg = cfg
        self.params = actor_parameters(model)
        if cfg.freeze_estimator:  # no gradient reaches it: the update skips it
            frozen = freeze_estimator(model)
            self.params = [p for p in self.params if id(p) not in frozen]
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.learning_rate)
        self.batch_gen = torch.Generator().manual_seed(self.seed * 1000 + 51)
        self.mix_gen = torch.Generator(device=self.device).manual_seed(self.seed * 1000 + 53)
        self.generators = {"minibatch": self.batch_gen, "mix": self.mix_gen}
        self.teacher = make_teacher(cfg.teacher, env, cfg)
        self.weights = torch.tensor(cfg.action_weights, device=self.device)
        self.buffer: collections.deque = collections.deque(maxlen=cfg.buffer_rollouts)
        self.obs = env.reset()
        self.state = model.initial_state(env.num_envs, self.device)
        self.last_done = torch.ones(env.num_envs, dtype=torch.bool, device=self.device)
        self.average = [p.detach().clone() for p in self.params] if cfg.ema_decay > 0 else None
        """The moving average of :attr:`params` (``cfg.ema_decay``); None when off or handed on."""
        self.last_weights: list[torch.Tensor] = []
        """The current weights the average replaced at the end (:meth:`finish`), kept in the
        last checkpoint under ``carried/last_weights`` (in :attr:`params` order)."""

    def _progress(self, budget_share: float, iterations: int) -> float:
        """How far [0, 1] the stage is through ``budget_share`` of its time budget, or through
        ``iterations`` when it has no budget or the share is 0."""
        if budget_share > 0 and self.max_time_s > 0:
            return min(1.0, self.elapsed_s / (budget_share * self.max_time_s))
        return min(1.0, self.iteration / max(1, iterations))

    @property
    def beta(self) -> float:
        """Teacher-execution probability of the current iteration."""
        c = self.cfg
        frac = self._progress(c.beta_time_fraction, c.beta_iterations)
        return c.beta_start + (c.beta_end - c.beta_start) * frac

    @property
    def learning_rate(self) -> float:
        """Adam's learning rate at the current iteration (``cfg.learning_rate_end_scale``)."""
        c = self.cfg
        frac = self._progress(1.0, self.iterations)
        return c.learning_rate * (1.0 + (c.learning_rate_end_scale - 1.0) * frac)

    def carried_state(self) -> dict[str, Any]:
        teacher = self.teacher.state_dict() if hasattr(self.teacher, "state_dict") else {}
        return {
            "obs": self.obs,
            "state": self.state,
            "last_done": self.last_done,
            "teacher": teacher,
            "buffer": list(self.buffer),
            "average": self.average,
            "last_weights": self.last_weights,
        }

    def load_carried_state(self, state: Mapping[str, Any]) -> None:
        self.obs, self.state, self.last_done = state["obs"], state["state"], state["last_done"]
        if state.get("teacher") and hasattr(self.teacher, "load_state_dict"):
            self.teacher.load_state_dict(state["teacher"])
        self.buffer.clear()
        self.buffer.extend(state.get("buffer", []))
        if self.average is not None:  # else averaging is off, or the stage already ended
            self.average = state.get("average")
            if self.average is not None and len(self.average) != len(self.params):
                raise CheckpointError(f"the checkpoint averages {len(self.average)} tensors, "
                                      f"this stage trains {len(self.params)}")  # fmt: skip
        self.last_weights = list(state.get("last_weights") or [])

    def finish(self) -> None:
        """Hand on the moving average (``cfg.ema_decay``): it replaces the weights."""
        if self.average is None:
            return
        with torch.no_grad():
            self.last_weights = [p.detach().clone() for p in self.params]
            for p, avg in zip(self.params, self.average, strict=True):
                p.copy_(avg)
        self.average = None

    # -- collection ------------------------------------------------------------------------------
    @torch.no_grad()
    def collect(self) -> dict[str, float]:
        """One rollout into the buffer; returns rollout statistics."""
        self.model.eval()
        c, env, dev = self.cfg, self.env, self.device
        t_len, n = c.num_steps, env.num_envs
        self.state = self.model.refresh_depth_cache(self.state, self.obs["depth"])
        depth = self.obs["depth"]
        nf = depth.shape[1]
        half = torch.float16
        roll = {
            "obs": {k: torch.empty((t_len, *self.obs[k].shape), device=dev, dtype=half)
                    for k in DAGGER_KEYS},  # fmt: skip
            "depth_seq": torch.empty((nf - 1 + t_len, n, *depth.shape[2:]), device=dev, dtype=half),
            "labels": torch.empty((t_len, n, 3), device=dev),
            "done_prev": torch.empty((t_len, n), dtype=torch.bool, device=dev),
            "state0": {k: v.clone() for k, v in self.state.items()},
        }
        roll["depth_seq"][:nf] = depth.transpose(0, 1)
        beta = self.beta
        if hasattr(env, "curricula"):
            env.curricula = beta <= c.curriculum_beta
        sums: dict[str, torch.Tensor] = {}
        episodes: dict[str, list[torch.Tensor]] = {}
        collided = torch.zeros((t_len, n), dtype=torch.bool, device=dev)
        detour = torch.zeros((t_len, n), dtype=torch.bool, device=dev)
        for t in range(t_len):
            obs = self.obs
            for k in DAGGER_KEYS:
                roll["obs"][k][t].copy_(obs[k])
            if t > 0:
                roll["depth_seq"][nf - 1 + t].copy_(obs["depth"][:, -1])
            roll["done_prev"][t] = self.last_done
            out = self.model.act(obs, self.state, deterministic=True)
            label = self.teacher()
            if c.detour_weight:
                detour[t] = self.teacher.detour
            target = overshoot_turns(label, env.a_max, c.turn_overshoot)
            roll["labels"][t] = target
            noise = torch.randn(label.shape, generator=self.mix_gen, device=dev)
            student = out.mean + c.student_noise * noise
            use_teacher = torch.rand(n, generator=self.mix_gen, device=dev) < beta
            action = torch.where(use_teacher[:, None], label, student)
            errors = anchor_errors(out.anchors, obs)
            gap = (out.mean - target).square() * self.weights
            errors["imitation/rollout_error"] = gap.sum(-1).mean()
            sum_into(sums, errors, t_len)
            self.obs, _, term, trunc, extras = env.step(action)
            done = term | trunc
            hit = extras["terms"].get("collision")
            collided[t] = env.last_collided if hit is None else env.last_collided | (hit != 0)
            for k, v in extras.get("episode", {}).items():
                if v.numel():
                    episodes.setdefault(k, []).append(v.float())
            self.state = self.model.reset_state(out.state, done)
            if c.teacher_follows_student and hasattr(self.teacher, "follow"):
                self.teacher.follow(action)
            if hasattr(self.teacher, "reset"):
                self.teacher.reset(done)
            self.last_done = done
        ended = torch.cat([roll["done_prev"][1:], self.last_done[None]])  # step t ended its episode
        roll["weight"] = collision_weights(collided, ended, c.collision_horizon, c.collision_weight)
        roll["weight"] += c.detour_weight * detour.float()
        self.buffer.append(roll)
        stats = read_sums(sums)
        stats["dagger/collision_steps"] = float(collided.float().mean())
        if c.detour_weight:
            stats["dagger/detour_steps"] = float(detour.float().mean())
        for k in ("success", "collided", "final_distance", "level"):
            if k in episodes:
                stats[f"episode/{k}"] = float(torch.cat(episodes[k]).mean())
        stats["episode/count"] = float(sum(len(v) for v in episodes.get("success", [])))
        stats["dagger/beta"] = beta
        stats["dagger/learning_rate"] = self.learning_rate
        return stats

    # -- update ----------------------------------------------------------------------------------
    def _loss(self, roll: Mapping[str, Any], ids: torch.Tensor) -> tuple[torch.Tensor, dict]:
        obs = {k: v.index_select(1, ids).float() for k, v in roll["obs"].items()}
        obs["depth_seq"] = roll["depth_seq"].index_select(1, ids).float()
        labels = roll["labels"].index_select(1, ids)
        state0 = {k: v.index_select(0, ids) for k, v in roll["state0"].items()}
        ev = self.model.evaluate(
            obs, state0, roll["done_prev"].index_select(1, ids), labels, values=False
        )
        err = ((ev.mean - labels).square() * self.weights).sum(-1)
        w = roll["weight"].index_select(1, ids) if "weight" in roll else torch.ones_like(err)
        imitation = (err * w).sum() / w.sum()
        est = self.model.estimation_loss(ev.anchors, obs)
        loss = imitation + self.cfg.estimation_coef * est
        return loss, {"loss/imitation": imitation.detach(), "loss/estimation": est.detach()}

    def update(self) -> dict[str, float]:
        """``updates_per_iteration`` gradient steps, each on the sequences of
        ``num_envs / num_mini_batches`` random envs of a random rollout of the buffer."""
        self.model.train()
        c = self.cfg
        sums: dict[str, torch.Tensor] = {}
        n = self.env.num_envs
        size = max(1, n // c.num_mini_batches)
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate
        for _ in range(c.updates_per_iteration):
            r = int(torch.randint(len(self.buffer), (1,), generator=self.batch_gen))
            ids = torch.randperm(n, generator=self.batch_gen)[:size].to(self.device)
            loss, parts = self._loss(self.buffer[r], ids)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"non-finite DAgger loss at iteration {self.iteration}")
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(self.params, c.max_grad_norm)
            self.optimizer.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
        return {k: float(v) / c.updates_per_iteration for k, v in sums.items()}

    def iterate(self) -> dict[str, float]:
        t0 = time.perf_counter()
        stats = self.collect()
        t1 = time.perf_counter()
        stats.update(self.update())
        if self.average is not None:
            with torch.no_grad():
                for avg, p in zip(self.average, self.params, strict=True):
                    avg.lerp_(p, 1.0 - self.cfg.ema_decay)
        t2 = time.perf_counter()
        samples = self.cfg.num_steps * self.env.num_envs
        self.samples += samples
        stats["perf/samples_per_s"] = samples / max(t2 - t0, 1e-9)
        stats["perf/collect_s"] = t1 - t0
        stats["perf/update_s"] = t2 - t1
        stats["samples"] = float(self.samples)
        return stats

    def postfix(self, stats: Mapping[str, float]) -> dict[str, str]:
        return {
            "it": str(self.iteration),
            "success": f"{stats.get('episode/success', float('nan')):.2f}",
            "imit": f"{stats.get('loss/imitation', float('nan')):.3f}",
            "beta": f"{stats['dagger/beta']:.2f}",
        }
