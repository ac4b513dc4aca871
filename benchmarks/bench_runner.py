"""Onboard runner latency: one 10 Hz ``GuidePolicyRunner.step`` on one CPU thread, batch 1.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_runner.py --steps 500

For each network preset (``small``, ``paper``) it exports a randomly initialised GUIDE actor
(latency does not depend on the weights), then times, per 10 Hz step:

- ``step``: ``runner.step(depth)`` — preprocessing, buffer updates, the ONNX graph, the
  command filter and the halt rule;
- ``step+push``: the same plus pushing the 20 proprio frames of that step one by one
  (``push_proprio`` at 200 Hz, as a robot's control loop does);
- ``graph``: ``session.run`` alone on the same inputs;
- ``preprocess``: the depth preprocessing alone;
- ``torch_act``: ``model.act`` in torch eager, for comparison (one thread too).

Depth frames are 240x424 (a D435i stream, 4x the camera model) unless ``--depth-k 1``.
Prints median and p99 in milliseconds; ``--json FILE`` writes
``{"runner_step_ms": {"small": {"median": ..., "p99": ...}, ...}, ...}`` with the sizes used.
Timings on a shared machine are noisy: report them as such.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from guide.config.networks import NETWORK_PRESETS
from guide.config.rl import TrainConfig
from guide.contracts import observation_shapes
from guide.deploy.export import export_onnx
from guide.deploy.runner import GuidePolicyRunner
from guide.networks import GuideActorCritic

OBS_SHAPES = observation_shapes()
"""The default env's observation shapes (``guide.contracts``)."""


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "n": len(a)}


def bench(preset: str, steps: int, warmup: int, depth_k: int, tmp: Path) -> dict[str, dict]:
    torch.manual_seed(0)
    net = NETWORK_PRESETS[preset]
    model = GuideActorCritic(net, "full", OBS_SHAPES).eval()
    with torch.no_grad():  # keep the target estimate far from the halt radius
        model.anchor_heads["goal"][-1].bias.add_(torch.tensor([5.0, 0.0, 0.0]))
    path = tmp / f"{preset}.onnx"
    export_onnx(model, TrainConfig(network=net), path, git=("bench", False))
    runner = GuidePolicyRunner(path, num_threads=1)
    cam = runner.camera
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 6.0, size=(steps + warmup, depth_k * cam.height, depth_k * cam.width))
    depth = depth.astype(np.float32)
    frames = rng.normal(0, 0.3, size=(steps + warmup, 20, 46)).astype(np.float32)
    runner.reset([5.0, 1.0, 0.0])
    runner.push_proprio(frames[0, -1])
    state = model.initial_state(1, "cpu")
    names = runner._out_names
    t_step, t_full, t_pre, t_graph, t_torch = [], [], [], [], []
    # the runner measurements are interleaved per iteration, so machine noise hits them alike
    for i in range(steps + warmup):
        t0 = time.perf_counter()
        out = runner.step(depth[i])
        t1 = time.perf_counter()
        for f in frames[i]:
            runner.push_proprio(f)
        t2 = time.perf_counter()
        runner.preprocess(depth[i])
        t3 = time.perf_counter()
        obs = runner.observation()
        feed = {**obs, **runner._state}
        t4 = time.perf_counter()
        runner._sess.run(names, feed)
        t5 = time.perf_counter()
        if not out.ok or out.halt:
            raise RuntimeError(f"benchmark step {i} did not run the policy: {out}")
        if i >= warmup:
            t_step.append((t1 - t0) * 1e3)
            t_full.append((t2 - t0) * 1e3)
            t_pre.append((t3 - t2) * 1e3)
            t_graph.append((t5 - t4) * 1e3)
    # torch eager in its own loop: its weights would evict the graph's from the CPU caches
    obs_t = {k: torch.as_tensor(v) for k, v in runner.observation().items()}
    with torch.inference_mode():
        for i in range(steps + warmup):
            t6 = time.perf_counter()
            state = model.act(obs_t, state, deterministic=True).state
            if i >= warmup:
                t_torch.append((time.perf_counter() - t6) * 1e3)
    params = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("critic"))
    return {
        "step": _stats(t_step),
        "step+push": _stats(t_full),
        "graph": _stats(t_graph),
        "preprocess": _stats(t_pre),
        "torch_act": _stats(t_torch),
        "actor_params": {"median": float(params), "p99": float(params), "n": 1},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", nargs="+", default=["small", "paper"], choices=NETWORK_PRESETS)
    p.add_argument("--steps", type=int, default=500, help="timed 10 Hz steps per preset")
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--depth-k", type=int, default=4, help="depth frame = k x (60 x 106)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets:
            results[preset] = bench(preset, args.steps, args.warmup, args.depth_k, Path(tmp))
    h, w = 60 * args.depth_k, 106 * args.depth_k
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"runner latency per 10 Hz step, batch 1, 1 thread, depth {h}x{w} (ms); load average "
        f"{load:.1f} on {os.cpu_count()} cores (a loaded machine inflates every figure)"
    )
    print(f"{'preset':<8} {'what':<11} {'median':>8} {'p99':>8}")
    for preset, r in results.items():
        print(f"{preset:<8} actor parameters: {int(r['actor_params']['median']):,}")
        for what in ("step", "step+push", "graph", "preprocess", "torch_act"):
            print(f"{preset:<8} {what:<11} {r[what]['median']:8.3f} {r[what]['p99']:8.3f}")
    if args.json:
        doc = {
            "runner_step_ms": {k: r["step"] for k, r in results.items()},
            "runner_step_with_push_ms": {k: r["step+push"] for k, r in results.items()},
            "runner_graph_ms": {k: r["graph"] for k, r in results.items()},
            "runner_preprocess_ms": {k: r["preprocess"] for k, r in results.items()},
            "torch_act_ms": {k: r["torch_act"] for k, r in results.items()},
            "sizes": {"batch": 1, "threads": 1, "depth_hw": [h, w], "steps": args.steps},
            "load_average": load,
        }
        args.json.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
