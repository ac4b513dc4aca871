"""``guide eval``: benchmark a checkpoint or a baseline on the paper's settings.

Examples::

    guide eval --checkpoint runs/cpu/last.pt --setting all --json out.json --plots plots/
    guide eval --baseline oracle --setting maze-hard --layouts 10 --episodes 100
    guide eval --checkpoint models/cpu-full.pt --drive oracle --setting all --no-deployment
    guide eval --checkpoint runs/cpu/last.pt --setting cluttered-easy --backend mujoco

Bad input -- sizes (``--layouts``, ``--episodes``, ``--num-envs`` >= 1, episodes >= layouts),
the device, the checkpoint, an output (``--json``, ``--markdown``, ``--plots``) that cannot be
written -- is refused before the first episode (exit 2, one line on stderr). The tables are
printed before the files are written; a write that fails at the end exits 1.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from guide.cli.errors import one_line
from guide.config.base import ConfigError, require_device
from guide.config.eval import SETTINGS, EvalConfig


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guide eval", description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="checkpoint of a training run (e.g. runs/<run>/last.pt)")
    src.add_argument(
        "--baseline", choices=("oracle", "classical", "explorer"), help="a non-learned baseline"
    )
    p.add_argument(
        "--drive",
        choices=("oracle", "classical", "explorer"),
        help="with --checkpoint: this baseline drives and the checkpoint only estimates its "
        "anchors (the estimator's MTE along the baseline's trajectories)",
    )
    p.add_argument("--setting", default="all", choices=(*SETTINGS, "all"))
    d = EvalConfig()
    p.add_argument("--layouts", type=int, default=d.layouts, help="layouts per setting")
    p.add_argument("--episodes", type=int, default=d.episodes, help="episodes per setting")
    p.add_argument("--seed", type=int, default=d.seed, help="evaluation seed (layouts, pairs)")
    p.add_argument("--num-envs", type=int, default=d.num_envs, help="episodes run in parallel")
    p.add_argument(
        "--success-heading",
        type=float,
        default=d.success_heading,
        help="yaw error allowed at success [rad]; default pi = any (the paper's SR)",
    )
    p.add_argument(
        "--success-hold-s",
        type=float,
        default=d.success_hold_s,
        help="time to hold success [s]; default 0 = first arrival (0.5 with --success-heading "
        "0.5 = the training criterion)",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", help="write metrics as JSON")
    p.add_argument("--markdown", help="write the tables as markdown")
    p.add_argument("--plots", help="folder for trajectory plots and an episode animation")
    p.add_argument("--samples", type=int, default=8, help="episodes per trajectory plot")
    p.add_argument(
        "--stochastic", action="store_true", help="sample actions (default: --deterministic)"
    )
    p.add_argument("--deterministic", action="store_true", help="mean actions (the default)")
    p.add_argument("--no-deployment", action="store_true", help="skip the FD (halt-rule) pass")
    p.add_argument("--no-noise", action="store_true", help="turn the depth noise off")
    p.add_argument("--backend", choices=("surrogate", "mujoco"), help="locomotion backend")
    return p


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


def check_outputs(args: argparse.Namespace) -> None:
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
    args = build_parser().parse_args(argv)
    if args.drive and not args.checkpoint:
        print("guide eval: --drive needs --checkpoint", file=sys.stderr)
        return 2
    if args.stochastic and args.deterministic:
        print("guide eval: --stochastic and --deterministic exclude each other", file=sys.stderr)
        return 2
    if args.samples < 0:
        raise ConfigError(f"--samples must be >= 0, got {args.samples}")
    require_device(args.device)
    from tqdm import tqdm

    from guide.eval.report import resolve_settings, run_benchmark, write_results
    from guide.workflows.evaluate import controller_factory

    cfg = EvalConfig(
        layouts=args.layouts,
        episodes=args.episodes,
        seed=args.seed,
        num_envs=args.num_envs,
        deterministic=not args.stochastic,
        deployment_mode=not args.no_deployment,
        depth_noise=not args.no_noise,
        success_heading=args.success_heading,
        success_hold_s=args.success_hold_s,
    )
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
        write_results({row: results}, args.json, args.markdown, extra={"eval": vars(args)})
    except OSError as err:
        print(f"guide eval: writing the results failed: {err}", file=sys.stderr)
        return 1
    return 0
