"""What every supervised training stage shares: the loop, its checkpoints, logging and stops.

A stage (:class:`guide.rl.estimator.EstimatorTrainer`, :class:`guide.rl.dagger.DaggerTrainer`)
implements :meth:`StageTrainer.iterate` (collect, then update) and names the extra state it
carries between iterations; :class:`StageTrainer` runs it for an iteration count or a
wall-time budget with a progress bar, writes TensorBoard scalars under ``<stage>/`` and an
atomic checkpoint ``<run_dir>/<stage>.pt`` every ``save_interval`` iterations, on SIGINT /
SIGTERM and at the end. The checkpoint has the layout of :mod:`guide.rl.checkpoint` (so
``load_policy`` and ``guide eval`` read it) plus ``stage`` and ``complete``; loading it
continues the stage exactly (weights, Adam, RNGs, env state, carried recurrent state).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from guide.provenance import git_hash
from guide.rl.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    atomic_save,
    capture_rng,
    check_model,
    restore_rng,
)

__all__ = ["StageTrainer", "to_cpu", "to_device"]

log = logging.getLogger(__name__)


def to_cpu(x: Any) -> Any:
    """Tensors of a nested dict / list moved to the CPU and detached."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu()
    if isinstance(x, Mapping):
        return {k: to_cpu(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(to_cpu(v) for v in x)
    return x


def to_device(x: Any, device: torch.device) -> Any:
    """Tensors of a nested dict / list moved to ``device``."""
    if isinstance(x, torch.Tensor):
        return x.to(device)
    if isinstance(x, Mapping):
        return {k: to_device(v, device) for k, v in x.items()}
    if isinstance(x, list):
        return [to_device(v, device) for v in x]
    return x


class StageTrainer:
    """Base of a supervised stage: subclasses set :attr:`name`, build ``self.optimizer`` and
    implement :meth:`iterate`, :meth:`carried_state` and :meth:`load_carried_state`.

    Args:
        env: the stage's env (``state_dict`` / ``load_state_dict`` for exact resume).
        model: the actor-critic being trained (on ``env.device``).
        seed: stage seed (its generators derive from it).
        iterations: iterations to reach.
        max_time_s: training wall-time budget of the stage, counted over resumes [s]; 0 = none.
        run_dir: where ``<name>.pt`` and TensorBoard events go; None writes nothing.
        config_dict: the resolved run config stored in checkpoints.
        save_interval, progress, tensorboard: as ``RunnerConfig``.
        value_groups: the model's critics (checkpoint meta, for ``load_policy``).
    """

    name = "stage"

    def __init__(
        self,
        env: Any,
        model: nn.Module,
        *,
        seed: int,
        iterations: int,
        max_time_s: float = 0.0,
        run_dir: str | Path | None = None,
        config_dict: Mapping[str, Any] | None = None,
        save_interval: int = 10,
        progress: bool = True,
        tensorboard: bool = True,
        value_groups: tuple[str, ...] = ("sparse", "dense"),
    ) -> None:
        self.env = env
        self.model = model
        self.device = torch.device(env.device)
        self.seed = int(seed)
        self.iterations = int(iterations)
        self.max_time_s = float(max_time_s)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.config_dict = dict(config_dict or {})
        self.save_interval = max(1, int(save_interval))
        self.progress = progress
        self.tensorboard = tensorboard
        self.value_groups = tuple(value_groups)
        self.iteration = 0
        self.samples = 0
        self.elapsed_s = 0.0
        """Training wall time of the stage so far, over resumes [s] (the budget counts it)."""
        self.complete = False
        self.history: list[dict[str, float]] = []
        self.optimizer: torch.optim.Optimizer | None = None
        self.generators: dict[str, torch.Generator] = {}
        self.last_checkpoint: Path | None = None
        self._stop = False
        self._writer = None
        self._git = git_hash()  # the code the run started with, not the tree at each save

    # -- to implement ------------------------------------------------------------------------
    def iterate(self) -> dict[str, float]:
        """One iteration (collect + update); returns its statistics."""
        raise NotImplementedError

    def carried_state(self) -> dict[str, Any]:
        """Tensors carried from one iteration to the next (observation, recurrent state...)."""
        return {}

    def load_carried_state(self, state: Mapping[str, Any]) -> None:
        """Inverse of :meth:`carried_state`."""

    def finish(self) -> None:
        """Called once the stage reaches its end, before its last checkpoint: what the stage
        hands on (for example averaged weights) goes into the model here."""

    # -- checkpoints ---------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path | None:
        """``<run_dir>/<name>.pt`` (None without a run directory)."""
        return None if self.run_dir is None else self.run_dir / f"{self.name}.pt"

    def checkpoint_dict(self) -> dict[str, Any]:
        """The stage's checkpoint (see the module docstring)."""
        assert self.optimizer is not None
        env_state = self.env.state_dict() if hasattr(self.env, "state_dict") else None
        return {
            "format_version": FORMAT_VERSION,
            "stage": self.name,
            "complete": self.complete,
            "iteration": self.iteration,
            "samples": self.samples,
            "elapsed_s": self.elapsed_s,
            "model": to_cpu(self.model.state_dict()),
            "optimizer": to_cpu(self.optimizer.state_dict()),
            "config": self.config_dict,
            "git_hash": self._git,
            "meta": {
                "obs_shapes": {k: list(v) for k, v in dict(self.env.obs_shapes).items()},
                "value_groups": list(self.value_groups),
                "num_envs": int(self.env.num_envs),
                "world_size": 1,
            },
            "rng": capture_rng(self.generators),
            "ranks": [],
            "carried": to_cpu({"env": env_state, **self.carried_state()}),
        }

    def save(self) -> Path | None:
        """Write ``<run_dir>/<name>.pt`` atomically; returns the path (None without a run dir)."""
        path = self.checkpoint_path
        if path is None:
            return None
        self.last_checkpoint = atomic_save(self.checkpoint_dict(), path)
        log.info("%s checkpoint: %s (iteration %d)", self.name, path, self.iteration)
        return self.last_checkpoint

    def load(self, ckpt: Mapping[str, Any]) -> None:
        """Continue from a checkpoint of this stage (exactly, when it carries the env state)."""
        if ckpt.get("stage") != self.name:
            raise CheckpointError(
                f"checkpoint is of stage {ckpt.get('stage')!r}, not {self.name!r}"
            )
        check_model(ckpt["model"], self.model)
        self.model.load_state_dict(ckpt["model"])
        assert self.optimizer is not None
        try:
            self.optimizer.load_state_dict(to_device(ckpt["optimizer"], self.device))
        except (ValueError, KeyError) as err:
            raise CheckpointError(f"optimizer state does not fit this stage: {err}") from err
        self.iteration = int(ckpt["iteration"])
        self.samples = int(ckpt.get("samples", 0))
        self.elapsed_s = float(ckpt.get("elapsed_s", 0.0))
        self.complete = bool(ckpt.get("complete", False))
        restore_rng(ckpt["rng"], self.generators)
        carried = to_device(ckpt.get("carried") or {}, self.device)
        if carried.get("env") is not None and hasattr(self.env, "load_state_dict"):
            if int(ckpt["meta"].get("num_envs", -1)) != int(self.env.num_envs):
                raise CheckpointError(
                    f"{self.name} checkpoint has {ckpt['meta'].get('num_envs')} envs, this "
                    f"stage {self.env.num_envs}"
                )
            self.env.load_state_dict(carried["env"])
            self.load_carried_state(carried)

    # -- logging and the loop -------------------------------------------------------------------
    def log(self, stats: Mapping[str, float]) -> None:
        """Keep ``stats`` in :attr:`history` and write them as ``<name>/<key>`` scalars."""
        self.history.append(dict(stats))
        if self.run_dir is None or not self.tensorboard:
            return
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.run_dir))
        for k, v in stats.items():
            if k != "iteration" and math.isfinite(v):
                self._writer.add_scalar(f"{self.name}/{k}", v, self.iteration)

    def _install_signals(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        old: dict[int, Any] = {}

        def handler(signum, frame):  # noqa: ARG001
            if self._stop:
                signal.signal(signum, old.get(signum, signal.SIG_DFL))
                raise KeyboardInterrupt
            log.warning("signal %d: finishing this iteration, then saving a checkpoint", signum)
            self._stop = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)
        return old

    @property
    def stop_requested(self) -> bool:
        """True once SIGINT / SIGTERM asked the run to stop."""
        return self._stop

    def learn(self, until_s: float | None = None) -> list[dict[str, float]]:
        """Iterate until :attr:`iterations`, the time budget (:attr:`max_time_s` of training
        wall time, counted over resumes) or a signal; checkpoints as the module docstring
        says. ``until_s`` pauses it earlier, once :attr:`elapsed_s` reaches it (a benchmark
        evaluating between chunks). Marks the stage complete when it reached its end
        (iterations or budget), not on a pause or a signal. Returns this call's statistics."""
        start = len(self.history)
        old = self._install_signals()
        bar = None
        if self.progress and self.iteration < self.iterations:
            from tqdm import tqdm

            if self.max_time_s > 0:
                bar = tqdm(total=round(self.max_time_s), initial=round(self.elapsed_s),
                           desc=self.name, unit="s", dynamic_ncols=True)  # fmt: skip
            else:
                bar = tqdm(total=self.iterations, initial=self.iteration, desc=self.name,
                           unit="it", dynamic_ncols=True)  # fmt: skip

        def out_of_budget() -> bool:
            return self.max_time_s > 0 and self.elapsed_s >= self.max_time_s

        def out_of_time() -> bool:
            return out_of_budget() or (until_s is not None and self.elapsed_s >= until_s)

        try:
            mark = time.perf_counter()
            while self.iteration < self.iterations and not self._stop and not out_of_time():
                stats = self.iterate()
                # the iteration and the one before's logging and checkpoint write (all but
                # the stage's last write count against the budget)
                now = time.perf_counter()
                self.elapsed_s += now - mark
                mark = now
                self.iteration += 1
                stats["iteration"] = float(self.iteration)
                self.log(stats)
                timed_out = out_of_time()
                if bar is not None:
                    if self.max_time_s > 0:
                        bar.n = min(bar.total, round(self.elapsed_s))
                        bar.refresh()
                    else:
                        bar.update(1)
                    bar.set_postfix(self.postfix(stats))
                if timed_out:
                    break
                if self.iteration % self.save_interval == 0:
                    self.save()
            self.complete = self.iteration >= self.iterations or out_of_budget()
            if self.complete:
                self.finish()
            self.save()
        finally:
            if bar is not None:
                bar.close()
            for sig, h in old.items():
                signal.signal(sig, h)
            if self._writer is not None:
                self._writer.flush()
        return self.history[start:]

    def postfix(self, stats: Mapping[str, float]) -> dict[str, str]:
        """What the progress bar shows after an iteration."""
        return {"it": str(self.iteration)}

    def close(self) -> None:
        """Close the TensorBoard writer."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
