"""``guide eval``: benchmark a checkpoint or a baseline on the paper's settings.

Examples::

    guide eval --checkpoint runs/cpu/last.pt --setting all --json out.json --plots plots/
    guide eval --baseline oracle --setting maze-hard --layouts 10 --episodes 100
    guide eval --checkpoint models/cpu-full.pt --drive oracle --setting all --no-deployment-mode
    guide eval --checkpoint runs/cpu/last.pt --setting cluttered-easy --backend mujoco

The flags are the fields of :class:`Args` (tyro); those of
:class:`guide.config.eval.EvalConfig` carry no prefix (``--layouts``, ``--episodes``,
``--num-envs``, ``--success-heading``, ``--no-deterministic`` = sampled actions,
``--no-deployment-mode`` = skip the FD pass, ``--no-depth-noise``, ...).

Bad input -- sizes (``--layouts``, ``--episodes``, ``--num-envs`` >= 1, episodes >= layouts),
the device, the checkpoint, an output (``--json``, ``--markdown``, ``--plots``) that cannot be
written -- is refused before the first episode (exit 2, one line on stderr). The tables are
printed before the files are written; a write that fails at the end exits 1.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path
from typing import Annotated, Literal

import tyro

from guide.cli.errors import one_line
from guide.config.base import ConfigError, require_device, to_dict
from guide.config.eval import SETTINGS, EvalConfig

Baseline = Literal["oracle", "classical", "explorer"]
Setting = Literal[(*SETTINGS, "all")]  # type: ignore[valid-type]


@dataclasses.dataclass(frozen=True)
class Args:
    """Benchmark a checkpoint or a baseline on the paper's settings."""

    checkpoint: str | None = None
    """Checkpoint of a training run (e.g. runs/<run>/last.pt); give it or --baseline."""
    baseline: Baseline | None = None
    """A non-learned baseline instead of a checkpoint."""
    drive: Baseline | None = None
    """With --checkpoint: this baseline drives and the checkpoint only estimates its anchors
    (the estimator's MTE along the baseline's trajectories)."""
    setting: Setting = "all"
    """Benchmark setting, or all four."""
    eval: Annotated[EvalConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=EvalConfig
    )
    """How the benchmark is sized and scored (its flags without a prefix: --layouts,
    --episodes, --num-envs, --no-deterministic, --no-deployment-mode, --no-depth-noise, ...)."""
    device: str = "cpu"
    """Torch device: cpu, cuda, cuda:N, mps."""
    json: str | None = None
    """Write the metrics as JSON to this file."""
    markdown: str | None = None
    """Write the tables as markdown to this file."""
    plots: str | None = None
    """Folder for trajectory plots and an episode animation."""
    samples: int = 8
    """Episodes per trajectory plot [count, >= 0]."""
    backend: Literal["surrogate", "mujoco"] | None = None
    """Locomotion backend; None: the env config's."""

    def check(self) -> None:
        """Raise ConfigError for a bad value or combination (run after tyro, whose own
        rendering of a ``__post_init__`` error would not be the one-line message)."""
        if (self.checkpoint is None) == (self.baseline is None):
            raise ConfigError(
                "give exactly one of --checkpoint CKPT or --baseline {oracle,classical,explorer}"
            )
        if self.drive is not None and self.checkpoint is None:
            raise ConfigError("--drive needs --checkpoint")
        if self.samples < 0:
            raise ConfigError(f"--samples must be >= 0, got {self.samples}")


def parse(argv: list[str] | None = None) -> Args:
    """``guide eval``'s arguments; tyro exits 2 on a malformed command line (0 on --help), a
    bad combination or size raises ConfigError."""
    args = tyro.cli(Args, args=argv, prog="guide eval")
    args.check()
    return args


def check_output_file(path: str, option: str) -> None:
    """Raise ConfigError unless ``path`` can be written as a file (its folder is created, a
    probe file opened for appending and removed again when it was not there)."""
    target = Path(path)
    if target.is_dir():
        raise ConfigError(f"{option} {path}: is a directory, not a file")
    existed = target.exists()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target, "a"):
            pass
    except OSError as err:
        raise ConfigError(f"{option} {path}: cannot write there ({err.strerror or err})") from err
    if not existed:
        target.unlink()


def check_output_dir(path: str, option: str) -> None:
    """Raise ConfigError unless files can be written in folder ``path`` (created)."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        raise ConfigError(f"{option} {path}: cannot write there ({err.strerror or err})") from err


def check_outputs(args: Args) -> None:
    """Every output of the command is writable: checked before the first episode."""
    for option in ("json", "markdown"):
        if getattr(args, option):
            check_output_file(getattr(args, option), f"--{option}")
    if args.plots:
        check_output_dir(args.plots, "--plots")


def main(argv: list[str] | None = None) -> int:
    """Run ``guide eval``. Exit codes (``guide.cli.errors``): 0 done; 2 bad input (options,
    sizes, checkpoint, device, an output that cannot be written), all checked before the
    first episode; 1 writing the results failed at the end (the tables are printed first)."""
    args = parse(argv)
    cfg = args.eval
    require_device(args.device)
    from tqdm import tqdm

    from guide.eval.report import resolve_settings, run_benchmark, write_results
    from guide.workflows.evaluate import controller_factory

    try:
        settings = resolve_settings(args.setting)
        factory, env_cfg, row = controller_factory(
            args.checkpoint, args.baseline, args.device, cfg.deterministic, cfg.seed,
            args.drive,
        )  # fmt: skip
    except (ValueError, FileNotFoundError) as err:
        print(f"guide eval: {one_line(str(err))}", file=sys.stderr)
        return 2
    check_outputs(args)  # before the first episode
    bars: dict[str, tqdm] = {}

    def progress(name: str, done: int, total: int) -> None:
        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = tqdm(total=total, desc=name, unit="ep", leave=True)
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()

    results = run_benchmark(
        factory,
        env_cfg,
        settings,
        cfg,
        args.device,
        args.plots,
        args.samples,
        args.backend,
        progress,
    )
    print(write_results({row: results}))  # the tables first: a failed write loses nothing
    try:
        write_results({row: results}, args.json, args.markdown, extra={"eval": to_dict(args)})
    except OSError as err:
        print(f"guide eval: writing the results failed: {err}", file=sys.stderr)
        return 1
    return 0
