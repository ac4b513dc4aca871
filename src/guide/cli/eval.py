"""``guide eval``: benchmark a checkpoint or a baseline on the paper's settings.

Examples::

    guide eval --checkpoint runs/cpu/last.pt --setting all --json out.json --plots plots/
    guide eval --baseline oracle --setting maze-hard --layouts 10 --episodes 100
    guide eval --checkpoint models/cpu-full.pt --drive oracle --setting all --no-deployment
    guide eval --checkpoint runs/cpu/last.pt --setting cluttered-easy --backend mujoco
"""

from __future__ import annotations

import argparse
import sys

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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.drive and not args.checkpoint:
        print("guide eval: --drive needs --checkpoint", file=sys.stderr)
        return 2
    if args.stochastic and args.deterministic:
        print("guide eval: --stochastic and --deterministic exclude each other", file=sys.stderr)
        return 2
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
        print(f"guide eval: {err}", file=sys.stderr)
        return 2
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
    md = write_results({row: results}, args.json, args.markdown, extra={"eval": vars(args)})
    print(md)
    return 0
