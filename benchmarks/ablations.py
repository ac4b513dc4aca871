"""Train and evaluate every ablation variant of the paper and assemble Tables 1 and 2.

Each variant is trained with the same preset, seed and wall-time budget, then evaluated on the
same benchmark episodes (layouts and spawn/goal pairs fixed by ``--eval-seed``); the oracle and
classical baselines are added as reference rows. Results go to ``OUT/ablations.json`` and
``OUT/ablations.md``; each run keeps its own folder (checkpoints, TensorBoard) under ``OUT``.

Examples::

    # paper scale on a GPU (hours per variant)
    python benchmarks/ablations.py --preset paper --minutes 240 --out runs/ablations
    # a CPU smoke of the whole pipeline (minutes)
    python benchmarks/ablations.py --preset cpu --minutes 2 --layouts 2 --episodes 8 \
        --settings cluttered-easy maze-easy --out /tmp/ablations
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from guide.config.eval import SETTINGS, EvalConfig
from guide.config.networks import VARIANTS
from guide.eval.report import run_benchmark, write_results
from guide.workflows.demo import DemoConfig, train
from guide.workflows.evaluate import controller_factory

ROW_NAMES = {
    "full": "GUIDE (Full)",
    "no-high-freq": "(i) w/o High-Freq. Prop",
    "no-target": "(ii) w/o Target Prediction",
    "no-spawn": "(iii) w/o Spawn Prediction",
    "no-velocity": "(iv) w/o Velocity Prediction",
    "single-critic": "(v) w/o Multi-Critic",
    "gt-inference": "(vi) GUIDE-GT-Inference",
    "gt-train": "(vii) GUIDE-GT-Train",
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--variants", nargs="+", default=list(ROW_NAMES), choices=list(VARIANTS))
    p.add_argument("--minutes", type=float, default=60.0, help="training wall time per variant")
    p.add_argument("--num-envs", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    p.add_argument("--layouts", type=int, default=50)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="evaluation device")
    p.add_argument("--no-baselines", action="store_true")
    p.add_argument("--out", default="runs/ablations")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = Path(args.out)
    ecfg = EvalConfig(layouts=args.layouts, episodes=args.episodes, seed=args.eval_seed)
    results: dict[str, dict] = {}
    for variant in args.variants:
        dcfg = DemoConfig(
            out=str(out / variant),
            minutes=args.minutes,
            preset=args.preset,
            variant=variant,
            num_envs=args.num_envs,
            seed=args.seed,
        )
        ckpt, _history = train(dcfg, out / variant)
        factory, env_cfg, _ = controller_factory(str(ckpt), None, args.device)
        results[ROW_NAMES[variant]] = run_benchmark(
            factory, env_cfg, args.settings, ecfg, args.device
        )
        write_results(results, out / "ablations.json", out / "ablations.md")  # after every variant
    if not args.no_baselines:
        for baseline in ("oracle", "classical"):
            factory, env_cfg, name = controller_factory(None, baseline, args.device)
            results[name] = run_benchmark(factory, env_cfg, args.settings, ecfg, args.device)
    md = write_results(results, out / "ablations.json", out / "ablations.md")
    print(md)
    print(json.dumps({"out": str(out)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
