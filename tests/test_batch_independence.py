"""A benchmark is a function of (policy, setting, seed, episodes, layouts), not of --num-envs:
the same small suite at two batch sizes gives the same per-episode results, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from guide import streams
from guide.config.env import get_env_config
from guide.config.eval import EvalConfig
from guide.envs import make_env, sample_episodes
from guide.eval.controllers import ClassicalController, OracleController, PolicyController
from guide.eval.runner import evaluate_setting

ENV_CFG = get_env_config("default")


def assert_same_logs(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key in a:
        assert np.array_equal(a[key], b[key], equal_nan=True), (key, a[key], b[key])


def run(factory, setting, env_cfg, cfg, sizes):
    """``(metrics, episode log)`` of ``factory`` on ``setting`` at each of ``sizes`` envs."""
    return [
        evaluate_setting(factory, setting, env_cfg, dataclasses.replace(cfg, num_envs=n))[:2]
        for n in sizes
    ]


def test_oracle_benchmark_does_not_depend_on_num_envs():
    """3 episodes on 3 slots vs 2 (a slot reused, episodes ending in another order): the
    command limits and the locomotion follow the episode, not the slot."""
    cfg = EvalConfig(layouts=2, episodes=3, deployment_mode=False, timeout_s=10.0, seed=3)
    logs = run(lambda env: OracleController(env), "cluttered-easy", ENV_CFG, cfg, (3, 2))
    assert_same_logs(logs[0][1], logs[1][1])
    assert logs[0][0]["at_s"] == logs[1][0]["at_s"] and logs[0][0]["sr"] == 100.0


def test_classical_benchmark_on_mujoco_does_not_depend_on_num_envs():
    """The physics backend: reset joint noise and sensor noise keyed by the episode (the
    classical baseline dead-reckons on the noisy proprio), the trot controller batch-invariant:
    3 episodes on 3 slots vs 2."""
    pytest.importorskip("mujoco")
    env_cfg = dataclasses.replace(
        ENV_CFG,
        locomotion_backend="mujoco",
        mujoco=dataclasses.replace(ENV_CFG.mujoco, init_noise_q=0.02),
    )
    cfg = EvalConfig(layouts=2, episodes=3, deployment_mode=False, timeout_s=3.0, seed=3)

    def classical(env):
        return ClassicalController(env.cfg.camera, env.num_envs, env.device)

    logs = run(classical, "cluttered-easy", env_cfg, cfg, (3, 2))
    assert_same_logs(logs[0][1], logs[1][1])


def test_classical_benchmark_does_not_depend_on_num_envs():
    """The depth-reading baseline (depth noise per episode, dead-reckoning anchors)."""
    cfg = EvalConfig(layouts=1, episodes=3, deployment_mode=False, timeout_s=3.0, seed=5)

    def classical(env):
        return ClassicalController(env.cfg.camera, env.num_envs, env.device)

    logs = run(classical, "maze-easy", ENV_CFG, cfg, (3, 1))
    assert_same_logs(logs[0][1], logs[1][1])
    assert logs[0][0]["mte_target_m"] == logs[1][0]["mte_target_m"]


def test_policy_benchmark_with_fd_does_not_depend_on_num_envs():
    """A random-init policy (recurrent state, depth noise, anchors, the deployment pass's FD),
    sampling actions (the mean plus noise keyed by episode and step): 3 envs vs 1 (every
    episode in slot 0)."""
    from guide.config.rl import get_train_config
    from guide.workflows.factory import build_model

    tcfg = get_train_config("smoke")
    cfg = EvalConfig(layouts=2, episodes=3, timeout_s=1.0, deployment_mode=True, halt_radius=3.0)
    probe = make_env(tcfg.env, num_envs=1, seed=0)
    torch.manual_seed(0)
    model = build_model(tcfg, probe.obs_shapes, probe.reward_groups).eval()

    def factory(env):
        return PolicyController(model, env.num_envs, env.device, False, env=env, seed=4)

    logs = run(factory, "cluttered-easy", tcfg.env, cfg, (3, 1))
    assert_same_logs(logs[0][1], logs[1][1])
    assert {"err_target_sum", "err_vel_sum", "fd"} <= set(logs[0][1])
    for key in ("mte_target_m", "mte_spawn_m", "mte_velocity_mps", "fd_m", "at_s"):
        assert logs[0][0][key] == logs[1][0][key], key


def test_fixed_episode_streams_restart_per_episode():
    """An episode's first observation, command limits and locomotion draws are the same
    whichever slot starts it and whatever that slot played before."""
    eps = sample_episodes("cluttered", 0.3, [1_000_000_001], 4, (2.0, 6.0), seed=0)
    a = make_env("smoke", num_envs=4, seed=9, episodes=eps)
    b = make_env("smoke", num_envs=1, seed=9, episodes=eps)
    first_a = a.observations()
    for k in range(4):  # b plays episode k in slot 0 after k truncated episodes
        if k:
            b.truncate_next_step(torch.tensor([True]))
            b.step(torch.full((1, 3), 0.3))
        assert int(b.episode_index[0]) == k
        assert torch.equal(b.a_max[0], a.a_max[k]) and torch.equal(b.da_max[0], a.da_max[k])
        assert torch.equal(b.locomotion.gain[0], a.locomotion.gain[k])
        for key, v in b.observations().items():
            assert torch.equal(v[0], first_a[key][k]), (k, key)
    assert not torch.equal(a.a_max[0], a.a_max[1])  # still random per episode


def test_stream_draws_are_pure_functions_of_their_keys():
    key = streams.seed_key(2**63 - 1)
    ep = torch.tensor([0, 1, 2, 7, -1])
    k = streams.episode_keys(key, ep, "depth")
    assert torch.equal(k[[3, 0]], streams.episode_keys(key, ep[[3, 0]], "depth"))
    assert not torch.equal(k, streams.episode_keys(key, ep, "command"))
    assert int(k.min()) >= 0 and int(k.max()) < 2**32
    u = streams.uniforms(k, 4, counter=torch.tensor([0, 0, 3, 3, 0]))
    assert float(u.min()) >= 0.0 and float(u.max()) < 1.0
    z = streams.normals(streams.episode_keys(key, torch.arange(4000), "action"), 3)
    assert (
        torch.isfinite(z).all() and abs(float(z.mean())) < 0.05 and abs(float(z.std()) - 1) < 0.05
    )
    with pytest.raises(ValueError, match="channel"):
        streams.episode_keys(key, ep, "nope")


def test_normal_draws_stay_finite_in_the_top_cell():
    # key 20009, draw 612: the uniform is the grid's last cell, whose centre is 1.0 in float32
    # (a MuJoCo sensor-noise draw of inf turned a 30-episode benchmark's frames to NaN)
    keys = torch.tensor([20009])
    assert float(streams.uniforms(keys, 613)[0, 612]) == 1.0 - 2.0**-24
    z = streams.normals(keys, 613)[0, 612]
    assert torch.isfinite(z) and 5.0 < float(z) < 6.0


def test_keyed_surrogate_batch_equals_each_env_alone_exactly():
    """40 envs (full SIMD vectors) vs each alone (the vector remainder): the same keys give the
    same frames and poses bit for bit (no size-dependent routine such as atan2 or pow)."""
    from guide.robot.surrogate import SurrogateLocomotion

    n = 40
    g = torch.Generator().manual_seed(0)
    cmd = torch.rand(n, 3, generator=g) * 1.2 - 0.4
    pose = torch.rand(n, 3, generator=g) * 4.0
    keys = torch.randint(0, 2**32, (n,), generator=g)
    batch = SurrogateLocomotion(None, n, "cpu", 3)
    batch.reset(torch.arange(n), pose, episode_keys=keys)
    outs = [batch.step(cmd, torch.full((n,), 0.1 * t)) for t in range(3)]
    for i in (0, 17, 39):
        one = SurrogateLocomotion(None, 1, "cpu", 3)
        one.reset(torch.tensor([0]), pose[i : i + 1], episode_keys=keys[i : i + 1])
        for t, out in enumerate(outs):
            ls = one.step(cmd[i : i + 1], torch.full((1,), 0.1 * t))
            assert torch.equal(ls.frames[0], out.frames[i]), (i, t)
            assert torch.equal(ls.base_pos_w[0], out.base_pos_w[i]), (i, t)
