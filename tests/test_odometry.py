"""The dead-reckoning prior of the anchors: step and sequence agree, poses compose, it exports."""

from __future__ import annotations

import dataclasses
import math

import torch

from conftest import OBS_SHAPES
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


def test_sequence_replays_the_steps_with_resets():
    t_len, b = 9, 3
    frames = _frames(t_len, b)
    reset = torch.zeros(t_len, b, dtype=torch.bool)
    reset[0, 0] = reset[4, 1] = reset[6, 1] = True
    pose0 = torch.randn(b, 3)
    seq = odometry.integrate_sequence(pose0, frames, reset, 0.005)
    pose = pose0
    for t in range(t_len):
        pose = odometry.integrate_step(pose, frames[t], reset[t].float(), 0.005)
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


def _model():
    cfg = dataclasses.replace(NETWORK_PRESETS["small"], odometry_prior=True, prop_dim=16,
                              prop_gru_dim=16, depth_dim=16, spatial_gru_dim=16,
                              actor_hidden=(16,), critic_hidden=(16,), map_dim=16,
                              critic_vec_dim=16)  # fmt: skip
    torch.manual_seed(0)
    return GuideActorCritic(cfg, "full", OBS_SHAPES).eval()


def test_model_with_the_prior_acts_and_replays_alike(tmp_path):
    m = _model()
    assert m.state_keys[-1] == "pose"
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
    acted = []
    with torch.no_grad():
        for t in range(t_len):
            out = m.act({k: v[t] for k, v in obs.items()}, state, deterministic=True)
            acted.append(out.anchors["goal"])
            state = out.state
        ev = m.evaluate(obs, state0, torch.zeros(t_len, b, dtype=torch.bool),
                        torch.zeros(t_len, b, 3))  # fmt: skip
    torch.testing.assert_close(ev.anchors["goal"], torch.stack(acted), rtol=1e-4, atol=1e-5)
    # an untrained model's goal anchor is the dead-reckoned goal itself (zero corrections)
    pose = ev.state["pose"]
    goal, _ = odometry.anchors_from_pose(pose, obs["goal0"][-1])
    torch.testing.assert_close(ev.anchors["goal"][-1], goal, rtol=1e-4, atol=1e-5)


def test_model_with_the_prior_exports_its_pose_state(tmp_path):
    import onnxruntime as ort

    from guide.networks.export import export_onnx

    m = _model()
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
    assert abs(float(out["pose_out"][0, 0]) - 0.05) < 1e-5  # 0.5 m/s for 0.1 s
