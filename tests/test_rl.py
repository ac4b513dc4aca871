"""Trainer: GAE against hand-computed numbers, Multi-Critic advantages, PPO, checkpoints, resume."""

from __future__ import annotations

import math
import os
import signal

import pytest
import torch

from guide.config.base import ConfigError
from guide.config.rl import PPOConfig, RunnerConfig
from guide.rl.checkpoint import CheckpointError, load_checkpoint
from guide.rl.gae import combine_advantages, compute_gae
from guide.rl.normalizer import ValueNormalizer
from guide.rl.ppo import gaussian_kl
from guide.rl.runner import Runner, TrainingStopped
from test_rl_dummies import DummyEnv, TinyPolicy, TinyPolicyGen, small_cfgs


def _col(x):
    return torch.tensor(x, dtype=torch.float32).reshape(-1, 1, 1)


def test_gae_three_steps_with_done_and_timeout():
    # step 0 ordinary, step 1 terminated (no bootstrap), step 2 truncated (bootstraps V(s_2)).
    gamma, lam = 0.9, 0.8
    rewards, values = _col([1.0, 2.0, 3.0]), _col([0.5, 1.0, 1.5])
    last = torch.tensor([[2.0]])
    dones = torch.tensor([[False], [True], [True]])
    time_outs = torch.tensor([[False], [False], [True]])
    adv, ret = compute_gae(rewards, values, last, dones, time_outs, gamma, lam)
    # t=2: r' = 3 + 0.9 * 1.5 = 4.35; delta = 4.35 - 1.5 = 2.85; A = 2.85 (episode ends)
    # t=1: delta = 2 - 1.0 = 1.0; A = 1.0 (terminated: nothing flows back)
    # t=0: delta = 1 + 0.9 * 1.0 - 0.5 = 1.4; A = 1.4 + 0.9 * 0.8 * 1.0 = 2.12
    torch.testing.assert_close(adv.flatten(), torch.tensor([2.12, 1.0, 2.85]))
    torch.testing.assert_close(ret.flatten(), torch.tensor([2.62, 2.0, 4.35]))
    # the last value bootstraps an unfinished rollout: no dones -> A_2 = 3 + 0.9*2 - 1.5
    adv2, _ = compute_gae(
        rewards,
        values,
        last,
        torch.zeros(3, 1, dtype=torch.bool),
        torch.zeros(3, 1, dtype=torch.bool),
        gamma,
        lam,
    )
    assert adv2[2].item() == pytest.approx(3.3)
    # terminated and truncated at once is a termination: no bootstrap
    adv3, _ = compute_gae(
        rewards, values, last, dones, torch.zeros(3, 1, dtype=torch.bool), gamma, lam
    )
    assert adv3[2].item() == pytest.approx(1.5)


def test_gae_rejects_bad_shapes():
    with pytest.raises(ValueError, match="last_values must be"):
        compute_gae(
            torch.zeros(3, 2, 1),
            torch.zeros(3, 2, 1),
            torch.zeros(2),
            torch.zeros(3, 2, dtype=torch.bool),
            torch.zeros(3, 2, dtype=torch.bool),
            0.99,
            0.95,
        )


def test_zero_group_equals_single_critic():
    g = torch.Generator().manual_seed(1)
    t, n = 12, 5
    r = torch.randn(t, n, 1, generator=g)
    v = torch.randn(t, n, 1, generator=g)
    last = torch.randn(n, 1, generator=g)
    dones = torch.rand(t, n, generator=g) < 0.2
    touts = dones & (torch.rand(t, n, generator=g) < 0.5)
    single, _ = compute_gae(r, v, last, dones, touts, 0.99, 0.95)
    two, ret = compute_gae(
        torch.cat([r, torch.zeros_like(r)], -1),
        torch.cat([v, torch.zeros_like(v)], -1),
        torch.cat([last, torch.zeros_like(last)], -1),
        dones,
        touts,
        0.99,
        0.95,
    )
    assert (two[..., 1] == 0).all() and (ret[..., 1] == 0).all()
    a_two = combine_advantages(two, torch.tensor([0.7, 2.0]))
    a_single = combine_advantages(single, torch.tensor([1.0]))
    torch.testing.assert_close(a_two, a_single)


def test_combined_advantage_is_normalised():
    g = torch.Generator().manual_seed(2)
    adv = torch.randn(36, 16, 2, generator=g) * torch.tensor([0.01, 30.0]) + 5.0
    a = combine_advantages(adv, torch.tensor([2.0, 0.5]))
    assert a.shape == (36, 16)
    assert a.mean().item() == pytest.approx(0.0, abs=1e-6)
    assert a.std().item() == pytest.approx(1.0, abs=1e-5)
    # weights matter: the combination is sum_k w_k A_k before normalising
    c = 2.0 * adv[..., 0] + 0.5 * adv[..., 1]
    torch.testing.assert_close(a, (c - c.mean()) / (c.std() + 1e-8))


def test_gaussian_kl_against_closed_form():
    mu0, s0, mu1, s1 = (
        torch.tensor([[0.3]]),
        torch.tensor([[0.5]]),
        torch.tensor([[-0.1]]),
        torch.tensor([[0.8]]),
    )
    ref = math.log(0.8 / 0.5) + (0.25 + 0.16) / (2 * 0.64) - 0.5
    assert gaussian_kl(mu0, s0, mu1, s1).item() == pytest.approx(ref, rel=1e-6)


def _runner(tmp_path=None, seed=3, init_seed=0, policy=None, env=None, ppo=None, config=None, **kw):
    torch.manual_seed(init_seed)
    if policy is None or isinstance(policy, type):  # a class: build it after seeding
        policy = (policy or TinyPolicy)()
    p, r = small_cfgs()
    ppo = ppo or p
    return Runner(
        env or DummyEnv(num_envs=8, seed=seed),
        policy,
        ppo,
        r,
        seed=seed,
        run_dir=tmp_path,
        config_dict=config or {"ppo": {"clip": ppo.clip}, "seed": seed},
        **kw,
    )


def _flat(model):
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()])


def test_storage_replay_reproduces_collection_log_probs():
    run = _runner(env=DummyEnv(num_envs=8, seed=3, max_steps=4))
    run.collect()
    st = run.storage
    assert st.dones.any() and st.done_prev[0].all()  # episodes end inside the rollout
    ev = run.model.evaluate(st.obs, st.state0, st.done_prev, st.actions)
    torch.testing.assert_close(ev.log_prob, st.log_probs)
    torch.testing.assert_close(run.ppo.values_from_model(ev.values), st.values)


def test_storage_takes_whole_transitions_and_lr_is_public():
    run = _runner()
    with pytest.raises(ValueError, match="transition lacks rewards, dones, time_outs"):
        run.ppo.act(run.obs, run.state, run.last_done)
        run.storage.add(run.ppo.transition)
    run.ppo.set_learning_rate(3e-4)
    assert run.ppo.learning_rate == 3e-4
    assert all(g["lr"] == 3e-4 for g in run.ppo.optimizer.param_groups)


def test_ppo_update_trains_and_adapts_lr():
    run = _runner(
        env=DummyEnv(num_envs=8, seed=3, max_steps=4),
        ppo=PPOConfig(
            num_steps=6,
            num_mini_batches=2,
            num_epochs=2,
            learning_rate=1e-2,
            lr_max=1e-2,
            desired_kl=1e-6,
        ),
    )
    before = _flat(run.model).clone()
    stats = run.iterate()
    assert not torch.equal(before, _flat(run.model))
    assert stats["policy/learning_rate"] < 1e-2  # KL far above the target: LR decreased
    for key in (
        "loss/surrogate",
        "loss/value",
        "loss/value_sparse",
        "loss/value_dense",
        "loss/entropy",
        "loss/estimation",
        "loss/estimation_vel",
        "policy/kl",
        "reward/progress",
        "reward_group/dense",
        "anchor/vel_error",
        "episode/success",
        "env/level",
        "perf/samples_per_s",
        "perf/env_fraction",
    ):
        assert key in stats and math.isfinite(stats[key]), key
    assert 0.0 < stats["perf/env_fraction"] < 1.0


def test_single_critic_trains_on_weighted_reward_sum():
    ppo = PPOConfig(num_steps=6, num_mini_batches=2, num_epochs=1, group_weights=(2.0, 0.5))
    run = _runner(policy=TinyPolicy(groups=1), ppo=ppo, value_groups=("total",))
    run.collect()
    assert run.storage.rewards.shape == (6, 8, 1)
    env = DummyEnv(num_envs=8, seed=3)  # same seed, same first step
    env.reset()
    torch.manual_seed(3)
    # recompute step 0's reward from the stored action
    _, rew, _, _, _ = env.step(run.storage.actions[0])
    torch.testing.assert_close(
        run.storage.rewards[0, :, 0], 2.0 * rew["sparse"] + 0.5 * rew["dense"]
    )


@pytest.mark.parametrize("policy_cls", [TinyPolicy, TinyPolicyGen], ids=["global-rng", "generator"])
def test_resume_reproduces_next_iterations_exactly(tmp_path, policy_cls):
    straight = _runner(policy=policy_cls)
    stats_a = [straight.iterate() for _ in range(3)]
    torch.manual_seed(12345)  # whatever happened to the global RNG in between
    first = _runner(tmp_path / "run", policy=policy_cls)
    first.learn(2)
    ckpt_path = tmp_path / "run" / "last.pt"
    raw = torch.load(ckpt_path, weights_only=True)  # plain tensors / containers only
    assert raw["iteration"] == 2 and raw["git_hash"] and raw["format_version"] == 1
    # other initial weights: everything must come from the file
    resumed = _runner(init_seed=99, policy=policy_cls)
    resumed.load(load_checkpoint(ckpt_path))
    assert resumed.iteration == 2
    stats_c = resumed.iterate()
    assert torch.equal(_flat(resumed.model), _flat(straight.model))
    for k in ("loss/surrogate", "loss/value", "policy/kl", "reward_group/dense"):
        assert stats_c[k] == stats_a[2][k], k


def test_learn_writes_run_dir_and_stops_at_target(tmp_path):
    run = _runner(tmp_path / "r")
    hist = run.learn(2)
    assert len(hist) == 2 and run.iteration == 2
    assert (tmp_path / "r" / "config.json").is_file() and (tmp_path / "r" / "last.pt").is_file()
    assert not list((tmp_path / "r").glob(".*tmp*"))  # atomic writes leave no temporaries


def test_corrupt_or_missing_checkpoint_fails_clearly(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"definitely not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(bad)
    run = _runner(tmp_path / "r")
    good = run.save()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(trunc)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    torch.save({"model": {}}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a guide checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_mismatched_checkpoint_names_what_differs(tmp_path):
    good = _runner(tmp_path / "r").save()
    ckpt = load_checkpoint(good)
    with pytest.raises(CheckpointError, match=r"another architecture[\s\S]*gru\.weight_hh"):
        _runner(policy=TinyPolicy(hidden=16)).load(ckpt)
    with pytest.raises(CheckpointError, match=r"ppo\.clip: checkpoint 0\.2 != run 0\.3"):
        _runner(config={"ppo": {"clip": 0.3}, "seed": 3}).load(ckpt)


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tmp_path):
    run = _runner(tmp_path / "r", env=DummyEnv(num_envs=8, seed=3, nan_after=8))
    with pytest.raises(
        TrainingStopped, match=r"non-finite rewards in group\(s\) dense[\s\S]*last good checkpoint"
    ):
        run.learn(3)
    ckpt = load_checkpoint(tmp_path / "r" / "last.pt")
    assert ckpt["iteration"] == 1
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())


def test_bad_configs_raise_config_errors():
    with pytest.raises(ConfigError, match="schedule"):
        PPOConfig(schedule="cosine")
    with pytest.raises(ConfigError, match="equal length"):
        PPOConfig(group_weights=(1.0,))
    with pytest.raises(ConfigError, match="num_envs"):
        RunnerConfig(num_envs=0)
    with pytest.raises(ConfigError, match="reward groups"):
        _runner(ppo=PPOConfig(num_steps=6, group_names=("a", "b")))
    with pytest.raises(ConfigError, match="num_mini_batches"):
        _runner(ppo=PPOConfig(num_steps=6, num_mini_batches=16))


class _NaNEstimation(TinyPolicy):
    def estimation_loss(self, anchors, obs):
        loss, info = super().estimation_loss(anchors, obs)
        return loss * float("nan"), info


def test_non_finite_network_loss_is_named():
    run = _runner(policy=_NaNEstimation())
    before = _flat(run.model).clone()
    with pytest.raises(
        TrainingStopped, match=r"non-finite loss \(estimation\)[\s\S]*no checkpoint"
    ):
        run.learn(1)
    assert torch.equal(before, _flat(run.model))  # the bad step was never applied


def test_a_run_budget_counts_its_checkpoint_writes_and_resumes(tmp_path, monkeypatch):
    """``runner.max_time_s`` counts the iterations and their checkpoint writes, over resumes."""
    import guide.rl.runner as runner_mod

    clock = [0.0]
    monkeypatch.setattr(runner_mod, "time", type("Clock", (), {"perf_counter": lambda: clock[0]}))

    def timed(save_s):
        run = _runner(tmp_path / "r")
        run.rcfg = RunnerConfig(num_envs=8, max_time_s=15.0, save_interval=1, progress=False,
                                tensorboard=False)  # fmt: skip
        iterate, save = run.iterate, run.save

        def slow_iterate():
            clock[0] += 1.0
            return iterate()

        def slow_save():
            clock[0] += save_s
            return save()

        run.iterate, run.save = slow_iterate, slow_save
        return run

    first = timed(save_s=10.0)
    first.learn(10)
    assert first.iteration == 3  # 1 s, then 10 + 1, then 10 + 1: 23 s >= 15
    assert first.elapsed_s == pytest.approx(23.0)
    ckpt = load_checkpoint(tmp_path / "r" / "last.pt")
    assert ckpt["elapsed_s"] == pytest.approx(23.0)
    resumed = timed(save_s=0.0)
    resumed.load(ckpt)
    assert resumed.learn(10) == [] and resumed.iteration == 3  # the budget is spent
    resumed.rcfg = RunnerConfig(num_envs=8, max_time_s=25.5, save_interval=1, progress=False,
                                tensorboard=False)  # fmt: skip
    resumed.learn(10)
    assert resumed.iteration == 6 and resumed.elapsed_s == pytest.approx(26.0)


class _SigtermEnv(DummyEnv):
    """Sends this process SIGTERM at its 4th step (inside the first rollout)."""

    def step(self, action):
        if self.steps == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return super().step(action)


def test_sigterm_finishes_the_iteration_and_saves(tmp_path):
    run = _runner(tmp_path / "r", env=_SigtermEnv(num_envs=8, seed=3))
    run.rcfg = RunnerConfig(num_envs=8, save_interval=100, progress=False, tensorboard=False)
    before = signal.getsignal(signal.SIGTERM)
    hist = run.learn(5)
    assert len(hist) == 1 and run.stop_requested
    assert load_checkpoint(tmp_path / "r" / "last.pt")["iteration"] == 1
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored


def test_value_normalizer_matches_batch_moments():
    g = torch.Generator().manual_seed(4)
    a = torch.randn(36, 8, 2, generator=g) * torch.tensor([1.0, 300.0]) + torch.tensor(
        [0.1, -500.0]
    )
    b = torch.randn(36, 5, 2, generator=g) * torch.tensor([2.0, 100.0])
    norm = ValueNormalizer(2, "cpu")
    norm.update(a)
    norm.update(b)
    ref = torch.cat([a.reshape(-1, 2), b.reshape(-1, 2)]).double()
    torch.testing.assert_close(norm.mean, ref.mean(0))
    torch.testing.assert_close(norm.var, ref.var(0, unbiased=False))
    x = torch.randn(3, 2)
    torch.testing.assert_close(norm.denormalize(norm.normalize(x)), x, atol=1e-4, rtol=1e-5)
    z = norm.normalize(ref.float())
    assert z.mean(0).abs().max() < 1e-4 and (z.std(0, unbiased=False) - 1).abs().max() < 1e-4
