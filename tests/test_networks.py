"""Tests of guide.networks: shapes, state resets, rollout == replay, gradients, no goal leak, ONNX."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from conftest import OBS_SHAPES as SHAPES
from conftest import TINY_NETWORK as TINY
from conftest import random_obs
from guide.config.base import ConfigError
from guide.config.networks import NETWORK_PRESETS, VARIANTS, NetworkConfig
from guide.networks import GuideActorCritic, parameter_counts, parameter_table
from guide.networks.sequence import depth_window_index, fragment_layout, gru_scan_with_resets

GROUPS = ("sparse", "dense")


def make(variant: str = "full", cfg: NetworkConfig = TINY, seed: int = 0) -> GuideActorCritic:
    torch.manual_seed(seed)
    return GuideActorCritic(cfg, variant, SHAPES, GROUPS)


def rollout_data(t_len: int, b: int, done_prev: torch.Tensor, seed: int = 0):
    """(T, B) observations whose depth histories follow the env contract: each step shifts in one
    new frame; after a reset (``done_prev[t]``) the window is the new first frame repeated."""
    gen = torch.Generator().manual_seed(seed)
    obs = random_obs((t_len, b), gen)
    newest = torch.rand(t_len, b, 30, 43, generator=gen) - 0.5
    depth = torch.empty(t_len, b, 8, 30, 43)
    for t in range(t_len):
        for e in range(b):
            if t == 0 or done_prev[t, e]:
                depth[t, e] = newest[t, e].expand(8, 30, 43)
            else:
                depth[t, e] = torch.cat([depth[t - 1, e, 1:], newest[t, e : e + 1]], 0)
    obs["depth"] = depth
    obs["prop_high"][:, :, -1] = obs["prop_low"][:, :, -1]
    return obs


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_shapes_every_variant(variant: str) -> None:
    m = make(variant)
    b, t_len = 3, 4
    gen = torch.Generator().manual_seed(1)
    obs = random_obs(b, gen)
    out = m.act(obs, m.initial_state(b, "cpu"), generator=gen)
    assert out.action.shape == (b, 3) and out.mean.shape == (b, 3) and out.log_prob.shape == (b,)
    expected = {
        "gt-train": set(),
        "no-target": {"vel", "spawn"},
        "no-spawn": {"vel", "goal"},
        "no-velocity": {"goal", "spawn"},
    }.get(variant, {"vel", "goal", "spawn"})
    assert set(out.anchors) == expected == set(m.anchor_names)
    for a in out.anchors.values():
        assert a.shape == (b, 3)
    g = 1 if variant == "single-critic" else 2
    assert m.value(obs).shape == (b, g)
    assert set(out.state) == {"h_prop", "h_spatial", "depth_feat", "fresh"}
    assert out.state["h_prop"].shape == (b, TINY.prop_gru_dim)
    assert out.state["depth_feat"].shape == (b, 8, TINY.depth_dim)
    seq = rollout_data(t_len, b, torch.zeros(t_len, b, dtype=torch.bool))
    ev = m.evaluate(seq, m.initial_state(b, "cpu"), torch.zeros(t_len, b, dtype=torch.bool),
                    torch.zeros(t_len, b, 3))  # fmt: skip
    assert ev.mean.shape == (t_len, b, 3) and ev.log_prob.shape == (t_len, b)
    assert ev.entropy.shape == (t_len, b) and ev.values.shape == (t_len, b, g)
    assert set(ev.anchors) == expected
    loss = m.estimation_loss(ev.anchors, seq)
    assert loss.shape == () and (loss.item() > 0) == bool(expected)


def test_unknown_variant_and_bad_shapes() -> None:
    with pytest.raises(ConfigError, match="valid variants: full, gt-inference"):
        GuideActorCritic(TINY, "no-such", SHAPES, GROUPS)
    bad = dict(SHAPES)
    del bad["critic_maps"]
    with pytest.raises(ConfigError, match="critic_maps"):
        GuideActorCritic(TINY, "full", bad, GROUPS)
    with pytest.raises(ConfigError, match="prop_heads"):
        dataclasses.replace(TINY, prop_heads=5)
    m = make()
    with pytest.raises(ValueError, match="obs lacks"):
        m.act({"prop_low": torch.zeros(1, 10, 46)}, m.initial_state(1, "cpu"))


def test_reset_state_only_masked_envs() -> None:
    m = make()
    gen = torch.Generator().manual_seed(2)
    b = 5
    state = m.act(random_obs(b, gen), m.initial_state(b, "cpu"), generator=gen).state
    done = torch.tensor([False, True, False, False, True])
    new = m.reset_state(state, done)
    for k, v in new.items():
        assert torch.equal(v[~done], state[k][~done]), k
        if k == "fresh":
            assert torch.all(v[done] == 1) and torch.all(state[k] == 0)
        else:
            assert torch.all(v[done] == 0) and v[done].numel() > 0
            assert torch.all(state[k][done].abs().sum(-1) > 0)
    # a reset env behaves exactly like a brand-new one
    obs = random_obs(b, gen)
    a_reset = m.act(obs, new, deterministic=True).mean
    a_fresh = m.act(obs, m.initial_state(b, "cpu"), deterministic=True).mean
    torch.testing.assert_close(a_reset[done], a_fresh[done], rtol=0, atol=1e-6)
    assert not torch.allclose(a_reset[~done], a_fresh[~done], atol=1e-6)
    assert new["h_prop"].requires_grad
    det = m.detach_state(new)
    assert all(not v.requires_grad for v in det.values())
    assert all(torch.equal(det[k], new[k]) for k in new)


@pytest.mark.parametrize("variant", ["full", "no-high-freq", "gt-train", "single-critic"])
def test_rollout_equals_evaluate(variant: str) -> None:
    """Step-by-step act (with resets inside the sequence) == whole-sequence evaluate."""
    m = make(variant)
    t_len, b = 12, 4
    done_prev = torch.zeros(t_len, b, dtype=torch.bool)
    done_prev[3, 1] = done_prev[7, 1] = done_prev[5, 2] = done_prev[1, 0] = True
    done_prev[11, 3] = done_prev[10, 0] = True
    # a warm prefix so that state0 is not fresh and carries a real depth cache
    pre_len = 3
    full_done = torch.cat([torch.zeros(pre_len, b, dtype=torch.bool), done_prev], 0)
    obs_all = rollout_data(pre_len + t_len, b, full_done, seed=3)
    gen = torch.Generator().manual_seed(4)
    state = m.initial_state(b, "cpu")
    with torch.no_grad():
        for t in range(pre_len):
            state = m.act({k: v[t] for k, v in obs_all.items()}, state, generator=gen).state
        state0 = state
        acts, logps, values, anchors = [], [], [], []
        for t in range(t_len):
            o = {k: v[pre_len + t] for k, v in obs_all.items()}
            state = m.reset_state(state, done_prev[t])
            out = m.act(o, state, generator=gen)
            state = out.state
            acts.append(out.action)
            logps.append(out.log_prob)
            values.append(m.value(o))
            anchors.append(out.anchors)
        seq = {k: v[pre_len:] for k, v in obs_all.items()}
        actions = torch.stack(acts)
        ev = m.evaluate(seq, state0, done_prev, actions)
        ev_ref = m.evaluate(seq, state0, done_prev, actions, reencode_depth=True)
    tol = {"rtol": 0, "atol": 1e-5}
    torch.testing.assert_close(ev.log_prob, torch.stack(logps), **tol)
    torch.testing.assert_close(ev.values, torch.stack(values), **tol)
    for k in m.anchor_names:
        torch.testing.assert_close(ev.anchors[k], torch.stack([a[k] for a in anchors]), **tol)
    for k in state:
        torch.testing.assert_close(ev.state[k], state[k], **tol)
    # feature reuse == naive re-encoding of all 8 frames of every window
    torch.testing.assert_close(ev.log_prob, ev_ref.log_prob, **tol)
    torch.testing.assert_close(ev.mean, ev_ref.mean, **tol)


def test_fresh_state0_and_reset_at_step0() -> None:
    m = make()
    t_len, b = 5, 3
    done_prev = torch.zeros(t_len, b, dtype=torch.bool)
    done_prev[0, 2] = True
    obs = rollout_data(t_len, b, done_prev, seed=5)
    gen = torch.Generator().manual_seed(0)
    state0 = m.act(
        {k: v[0] for k, v in obs.items()}, m.initial_state(b, "cpu"), generator=gen
    ).state
    state0 = m.reset_state(state0, torch.tensor([True, False, False]))  # env 0 fresh
    state, logps = state0, []
    with torch.no_grad():
        for t in range(t_len):
            state = m.reset_state(state, done_prev[t])
            out = m.act({k: v[t] for k, v in obs.items()}, state, deterministic=True)
            state = out.state
            logps.append(out.mean)
        ev = m.evaluate(obs, state0, done_prev, torch.zeros(t_len, b, 3))
    torch.testing.assert_close(ev.mean[:, [0, 2]], torch.stack(logps)[:, [0, 2]], rtol=0, atol=1e-5)


def test_fragment_layout_and_scan_reference() -> None:
    starts = torch.tensor([[0, 0], [1, 0], [0, 0], [0, 1]], dtype=torch.bool)  # (T=4, B=2)
    frag, pos, first_env, length = fragment_layout(starts)
    # env 0: t0..0 | t1..3 ; env 1: t0..2 | t3
    assert frag.tolist() == [0, 1, 1, 1, 2, 2, 2, 3]
    assert pos.tolist() == [0, 0, 1, 2, 0, 1, 2, 0]
    assert first_env.tolist() == [0, -1, 1, -1] and length == 3
    torch.manual_seed(0)
    gru = torch.nn.GRU(5, 7)
    x = torch.randn(4, 2, 5)
    h0 = torch.randn(2, 7)
    y, h_last = gru_scan_with_resets(gru, x, h0, starts)
    h = h0.clone()
    ref = []
    for t in range(4):
        h = torch.where(starts[t, :, None] & (t > 0), torch.zeros_like(h), h)
        h = gru(x[t : t + 1], h[None])[1][0]
        ref.append(h)
    torch.testing.assert_close(y, torch.stack(ref), rtol=0, atol=1e-6)
    torch.testing.assert_close(h_last, ref[-1], rtol=0, atol=1e-6)


def test_depth_window_index_hand_example() -> None:
    reset = torch.tensor([[False], [False], [True], [False]])
    idx = depth_window_index(reset, 3)[:, 0]
    # positions: 0..2 = depth[0] frames, 3 = newest of step 1, 4 = step 2, 5 = step 3
    assert idx.tolist() == [[0, 1, 2], [1, 2, 3], [4, 4, 4], [4, 4, 5]]


def test_estimation_loss_reaches_proprio_encoder_and_values() -> None:
    m = make()
    t_len, b = 4, 3
    done_prev = torch.zeros(t_len, b, dtype=torch.bool)
    obs = rollout_data(t_len, b, done_prev, seed=6)
    ev = m.evaluate(obs, m.initial_state(b, "cpu"), done_prev, torch.zeros(t_len, b, 3))
    loss = m.estimation_loss(ev.anchors, obs)
    loss.backward()
    for name in ("prop.high_enc.0.weight", "prop.low_enc.0.weight", "prop_gru.weight_hh_l0"):
        g = dict(m.named_parameters())[name].grad
        assert g is not None and g.abs().sum() > 0, name
    # the estimation loss does not train the depth branch, actor or critic
    for name in ("depth_cnn.fc.0.weight", "actor.0.weight", "critic.head.layers.0.weight"):
        g = dict(m.named_parameters())[name].grad
        assert g is None or g.abs().sum() == 0, name
    # analytic value of the loss on a hand example
    a = {"vel": torch.tensor([[1.0, 0, 0]]), "goal": torch.tensor([[3.0, 0, 0]]),
         "spawn": torch.tensor([[0.0, 0.5, 0]])}  # fmt: skip
    o = {"vel_b": torch.zeros(1, 3), "goal_b": torch.zeros(1, 3), "spawn_b": torch.zeros(1, 3)}
    # MSE 1 + Huber(3, d=1) = 1*(3 - 0.5) = 2.5 + Huber(0.5) = 0.125
    assert m.estimation_loss(a, o).item() == pytest.approx(1 + 2.5 + 0.125)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_no_streaming_goal_in_actor(variant: str) -> None:
    m = make(variant)
    b = 3
    gen = torch.Generator().manual_seed(7)
    obs = random_obs(b, gen)
    obs2 = dict(obs)
    obs2["goal_b"] = obs["goal_b"] + 5.0
    obs2["spawn_b"] = obs["spawn_b"] - 3.0
    obs2["vel_b"] = obs["vel_b"] + 1.0
    st = m.initial_state(b, "cpu")
    a1 = m.act(obs, st, deterministic=False, generator=torch.Generator().manual_seed(0))
    a2 = m.act(obs2, st, deterministic=False, generator=torch.Generator().manual_seed(0))
    changed = not torch.allclose(a1.action, a2.action)
    assert changed == (variant == "gt-train")
    if variant == "gt-inference":  # the oracle reads ground truth only at inference
        d1 = m.act(obs, st, deterministic=True).action
        d2 = m.act(obs2, st, deterministic=True).action
        assert not torch.allclose(d1, d2)
    # the exported (deployable) actor never reads goal_b / spawn_b except gt-train
    names = m.export_actor().input_names
    assert ("goal_b" in names) == (variant == "gt-train")


def test_parameter_table_prints_modules(capsys) -> None:
    for preset in ("small", "paper"):
        m = make("full", NETWORK_PRESETS[preset])
        table = parameter_table(m)
        print(f"[{preset}]\n{table}")
        counts = parameter_counts(m)
        assert counts["total"] == sum(p.numel() for p in m.parameters())
        parts = sum(v for k, v in counts.items() if k != "total")
        assert parts == counts["total"]
        for k in ("prop", "prop_gru", "anchor_heads", "depth_cnn", "cross", "actor", "critic"):
            assert k in table
    # single-critic has one value network: fewer critic parameters
    assert parameter_counts(make("single-critic"))["critic"] < parameter_counts(make())["critic"]
    assert "small" in capsys.readouterr().out


@pytest.mark.parametrize("variant", ["no-high-freq", "gt-train"])
def test_onnx_export_variants(tmp_path, variant: str) -> None:
    import onnxruntime as ort

    from guide.networks import export_onnx

    m = make(variant).eval()
    path = tmp_path / "actor.onnx"
    wrapper = export_onnx(m, str(path))
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    args = wrapper.example_inputs(1)
    feeds = {n: a.numpy() for n, a in zip(wrapper.input_names, args)}
    outs = sess.run(None, feeds)
    with torch.no_grad():
        ref = wrapper(*args)
    for o, r in zip(outs, ref):
        assert o.shape == tuple(r.shape)
        torch.testing.assert_close(torch.from_numpy(o), r, rtol=0, atol=1e-5)


def test_onnx_export_with_state(tmp_path) -> None:
    import numpy as np
    import onnxruntime as ort

    from guide.networks import export_onnx

    m = make("full").eval()
    path = tmp_path / "actor.onnx"
    wrapper = export_onnx(m, str(path))
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == wrapper.input_names
    assert [o.name for o in sess.get_outputs()] == wrapper.output_names
    gen = torch.Generator().manual_seed(8)
    b = 2
    obs = random_obs(b, gen)
    state = m.initial_state(b, "cpu")
    feeds_state = {k: v.numpy() for k, v in state.items()}
    for _ in range(3):  # a few recurrent steps through onnxruntime vs torch
        with torch.no_grad():
            ref = m.act(obs, state, deterministic=True)
        feeds = {k: obs[k].numpy() for k in ("prop_low", "prop_high", "depth", "goal0")}
        feeds.update(feeds_state)
        outs = dict(zip(wrapper.output_names, sess.run(None, feeds)))
        np.testing.assert_allclose(outs["action_mean"], ref.mean.numpy(), atol=1e-5)
        np.testing.assert_allclose(outs["goal"], ref.anchors["goal"].numpy(), atol=1e-5)
        state = ref.state
        feeds_state = {k: outs[f"{k}_out"] for k in state}
        np.testing.assert_allclose(feeds_state["h_spatial"], state["h_spatial"].numpy(), atol=1e-5)
        obs = random_obs(b, gen)


def test_no_high_freq_reads_only_50hz_frames() -> None:
    b = 2
    gen = torch.Generator().manual_seed(9)
    obs = random_obs(b, gen)
    for variant, reads_200hz in (("no-high-freq", False), ("full", True)):
        m = make(variant)
        st = m.initial_state(b, "cpu")
        ref = m.act(obs, st, deterministic=True).mean
        o2 = dict(obs)
        ph = obs["prop_high"].clone()
        ph[:, [0, 1, 2, 4, 18]] += 1.0  # frames between the 50 Hz samples 3, 7, ..., 19
        o2["prop_high"] = ph
        changed = not torch.allclose(m.act(o2, st, deterministic=True).mean, ref, atol=1e-7)
        assert changed == reads_200hz, variant
        ph = obs["prop_high"].clone()
        ph[:, 15] += 1.0  # a 50 Hz sample
        o2["prop_high"] = ph
        assert not torch.allclose(m.act(o2, st, deterministic=True).mean, ref, atol=1e-7)
