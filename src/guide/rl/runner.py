"""The on-policy training loop: collect a rollout, compute Multi-Critic advantages, update.

The runner sees only the env protocol (``guide.contracts.VecEnv``: ``reset``, ``step`` -> obs,
reward groups, terminated, truncated, extras; ``num_envs``, ``device``, ``reward_groups``,
``obs_shapes``) and, as in
rsl_rl's ``OnPolicyRunner``, drives the algorithm (:class:`~guide.rl.ppo.PPO`:
``start_rollout``, ``act``, ``process_env_step``, ``compute_returns``, ``update``), which owns
the rollout storage; of the model it calls only ``initial_state`` and ``detach_state`` itself
(and reads ``samples_with_generator``). Everything that decides the next iteration --
weights, optimizer, learning rate, RNGs, the env, the current observation and recurrent
state -- is in the checkpoint, so a resumed run continues exactly as the uninterrupted one
would.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from guide.config.base import ConfigError
from guide.config.rl import PPOConfig, RunnerConfig
from guide.contracts import ANCHOR_KEYS, VecEnv
from guide.provenance import git_hash
from guide.rl.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    atomic_save,
    capture_rng,
    check_config,
    check_model,
    restore_rng,
)
from guide.rl.distributed import DistContext
from guide.rl.ppo import PPO, NonFiniteLossError

__all__ = ["Runner", "TrainingStopped"]

log = logging.getLogger(__name__)


class TrainingStopped(RuntimeError):
    """Training stopped on a non-finite loss; the last good checkpoint was kept."""


def _to_cpu(x: Any) -> Any:
    if isinstance(x, Tensor):
        return x.detach().cpu()
    if isinstance(x, Mapping):
        return {k: _to_cpu(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(_to_cpu(v) for v in x)
    return x


def _to_device(x: Any, device: torch.device) -> Any:
    if isinstance(x, Tensor):
        return x.to(device)
    if isinstance(x, Mapping):
        return {k: _to_device(v, device) for k, v in x.items()}
    if isinstance(x, list):
        return [_to_device(v, device) for v in x]
    return x


class Runner:
    """Train ``model`` on ``env`` with recurrent Multi-Critic PPO.

    Args:
        env: a vectorised env (``guide.contracts.VecEnv``, ``num_envs`` envs).
        model: the actor-critic on ``env.device`` (``guide.contracts.ActorCritic``).
        ppo: PPO hyper-parameters (``ppo.group_names`` must equal ``env.reward_groups``).
        runner: run length, checkpoint and logging options.
        seed: run seed; this rank's RNGs use ``seed + rank``.
        value_groups: the model's critics; equal to the reward groups (Multi-Critic) or one
            group (single critic, trained on ``sum_k w_k r^k``). Default: the reward groups.
        run_dir: where checkpoints, TensorBoard files and ``config.json`` go (rank 0);
            ``None`` writes nothing.
        config_dict: the resolved run config (``to_dict(TrainConfig)``) stored in checkpoints.
        dist_ctx: distributed context (single process by default).
    """

    def __init__(
        self,
        env: VecEnv,
        model: nn.Module,
        ppo: PPOConfig,
        runner: RunnerConfig,
        seed: int = 0,
        value_groups: Sequence[str] | None = None,
        run_dir: str | Path | None = None,
        config_dict: Mapping[str, Any] | None = None,
        dist_ctx: DistContext | None = None,
    ) -> None:
        self.env = env
        self.model = model
        self.cfg = ppo
        self.rcfg = runner
        self.dist = dist_ctx or DistContext()
        self.device = torch.device(env.device)
        self.num_envs = int(env.num_envs)
        self.seed = int(seed)
        self.run_dir = Path(run_dir) if run_dir is not None and self.dist.is_main else None
        self.config_dict = dict(config_dict or {})
        self.reward_groups = tuple(env.reward_groups)
        if tuple(ppo.group_names) != self.reward_groups:
            raise ConfigError(
                f"ppo.group_names {tuple(ppo.group_names)} must equal the env's reward groups "
                f"{self.reward_groups}"
            )
        self.value_groups = tuple(value_groups) if value_groups else self.reward_groups
        weights = torch.tensor(ppo.group_weights, dtype=torch.float32, device=self.device)
        if self.value_groups == self.reward_groups:
            self._reward_weights = None  # rewards map one-to-one onto critics
            adv_weights = weights
        elif len(self.value_groups) == 1:
            self._reward_weights = weights  # single critic on sum_k w_k r^k
            adv_weights = torch.ones(1, device=self.device)
        else:
            raise ConfigError(
                f"value groups {self.value_groups} must equal the reward groups "
                f"{self.reward_groups} or be a single group"
            )
        if ppo.num_mini_batches > self.num_envs:
            raise ConfigError(
                f"ppo.num_mini_batches ({ppo.num_mini_batches}) exceeds num_envs ({self.num_envs})"
            )
        rank = self.dist.rank
        self.generator = torch.Generator().manual_seed(self.seed * 1000 + 17 + rank)
        self.action_generator = torch.Generator(device=self.device)
        self.action_generator.manual_seed(self.seed * 1000 + 29 + rank)
        if not model.samples_with_generator:  # the policy samples from torch's global RNG
            torch.manual_seed(self.seed * 1000 + 29 + rank)
        self.dist.broadcast_module(model)
        self.ppo = PPO(model, ppo, adv_weights, self.dist, self.value_groups)
        self.storage = self.ppo.init_storage(ppo.num_steps, self.num_envs, self.device)
        """The algorithm's rollout storage (read-only here: :attr:`ppo` fills it)."""
        self.iteration = 0
        self.elapsed_s = 0.0
        """Training wall time of the run so far, over resumes [s] (``max_time_s`` counts it)."""
        self.critic_warmup_until = ppo.critic_warmup_iterations
        """Iterations below this train only the critics (``PPOConfig.critic_warmup_iterations``
        counted from the start of the run, or from a warm start: see ``guide.workflows``)."""
        self.obs: dict[str, Tensor] = env.reset()
        self.state: dict[str, Tensor] = model.initial_state(self.num_envs, self.device)
        self.last_done = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self.history: list[dict[str, float]] = []
        self.last_checkpoint: Path | None = None
        self._stop = False
        self._writer = None
        self._git = git_hash()

    # -- rollout --------------------------------------------------------------------------------

    def _group_rewards(self, rewards: Mapping[str, Tensor]) -> Tensor:
        r = torch.stack([rewards[k].float() for k in self.reward_groups], dim=-1)  # (N, K)
        if self._reward_weights is not None:
            r = (r * self._reward_weights).sum(-1, keepdim=True)
        return r

    @staticmethod
    def _anchor_errors(anchors: Mapping[str, Tensor], obs: Mapping[str, Tensor]) -> dict:
        """Per-env anchor errors ``(N,)``: velocity L2 [m/s], target / spawn xy L2 [m] and
        wrapped yaw [rad], for the heads the model has."""
        out = {}
        for name, key in ANCHOR_KEYS.items():
            pred = anchors.get(name)
            if pred is None or key not in obs:
                continue
            err = pred - obs[key]
            if name == "vel":
                out["anchor/vel_error"] = err.norm(dim=-1)
            else:  # position part [x, y]; the yaw error apart
                out[f"anchor/{name}_error_m"] = err[..., :2].norm(dim=-1)
                if err.shape[-1] > 2:
                    yaw = torch.atan2(torch.sin(err[..., 2]), torch.cos(err[..., 2])).abs()
                    out[f"anchor/{name}_yaw_error_rad"] = yaw
        return out

    @torch.no_grad()
    def collect(self) -> dict[str, float]:
        """Run ``num_steps`` env steps with the current policy into the algorithm's storage,
        then compute the returns and advantages.

        Returns rollout statistics: mean per-step reward per term and group, anchor errors,
        episode metrics of the episodes that ended, the env's log of the last step, timing.

        Nothing in the loop reads the device: the statistics are summed there and read
        once, after the rollout (the env's ``extras["log"]`` is computed when read, so only the
        last step's is).
        """
        self.model.eval()
        self.state = self.ppo.start_rollout(self.obs, self.state)
        sums: dict[str, Tensor] = {}
        episode: dict[str, list[Tensor]] = {}
        env_log: Mapping[str, float] = {}
        env_time = 0.0
        t_start = time.perf_counter()

        def acc(name: str, value: Tensor) -> None:
            v = value.detach().float().mean()
            sums[name] = sums[name] + v if name in sums else v

        for _ in range(self.cfg.num_steps):
            obs = self.obs
            out = self.ppo.act(obs, self.state, self.last_done, self.action_generator)
            anchor_err = self._anchor_errors(out.anchors, obs)
            t0 = time.perf_counter()
            next_obs, rewards, terminated, truncated, extras = self.env.step(out.action)
            env_time += time.perf_counter() - t0
            terminated = terminated.bool()
            truncated = truncated.bool() | extras.get("time_outs", truncated).bool()
            done = terminated | truncated
            self.state = self.ppo.process_env_step(
                self._group_rewards(rewards), done, truncated & ~terminated, out.state
            )
            for k, v in rewards.items():
                acc(f"reward_group/{k}", v)
            for k, v in extras.get("terms", {}).items():
                acc(f"reward/{k}", v)
            for k, v in anchor_err.items():
                acc(k, v)
            for k, v in extras.get("episode", {}).items():
                if isinstance(v, Tensor) and v.numel():
                    episode.setdefault(k, []).append(v.detach().float().reshape(-1))
            env_log = extras.get("log", env_log)
            self.obs = next_obs
            self.last_done = done
        self.ppo.compute_returns(self.obs)
        collect_s = time.perf_counter() - t_start
        # one host read: the per-step sums and the ended episodes' means (float32 values)
        means = [torch.cat(vs).mean() for vs in episode.values()]
        values = torch.stack(list(sums.values()) + means).tolist() if sums or means else []
        stats = {k: v / self.cfg.num_steps for k, v in zip(sums, values)}
        for k, v in zip(episode, values[len(sums) :]):
            stats[f"episode/{k}"] = v
        stats["episode/count"] = float(sum(len(v) for v in next(iter(episode.values()), [])))
        for k, v in env_log.items():
            stats[f"env/{k}"] = float(v)
        stats["perf/collect_s"] = collect_s
        stats["perf/env_s"] = env_time
        return stats

    # -- one iteration ---------------------------------------------------------------------------

    def iterate(self) -> dict[str, float]:
        """One training iteration (rollout + PPO update); returns its statistics."""
        t0 = time.perf_counter()
        stats = self.collect()
        t1 = time.perf_counter()
        self.ppo.actor_frozen = self.iteration < self.critic_warmup_until
        stats.update(self.ppo.update(self.storage, self.generator))
        stats["policy/actor_frozen"] = float(self.ppo.actor_frozen)
        self.state = self.model.detach_state(self.state)
        t2 = time.perf_counter()
        self.iteration += 1
        samples = self.cfg.num_steps * self.num_envs * self.dist.world_size
        stats["perf/update_s"] = t2 - t1
        stats["perf/iteration_s"] = t2 - t0
        stats["perf/samples_per_s"] = samples / max(t2 - t0, 1e-9)
        stats["perf/env_fraction"] = stats["perf/env_s"] / max(t2 - t0, 1e-9)
        stats["iteration"] = float(self.iteration)
        return stats

    # -- checkpoints ----------------------------------------------------------------------------

    def _generators(self) -> dict[str, torch.Generator]:
        return {"minibatch": self.generator, "action": self.action_generator}

    def _rank_state(self) -> dict[str, Any]:
        env_state = None
        if hasattr(self.env, "state_dict"):
            env_state = self.env.state_dict()
        return _to_cpu(
            {
                "rng": capture_rng(self._generators()),
                "env": env_state,
                "obs": self.obs,
                "state": self.state,
                "last_done": self.last_done,
            }
        )

    def checkpoint_dict(self) -> dict[str, Any]:
        """Everything needed to continue this run exactly (see :mod:`guide.rl.checkpoint`).

        Collective on several ranks (each rank's env / RNG / carried state is gathered)."""
        rank_state = self._rank_state()
        if self.dist.enabled:
            import torch.distributed as dist

            ranks: list[Any] | None = [None] * self.dist.world_size if self.dist.is_main else None
            dist.gather_object(rank_state, ranks, dst=0)
            # no rank moves on, or exits and tears the group down, before rank 0 holds every
            # rank's state (a gloo rank that left early aborted once)
            dist.barrier()
        else:
            ranks = [rank_state]
        return {
            "format_version": FORMAT_VERSION,
            "iteration": self.iteration,
            "critic_warmup_until": self.critic_warmup_until,
            "elapsed_s": self.elapsed_s,
            "model": _to_cpu(self.model.state_dict()),
            "optimizer": _to_cpu(self.ppo.optimizer.state_dict()),
            "learning_rate": self.ppo.learning_rate,
            "value_norm": (
                self.ppo.value_norm.state_dict() if self.ppo.value_norm is not None else None
            ),
            "config": self.config_dict,
            "git_hash": self._git,
            "meta": {
                "obs_shapes": {k: list(v) for k, v in dict(self.env.obs_shapes).items()},
                "value_groups": list(self.value_groups),
                "reward_groups": list(self.reward_groups),
                "world_size": self.dist.world_size,
                "num_envs": self.num_envs,
            },
            "rng": ranks[0]["rng"] if ranks else {},
            "ranks": ranks,
        }

    def save(self, path: str | Path | None = None) -> Path | None:
        """Write a checkpoint atomically (rank 0; collective on several ranks).

        ``path`` defaults to ``<run_dir>/last.pt``; returns the path written (None on ranks
        other than 0 or without a run directory and path)."""
        ckpt = self.checkpoint_dict()
        if not self.dist.is_main:
            return None
        if path is None:
            if self.run_dir is None:
                return None
            path = self.run_dir / "last.pt"
        written = atomic_save(ckpt, path)
        self.last_checkpoint = written
        log.info("checkpoint: %s (iteration %d)", written, self.iteration)
        return written

    def load(self, ckpt: Mapping[str, Any], strict_config: bool = True) -> None:
        """Continue from a checkpoint dict (:func:`guide.rl.checkpoint.load_checkpoint`).

        Raises CheckpointError when the architecture or (outside ``runner``) the config
        differs, naming what differs."""
        if strict_config and self.config_dict:
            check_config(ckpt["config"], self.config_dict)
        meta = ckpt.get("meta", {})
        if tuple(meta.get("value_groups", self.value_groups)) != self.value_groups:
            raise CheckpointError(
                f"checkpoint critics {tuple(meta['value_groups'])} != this run's {self.value_groups}"
            )
        check_model(ckpt["model"], self.model)
        self.model.load_state_dict(ckpt["model"])
        if ckpt["optimizer"]:
            try:
                self.ppo.optimizer.load_state_dict(_to_device(ckpt["optimizer"], self.device))
            except (ValueError, KeyError) as err:
                raise CheckpointError(f"optimizer state does not fit this model: {err}") from err
        else:  # a shipped checkpoint (guide.rl.checkpoint.ship_checkpoint): weights only
            log.info("checkpoint has no optimizer state: Adam starts fresh")
        self.ppo.set_learning_rate(float(ckpt.get("learning_rate", self.cfg.learning_rate)))
        if self.ppo.value_norm is not None and ckpt.get("value_norm") is not None:
            self.ppo.value_norm.load_state_dict(_to_device(ckpt["value_norm"], self.device))
        self.iteration = int(ckpt["iteration"])
        self.critic_warmup_until = int(ckpt.get("critic_warmup_until", 0))
        self.elapsed_s = float(ckpt.get("elapsed_s", 0.0))
        ranks = ckpt.get("ranks") or []
        same_layout = (
            int(meta.get("world_size", 1)) == self.dist.world_size
            and int(meta.get("num_envs", self.num_envs)) == self.num_envs
            and len(ranks) == self.dist.world_size
        )
        if not same_layout:
            log.warning(
                "checkpoint was written by %s rank(s) x %s envs; this run has %d x %d: weights, "
                "optimizer and iteration restored, envs and RNGs start fresh (not bit-for-bit)",
                meta.get("world_size"),
                meta.get("num_envs"),
                self.dist.world_size,
                self.num_envs,
            )
            return
        rs = ranks[self.dist.rank]
        restore_rng(rs["rng"], self._generators())
        if rs.get("env") is not None and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(_to_device(rs["env"], self.device))
            self.obs = _to_device(rs["obs"], self.device)
            self.state = _to_device(rs["state"], self.device)
            self.last_done = rs["last_done"].to(self.device)
        else:
            log.warning(
                "the env exposes no state_dict/load_state_dict: it restarts from reset(), so the "
                "resumed run is not bit-for-bit identical to an uninterrupted one"
            )
        self.dist.barrier()

    # -- logging --------------------------------------------------------------------------------

    def _log(self, stats: Mapping[str, float]) -> None:
        if not self.dist.is_main:
            return
        self.history.append(dict(stats))
        if self.run_dir is None or not self.rcfg.tensorboard:
            return
        if self.iteration % self.rcfg.log_interval:
            return
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.run_dir))
        for k, v in stats.items():
            if k != "iteration" and math.isfinite(v):
                self._writer.add_scalar(k, v, self.iteration)

    def write_run_info(self) -> None:
        """Write ``config.json`` (resolved config, git hash, obs shapes) into the run dir."""
        if self.run_dir is None:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        info = {
            "config": self.config_dict,
            "git_hash": self._git,
            "obs_shapes": {k: list(v) for k, v in dict(self.env.obs_shapes).items()},
            "value_groups": list(self.value_groups),
            "world_size": self.dist.world_size,
        }
        (self.run_dir / "config.json").write_text(json.dumps(info, indent=2, default=str))

    # -- the loop -------------------------------------------------------------------------------

    def _install_signals(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        old: dict[int, Any] = {}

        def handler(signum, frame):  # noqa: ARG001
            if self._stop:  # second signal: give up immediately
                signal.signal(signum, old.get(signum, signal.SIG_DFL))
                raise KeyboardInterrupt
            log.warning("signal %d: finishing this iteration, then saving a checkpoint", signum)
            self._stop = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)
        return old

    @property
    def stop_requested(self) -> bool:
        """True once SIGINT / SIGTERM asked this run to stop (callers looping over
        :meth:`learn` should stop too)."""
        return self._stop

    def _stop_all(self, timed_out: bool = False) -> bool:
        if not self.dist.enabled:  # one process: no device round trip
            return self._stop or timed_out
        # every rank must take the same decision (a checkpoint save is collective)
        flag = torch.tensor([1.0 if (self._stop or timed_out) else 0.0], device=self.device)
        return bool(self.dist.all_reduce_sum(flag) > 0)

    def learn(
        self, iterations: int | None = None, until_s: float | None = None
    ) -> list[dict[str, float]]:
        """Train until ``iterations`` (default ``runner.iterations``) have been completed,
        a signal arrives or the run's training wall time (:attr:`elapsed_s`, counted over
        resumes) reaches ``runner.max_time_s`` (or ``until_s``, a pause between the chunks of
        a benchmark); always ends with a checkpoint (when there is a run directory). Returns
        the per-iteration statistics of this call.

        Raises:
            TrainingStopped: a loss or gradient became NaN / inf (no step was applied from it;
                the last good checkpoint stays on disk).
        """
        target = self.rcfg.iterations if iterations is None else int(iterations)
        self.write_run_info()
        start = len(self.history)
        old = self._install_signals()
        bar = None
        if self.dist.is_main and self.rcfg.progress and target > self.iteration:
            from tqdm import tqdm

            if self.rcfg.max_time_s > 0:  # a time budget: the bar (and its ETA) counts seconds
                bar = tqdm(total=round(self.rcfg.max_time_s), initial=round(self.elapsed_s),
                           desc="train", unit="s", dynamic_ncols=True)  # fmt: skip
            else:
                bar = tqdm(total=target, initial=self.iteration, desc="train", unit="it",
                           dynamic_ncols=True)  # fmt: skip
        budget = self.rcfg.max_time_s
        if until_s is not None:
            budget = until_s if budget <= 0 else min(budget, until_s)
        try:
            mark = time.perf_counter()
            while self.iteration < target and not (budget > 0 and self.elapsed_s >= budget):
                try:
                    stats = self.iterate()
                except NonFiniteLossError as err:
                    where = (
                        f"the last good checkpoint is {self.last_checkpoint}"
                        if self.last_checkpoint
                        else "no checkpoint had been written yet"
                    )
                    raise TrainingStopped(
                        f"training stopped at iteration {self.iteration + 1}: {err}; {where}"
                    ) from err
                # the iteration and the one before's logging and checkpoint writes (all but
                # the run's last write count against the budget)
                now = time.perf_counter()
                self.elapsed_s += now - mark
                mark = now
                self._log(stats)
                if bar is not None:
                    if self.rcfg.max_time_s > 0:
                        bar.n = min(bar.total, round(self.elapsed_s))
                        bar.refresh()
                    else:
                        bar.update(1)
                    post = {"it": self.iteration, "sps": f"{stats['perf/samples_per_s']:.0f}"}
                    if "episode/success" in stats:
                        post["success"] = f"{stats['episode/success']:.2f}"
                    bar.set_postfix(post)
                if self.rcfg.keep_interval and self.iteration % self.rcfg.keep_interval == 0:
                    ck = self.checkpoint_dict()
                    if self.dist.is_main and self.run_dir is not None:
                        atomic_save(ck, self.run_dir / f"model_{self.iteration:06d}.pt")
                timed_out = budget > 0 and self.elapsed_s >= budget
                stop = self._stop_all(timed_out)
                if (
                    stop
                    or self.iteration % self.rcfg.save_interval == 0
                    or self.iteration == target
                ):
                    self.save()
                if stop:
                    log.info("stopping at iteration %d", self.iteration)
                    break
        finally:
            if bar is not None:
                bar.close()
            for sig, h in old.items():
                signal.signal(sig, h)
            if self._writer is not None:
                self._writer.flush()
        return self.history[start:]

    def close(self) -> None:
        """Close the TensorBoard writer."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
