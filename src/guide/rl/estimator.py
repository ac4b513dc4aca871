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

Two options serve a later round on a trained policy: ``driver="policy"`` lets the model's own
actor drive (:class:`PolicyDriver`, depth rendered), so the data are the states the policy
reaches; ``fit="velocity-head"`` refits the velocity head alone on the proprio GRU outputs
recorded during the collection (the rest of the network untouched, so the actor reads the same
GRU state, and the fit needs no replay).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import nn

from guide.config.rl import EstimatorConfig
from guide.contracts import ANCHOR_KEYS, ESTIMATOR_INPUTS, TARGET_KEYS
from guide.rl.stage import StageTrainer

__all__ = [
    "ESTIMATOR_KEYS",
    "EstimatorTrainer",
    "anchor_errors",
    "estimator_parameters",
    "freeze_estimator",
    "read_sums",
    "sum_into",
]

ESTIMATOR_KEYS = ESTIMATOR_INPUTS + TARGET_KEYS
"""Observation keys the estimator reads or is fitted to (``prop_low, prop_high, goal0, vel_b,
goal_b, spawn_b``)."""


def estimator_parameters(model: nn.Module) -> list[nn.Parameter]:
    """Parameters of the estimator: proprio encoder, proprio GRU, anchor heads."""
    mods = (model.prop, model.prop_gru, model.anchor_heads)
    return [p for m in mods for p in m.parameters()]


def freeze_estimator(model: nn.Module) -> set[int]:
    """Stop gradients into the estimator (:func:`estimator_parameters`); returns their ``id``s
    so an optimizer can leave them out."""
    params = estimator_parameters(model)
    for p in params:
        p.requires_grad_(False)
    return {id(p) for p in params}


def anchor_errors(anchors: Mapping[str, torch.Tensor], obs: Mapping[str, torch.Tensor]) -> dict:
    """Mean anchor errors of the heads present, 0-d tensors on the anchors' device (summed
    there and read once, so a rollout loop does not wait on the device each step), named as
    the PPO runner logs them: velocity L2 ``anchor/vel_error`` [m/s], goal / spawn xy L2
    ``anchor/goal_error_m`` [m] ..."""
    out = {}
    for name, key in ANCHOR_KEYS.items():
        if name in anchors:
            dims = 3 if name == "vel" else 2
            err = torch.linalg.vector_norm(anchors[name][..., :dims] - obs[key][..., :dims], dim=-1)
            out["anchor/vel_error" if name == "vel" else f"anchor/{name}_error_m"] = err.mean()
    return out


def sum_into(sums: dict[str, torch.Tensor], values: Mapping[str, torch.Tensor], over: int) -> None:
    """Add ``values / over`` (0-d tensors) into ``sums`` on their device, without reading them:
    a rollout loop's running means (:func:`read_sums` reads them once, after the loop)."""
    for k, v in values.items():
        sums[k] = sums[k] + v / over if k in sums else v / over


def read_sums(sums: Mapping[str, torch.Tensor]) -> dict[str, float]:
    """``sums`` as floats, in one read of the device."""
    return dict(zip(sums, torch.stack(list(sums.values())).tolist())) if sums else {}


class PolicyDriver:
    """The model's own actor drives its env, deterministically (the benchmark's actions).

    :meth:`step` returns the action and what the estimator saw on the way: the anchors and the
    proprio GRU's output ``z_p (N, Hp)`` (the anchor heads' input). The recurrent state lives
    here; :meth:`restart` clears it for envs that all start a new episode.
    """

    def __init__(self, model: nn.Module, num_envs: int, device: torch.device) -> None:
        self.model, self.num_envs, self.device = model, int(num_envs), device
        self.restart()

    def restart(self) -> None:
        self.state = self.model.initial_state(self.num_envs, self.device)

    def step(self, obs: Mapping[str, torch.Tensor], done_prev: torch.Tensor):
        """``(action (N, 3), anchors {k: (N, 3)}, z_p (N, Hp))`` at ``obs``; ``done_prev
        (N,)`` marks the envs whose episode (re)started with this observation."""
        self.state = self.model.reset_state(self.state, done_prev)
        out = self.model.act(obs, self.state, deterministic=True)
        self.state = out.state
        return out.mean, out.anchors, out.state["h_prop"]


class EstimatorTrainer(StageTrainer):
    """Fit the estimator on chunks of driven rollouts (see the module docstring).

    Args:
        env: a ``NavEnv`` (built with ``render_depth=False`` and the stage's episode length).
        model: a ``GuideActorCritic`` with at least one anchor head.
        cfg: the stage config.
        seed: stage seed (driver and mini-batch generators).
        more_envs: further envs of the same size (one per further ``cfg.backends`` entry):
            every collection runs on each env, and the mini-batches mix them.
        **kwargs: :class:`guide.rl.stage.StageTrainer` options.
    """

    name = "estimator"

    def __init__(
        self,
        env: Any,
        model: nn.Module,
        cfg: EstimatorConfig,
        seed: int,
        more_envs: Sequence[Any] = (),
        **kwargs,
    ):
        super().__init__(env, model, seed=seed, iterations=cfg.iterations,
                         max_time_s=cfg.max_time_s, **kwargs)  # fmt: skip
        from guide.envs.teachers import ExcitationDriver

        if not getattr(model, "anchor_names", ()):
            raise ValueError(f"variant {model.variant!r} has no anchor heads to pretrain")
        self.envs = (env, *more_envs)
        if any(e.num_envs != env.num_envs for e in self.envs):
            raise ValueError("the estimator's envs must all have the same num_envs")
        if len(self.envs) > 1 and not cfg.restart:
            raise ValueError("several estimator envs need cfg.restart")
        self.cfg = cfg
        self.head_only = cfg.fit == "velocity-head"
        if self.head_only and "vel" not in model.anchor_names:
            raise ValueError(f"estimator.fit='velocity-head': variant {model.variant!r} has none")
        self.params = (list(model.anchor_heads["vel"].parameters()) if self.head_only
                       else estimator_parameters(model))  # fmt: skip
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.learning_rate)
        self.batch_gen = torch.Generator().manual_seed(self.seed * 1000 + 41)
        self.drive_gen = torch.Generator(device=self.device).manual_seed(self.seed * 1000 + 43)
        self.generators = {"minibatch": self.batch_gen, "driver": self.drive_gen}
        if cfg.driver == "policy":
            self.drivers = [PolicyDriver(model, e.num_envs, self.device) for e in self.envs]
        else:
            self.drivers = [ExcitationDriver(e, self.drive_gen) for e in self.envs]
        # what a collection keeps: the head's fit needs its input and targets, not the frames
        self.keys = TARGET_KEYS + ("z_p",) if self.head_only else ESTIMATOR_KEYS
        self.obs = env.reset()
        n = env.num_envs
        self.h = model.estimator_state(n, self.device)
        self.last_done = torch.ones(n, dtype=torch.bool, device=self.device)

    _DRIVER_STATE = ("mode", "left", "scale", "twist")

    def carried_state(self) -> dict[str, Any]:
        # a policy driver carries nothing: it restarts with every collection (cfg.restart)
        names = self._DRIVER_STATE if self.cfg.driver == "excitation" else ()
        drivers = [{k: getattr(d, k) for k in names} for d in self.drivers]
        carried = {"obs": self.obs, "h": self.h, "last_done": self.last_done}
        if len(drivers) == 1:
            return {**carried, "driver": drivers[0]}
        more = [e.state_dict() for e in self.envs[1:]]
        return {**carried, "driver": drivers, "more_envs": more}

    def load_carried_state(self, state: Mapping[str, Any]) -> None:
        self.obs, self.h, self.last_done = state["obs"], state["h"], state["last_done"]
        drivers = state["driver"]
        drivers = [drivers] if isinstance(drivers, Mapping) else list(drivers)
        if len(drivers) != len(self.drivers):
            raise ValueError(f"the checkpoint drove {len(drivers)} estimator env(s), this stage "
                             f"has {len(self.drivers)} (estimator.backends)")  # fmt: skip
        for driver, saved in zip(self.drivers, drivers, strict=True):
            for k, v in saved.items():
                setattr(driver, k, v)
        for env, saved in zip(self.envs[1:], state.get("more_envs", ()), strict=True):
            env.load_state_dict(saved)

    @torch.no_grad()
    def collect(self) -> tuple[dict[str, torch.Tensor], torch.Tensor, dict, dict]:
        """One collection: ``(obs {key: (T, N, ...)}, done_prev (T, N), state0 {name: (N,
        ...)}, stats)``, with ``N`` the envs of all backends side by side (``N = n x
        len(envs)``), so each mini-batch mixes them.

        With ``cfg.restart`` every env starts a fresh episode first (``h0`` is zero): every
        sequence then begins at an episode start, so the replay never starts from a GRU state
        that an older network wrote (with carried states, the estimate of position, which the
        GRU holds for the whole episode, is decoded by weights that changed since)."""
        self.model.eval()
        parts = [self._collect_on(e, d) for e, d in zip(self.envs, self.drivers, strict=True)]
        if len(parts) == 1:
            return parts[0]
        stats: dict[str, float] = {}
        for env, (*_, errors) in zip(self.envs, parts, strict=True):
            backend = env.cfg.locomotion_backend
            for k, v in errors.items():
                stats[k] = stats.get(k, 0.0) + v / len(parts)
                stats[k.replace("anchor/", f"anchor_{backend}/")] = v
        obs = {k: torch.cat([p[0][k] for p in parts], 1) for k in self.keys}
        done_prev = torch.cat([p[1] for p in parts], 1)
        h0 = {k: torch.cat([p[2][k] for p in parts], 0) for k in parts[0][2]}
        return obs, done_prev, h0, stats

    def _collect_on(self, env: Any, driver: Any):
        """:meth:`collect` on one env; the carried observation and state are the first env's
        (several envs need ``restart``, so theirs are never carried). With ``fit=
        "velocity-head"`` the sequences hold the targets and ``z_p (T, N, Hp)``, the heads'
        input, instead of the proprio frames."""
        t_len, n = self.cfg.num_steps, env.num_envs
        if self.cfg.restart:
            self.obs = env.reset()
            self.h = self.model.estimator_state(n, self.device)
            self.last_done = torch.ones_like(self.last_done)
            if isinstance(driver, PolicyDriver):
                driver.restart()
        shapes = {**{k: self.obs[k].shape for k in ESTIMATOR_KEYS}, "z_p": self.h["h_prop"].shape}
        seq = {k: torch.empty((t_len, *shapes[k]), device=self.device) for k in self.keys}
        done_prev = torch.empty((t_len, n), dtype=torch.bool, device=self.device)
        h0 = {k: v.clone() for k, v in self.h.items()}
        err_sum: dict[str, torch.Tensor] = {}
        for t in range(t_len):
            one = {k: self.obs[k][None] for k in ESTIMATOR_KEYS}
            action, anchors, z_p = self._drive(driver, one)
            step = {**self.obs, "z_p": z_p}
            for k in self.keys:
                seq[k][t].copy_(step[k])
            done_prev[t] = self.last_done
            sum_into(err_sum, anchor_errors(anchors, one), t_len)
            self.obs, _, term, trunc, _ = env.step(action)
            self.last_done = term | trunc
        return seq, done_prev, h0, read_sums(err_sum)

    def _drive(self, driver: Any, one: Mapping[str, torch.Tensor]):
        """One step's ``(action (N, 3), anchors {k: (1, N, 3)}, z_p (N, Hp))`` at ``one``,
        the current observation as a length-1 sequence: the policy driver's own, or the
        estimator's (its state carried in ``self.h``) beside the scripted driver's action."""
        if isinstance(driver, PolicyDriver):
            action, anchors, z_p = driver.step(self.obs, self.last_done)
            return action, {k: v[None] for k, v in anchors.items()}, z_p
        anchors, self.h = self.model.estimate_sequence(one, self.h, self.last_done[None])
        return driver(), anchors, self.h["h_prop"]

    def iterate(self) -> dict[str, float]:
        t0 = time.perf_counter()
        obs_seq, done_prev, h0, stats = self.collect()
        t1 = time.perf_counter()
        self.model.train()
        c = self.cfg
        n = done_prev.shape[1]
        fit = self._fit_velocity_head if self.head_only else self._fit_sequences
        sums, count = fit(obs_seq, done_prev, h0)
        t2 = time.perf_counter()
        samples = c.num_steps * n
        self.samples += samples
        stats.update({k: v / count for k, v in sums.items()})
        stats["perf/samples_per_s"] = samples / max(t2 - t0, 1e-9)
        stats["perf/collect_s"] = t1 - t0
        stats["perf/update_s"] = t2 - t1
        stats["samples"] = float(self.samples)
        return stats

    def _update(self, loss: torch.Tensor) -> None:
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite estimator loss at iteration {self.iteration}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.params, self.cfg.max_grad_norm)
        self.optimizer.step()

    def _fit_sequences(self, obs_seq, done_prev, h0) -> tuple[dict[str, float], int]:
        """``num_epochs`` passes of whole-sequence mini-batches; ``(loss sums, updates)``."""
        c = self.cfg
        sums: dict[str, float] = {}
        count = 0
        n = done_prev.shape[1]
        for _ in range(c.num_epochs):
            perm = torch.randperm(n, generator=self.batch_gen).to(self.device)
            for ids in perm.tensor_split(min(c.num_mini_batches, n)):
                sub = {k: v.index_select(1, ids) for k, v in obs_seq.items()}
                state0 = {k: v.index_select(0, ids) for k, v in h0.items()}
                anchors, _ = self.model.estimate_sequence(sub, state0, done_prev[:, ids])
                terms = self.model.estimation_terms(anchors, sub)
                self._update(torch.stack(list(terms.values())).sum())
                for k, v in terms.items():
                    sums[f"loss/{k}"] = sums.get(f"loss/{k}", 0.0) + float(v.detach())
                count += 1
        return sums, count

    def _fit_velocity_head(self, seq, done_prev, h0) -> tuple[dict[str, float], int]:
        """``num_epochs`` passes over every recorded step, shuffled into ``num_mini_batches``:
        the velocity head on ``z_p`` against ``vel_b`` (the loss of
        ``estimation_terms["vel"]``); ``(loss sums, updates)``."""
        c, head = self.cfg, self.model.anchor_heads["vel"]
        z, target = seq["z_p"].flatten(0, 1), seq["vel_b"].flatten(0, 1)
        total = torch.zeros((), device=self.device)
        for _ in range(c.num_epochs):
            perm = torch.randperm(len(z), generator=self.batch_gen).to(self.device)
            for ids in perm.tensor_split(min(c.num_mini_batches, len(z))):
                loss = (head(z[ids]) - target[ids]).square().sum(-1).mean()
                self._update(loss)
                total += loss.detach()
        count = c.num_epochs * min(c.num_mini_batches, len(z))
        return {"loss/vel": float(total)}, count

    def postfix(self, stats: Mapping[str, float]) -> dict[str, str]:
        return {
            "it": str(self.iteration),
            "goal_m": f"{stats.get('anchor/goal_error_m', float('nan')):.2f}",
            "vel": f"{stats.get('anchor/vel_error', float('nan')):.3f}",
            "sps": f"{stats['perf/samples_per_s']:.0f}",
        }
