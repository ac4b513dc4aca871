"""guide.deploy on bad input: export refuses a model with NaN / inf weights, a NaN-producing
graph and an ``--out`` that would destroy a checkpoint; the runner refuses corrupt files,
non-finite weights, raw sensor units, impossible goals and filters, and turns impossible depth /
proprio or stale proprio into named zero-twist faults with per-name counters."""

from __future__ import annotations

import hashlib

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper

from conftest import save_tiny_checkpoint
from guide.cli.export import main as export_main
from guide.config.base import ConfigError
from guide.config.deploy import ExportConfig, PolicyRunnerConfig
from guide.contracts import PROPRIO_SLICES
from guide.deploy import metadata as md
from guide.deploy.export import export_onnx, graph_spec, parity_check
from guide.deploy.runner import FAULTS, GuidePolicyRunner
from test_deploy import depth_for, frames_for, make_model, train_cfg

QUICK = ExportConfig(parity_steps=2)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    model = make_model()
    path = tmp_path_factory.mktemp("safety") / "policy.onnx"
    export_onnx(model, train_cfg(), path, QUICK, git=("abc123", False))
    return model, path


def started(path, rng, **kw) -> GuidePolicyRunner:
    """A runner after reset and one good step."""
    runner = GuidePolicyRunner(path, **kw)
    runner.reset([3.0, 1.0, 0.0])
    runner.push_proprio(frames_for(rng, 1))
    assert runner.step(depth_for(rng, runner.camera)).ok
    return runner


def zero_fault(out, name: str) -> None:
    assert out.fault == name, out
    assert np.array_equal(out.cmd, np.zeros(3)) and np.array_equal(out.raw, np.zeros(3))


# --------------------------------------------------------------------------- export
def test_export_refuses_non_finite_parameters_and_buffers(tmp_path):
    for fill, where in ((np.nan, "one"), (np.nan, "all"), (np.inf, "one")):
        model = make_model()
        with torch.no_grad():
            w = model.actor[0].weight
            w[0, 0] = fill
            if where == "all":
                w.fill_(fill)
        with pytest.raises(ValueError, match=r"parameter 'actor\.0\.weight' has .* NaN / inf"):
            export_onnx(model, train_cfg(), tmp_path / "p.onnx", QUICK)
    model = make_model()
    model.scaling.frame_scale[3] = np.inf
    with pytest.raises(ValueError, match=r"buffer 'scaling\.frame_scale'"):
        export_onnx(model, train_cfg(), tmp_path / "b.onnx", QUICK)
    assert not (tmp_path / "p.onnx").exists() and not (tmp_path / "b.onnx").exists()


def test_export_fails_when_the_graph_outputs_nan(tmp_path):
    """Finite but overflowing weights give inf / NaN actions on both sides; |inf - inf| is NaN,
    which a plain ``max`` skips ("parity 0.0"): the check must fail instead."""
    model = make_model()
    with torch.no_grad():
        model.actor[-1].weight.fill_(3e38)
    with pytest.raises(ValueError, match="NaN / inf outputs"):
        export_onnx(model, train_cfg(), tmp_path / "nan.onnx", QUICK)


def test_parity_check_is_nan_aware(exported, tmp_path):
    model, path = exported
    bad = make_model()
    with torch.no_grad():
        bad.actor[-1].bias[0] = np.nan  # torch side NaN, the ONNX file is clean
    actor = bad.export_actor().eval()
    assert parity_check(actor, path, graph_spec(bad, actor), steps=2) == float("inf")
    clean = model.export_actor().eval()
    spec = graph_spec(model, clean)
    assert parity_check(clean, path, spec, steps=2) < 1e-5
    # ONNX side NaN, torch clean
    proto = onnx.load(str(path))
    init = next(t for t in proto.graph.initializer if t.name.endswith("actor.2.bias"))
    arr = numpy_helper.to_array(init).copy()
    arr.flat[:] = np.nan
    init.CopyFrom(numpy_helper.from_array(arr, init.name))
    nan_path = tmp_path / "nan.onnx"
    onnx.save(proto, str(nan_path))
    assert parity_check(clean, nan_path, spec, steps=2) == float("inf")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "last.pt")


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_export_cli_never_overwrites_a_checkpoint(checkpoint, tmp_path):
    before = _digest(checkpoint)
    other = tmp_path / "other.pt"
    other.write_bytes(checkpoint.read_bytes())
    disguised = tmp_path / "disguised.onnx"  # a checkpoint under an .onnx name
    disguised.write_bytes(checkpoint.read_bytes())
    cases = [
        (checkpoint, "is the input checkpoint"),
        (other, "must be a .onnx file"),
        (tmp_path / "new.pt", "must be a .onnx file"),
        (disguised, "not an ONNX file"),
    ]
    for out, msg in cases:
        with pytest.raises(ConfigError, match=msg):
            export_main(["--checkpoint", str(checkpoint), "--out", str(out)])
    assert _digest(checkpoint) == before and _digest(other) == before
    assert _digest(disguised) == before and not (tmp_path / "new.pt").exists()
    model = make_model()
    with pytest.raises(FileExistsError, match="not an ONNX file"):
        export_onnx(model, train_cfg(), disguised, QUICK)
    with pytest.raises(IsADirectoryError, match="directory"):
        export_onnx(model, train_cfg(), tmp_path, QUICK)


def test_export_cli_directory_out_writes_stem_onnx(checkpoint, tmp_path, capsys):
    new_dir = tmp_path / "exports"
    assert export_main(["--checkpoint", str(checkpoint), "--out", f"{new_dir}/"]) == 0
    target = new_dir / "last.onnx"
    assert target.is_file() and md.read_metadata(target)["variant"] == "no-spawn"
    assert "last.onnx" in capsys.readouterr().out
    st = target.stat()
    first = (st.st_ino, st.st_mtime_ns)
    # an existing directory without the slash; the earlier export is replaced (it is ONNX)
    assert export_main(["--checkpoint", str(checkpoint), "--out", str(new_dir)]) == 0
    assert sorted(p.name for p in new_dir.iterdir()) == ["last.onnx"]
    st = target.stat()
    # rewritten: a new file moved into place (the bytes can be the same within one second)
    assert (st.st_ino, st.st_mtime_ns) != first
    GuidePolicyRunner(target)


# --------------------------------------------------------------------------- runner: loading
def test_runner_refuses_corrupt_files_and_non_finite_weights(exported, checkpoint, tmp_path):
    _, path = exported
    blob = path.read_bytes()
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(blob[: len(blob) // 2])
    for bad in (truncated, checkpoint):
        with pytest.raises(ValueError, match=rf"{bad.name}.*not a valid ONNX policy"):
            GuidePolicyRunner(bad)
    proto = onnx.load(str(path))
    init = proto.graph.initializer[len(proto.graph.initializer) // 2]
    arr = numpy_helper.to_array(init).copy()
    arr.flat[0] = np.nan
    init.CopyFrom(numpy_helper.from_array(arr, init.name))
    nan_path = tmp_path / "nan_weight.onnx"
    onnx.save(proto, str(nan_path))
    with pytest.raises(ValueError, match=rf"initializer '{init.name}' has 1 NaN / inf"):
        GuidePolicyRunner(nan_path)


def test_runner_validates_the_command_filter(exported):
    _, path = exported
    inf = float("inf")
    for override, key in (
        ({"a_max": [inf] * 3}, "a_max"),
        ({"a_max": [1.0, -0.1, 0.5]}, "a_max"),
        ({"a_max": [5.0, 0.5, 0.5]}, "a_max"),  # vx above the Lite3's 1.5 m/s
        ({"da_max": [np.nan, 0.1, 0.1]}, "da_max"),
        ({"da_max": [0.1, 0.1]}, "da_max"),
        ({"alpha": np.nan}, "alpha"),
    ):
        with pytest.raises(ValueError, match=key):
            GuidePolicyRunner(path, command_filter=override)
    ok = GuidePolicyRunner(path, command_filter={"a_max": [1.5, 0.8, 0.8], "da_max": 0.3})
    assert np.allclose(ok.a_max, [1.5, 0.8, 0.8]) and np.allclose(ok.da_max, 0.3)


def test_runner_refuses_impossible_goals_and_configs(exported):
    _, path = exported
    runner = GuidePolicyRunner(path)
    for goal in ([1e30, 1e30, 0.0], [80.0, 80.0, 0.0], [2.0, 0.0, 90.0], [0, 0, np.inf]):
        with pytest.raises(ValueError, match="goal0"):
            runner.reset(goal)
    runner.reset([99.0, 0.0, -3.1])
    assert runner.is_reset
    for field, value in (("max_depth_m", -1.0), ("depth_scale", 0.0), ("max_ang_vel", np.nan)):
        with pytest.raises(ConfigError, match=field):
            PolicyRunnerConfig(**{field: value})


# --------------------------------------------------------------------------- runner: depth
def test_integer_depth_needs_its_unit(exported):
    _, path = exported
    rng = np.random.default_rng(0)
    runner = started(path, rng)
    cam = runner.camera
    metres = np.round(depth_for(rng, cam), 3)
    z16 = np.round(metres * 1000).astype(np.uint16)  # a RealSense Z16 frame, 1 mm per unit
    runner.push_proprio(frames_for(rng, 20))
    with pytest.raises(ValueError, match="integer dtype uint16.*depth_scale"):
        runner.step(z16)
    with pytest.raises(ValueError, match="uint16"):
        runner.step(z16.astype(np.int32), depth_scale=0.001)
    # told the unit (per call or by the config), the frame is the metre frame
    frames = frames_for(rng, 20)
    by_config = started(path, np.random.default_rng(0), config=PolicyRunnerConfig(depth_scale=1e-3))
    ref = started(path, np.random.default_rng(0))
    outs = []
    for r, kw in ((runner, {"depth_scale": 0.001}), (by_config, {}), (ref, None)):
        r.push_proprio(frames)
        outs.append(r.step(z16, **kw) if kw is not None else r.step(metres))
    assert all(o.ok for o in outs)
    assert np.allclose(outs[0].raw, outs[2].raw, atol=1e-6)
    assert np.allclose(outs[1].raw, outs[2].raw, atol=1e-6)


def test_impossible_depth_is_a_fault(exported):
    _, path = exported
    rng = np.random.default_rng(1)
    runner = started(path, rng)
    cam = runner.camera
    huge = depth_for(rng, cam)
    huge[10, 10] = 1e30
    negative = depth_for(rng, cam)
    negative[0, :5] = -0.5
    frames = {
        "one pixel at 1e30 m": huge,
        "millimetres as float": rng.uniform(0.0, 1e6, size=(cam.height, cam.width)),
        "negative pixels": negative,
    }
    for frame in frames.values():
        runner.push_proprio(frames_for(rng, 20))
        zero_fault(runner.step(frame.astype(np.float32)), "implausible_depth")
        with pytest.raises(ValueError, match="implausible_depth"):
            runner.preprocess(frame)
    runner.push_proprio(frames_for(rng, 20))
    edge = depth_for(rng, cam)
    edge[0, 0] = 65.535  # the largest Z16 value at 1 mm: far, but possible
    assert runner.step(edge).ok
    assert runner.fault_counts["implausible_depth"] == 3


# --------------------------------------------------------------------------- runner: proprio
def _garbage(rng: np.random.Generator) -> dict[str, np.ndarray]:
    good = frames_for(rng, 20)
    sl = PROPRIO_SLICES

    def edited(name: str, value: float, col: int = 0) -> np.ndarray:
        f = good.copy()
        f[:, sl[name].start + col] = value
        return f

    grav = good.copy()
    grav[:, sl["gravity_b"]] *= 0.5
    return {
        "all 1e6": np.full((20, 46), 1e6, np.float32),
        "all 3e38": np.full((20, 46), 3e38, np.float32),
        "N(0, 100)": rng.normal(0.0, 100.0, size=(20, 46)).astype(np.float32),
        "knee beyond its limit": edited("q", 2.792 + 0.6, col=2),
        "target beyond its limit": edited("q_target_prev", -0.523 - 0.6),
        "joint speed 200 rad/s": edited("dq", 200.0, col=5),
        "gyro 60 rad/s": edited("ang_vel_b", -60.0, col=2),
        "|gravity| 0.5": grav,
        "a_prev 10 m/s": edited("a_prev", 10.0),
        "negative t_ep": edited("t_ep", -1.0),
    }


def test_impossible_proprio_is_a_fault_and_never_reaches_the_policy(exported):
    _, path = exported
    rng = np.random.default_rng(2)
    runner = started(path, rng)
    cam = runner.camera
    before = runner.observation()["prop_high"].copy()
    garbage = _garbage(rng)
    for frames in garbage.values():
        runner.push_proprio(frames)
        zero_fault(runner.step(depth_for(rng, cam)), "implausible_proprio")
    # dropped, not stored: the 200 Hz ring still holds the good frames
    assert np.array_equal(runner.observation()["prop_high"], before)
    assert runner.fault_counts["implausible_proprio"] == len(garbage)
    # one bad frame in a batch of 20: dropped, reported once; the next fresh batch runs
    mixed = frames_for(rng, 20)
    mixed[7, PROPRIO_SLICES["q"]] = 1e6
    runner.push_proprio(mixed)
    zero_fault(runner.step(depth_for(rng, cam)), "implausible_proprio")
    runner.push_proprio(frames_for(rng, 20))
    assert runner.step(depth_for(rng, cam)).ok
    # what the simulator produces at its extremes is still plausible
    edge = frames_for(rng, 20)
    edge[:, PROPRIO_SLICES["q"]] = [0.523, 0.314, 2.792] * 4
    edge[:, PROPRIO_SLICES["dq"]] = 95.0
    edge[:, PROPRIO_SLICES["ang_vel_b"]] = 32.0
    runner.push_proprio(edge)
    assert runner.step(depth_for(rng, cam)).ok


def test_no_step_runs_on_stale_proprio(exported):
    _, path = exported
    rng = np.random.default_rng(3)
    runner = started(path, rng)
    cam = runner.camera
    nan_depth = depth_for(rng, cam)
    nan_depth[0, 0] = np.nan
    runner.push_proprio(frames_for(rng, 20))
    zero_fault(runner.step(nan_depth), "nonfinite_depth")
    # good depth now, but no frame since the faulty step: it would run on old proprio
    zero_fault(runner.step(depth_for(rng, cam)), "stale_proprio")
    zero_fault(runner.step(depth_for(rng, cam)), "stale_proprio")
    # after a dropped (non-finite) frame, too
    bad = frames_for(rng, 20)
    bad[3, 12] = np.inf
    runner.push_proprio(bad)
    zero_fault(runner.step(depth_for(rng, cam)), "nonfinite_proprio")
    zero_fault(runner.step(depth_for(rng, cam)), "stale_proprio")
    runner.push_proprio(frames_for(rng, 20))
    assert runner.step(depth_for(rng, cam)).ok
    counts = runner.fault_counts
    assert set(counts) == set(FAULTS)
    assert counts["stale_proprio"] == 3 and counts["nonfinite_depth"] == 1
    assert counts["nonfinite_proprio"] == 1 and sum(counts.values()) == 5
    runner.reset([3.0, 1.0, 0.0])  # counters span the runner's life, not one episode
    assert runner.fault_counts == counts
