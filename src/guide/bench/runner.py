"""Onboard runner latency: ``GuidePolicyRunner`` (onnxruntime, one thread, batch 1).

The preset's model (randomly initialised: latency does not depend on the weights) is exported
with ``guide.deploy.export_onnx`` to a temporary file and run as on the robot. Inputs: raw depth
frames ``cfg.runner_depth_scale`` times the camera model's resolution (4: a 240 x 424 D435i
stream), uniform in [0.2, 6] m, and the 20 proprio frames of one surrogate policy step
standing still. Figures, keyed by batch (1), each the median per call [ms]:

- ``runner_step_ms``: one 10 Hz control step as the robot's loop runs it: the 20 frames pushed
  one by one (``push_proprio`` at 200 Hz), then ``step(depth)`` (checks, preprocessing,
  buffers, the graph, command filter, halt rule);
- ``runner_graph_ms``: ``session.run`` of the exported graph alone (its own one-thread session)
  on the inputs of the runner's last step;
- ``runner_preprocess_ms``: ``runner.preprocess(depth)`` alone.

Needs onnxruntime and onnx (optional): without them every figure reads None with a note. The
torch-eager comparison is ``actor_ms_per_step`` at batch 1.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from guide.bench.harness import FIGURES, RunContext, backend_missing, put

KEYS = tuple(k for k, f in FIGURES.items() if f.family == "runner")
"""The runner figures."""


def proprio_frames(ctx: RunContext) -> np.ndarray:
    """``(20, 46)`` float32: the frames of one surrogate policy step of a standing robot."""
    from guide.robot.surrogate import SurrogateLocomotion

    loco = SurrogateLocomotion(ctx.train_cfg.env.locomotion, 1, "cpu", ctx.cfg.seed)
    loco.reset(torch.zeros(1, dtype=torch.long), torch.zeros(1, 3))
    return loco.step(torch.zeros(1, 3), torch.zeros(1)).frames[0].numpy().astype(np.float32)


def exported_runner(ctx: RunContext, tmp: Path) -> tuple[Any, Path]:
    """The preset's actor exported under ``tmp`` and opened in a one-thread runner."""
    from guide.bench.actor import build_model
    from guide.deploy.export import export_onnx
    from guide.deploy.runner import GuidePolicyRunner

    path = tmp / "bench.onnx"
    export_onnx(build_model(ctx).eval(), ctx.train_cfg, path, git=("bench", False))
    return GuidePolicyRunner(path, num_threads=1), path


def graph_call(runner: Any, path: Path) -> Any:
    """A function running the graph alone (a one-thread session of its own) on the inputs of
    ``runner``'s last step and the initial recurrent state."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    state = {e["input"]: np.asarray(e["init"], np.float32) for e in runner.metadata["state"]}
    feed = {**runner.observation(), **state}
    names = [o.name for o in sess.get_outputs()]
    return lambda: sess.run(names, feed)


def measure(ctx: RunContext) -> None:
    """Fill ``runner_step_ms[1]``, ``runner_graph_ms[1]`` and ``runner_preprocess_ms[1]``."""
    missing = backend_missing("onnxruntime") or backend_missing("onnx")
    if missing:
        ctx.skip(KEYS, [1], missing)
        return
    frames = proprio_frames(ctx)
    with tempfile.TemporaryDirectory() as tmp:
        runner, path = exported_runner(ctx, Path(tmp))
        k, cam = ctx.cfg.runner_depth_scale, runner.camera
        rng = np.random.default_rng(ctx.cfg.seed)
        depth = rng.uniform(0.2, 6.0, (k * cam.height, k * cam.width)).astype(np.float32)
        runner.reset([5.0, 1.0, 0.0])

        def control_step() -> None:
            for f in frames:
                runner.push_proprio(f)
            out = runner.step(depth)
            if not out.ok:
                raise RuntimeError(f"the runner refused the benchmark step: fault {out.fault}")

        control_step()  # fills the buffers the graph call reads
        timings = {
            "runner_step_ms": control_step,
            "runner_graph_ms": graph_call(runner, path),
            "runner_preprocess_ms": lambda: runner.preprocess(depth),
        }
        for key, fn in timings.items():
            if key in ctx.results:
                put(ctx.results, key, 1, 1e3 * ctx.timing(fn).median_s)
