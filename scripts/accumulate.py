"""One round of accumulated training: resume from models/<preset>-<variant>.pt, train, evaluate,
and ship (optionally commit) the result only when it scores higher. See guide.workflows.accumulate.

    python scripts/accumulate.py --preset paper --device cuda --minutes 50 --commit   # a GPU session
    python scripts/accumulate.py --preset cpu --minutes 90 --commit  # a CPU round: DAgger + PPO
    python scripts/accumulate.py --preset cpu --candidate runs/<run>/last.pt          # score a finished run
    python scripts/accumulate.py --preset cpu --candidate runs/<run>/dagger.pt --fresh  # ... trained from scratch
    python scripts/accumulate.py --preset cpu --models models/lineage-2  # a second lineage, from scratch
    python scripts/accumulate.py --preset cpu --promote models/lineage-2  # ... ships when it scores higher
    python scripts/accumulate.py --preset cpu --promote models/lineage-2 --evaluate \
        --episodes 1000 --layouts 50 --protocol-seed 2  # ... higher on other episodes
    python scripts/accumulate.py --preset cpu --stages dagger --minutes 13.8 --max-minutes 240
    python scripts/accumulate.py --preset cpu --candidate runs/<run>/dagger.pt --confirm-seed 4  # decided on other episodes
    python scripts/accumulate.py --preset cpu --promote models/lineage-3 --max-minutes 240  # budget
    python scripts/accumulate.py --preset cpu --rescore --settings ...  # the record under another protocol
    python scripts/accumulate.py --preset cpu --stages dagger --physics-gap none  # surrogate only
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys

from guide.config.base import parse_overrides
from guide.workflows.accumulate import (
    SHIPPING_PROTOCOL,
    Protocol,
    RoundResult,
    accumulate,
    promote,
    rescore,
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", default="cpu", help="training preset (smoke, cpu, cpu-ppo, paper)")
    p.add_argument("--variant", default="full")
    p.add_argument("--models", default="models", help="folder of shipped checkpoints")
    p.add_argument("--minutes", type=float, default=60.0, help="training wall time [min]")
    p.add_argument("--candidate", help="score this checkpoint instead of training")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="runs", help="parent folder of the run directory")
    p.add_argument("--seed", type=int, default=0)
    default = SHIPPING_PROTOCOL
    p.add_argument("--settings", default=",".join(default.settings), help="scoring protocol")
    p.add_argument("--episodes", type=int, default=default.episodes, help="... per setting")
    p.add_argument("--layouts", type=int, default=default.layouts, help="... per setting")
    p.add_argument("--protocol-seed", type=int, default=default.seed,
                   help="... and the seed of its episodes")  # fmt: skip
    p.add_argument("--cr-limit", type=_optional_float, default=default.cr_limit,
                   help="collision rate [%%] above which each point costs a setting's SR a "
                        "point of the score ('none': the mean SR alone)")  # fmt: skip
    p.add_argument("--physics-gap", type=_optional_float, default=default.physics_gap,
                   metavar="POINTS",
                   help="the physics settings also play through MuJoCo; every SR point one "
                        "loses there beyond POINTS costs the score a point, spread over the "
                        "settings (default %(default)s, half the benchmark's 10; 'none': no "
                        "MuJoCo)")  # fmt: skip
    p.add_argument("--physics-episodes", type=int, default=default.physics_episodes,
                   help="... episodes each (cluttered-easy, maze-easy)")  # fmt: skip
    p.add_argument("--commit", action="store_true", help="git-commit what ships")
    p.add_argument(
        "--stages",
        help="a staged preset's stages for this round, e.g. dagger,ppo (default: all from "
        "scratch, all but estimator when continuing the shipped model)",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override of the training run, e.g. dagger.beta_time_fraction=0.5 "
                        "(a round continuing the shipped model starts its curricula over their "
                        "whole range unless these name them)")  # fmt: skip
    p.add_argument(
        "--fresh",
        action="store_true",
        help="the --candidate was trained from scratch: if it ships, it starts a new lineage",
    )
    p.add_argument(
        "--promote",
        metavar="DIR",
        help="train nothing: ship DIR's model (another lineage's models folder) in place of "
        "--models' when its record scores higher under the same protocol",
    )
    p.add_argument(
        "--evaluate",
        action="store_true",
        help="with --promote: evaluate both models under the protocol given (--settings, "
        "--episodes, --layouts, --protocol-seed) and compare those scores instead of the "
        "records' (episodes that neither lineage's rounds were selected on)",
    )
    p.add_argument(
        "--confirm-seed",
        type=int,
        metavar="SEED",
        help="a round: decide on other episodes than the protocol's, this seed's (the protocol's "
        "settings, --confirm-episodes over --confirm-layouts), both models evaluated on them; "
        "the record keeps the protocol's score",
    )
    p.add_argument("--confirm-episodes", type=int, default=1000, help="... per setting")
    p.add_argument("--confirm-layouts", type=int, default=50, help="... per setting")
    p.add_argument(
        "--max-minutes",
        type=float,
        metavar="MIN",
        help="a training budget [min] for a whole lineage (the benchmark's: 240): a round that "
        "would take the shipped lineage past it is refused before it trains; with --promote, "
        "DIR's lineage must be within it, and a shipped lineage over it is replaced whatever "
        "the scores",
    )
    p.add_argument(
        "--rescore",
        action="store_true",
        help="train nothing: score --models' shipped model under --settings / --episodes / "
        "--layouts and make that its record's protocol (the lineage unchanged)",
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    protocol = Protocol(
        tuple(args.settings.split(",")), args.episodes, args.layouts, args.protocol_seed,
        cr_limit=args.cr_limit, physics_gap=args.physics_gap,
        physics_episodes=args.physics_episodes,
    )  # fmt: skip
    if args.evaluate and not args.promote:
        p.error("--evaluate goes with --promote")
    if args.max_minutes is not None and args.rescore:
        p.error("--max-minutes goes with a round or --promote, not --rescore")
    if args.confirm_seed is not None and (args.promote or args.rescore):
        p.error("--confirm-seed goes with a round (use --evaluate with --promote)")
    confirm = None
    if args.confirm_seed is not None:
        confirm = dataclasses.replace(protocol, episodes=args.confirm_episodes,
                                      layouts=args.confirm_layouts, seed=args.confirm_seed)  # fmt: skip
    if args.promote:
        res = promote(args.promote, args.preset, args.variant, args.models, args.commit,
                      protocol if args.evaluate else None, args.device,
                      args.max_minutes)  # fmt: skip
        return _report(res)
    if args.rescore:
        res = rescore(args.preset, args.variant, args.models, protocol, args.device, args.commit)
        return _report(res, "the record now holds this protocol")
    res = accumulate(
        args.preset,
        args.variant,
        args.models,
        args.minutes,
        args.candidate,
        protocol,
        args.device,
        args.out,
        seed=args.seed,
        commit=args.commit,
        stages=tuple(args.stages.split(",")) if args.stages else None,
        fresh=args.fresh,
        overrides=parse_overrides(args.set),
        max_minutes=args.max_minutes,
        confirm=confirm,
    )
    return _report(res)


def _optional_float(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def _report(res: RoundResult, verdict: str | None = None) -> int:
    """Print what a round did; the exit status."""
    prev = "none" if res.previous is None else f"{res.previous:.2f}"
    verdict = verdict or ("shipped" if res.shipped else "kept the previous checkpoint")
    print(f"score {res.score:.2f} (previous {prev}): {verdict}")
    if res.confirmed is not None:
        c = res.confirmed
        print(f"  decided under {c['protocol']}: {c['score']:.2f} against the shipped "
              f"{c['replaced_score']:.2f}")  # fmt: skip
    for setting, m in res.metrics.items():
        keys = ("sr", "cr", "at_s", "mte_target_m", "mte_velocity_mps")
        figures = (f"{k} {m[k]:.3g}" for k in keys if m.get(k) is not None)
        print(f"  {setting}: {', '.join(figures)}")
    for f in res.files:
        print(f"  {f}")
    return 0


if __name__ == "__main__":
    from guide.cli.errors import run_guarded

    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a kill cleans up as Ctrl-C does
    sys.exit(run_guarded("accumulate", main, sys.argv[1:]))
