"""guide.deploy: ONNX export vs torch, metadata, the onboard runner (buffers, preprocessing,
command filter, halt rule, faults), the RealSense import guard and ``guide export``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from conftest import OBS_SHAPES, save_tiny_checkpoint
from conftest import TINY_NETWORK as TINY
from guide.config.base import ConfigError, from_dict
from guide.config.deploy import ExportConfig, PolicyRunnerConfig
from guide.config.env import CommandFilterConfig
from guide.config.rl import TrainConfig
from guide.config.sensors import CameraConfig
from guide.contracts import ACTOR_KEYS, PROPRIO_DIM, PROPRIO_SLICES
from guide.deploy import metadata as md
from guide.deploy.export import export_onnx
from guide.deploy.runner import GuidePolicyRunner
from guide.networks import GuideActorCritic
from guide.robot.command import filter_command
from guide.robot.lite3 import DEFAULT_JOINT_POS


def train_cfg(variant: str = "full") -> TrainConfig:
    """The run config a checkpoint of the tiny model would carry."""
    return TrainConfig(network=TINY, variant=variant)


def make_model(variant: str = "full", seed: int = 0) -> GuideActorCritic:
    """A tiny GUIDE actor-critic with O(1) actions (the default init makes them ~0) whose
    target estimate stays away from the halt radius (|g_xy| ~ 2 m)."""
    torch.manual_seed(seed)
    model = GuideActorCritic(TINY, variant, OBS_SHAPES)
    with torch.no_grad():
        model.actor[-1].weight.mul_(100.0)
        model.actor[-1].bias.normal_(0.0, 0.3)
        if "goal" in model.anchor_heads:
            model.anchor_heads["goal"][-1].bias.add_(torch.tensor([2.0, 1.0, 0.0]))
    return model.eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    model = make_model()
    path = tmp_path_factory.mktemp("deploy") / "policy.onnx"
    meta = export_onnx(model, train_cfg(), path, git=("abc123", False))
    return model, path, meta


def frames_for(rng: np.random.Generator, k: int, t0: float = 0.0) -> np.ndarray:
    """``(k, 46)`` plausible proprio frames (t_ep increasing by 5 ms, joints near the standing
    pose, unit gravity, small commands / rates), within the runner's plausibility limits."""
    f = rng.normal(0.0, 0.5, size=(k, PROPRIO_DIM)).astype(np.float32)
    f[:, 0] = t0 + 0.005 * np.arange(1, k + 1)
    f[:, PROPRIO_SLICES["a_prev"]] *= 0.4
    for name in ("q", "q_target_prev"):
        f[:, PROPRIO_SLICES[name]] = DEFAULT_JOINT_POS + rng.normal(0.0, 0.1, size=(k, 12))
    g = rng.normal(0.0, 0.1, size=(k, 3)) + [0.0, 0.0, -1.0]
    f[:, PROPRIO_SLICES["gravity_b"]] = g / np.linalg.norm(g, axis=1, keepdims=True)
    return f


def depth_for(rng: np.random.Generator, cam: CameraConfig, k: int = 1) -> np.ndarray:
    return rng.uniform(0.05, 6.0, size=(k * cam.height, k * cam.width)).astype(np.float32)


# --------------------------------------------------------------------------- export / parity
def _obs_from(rng: np.random.Generator, batch: int) -> dict[str, torch.Tensor]:
    """The actor inputs (``ACTOR_KEYS``) of ``batch`` envs within the env's value ranges."""
    s = {k: (batch, *OBS_SHAPES[k]) for k in ACTOR_KEYS}
    low = torch.as_tensor(rng.normal(size=s["prop_low"]), dtype=torch.float32)
    high = torch.as_tensor(rng.normal(size=s["prop_high"]), dtype=torch.float32)
    high[:, -1] = low[:, -1]
    depth = torch.as_tensor(rng.uniform(-0.5, 0.5, size=s["depth"]), dtype=torch.float32)
    goal0 = torch.as_tensor(rng.normal(0, 3, size=s["goal0"]), dtype=torch.float32)
    return {"prop_low": low, "prop_high": high, "depth": depth, "goal0": goal0}


@pytest.mark.parametrize("batch", [1, 3])
def test_onnx_matches_torch_act_over_sequences_with_resets(exported, batch):
    import onnxruntime as ort

    model, path, meta = exported
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outs = [o.name for o in sess.get_outputs()]
    st_names = [e["input"] for e in meta["state"]]
    rng = np.random.default_rng(batch)
    state = model.initial_state(batch, "cpu")
    ort_state = {k: v.numpy().copy() for k, v in state.items()}
    init = {k: v.numpy().copy() for k, v in model.initial_state(batch, "cpu").items()}
    worst, scale = 0.0, 0.0
    for t in range(14):
        done = torch.as_tensor(rng.random(batch) < 0.25) if t else torch.zeros(batch, dtype=bool)
        state = model.reset_state(state, done)
        for k in st_names:
            ort_state[k] = np.where(
                done.numpy().reshape(-1, *[1] * (init[k].ndim - 1)), init[k], ort_state[k]
            ).astype(np.float32)
        obs = _obs_from(rng, batch)
        with torch.no_grad():
            ref = model.act(obs, state, deterministic=True)
        feed = {k: v.numpy() for k, v in obs.items()} | ort_state
        got = dict(zip(outs, sess.run(outs, feed)))
        pairs = [(ref.mean, got["action_mean"])]
        pairs += [(ref.anchors[k], got[k]) for k in ("vel", "goal", "spawn")]
        pairs += [(ref.state[k], got[f"{k}_out"]) for k in st_names]
        for r, g in pairs:
            worst = max(worst, float(np.abs(r.numpy() - g).max()))
        scale = max(scale, float(ref.mean.abs().max()))
        state = ref.state
        ort_state = {k: got[f"{k}_out"] for k in st_names}
    assert worst < 1e-5
    assert scale > 0.05  # the comparison is not between near-zero outputs


def test_export_records_parity_and_refuses_bad_requests(exported, tmp_path):
    model, path, meta = exported
    assert meta["parity"]["max_scaled_diff"] < 1e-5
    with pytest.raises(ConfigError, match="opset"):
        export_onnx(model, train_cfg(), tmp_path / "x.onnx", ExportConfig(opset=13))
    oracle = GuideActorCritic(TINY, "gt-train", OBS_SHAPES)
    with pytest.raises(ConfigError, match="ground truth"):
        export_onnx(oracle, train_cfg(variant="gt-train"), tmp_path / "y.onnx")
    with pytest.raises(ConfigError, match="differs"):
        export_onnx(model, train_cfg(variant="no-spawn"), tmp_path / "z.onnx")
    with pytest.raises(ValueError, match="tolerance"):
        export_onnx(model, train_cfg(), tmp_path / "w.onnx", ExportConfig(parity_tolerance=-1.0))


def test_the_shipped_trained_checkpoint_exports(tmp_path):
    """A trained depth CNN gives frame features of O(100) on the self-check's random frames
    (float32 ulp ~1e-5 there): the check scales differences above 1, so the shipped
    ``models/cpu-full.pt`` exports (it did not under a purely absolute 1e-5)."""
    from pathlib import Path

    from guide.workflows.factory import load_policy

    shipped = Path(__file__).resolve().parents[1] / "models" / "cpu-full.pt"
    if not shipped.is_file():
        pytest.skip("no shipped checkpoint in this checkout")
    model, cfg = load_policy(shipped)
    meta = export_onnx(model, cfg, tmp_path / "shipped.onnx")
    assert meta["parity"]["max_scaled_diff"] < 1e-5


def test_export_leaves_model_mode_alone(tmp_path):
    model = make_model().train()
    export_onnx(model, train_cfg(), tmp_path / "p.onnx", ExportConfig(parity_steps=2))
    assert model.training


def test_variant_without_target_exports_and_never_halts(tmp_path):
    model = make_model("no-target")
    path = tmp_path / "nt.onnx"
    meta = export_onnx(model, train_cfg(variant="no-target"), path, ExportConfig(parity_steps=2))
    assert meta["anchors"]["names"] == ["vel", "spawn"]
    runner = GuidePolicyRunner(path)
    rng = np.random.default_rng(0)
    runner.reset([0.0, 0.0, 0.0])
    runner.push_proprio(frames_for(rng, 1))
    out = runner.step(depth_for(rng, runner.camera))
    assert out.ok and not out.halt and np.all(np.isnan(out.goal)) and np.all(np.isfinite(out.vel))


# --------------------------------------------------------------------------- metadata
def test_metadata_round_trips_and_describes_the_policy(exported):
    _, path, meta = exported
    back = md.read_metadata(path)
    assert back == json.loads(json.dumps(meta))
    assert back["timing"] == {"control_dt": 0.1, "proprio_dt": 0.005, "substeps": 20}
    assert back["history"] == {"prop_low": 10, "prop_high": 20, "depth": 8}
    assert back["observation"]["proprio_slices"] == {
        k: [s.start, s.stop] for k, s in PROPRIO_SLICES.items()
    }
    assert back["observation"]["joint_order"][:3] == ["FL_HipX", "FL_HipY", "FL_Knee"]
    assert len(back["observation"]["joint_order"]) == 12
    assert from_dict(CameraConfig, back["camera"]) == CameraConfig()
    cf = CommandFilterConfig()
    assert back["command_filter"]["alpha"] == pytest.approx(cf.alpha)
    mid = (np.asarray(cf.a_max_low) + np.asarray(cf.a_max_high)) / 2
    assert back["command_filter"]["a_max"] == pytest.approx(mid.tolist())
    mid = (np.asarray(cf.da_max_low) + np.asarray(cf.da_max_high)) / 2
    assert back["command_filter"]["da_max"] == pytest.approx(mid.tolist())
    assert back["variant"] == "full" and back["git_hash"] == "abc123"
    import guide

    assert back["guide_version"] == guide.__version__
    assert [e["name"] for e in back["state"]] == ["h_prop", "h_spatial", "depth_feat", "fresh"]
    assert np.asarray(back["state"][3]["init"]).tolist() == [1.0]  # fresh = 1 on reset
    assert back["network"]["prop_gru_dim"] == TINY.prop_gru_dim


def test_metadata_errors_and_other_props_kept(exported, tmp_path):
    import onnx

    _, path, meta = exported
    with pytest.raises(ValueError, match="lacks"):
        md.validate_metadata({k: v for k, v in meta.items() if k != "camera"})
    with pytest.raises(ValueError, match="format"):
        md.validate_metadata({**meta, "format": "other/9"})
    with pytest.raises(ValueError, match="no 'guide' metadata"):
        md.decode_metadata({"producer": "x"})
    with pytest.raises(ValueError, match="not valid JSON"):
        md.decode_metadata({"guide": "{"})
    with pytest.raises(FileNotFoundError):
        md.read_metadata(tmp_path / "missing.onnx")
    model = onnx.load(str(path))
    entry = model.metadata_props.add()
    entry.key, entry.value = "owner", "lab"
    copy = tmp_path / "copy.onnx"
    onnx.save(model, str(copy))
    md.write_metadata(copy, {**meta, "variant": "renamed"})
    props = {p.key: p.value for p in onnx.load(str(copy)).metadata_props}
    assert props["owner"] == "lab" and props["guide.variant"] == "renamed"
    assert md.read_metadata(copy)["variant"] == "renamed"


# --------------------------------------------------------------------------- runner
def test_runner_does_not_import_torch(exported):
    _, path, _ = exported
    code = (
        "import sys, numpy as np\n"
        "from guide.deploy.runner import GuidePolicyRunner\n"
        f"r = GuidePolicyRunner({str(path)!r})\n"
        "r.reset([2.0, 1.0, 0.0])\n"
        "q = [0.0, -0.7, 1.4] * 4\n"
        "r.push_proprio(r.compose_frame(np.zeros(3), [0, 0, -1.0], q, np.zeros(12), q))\n"
        "out = r.step(np.full((r.camera.height, r.camera.width), 2.0, np.float32))\n"
        "assert out.ok, out\n"
        "bad = sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))\n"
        "print('TORCH', bad)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "TORCH []" in res.stdout


def _reference_episode(model, runner, rng, steps, depth_k=1):
    """Drive ``runner`` and, independently, torch ``model.act`` on the same raw inputs;
    return the max |difference| of raw actions and of filtered commands and the outputs."""
    from guide.sensors import preprocess_depth

    cam = runner.camera
    goal0 = np.array([3.0, -1.0, 0.5], np.float32)
    runner.reset(goal0)
    state = model.initial_state(1, "cpu")
    prev = np.zeros(3, np.float32)
    high = low = depth = None
    d_raw = d_cmd = 0.0
    outs = []
    t0 = 0.0
    for t in range(steps):
        n = 1 if t == 0 else 20
        f = frames_for(rng, n, t0)
        t0 = float(f[-1, 0])
        runner.push_proprio(f)
        raw_depth = depth_for(rng, cam, depth_k)
        out = runner.step(raw_depth)
        # reference: histories built by hand, preprocessing by the shared torch path
        high = np.repeat(f[:1], 20, 0) if high is None else np.concatenate([high, f])[-20:]
        low = np.repeat(f[-1:], 10, 0) if low is None else np.concatenate([low, f[-1:]])[-10:]
        frame = preprocess_depth(torch.as_tensor(raw_depth)[None], cam, noise=None)[0].numpy()
        if depth is None:
            depth = np.repeat(frame[None], 8, 0)
        else:
            depth = np.concatenate([depth, frame[None]])[-8:]
        obs = {
            "prop_low": torch.as_tensor(low)[None],
            "prop_high": torch.as_tensor(high)[None],
            "depth": torch.as_tensor(depth)[None],
            "goal0": torch.as_tensor(goal0)[None],
        }
        with torch.no_grad():
            ref = model.act(obs, state, deterministic=True)
        state = ref.state
        raw = ref.mean[0].numpy()
        if out.halt:
            cmd = np.zeros(3, np.float32)
        else:
            cmd = filter_command(raw, prev, runner.alpha, runner.da_max, runner.a_max)
        prev = cmd
        d_raw = max(d_raw, float(np.abs(out.raw - raw).max()))
        d_cmd = max(d_cmd, float(np.abs(out.cmd - cmd).max()))
        assert np.allclose(out.goal, ref.anchors["goal"][0].numpy(), atol=1e-5)
        outs.append(out)
    return d_raw, d_cmd, outs


@pytest.mark.parametrize("depth_k", [1, 4])
def test_runner_reproduces_torch_policy_on_raw_inputs(exported, depth_k):
    model, path, _ = exported
    runner = GuidePolicyRunner(path)
    d_raw, d_cmd, outs = _reference_episode(model, runner, np.random.default_rng(7), 12, depth_k)
    assert d_raw < 1e-5 and d_cmd < 1e-5
    assert all(o.ok for o in outs)
    assert [o.step for o in outs] == list(range(12))
    obs = runner.observation()
    assert np.array_equal(obs["prop_high"][0, -1], obs["prop_low"][0, -1])


def test_runner_buffers_filled_with_first_frame_on_reset(exported):
    _, path, _ = exported
    runner = GuidePolicyRunner(path)
    rng = np.random.default_rng(1)
    runner.reset([1.0, 2.0, 0.0])
    first = frames_for(rng, 1)
    runner.push_proprio(first)
    raw = depth_for(rng, runner.camera)
    runner.step(raw)
    obs = runner.observation()
    assert np.array_equal(obs["prop_low"][0], np.repeat(first, 10, 0))
    assert np.array_equal(obs["prop_high"][0], np.repeat(first, 20, 0))
    frame = runner.preprocess(raw)
    assert np.array_equal(obs["depth"][0], np.repeat(frame[None], 8, 0))
    # next step: 20 new frames replace the 200 Hz history, one is appended at 10 Hz
    f = frames_for(rng, 20, 0.005)
    runner.push_proprio(f)
    runner.step(raw)
    obs = runner.observation()
    assert np.array_equal(obs["prop_high"][0], f)
    assert np.array_equal(obs["prop_low"][0, :9], np.repeat(first, 9, 0))
    assert np.array_equal(obs["prop_low"][0, 9], f[-1])
    # reset clears everything: the next episode starts from its own first frame
    runner.reset([1.0, 2.0, 0.0])
    second = frames_for(rng, 1)
    runner.push_proprio(second)
    runner.step(raw)
    assert np.array_equal(runner.observation()["prop_high"][0], np.repeat(second, 20, 0))


def test_runner_reset_frame_is_the_mean_of_the_rest_frames(exported):
    _, path, _ = exported
    runner = GuidePolicyRunner(path)
    rng = np.random.default_rng(2)
    rest = frames_for(rng, 200)
    rest[:, PROPRIO_SLICES["ang_vel_b"]] = rng.normal(0.0, 0.02, (200, 3)) + [0.0, 0.0, 0.01]
    bad = rest.copy()
    bad[3, 5] = np.nan  # a dropped reading: left out of the mean
    runner.reset([1.0, 2.0, 0.0], rest_frames=bad)
    runner.step(depth_for(rng, runner.camera))  # the first step runs on the rest frame alone
    want = np.delete(rest, 3, 0).mean(0)
    want[PROPRIO_SLICES["t_ep"]] = want[PROPRIO_SLICES["a_prev"]] = 0.0
    high = runner.observation()["prop_high"][0]
    np.testing.assert_allclose(high, np.repeat(want[None], 20, 0), rtol=1e-6, atol=1e-6)
    assert abs(high[0, PROPRIO_SLICES["ang_vel_b"]][2] - 0.01) < 0.006  # 0.02 / sqrt(200) x 4
    # unusable rest frames: a ValueError, and the runner is left as it was
    steps = runner.steps
    for rows in (np.full((5, PROPRIO_DIM), np.nan, np.float32), rest[:, :10]):
        with pytest.raises(ValueError, match="rest_frames"):
            runner.reset([0.0, 0.0, 0.0], rest_frames=rows)
    assert runner.steps == steps


def test_runner_preprocessing_equals_the_envs_shared_function(exported):
    from guide.sensors.preprocess import preprocess_depth

    _, path, _ = exported
    runner = GuidePolicyRunner(path)
    cam = runner.camera
    rng = np.random.default_rng(3)
    raw = depth_for(rng, cam)
    raw[5:9, 10:20] = 0.0  # 'no data' pixels read far
    want = preprocess_depth(torch.as_tensor(raw)[None], cam, noise=None)[0].numpy()
    # the env's torch path equals the runner's numpy path up to float32 rounding of the pool
    assert np.allclose(runner.preprocess(raw), want, atol=1e-6, rtol=0)
    assert np.array_equal(runner.preprocess(raw), preprocess_depth(raw[None], cam)[0])
    # analytic: a flat 2.55 m frame is the middle of [0.1, 5.0] m -> 0.0; 5 m -> +0.5
    assert np.allclose(runner.preprocess(np.full((60, 106), 2.55, np.float32)), 0.0, atol=1e-6)
    assert np.allclose(runner.preprocess(np.full((60, 106), 9.0, np.float32)), 0.5)
    # a 4x stream with constant 4x4 blocks gives the same frame as the base resolution
    up = np.kron(raw, np.ones((4, 4), np.float32))
    assert np.allclose(runner.preprocess(up), want, atol=1e-6)
    # the simulator's crop-only render (60x86) is accepted as well
    crop = raw[:, 10:96]
    assert np.allclose(runner.preprocess(crop), want, atol=1e-6)


def test_halt_rule_fires_on_own_target_estimate(tmp_path):
    def with_goal_bias(xy, name):
        model = make_model()
        head = model.anchor_heads["goal"][-1]
        with torch.no_grad():
            head.weight.zero_()
            head.bias.copy_(torch.tensor([xy[0], xy[1], 0.3]))
        path = tmp_path / name
        export_onnx(model, train_cfg(), path, ExportConfig(parity_steps=2))
        return GuidePolicyRunner(path)

    rng = np.random.default_rng(0)
    near = with_goal_bias((0.12, -0.15), "near.onnx")  # |g_xy| = 0.192 m < 0.2
    far = with_goal_bias((0.15, 0.14), "far.onnx")  # |g_xy| = 0.205 m
    for runner, expect in ((near, True), (far, False)):
        runner.reset([3.0, 0.0, 0.0])
        runner.push_proprio(frames_for(rng, 1))
        for _ in range(3):
            out = runner.step(depth_for(rng, runner.camera))
            runner.push_proprio(frames_for(rng, 20))
            assert out.ok and out.halt is expect
            assert np.allclose(out.goal[:2], (0.12, -0.15) if expect else (0.15, 0.14), atol=1e-6)
            if expect:
                assert np.array_equal(out.cmd, np.zeros(3)) and np.any(out.raw != 0)
            else:
                assert np.any(out.cmd != 0)
    # a wider radius makes the far policy halt too
    wide = GuidePolicyRunner(tmp_path / "far.onnx", config=PolicyRunnerConfig(halt_radius=0.21))
    wide.reset([3.0, 0.0, 0.0])
    wide.push_proprio(frames_for(rng, 1))
    assert wide.step(depth_for(rng, wide.camera)).halt


class _ScriptedSession:
    """Stands in for the onnxruntime session: returns scripted goal estimates, to test the
    runner's latch logic independently of a network."""

    def __init__(self, real, goals):
        self.real, self.goals, self.calls = real, list(goals), 0

    def run(self, names, feed):
        outs = self.real.run(names, feed)
        outs[names.index("goal")] = np.asarray([self.goals[self.calls]], np.float32)
        self.calls += 1
        return outs


@pytest.mark.parametrize("latch", [True, False])
def test_halt_latches_until_reset(exported, latch):
    _, path, _ = exported
    runner = GuidePolicyRunner(path, config=PolicyRunnerConfig(latch_halt=latch))
    goals = [(2.0, 0, 0), (0.1, 0, 0), (2.0, 0, 0), (2.0, 0, 0)]
    runner._sess = _ScriptedSession(runner._sess, goals)
    rng = np.random.default_rng(0)
    runner.reset([3.0, 0.0, 0.0])
    runner.push_proprio(frames_for(rng, 1))
    halts = []
    for _ in range(3):
        halts.append(runner.step(depth_for(rng, runner.camera)).halt)
        runner.push_proprio(frames_for(rng, 20))
    assert halts == ([False, True, True] if latch else [False, True, False])
    runner.reset([3.0, 0.0, 0.0])
    runner.push_proprio(frames_for(rng, 1))
    assert runner.step(depth_for(rng, runner.camera)).halt is False


def test_runner_rejects_bad_shapes_and_calls(exported):
    _, path, _ = exported
    runner = GuidePolicyRunner(path)
    rng = np.random.default_rng(0)
    cam = runner.camera
    with pytest.raises(RuntimeError, match="before reset"):
        runner.step(depth_for(rng, cam))
    with pytest.raises(RuntimeError, match="before reset"):
        runner.push_proprio(np.zeros(46))
    for g in ([1.0, 2.0], [np.nan, 0, 0], [[1, 2, 3]]):
        with pytest.raises(ValueError, match="goal0"):
            runner.reset(g)
    runner.reset([1.0, 0.0, 0.0])
    for bad in (np.zeros(45), np.zeros((2, 3, 46)), np.zeros((0, 46)), np.array(["a"] * 46)):
        with pytest.raises(ValueError, match="proprio"):
            runner.push_proprio(bad)
    runner.push_proprio(np.zeros(46))
    for bad in (np.zeros((59, 106)), np.zeros((120, 211)), np.zeros((1, 60, 106)), np.zeros(3)):
        with pytest.raises(ValueError, match="depth"):
            runner.step(bad)
    with pytest.raises(ValueError, match="command_filter"):
        GuidePolicyRunner(path, command_filter={"beta": 1.0})
    with pytest.raises(ValueError, match="alpha"):
        GuidePolicyRunner(path, command_filter={"alpha": 1.0})
    with pytest.raises(FileNotFoundError):
        GuidePolicyRunner(path.parent / "nope.onnx")


def test_runner_faults_give_zero_twist_and_do_not_advance(exported):
    _, path, _ = exported
    cam_rng = np.random.default_rng(5)
    a, b = GuidePolicyRunner(path), GuidePolicyRunner(path)
    cam = a.camera
    depths = [depth_for(cam_rng, cam) for _ in range(4)]
    rng = np.random.default_rng(6)
    frames = [frames_for(rng, 1)] + [frames_for(rng, 20, 0.1 * t) for t in range(1, 4)]
    for r in (a, b):
        r.reset([2.0, 1.0, 0.3])
    # before any proprio frame: missing
    out = a.step(depths[0])
    assert out.fault == "missing_proprio" and not out.ok
    assert np.array_equal(out.cmd, np.zeros(3)) and np.all(np.isnan(out.goal))
    for r in (a, b):
        r.push_proprio(frames[0])
        assert r.step(depths[0]).ok
        r.push_proprio(frames[1])
    # on a: NaN depth, then a frame mostly without data, then a NaN proprio frame
    nan_depth = depths[1].copy()
    nan_depth[3, 4] = np.nan
    assert a.step(nan_depth).fault == "nonfinite_depth"
    # a retry without new proprio would run on frames the faulty step already had: stale
    assert a.step(depths[1]).fault == "stale_proprio"
    a.push_proprio(frames_for(rng, 20, 0.2))
    holes = depths[1].copy()
    holes[:40] = 0.0
    out = a.step(holes)
    assert out.fault == "invalid_depth" and np.array_equal(out.cmd, np.zeros(3))
    assert np.all(np.isfinite(out.goal))  # the last good estimate is repeated
    bad = frames[1][:1].copy()
    bad[0, 12] = np.inf
    a.push_proprio(bad)
    assert a.step(depths[1]).fault == "nonfinite_proprio"
    # the faults did not advance a: given the same fresh frames it continues exactly like b,
    # which never saw them (the frames before the faults are still in both 200 Hz rings)
    fresh = frames_for(rng, 20, 0.5)
    for r in (a, b):
        r.push_proprio(fresh)
    oa, ob = a.step(depths[1]), b.step(depths[1])
    assert oa.ok and ob.ok
    assert np.array_equal(oa.raw, ob.raw) and np.array_equal(oa.goal, ob.goal)
    # ... except that after a fault the filter restarts from zero (a commanded standstill)
    assert not np.array_equal(oa.cmd, ob.cmd)
    assert np.all(np.abs(oa.cmd) <= a.da_max + 1e-6)
    # too few new 200 Hz frames before a step; the next step needs its own full quota
    a.push_proprio(frames[2][:10])
    assert a.step(depths[2]).fault == "missing_proprio"
    a.push_proprio(frames[2][10:])
    assert a.step(depths[2]).fault == "missing_proprio"
    a.push_proprio(frames[3])
    assert a.step(depths[2]).ok


def test_runner_command_filter_override(exported):
    _, path, _ = exported
    runner = GuidePolicyRunner(path, command_filter={"a_max": [0.01, 0.01, 0.01]})
    rng = np.random.default_rng(2)
    runner.reset([3.0, 0.0, 0.0])
    runner.push_proprio(frames_for(rng, 1))
    for _ in range(5):
        out = runner.step(depth_for(rng, runner.camera))
        runner.push_proprio(frames_for(rng, 20))
        assert np.all(np.abs(out.cmd) <= 0.01 + 1e-7)


# --------------------------------------------------------------------------- realsense, CLI
def test_realsense_guard_without_sdk(monkeypatch):
    import guide.deploy.realsense as rsmod

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'guide\[realsense\]'"):
        rsmod.RealSenseDepth()
    raw = np.array([[0, 1000], [2500, 65535]], np.uint16)
    assert np.allclose(rsmod.z16_to_metres(raw, 0.001), [[0.0, 1.0], [2.5, 65.535]])
    with pytest.raises(ValueError, match="uint16"):
        rsmod.z16_to_metres(raw.astype(np.float32), 0.001)
    with pytest.raises(ValueError, match="depth_scale"):
        rsmod.z16_to_metres(raw, 0.0)


def test_guide_export_cli_from_checkpoint(tmp_path, capsys):
    from guide.cli.main import main as guide_main
    from guide.config.base import to_dict

    cfg = TrainConfig(network=TINY, variant="no-spawn")
    ckpt = save_tiny_checkpoint(tmp_path / "last.pt", "no-spawn")
    out = tmp_path / "sub" / "policy.onnx"
    assert guide_main(["export", "--checkpoint", str(ckpt), "--out", str(out)]) == 0
    assert "variant no-spawn" in capsys.readouterr().out
    meta = md.read_metadata(out)
    assert meta["variant"] == "no-spawn" and meta["anchors"]["names"] == ["vel", "goal"]
    assert meta["camera"] == to_dict(cfg.env.camera)
    assert meta["timing"]["control_dt"] == pytest.approx(cfg.env.step_dt)
    runner = GuidePolicyRunner(out)
    rng = np.random.default_rng(0)
    runner.reset([2.0, 0.0, 0.0])
    runner.push_proprio(frames_for(rng, 1))
    assert runner.step(depth_for(rng, runner.camera)).ok
    assert guide_main(["export", "--checkpoint", str(tmp_path / "nope.pt"), "--out", str(out)]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_compose_frame_fills_time_and_executed_command(exported):
    _, path, _ = exported
    runner = GuidePolicyRunner(path)
    rng = np.random.default_rng(4)
    parts = {
        "ang_vel_b": rng.normal(size=3),
        "gravity_b": [0.0, 0.0, -1.0],
        "q": DEFAULT_JOINT_POS + rng.normal(0.0, 0.1, size=12),
        "dq": rng.normal(size=12),
        "q_target_prev": DEFAULT_JOINT_POS + rng.normal(0.0, 0.1, size=12),
    }
    with pytest.raises(RuntimeError, match="before reset"):
        runner.compose_frame(**parts)
    runner.reset([3.0, 0.0, 0.0])
    f0 = runner.compose_frame(**parts)
    assert f0[PROPRIO_SLICES["t_ep"]].tolist() == [0.0]
    assert np.array_equal(f0[PROPRIO_SLICES["a_prev"]], np.zeros(3))
    assert np.allclose(f0[PROPRIO_SLICES["q"]], parts["q"])
    assert np.allclose(f0[PROPRIO_SLICES["gravity_b"]], [0, 0, -1])
    runner.push_proprio(f0)
    out = runner.step(depth_for(rng, runner.camera))
    assert out.ok
    for k in range(1, 21):
        f = runner.compose_frame(**parts)
        assert f[0] == pytest.approx(0.005 * k)
        assert np.array_equal(f[PROPRIO_SLICES["a_prev"]], out.cmd)
        runner.push_proprio(f)
    assert runner.compose_frame(**parts, t_ep=7.5)[0] == 7.5
    with pytest.raises(ValueError, match="dq must have 12"):
        runner.compose_frame(**{**parts, "dq": np.zeros(11)})


def test_nonfinite_graph_output_is_a_fault(exported):
    _, path, _ = exported
    runner = GuidePolicyRunner(path)
    real = runner._sess

    class NaNSession:
        def run(self, names, feed):
            outs = real.run(names, feed)
            outs[0] = np.full_like(outs[0], np.nan)
            return outs

    rng = np.random.default_rng(0)
    runner.reset([3.0, 0.0, 0.0])
    runner.push_proprio(frames_for(rng, 1))
    runner._sess = NaNSession()
    out = runner.step(depth_for(rng, runner.camera))
    assert out.fault == "nonfinite_output" and np.array_equal(out.cmd, np.zeros(3))
    runner._sess = real  # the state did not take the bad step: the next one is the first
    assert runner.step(depth_for(rng, runner.camera)).fault == "stale_proprio"
    runner.push_proprio(frames_for(rng, 1))
    good = runner.step(depth_for(rng, runner.camera))
    assert good.ok and runner.observation()["prop_low"].shape == (1, 10, 46)
