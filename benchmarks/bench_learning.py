"""Does the ``cpu`` preset learn? Train for a bounded time; track cluttered-easy SR and anchor errors.

Not a test. Trains the ``cpu`` training preset for ``--minutes`` of training wall time and,
before training and every ``--eval-every`` minutes, evaluates the current policy on the
``cluttered-easy`` benchmark setting (fixed evaluation layouts and spawn/goal pairs, goal only at
t = 0, deterministic actions; ``guide.eval``). Prints the curve and writes
``<out>/learning_curve.json`` and ``<out>/learning_curve.png``; the run directory
``<out>/run`` holds the TensorBoard logs and checkpoints (``--resume <out>/run/last.pt``
continues a run). Example (2 CPU cores, about an hour)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_learning.py --minutes 60 --out bench_learning

Curve columns: training iteration, env samples, training wall minutes, cluttered-easy SR [%]
(the paper's: arrival within 0.2 m) and pose SR [%] (the training criterion: also heading within
0.5 rad, held 0.5 s), the mean final distance [m], MTE of the target / spawn / velocity anchors during the evaluation
episodes [m, m, m/s], and the training-episode success rate and anchor errors (from the rollouts).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import logging
import time
from pathlib import Path

import torch

from guide.config.base import override
from guide.config.eval import EvalConfig
from guide.config.rl import get_train_config
from guide.rl.checkpoint import load_checkpoint
from guide.rl.factory import make_runner

log = logging.getLogger("bench_learning")


def evaluate(runner, env_cfg, episodes: int, layouts: int, seed: int, pose: bool = False) -> dict:
    """SR and anchor MTE of the runner's current policy on cluttered-easy (deterministic).

    ``pose``: score with the training success criterion (heading within 0.5 rad, held 0.5 s)
    instead of the paper's SR (arrival within 0.2 m).
    """
    from guide.eval.controllers import PolicyController
    from guide.eval.runner import evaluate_setting

    model = runner.model
    model.eval()
    cfg = EvalConfig(
        layouts=layouts, episodes=episodes, num_envs=episodes, seed=seed, deployment_mode=False
    )
    if pose:
        cfg = dataclasses.replace(
            cfg, success_heading=env_cfg.success_heading, success_hold_s=env_cfg.success_hold_s
        )

    def factory(env):
        return PolicyController(model, env.num_envs, runner.device, deterministic=True)

    with torch.no_grad():
        metrics, _, _ = evaluate_setting(factory, "cluttered-easy", env_cfg, cfg, runner.device)
    return metrics


def _mean_recent(history: list[dict], key: str, n: int = 10) -> float | None:
    vals = [h[key] for h in history[-n:] if key in h]
    return sum(vals) / len(vals) if vals else None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--minutes", type=float, default=60.0, help="training wall time [min]")
    p.add_argument("--eval-every", type=float, default=10.0, help="evaluate every ... [min]")
    p.add_argument("--eval-episodes", type=int, default=64)
    p.add_argument("--eval-layouts", type=int, default=8)
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--out", default="bench_learning")
    p.add_argument("--resume", default=None, help="continue from this checkpoint")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="dotted config override, VALUE a Python literal (repeatable), e.g. "
        "--set env.curriculum.goal_distance_init='(1.0, 6.0)'",
    )
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    over = {"seed": args.seed, "runner.progress": False, "runner.iterations": 10**9}
    if args.num_envs:
        over["runner.num_envs"] = args.num_envs
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set wants KEY=VALUE, got {item!r}")
        try:
            over[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            over[key] = value  # a bare string
    cfg = override(get_train_config(args.preset), over)
    runner = make_runner(cfg, out / "run")
    curve_path = out / "learning_curve.json"
    curve: list[dict] = []
    train_s = 0.0
    if args.resume:
        ckpt = load_checkpoint(args.resume)
        runner.load(ckpt, strict_config=False)
        if curve_path.is_file():
            prev = json.loads(curve_path.read_text())
            curve, train_s = prev["curve"], prev["curve"][-1]["train_min"] * 60.0
    samples_per_it = cfg.ppo.num_steps * cfg.runner.num_envs

    def record() -> None:
        t0 = time.perf_counter()
        m = evaluate(runner, cfg.env, args.eval_episodes, args.eval_layouts, args.eval_seed)
        m_pose = evaluate(
            runner, cfg.env, args.eval_episodes, args.eval_layouts, args.eval_seed, pose=True
        )
        row = {
            "iteration": runner.iteration,
            "samples": runner.iteration * samples_per_it,
            "train_min": train_s / 60.0,
            "eval_sr": m["sr"],
            "eval_sr_pose": m_pose["sr"],
            "eval_final_distance_m": m["final_distance_m"],
            "eval_mte_target_m": m["mte_target_m"],
            "eval_mte_spawn_m": m["mte_spawn_m"],
            "eval_mte_velocity_mps": m["mte_velocity_mps"],
            "eval_cr": m["cr"],
            "train_success": _mean_recent(runner.history, "episode/success"),
            "train_goal_error_m": _mean_recent(runner.history, "anchor/goal_error_m"),
            "train_spawn_error_m": _mean_recent(runner.history, "anchor/spawn_error_m"),
            "train_vel_error": _mean_recent(runner.history, "anchor/vel_error"),
            "terrain_level": _mean_recent(runner.history, "env/curriculum/terrain_level", 1),
            "goal_distance_max": _mean_recent(
                runner.history, "env/curriculum/goal_distance_max", 1
            ),
            "eval_s": time.perf_counter() - t0,
        }
        curve.append(row)

        def f(v, d=2):
            return "-" if v is None else f"{v:.{d}f}"

        print(
            f"it {row['iteration']:5d}  {row['train_min']:6.1f} min  SR {f(row['eval_sr'], 1)} % "
            f"(pose {f(row['eval_sr_pose'], 1)} %)  "
            f"final d {f(row['eval_final_distance_m'])} m  MTE target {f(row['eval_mte_target_m'])} m "
            f"spawn {f(row['eval_mte_spawn_m'])} m vel {f(row['eval_mte_velocity_mps'])} m/s  "
            f"train success {f(row['train_success'])}  level {f(row['terrain_level'])}  "
            f"goal max {f(row['goal_distance_max'])} m",
            flush=True,
        )
        out.mkdir(parents=True, exist_ok=True)
        curve_path.write_text(json.dumps({"preset": args.preset, "curve": curve}, indent=2))

    if not curve:
        record()
    budget = args.minutes * 60.0
    while train_s < budget:
        chunk = min(args.eval_every * 60.0, budget - train_s)
        runner.rcfg = override(runner.rcfg, {"max_time_s": chunk})
        t0 = time.perf_counter()
        runner.learn(10**9)
        train_s += time.perf_counter() - t0
        record()
        if runner.stop_requested:  # Ctrl-C / SIGTERM: the runner saved a checkpoint
            break
    try:
        from guide.eval.plots import save_learning_curve

        keys = [
            "eval_sr",
            "eval_sr_pose",
            "eval_final_distance_m",
            "eval_mte_target_m",
            "eval_mte_spawn_m",
            "eval_mte_velocity_mps",
            "train_success",
        ]
        hist = {"train_min": [r["train_min"] for r in curve]}
        for k in keys:
            hist[k] = [float("nan") if r[k] is None else r[k] for r in curve]
        save_learning_curve(hist, out / "learning_curve.png", "train_min")
    except Exception as err:  # the plot is a convenience; the JSON is the result
        log.warning("no plot: %s", err)
    runner.close()


if __name__ == "__main__":
    main()
