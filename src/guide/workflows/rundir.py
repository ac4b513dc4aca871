"""Where a training run writes: a fresh run directory, or the run a ``--resume`` continues.

A run directory holds one run: ``config.json``, its checkpoints (``last.pt`` of the PPO stage,
``estimator.pt`` / ``dagger.pt`` of the supervised stages, ``model_<iteration>.pt``) and its
TensorBoard event files. Two runs never share one (the second would replace the first's
``last.pt`` and ``config.json`` and mix both runs' events). :func:`plan_run_dir` decides:

- ``--resume`` of a run's latest checkpoint (the last of its stage checkpoints present:
  ``last.pt``, else ``dagger.pt``, else ``estimator.pt``) continues that run in its own
  directory: checkpoints are replaced, events appended;
- ``--resume`` of an older checkpoint (``model_000005.pt`` of a run at iteration 10, an earlier
  stage's) or of one outside a run directory (``models/cpu-full.pt``) writes a new run
  directory: beside the old run, or under ``runner.out``;
- any other directory that exists and is not empty is refused (:class:`RunDirError`) unless
  ``force`` replaces the earlier run: its checkpoints, ``config.json`` and event files are
  deleted first (the checkpoint being resumed from is kept).

``guide.workflows.accumulate`` and ``guide demo`` name fresh run directories themselves and
do not go through this check.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

from guide.config.base import ConfigError, override
from guide.config.rl import STAGES, TrainConfig
from guide.workflows.factory import default_run_dir
from guide.workflows.recipe import stage_checkpoint_names

__all__ = [
    "RunDir",
    "RunDirError",
    "clear_run_dir",
    "is_run_dir",
    "latest_checkpoint",
    "plan_run_dir",
    "run_files",
]

log = logging.getLogger(__name__)

_ALL_STAGES = TrainConfig(stages=STAGES)


class RunDirError(ConfigError):
    """The run directory a command would write holds another run."""


@dataclasses.dataclass(frozen=True)
class RunDir:
    """What :func:`plan_run_dir` decided."""

    path: Path
    """The run directory to write."""
    continues: bool
    """The resumed run goes on in its own directory (its latest checkpoint was given)."""
    note: str
    """The decision in words, for the log."""


def run_files(path: Path) -> list[Path]:
    """The files of a run in ``path``: ``config.json``, stage checkpoints, ``model_*.pt``
    and TensorBoard event files (what :func:`clear_run_dir` deletes)."""
    if not path.is_dir():
        return []
    names = ["config.json", *stage_checkpoint_names(_ALL_STAGES)]
    found = [path / n for n in names if (path / n).is_file()]
    found += sorted(path.glob("model_*.pt")) + sorted(path.glob("events.out.tfevents.*"))
    return found


def is_run_dir(path: Path) -> bool:
    """``path`` is a folder holding a run's files (:func:`run_files`)."""
    return bool(run_files(path))


def latest_checkpoint(run_dir: Path, cfg: TrainConfig) -> Path | None:
    """The latest checkpoint of a run of ``cfg`` in ``run_dir``: the last of its stage
    checkpoints (:func:`guide.workflows.recipe.stage_checkpoint_names`) present, else None."""
    for name in reversed(stage_checkpoint_names(cfg)):
        if (run_dir / name).is_file():
            return run_dir / name
    return None


def plan_run_dir(
    cfg: TrainConfig,
    resume: str | Path | None = None,
    explicit: bool = False,
    force: bool = False,
) -> RunDir:
    """The run directory of a training run (the rules of the module docstring).

    Args:
        cfg: the run config; ``runner.out`` / ``runner.run_name`` name the directory when
            ``explicit`` or without ``resume`` (an empty name: a fresh timestamped one).
        resume: the checkpoint the run continues from, if any.
        explicit: the command line named the directory (``--out``, ``--runner.out``,
            ``--runner.run-name``); else a resume picks it from the checkpoint's place.
        force: replace an earlier run in the directory instead of refusing.

    Raises:
        RunDirError: the directory exists, is not empty and the run does not continue there
            (without ``force``).
    """
    src = Path(resume).resolve() if resume is not None else None
    home = src.parent if src is not None and is_run_dir(src.parent) else None
    latest = home is not None and latest_checkpoint(home, cfg) == src
    if src is None or explicit:
        path = default_run_dir(cfg)
    elif latest:
        path = home
    else:  # an older checkpoint, or one outside a run: a new run beside it / under runner.out
        out = home.parent if home is not None else Path(cfg.runner.out)
        path = default_run_dir(override(cfg, {"runner.out": str(out), "runner.run_name": ""}))
    continues = latest and path.resolve() == home
    if continues:
        note = f"continuing the run in {path} from its latest checkpoint {src.name}"
    elif src is None:
        note = f"new run directory {path}"
    elif home is None:
        note = f"{src} is not in a run directory: the resumed run writes a new one, {path}"
    else:
        note = (
            f"{src.name} is not the latest checkpoint of {home} "
            f"({latest_checkpoint(home, cfg) or 'none'}): the resumed run writes {path}"
        )
    if not continues and _occupied(path):
        if not force:
            raise RunDirError(_refusal(path, cfg))
        clear_run_dir(path, keep=src)
        note += " (--force: the earlier run's files there were deleted)"
    return RunDir(path, continues, note)


def _occupied(path: Path) -> bool:
    return path.exists() and (not path.is_dir() or any(path.iterdir()))


def _refusal(path: Path, cfg: TrainConfig) -> str:
    if not path.is_dir():
        return f"run directory {path} exists and is not a folder; choose another --out"
    files = run_files(path)
    what = ", ".join(p.name for p in files[:4]) + (" ..." if len(files) > 4 else "")
    head = (
        f"run directory {path} already holds a run ({what})"
        if files
        else f"run directory {path} is not empty"
    )
    latest = latest_checkpoint(path, cfg)
    hint = f"continue it with --resume {latest}, " if latest is not None else ""
    return (
        f"{head}; a second run there would replace its checkpoints and config.json and mix "
        f"TensorBoard events: {hint}choose another --runner.run-name / --out, or pass "
        "--force to replace it"
    )


def clear_run_dir(path: Path, keep: Path | None = None) -> list[Path]:
    """Delete the run files of ``path`` (:func:`run_files`) except ``keep``; returns them."""
    keep = keep.resolve() if keep is not None else None
    removed = [p for p in run_files(path) if p.resolve() != keep]
    for p in removed:
        p.unlink()
    if removed:
        log.warning("--force: deleted %d file(s) of the earlier run in %s", len(removed), path)
    return removed
