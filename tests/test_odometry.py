"""The dead-reckoning prior of the anchors: step and sequence agree, poses compose, it exports."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from conftest import OBS_SHAPES
from guide.config.base import ConfigError
from guide.config.networks import NETWORK_PRESETS
from guide.contracts import PROPRIO_DIM, PROPRIO_SLICES
from guide.networks import GuideActorCritic, odometry


def _frames(t, b, k=20, seed=0):
    g = torch.Generator().manual_seed(seed)
    f = torch.randn(t, b, k, PROPRIO_DIM, generator=g)
    f[..., PROPRIO_SLICES["a_prev"]] *= 0.5
    return f


def test_straight_walk_and_turn_in_place():
    f = torch.zeros(1, 20, PROPRIO_DIM)
    f[..., PROPRIO_SLICES["a_prev"]] = torch.tensor([1.0, 0.0, 0.0])
    pose = odometry.integrate_step(torch.zeros(1, 3), f, torch.zeros(1), 0.005)
    torch.testing.assert_close(pose, torch.tensor([[0.1, 0.0, 0.0]]))
    f = torch.zeros(1, 20, PROPRIO_DIM)
    f[..., PROPRIO_SLICES["ang_vel_b"]] = torch.tensor([0.0, 0.0, 2.0])
    pose = odometry.integrate_step(torch.tensor([[1.0, 0.0, 0.0]]), f, torch.zeros(1), 0.005)
    torch.testing.assert_close(pose, torch.tensor([[1.0, 0.0, 0.2]]))
    # at an episode start the (repeated) frames are not motion
    fresh = odometry.integrate_step(torch.ones(1, 3), f, torch.ones(1), 0.005)
    assert torch.equal(fresh, torch.zeros(1, 3))


def test_the_reset_frames_rate_calibrates_the_gyro_bias():
    bias = 0.01  # rad/s, in every frame: the reset frame (standing still) reads only it
    f = torch.zeros(1, 20, PROPRIO_DIM)
    f[..., PROPRIO_SLICES["ang_vel_b"]] = torch.tensor([0.0, 0.0, bias])
    raw, cal = torch.zeros(1, 3), torch.full((1, 4), 5.0)  # any state before the reset
    cal = odometry.integrate_step(cal, f, torch.ones(1), 0.005, gyro_bias=True)
    torch.testing.assert_close(cal, torch.tensor([[0.0, 0.0, 0.0, bias]]))
    for _ in range(10):  # 1 s standing still
        raw = odometry.integrate_step(raw, f, torch.zeros(1), 0.005)
        cal = odometry.integrate_step(cal, f, torch.zeros(1), 0.005, gyro_bias=True)
    torch.testing.assert_close(raw[0, 2], torch.tensor(bias))  # the raw heading drifts
    torch.testing.assert_close(cal, torch.tensor([[0.0, 0.0, 0.0, bias]]))
    f[..., PROPRIO_SLICES["ang_vel_b"]] = torch.tensor([0.0, 0.0, 1.0 + bias])
    cal = odometry.integrate_step(cal, f, torch.zeros(1), 0.005, gyro_bias=True)  # 1 rad/s turn
    torch.testing.assert_close(cal[0, 2], torch.tensor(0.1))


@pytest.mark.parametrize("width", [3, 4])
def test_sequence_replays_the_steps_with_resets(width):
    t_len, b = 9, 3
    frames = _frames(t_len, b)
    reset = torch.zeros(t_len, b, dtype=torch.bool)
    reset[0, 0] = reset[4, 1] = reset[6, 1] = True
    pose0 = torch.randn(b, width)
    cal = width == 4
    seq = odometry.integrate_sequence(pose0, frames, reset, 0.005, gyro_bias=cal)
    pose = pose0
    for t in range(t_len):
        pose = odometry.integrate_step(pose, frames[t], reset[t].float(), 0.005, gyro_bias=cal)
        torch.testing.assert_close(seq[t], pose, rtol=1e-5, atol=1e-6)


def test_anchors_of_a_pose():
    goal0 = torch.tensor([3.0, 1.0, 0.5])
    goal, spawn = odometry.anchors_from_pose(torch.zeros(3), goal0)
    torch.testing.assert_close(goal, goal0)
    torch.testing.assert_close(spawn, torch.zeros(3))
    # 1 m ahead, turned left by 90 degrees: the goal is 2 m to the right, 1 m ahead
    goal, spawn = odometry.anchors_from_pose(torch.tensor([1.0, 0.0, math.pi / 2]), goal0)
    torch.testing.assert_close(goal, torch.tensor([1.0, -2.0, 0.5 - math.pi / 2]))
    torch.testing.assert_close(spawn, torch.tensor([0.0, 1.0, -math.pi / 2]))


def test_a_velocity_estimate_replaces_the_commands():
    # the command says 1 m/s forward, the estimate says the base stands (a wall): the pose stays
    f = torch.zeros(1, 20, PROPRIO_DIM)
    f[..., PROPRIO_SLICES["a_prev"]] = torch.tensor([1.0, 0.0, 0.0])
    still = odometry.integrate_step(torch.zeros(1, 3), f, torch.zeros(1), 0.005, torch.zeros(1, 3))
    assert torch.equal(still, torch.zeros(1, 3))
    side = odometry.integrate_step(torch.zeros(1, 3), f, torch.zeros(1), 0.005,
                                   torch.tensor([[0.0, 0.5, 0.0]]))  # fmt: skip
    torch.testing.assert_close(side, torch.tensor([[0.0, 0.05, 0.0]]))


def test_sequence_with_velocities_replays_the_steps():
    t_len, b = 7, 3
    frames = _frames(t_len, b, seed=3)
    vel = torch.randn(t_len, b, 3, generator=torch.Generator().manual_seed(4))
    reset = torch.zeros(t_len, b, dtype=torch.bool)
    reset[2, 0] = reset[5, 2] = True
    pose0 = torch.randn(b, 3)
    seq = odometry.integrate_sequence(pose0, frames, reset, 0.005, vel)
    pose = pose0
    for t in range(t_len):
        pose = odometry.integrate_step(pose, frames[t], reset[t].float(), 0.005, vel[t])
        torch.testing.assert_close(seq[t], pose, rtol=1e-5, atol=1e-6)


def _model(velocity="command", variant="full", gyro_bias=False):
    cfg = dataclasses.replace(NETWORK_PRESETS["small"], odometry_prior=True, prop_dim=16,
                              prop_gru_dim=16, depth_dim=16, spatial_gru_dim=16,
                              actor_hidden=(16,), critic_hidden=(16,), map_dim=16,
                              critic_vec_dim=16, odometry_velocity=velocity,
                              odometry_gyro_bias=gyro_bias)  # fmt: skip
    torch.manual_seed(0)
    return GuideActorCritic(cfg, variant, OBS_SHAPES).eval()


def test_the_velocity_source_is_checked():
    with pytest.raises(ConfigError, match="odometry_velocity"):
        dataclasses.replace(NETWORK_PRESETS["small"], odometry_velocity="imu")
    with pytest.raises(ValueError, match="velocity head"):
        _model("head", "no-velocity")
    with pytest.raises(ConfigError, match="odometry_prior"):
        dataclasses.replace(NETWORK_PRESETS["small"], odometry_gyro_bias=True)


@pytest.mark.parametrize(("velocity", "gyro_bias"), [("command", False), ("head", False),
                                                     ("head", True)])  # fmt: skip
def test_model_with_the_prior_acts_and_replays_alike(velocity, gyro_bias):
    m = _model(velocity, gyro_bias=gyro_bias)
    assert m.state_keys[-1] == "pose"
    assert m.initial_state(1, "cpu")["pose"].shape == (1, 4 if gyro_bias else 3)
    t_len, b = 5, 2
    g = torch.Generator().manual_seed(1)
    obs = {"prop_low": torch.randn(t_len, b, 10, 46, generator=g),
           "prop_high": _frames(t_len, b, seed=2),
           "depth": torch.rand(t_len, b, 8, 30, 43, generator=g) - 0.5,
           "goal0": torch.randn(t_len, b, 3, generator=g).expand(t_len, b, 3).contiguous(),
           "critic_vec": torch.zeros(t_len, b, 66), "critic_maps": torch.zeros(t_len, b, 2, 60, 60)}  # fmt: skip
    obs["goal0"] = obs["goal0"][:1].expand(t_len, b, 3).contiguous()
    obs["depth"][1:, :, :-1] = obs["depth"][:-1, :, 1:]  # the env's depth history contract
    state = m.initial_state(b, "cpu")
    state0 = state
    acted, poses, vels = [], [], []
    with torch.no_grad():
        for t in range(t_len):
            out = m.act({k: v[t] for k, v in obs.items()}, state, deterministic=True)
            acted.append(out.anchors["goal"])
            poses.append(out.state["pose"])
            vels.append(out.anchors["vel"])
            state = out.state
        ev = m.evaluate(obs, state0, torch.zeros(t_len, b, dtype=torch.bool),
                        torch.zeros(t_len, b, 3))  # fmt: skip
    torch.testing.assert_close(ev.anchors["goal"], torch.stack(acted), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(ev.state["pose"], poses[-1], rtol=1e-4, atol=1e-5)
    # the pose integrates what the config names: the frames' commands or the velocity head
    v = vels[1] if velocity == "head" else None
    step = odometry.integrate_step(poses[0], obs["prop_high"][1], torch.zeros(b), 0.005, v,
                                   gyro_bias)  # fmt: skip
    torch.testing.assert_close(poses[1], step)
    # an untrained model's goal anchor is the dead-reckoned goal itself (zero corrections)
    pose = ev.state["pose"]
    goal, _ = odometry.anchors_from_pose(pose, obs["goal0"][-1])
    torch.testing.assert_close(ev.anchors["goal"][-1], goal, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(("velocity", "gyro_bias"), [("command", False), ("head", False),
                                                     ("head", True)])  # fmt: skip
def test_model_with_the_prior_exports_its_pose_state(tmp_path, velocity, gyro_bias):
    import onnxruntime as ort

    from guide.networks.export import export_onnx

    m = _model(velocity, gyro_bias=gyro_bias)
    path = tmp_path / "p.onnx"
    wrapper = export_onnx(m, str(path))
    assert "pose" in wrapper.input_names and "pose_out" in wrapper.output_names
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inputs = [x.numpy() for x in wrapper.example_inputs(1)]
    inputs[1][..., PROPRIO_SLICES["a_prev"]] = [0.5, 0.0, 0.0]
    inputs[wrapper.input_names.index("fresh")][:] = 0.0
    feed = dict(zip(wrapper.input_names, inputs))
    out = dict(zip(wrapper.output_names, sess.run(None, feed)))
    with torch.no_grad():
        ref = wrapper(*(torch.from_numpy(x) for x in inputs))
    torch.testing.assert_close(torch.from_numpy(out["pose_out"]), ref[-1], rtol=1e-5, atol=1e-6)
    assert out["pose_out"].shape == (1, 4 if gyro_bias else 3)
    if velocity == "command":
        assert abs(float(out["pose_out"][0, 0]) - 0.05) < 1e-5  # 0.5 m/s for 0.1 s
    else:  # the velocity head's estimate for 0.1 s
        vel = out["vel"]
        assert abs(float(out["pose_out"][0, 0]) - 0.1 * float(vel[0, 0])) < 1e-5
