"""The staged CPU recipe: estimator pretraining, DAgger, the PPO warm start, resume, the recipe."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from guide.config.base import ConfigError, to_dict
from guide.config.rl import DaggerConfig, EstimatorConfig, get_train_config
from guide.envs import make_env
from guide.rl.checkpoint import load_checkpoint
from guide.rl.dagger import DaggerTrainer, actor_parameters, collision_weights, overshoot_turns
from guide.rl.estimator import EstimatorTrainer, estimator_parameters
from guide.workflows.factory import build_model
from guide.workflows.recipe import run_recipe, stage_env_config, stage_trainers

SMOKE = get_train_config("smoke")
EST = EstimatorConfig(iterations=2, num_envs=4, num_steps=6, num_epochs=1, num_mini_batches=2)
DAG = DaggerConfig(iterations=2, num_steps=6, num_mini_batches=2, buffer_rollouts=2,
                   updates_per_iteration=2, beta_iterations=2)  # fmt: skip


def _cfg(**kw):
    return dataclasses.replace(SMOKE, **{"estimator": EST, "dagger": DAG, **kw})


def _model(cfg, env, seed=0):
    torch.manual_seed(seed)
    return build_model(cfg, env.obs_shapes, env.reward_groups)


def _estimator(cfg, seed=0, run_dir=None):
    env = make_env(stage_env_config(cfg, "estimator"), num_envs=cfg.estimator.num_envs, seed=seed)
    model = _model(cfg, env)
    kw = {"run_dir": run_dir, "config_dict": to_dict(cfg), "progress": False}
    return EstimatorTrainer(env, model, cfg.estimator, seed, **kw)


def _estimator_on(backends, cfg=None, run_dir=None):
    """The recipe's estimator trainer with one env per backend."""
    cfg = cfg or _cfg()
    est = dataclasses.replace(cfg.estimator, backends=backends)
    (_, trainer), = stage_trainers(  # fmt: skip
        dataclasses.replace(cfg, stages=("estimator",), estimator=est), run_dir, device="cpu"
    )
    trainer.progress = False
    return trainer


def _estimator_two_envs(cfg, seed=0, run_dir=None):
    return _estimator_on(("surrogate", "surrogate"), cfg, run_dir)


POLICY_HEAD = dataclasses.replace(EST, driver="policy", fit="velocity-head", num_epochs=2)


def _estimator_policy_head(cfg, seed=0, run_dir=None):
    """The estimator stage refitting the velocity head on the policy's own rollouts."""
    return _estimator(dataclasses.replace(cfg, estimator=POLICY_HEAD), seed, run_dir)


def _dagger(cfg, seed=0, run_dir=None):
    env = make_env(cfg.env, num_envs=cfg.runner.num_envs, seed=seed)
    model = _model(cfg, env)
    kw = {"run_dir": run_dir, "config_dict": to_dict(cfg), "progress": False}
    return DaggerTrainer(env, model, cfg.dagger, seed, **kw)


def test_estimator_env_has_no_depth_and_the_evaluation_length():
    ecfg = stage_env_config(_cfg(), "estimator")
    assert not ecfg.render_depth and not ecfg.randomize_first_time_limit
    assert ecfg.episode_length_s == EST.episode_length_s == 60.0
    env = make_env(ecfg, num_envs=2, seed=0)
    obs = env.reset()
    assert env.renderer is None and not obs["depth"].any()
    assert ecfg.locomotion == SMOKE.env.locomotion  # the height bob as the benchmark's


def test_only_the_estimator_stage_draws_the_height_bob_it_is_given():
    est = dataclasses.replace(EST, height_amplitude_scale=(0.5, 2.0), height_phase_jitter=3.0)
    cfg = _cfg(estimator=est)
    loco = stage_env_config(cfg, "estimator").locomotion
    assert loco.height_amplitude_scale == (0.5, 2.0) and loco.height_phase_jitter == 3.0
    assert stage_env_config(cfg, "dagger").locomotion == SMOKE.env.locomotion
    for bad in ({"height_amplitude_scale": (2.0, 1.0)}, {"height_amplitude_scale": (-1.0, 1.0)},
                {"height_phase_jitter": -0.1}):  # fmt: skip
        with pytest.raises(ConfigError, match="height"):
            dataclasses.replace(EST, **bad)


def test_stage_checkpoint_names_the_code_the_run_started_with(monkeypatch):
    import guide.rl.stage

    monkeypatch.setattr(guide.rl.stage, "git_hash", lambda: "at-start")
    tr = _estimator(_cfg())
    monkeypatch.setattr(guide.rl.stage, "git_hash", lambda: "committed-meanwhile")
    assert tr.checkpoint_dict()["git_hash"] == "at-start"


def test_estimator_loss_falls_on_a_fixed_batch():
    tr = _estimator(_cfg(estimator=dataclasses.replace(EST, learning_rate=3e-3)))
    obs_seq, done_prev, h0, _ = tr.collect()
    losses = []
    for _ in range(40):
        anchors, _ = tr.model.estimate_sequence(obs_seq, h0, done_prev)
        loss = torch.stack(list(tr.model.estimation_terms(anchors, obs_seq).values())).sum()
        tr.optimizer.zero_grad()
        loss.backward()
        tr.optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]


def test_estimator_updates_only_the_estimator():
    tr = _estimator(_cfg())
    est = {id(p) for p in estimator_parameters(tr.model)}
    before = {n: p.detach().clone() for n, p in tr.model.named_parameters()}
    tr.iterate()
    for name, p in tr.model.named_parameters():
        changed = not torch.equal(before[name], p)
        assert changed == (id(p) in est), name


def _dagger_averaged(cfg, seed=0, run_dir=None):
    dag = dataclasses.replace(cfg.dagger, ema_decay=0.5)
    return _dagger(dataclasses.replace(cfg, dagger=dag), seed, run_dir)


@pytest.mark.parametrize(
    "make",
    [_estimator, _estimator_two_envs, _estimator_policy_head, _dagger, _dagger_averaged],
    ids=["estimator", "two-envs", "policy-velocity-head", "dagger", "dagger-averaged"],
)
def test_resume_inside_a_stage_is_exact(tmp_path, make):
    """(With two estimator envs the second's episode draws must continue too.)"""
    cfg = _cfg()
    straight = make(cfg)
    straight.iterate()
    straight.iteration = 1
    straight.iterate()
    first = make(cfg, run_dir=tmp_path)
    first.iterate()
    first.iteration = 1
    first.save()
    resumed = make(cfg)
    resumed.load(load_checkpoint(tmp_path / f"{first.name}.pt"))
    resumed.iterate()
    for (name, a), b in zip(
        straight.model.state_dict().items(), resumed.model.state_dict().values()
    ):
        assert torch.equal(a, b), name
    averages = [getattr(t, "average", None) or [] for t in (straight, resumed)]
    assert all(torch.equal(a, b) for a, b in zip(*averages, strict=True))


def test_a_stage_budget_counts_its_checkpoint_writes(monkeypatch):
    """Wall time spent writing checkpoints counts against ``max_time_s`` like the iterations'."""
    import guide.rl.stage as stage

    clock = [0.0]
    monkeypatch.setattr(stage, "time", type("Clock", (), {"perf_counter": lambda: clock[0]}))
    trainer = _estimator(_cfg())
    trainer.iterations, trainer.max_time_s, trainer.save_interval = 10, 15.0, 1

    def tick(seconds, out=None):
        clock[0] += seconds
        return out

    monkeypatch.setattr(trainer, "iterate", lambda: tick(1.0, {}))
    monkeypatch.setattr(trainer, "save", lambda: tick(10.0))
    monkeypatch.setattr(trainer, "finish", lambda: None)
    trainer.learn()
    assert trainer.iteration == 3  # 1 s, then 10 + 1, then 10 + 1: 23 s >= 15
    assert trainer.elapsed_s == pytest.approx(23.0)


def test_dagger_hands_on_the_moving_average_of_its_weights(tmp_path):
    tr = _dagger_averaged(_cfg(), run_dir=tmp_path)
    weights = [[p.detach().clone() for p in tr.params]]
    update = tr.update

    def recorded():
        out = update()
        weights.append([p.detach().clone() for p in tr.params])
        return out

    tr.update = recorded
    tr.learn()
    assert tr.complete and len(weights) == 3 and tr.average is None
    ckpt = load_checkpoint(tmp_path / "dagger.pt")
    names = {id(p): n for n, p in tr.model.named_parameters()}
    for i, p in enumerate(tr.params):
        w0, w1, w2 = (w[i] for w in weights)
        assert torch.allclose(p, 0.25 * w0 + 0.25 * w1 + 0.5 * w2, atol=1e-6)
        assert torch.equal(ckpt["model"][names[id(p)]], p.detach())
        assert torch.equal(ckpt["carried"]["last_weights"][i], w2)
    assert any(not torch.equal(w[1], w[2]) for w in zip(*weights))  # the update moved them
    tr.learn()  # an ended stage hands on nothing twice
    assert all(torch.equal(p, ckpt["model"][names[id(p)]]) for p in tr.params)


def test_estimator_collections_run_on_every_backend_side_by_side():
    tr = _estimator_on(("surrogate", "mujoco"))
    assert [e.cfg.locomotion_backend for e in tr.envs] == ["surrogate", "mujoco"]
    assert [type(e.locomotion).__name__ for e in tr.envs] == ["SurrogateLocomotion",
                                                              "MujocoLocomotion"]  # fmt: skip
    obs, done_prev, h0, stats = tr.collect()
    n = EST.num_envs
    assert done_prev.shape == (EST.num_steps, 2 * n) and obs["vel_b"].shape[1] == 2 * n
    assert all(v.shape[0] == 2 * n for v in h0.values())
    sur, mj = stats["anchor_surrogate/vel_error"], stats["anchor_mujoco/vel_error"]
    assert stats["anchor/vel_error"] == pytest.approx((sur + mj) / 2)
    # the halves are the two backends' own rollouts: their true velocities differ
    assert not torch.equal(obs["vel_b"][:, :n], obs["vel_b"][:, n:])
    assert tr.iterate()["samples"] == EST.num_steps * 2 * n


def test_several_estimator_backends_need_restart_and_known_names():
    with pytest.raises(ConfigError, match="restart"):
        EstimatorConfig(backends=("surrogate", "mujoco"), restart=False)
    with pytest.raises(ConfigError, match="unknown backend"):
        EstimatorConfig(backends=("physx",))
    assert EstimatorConfig(backends="mujoco").backends == ("mujoco",)


def test_a_policy_driven_estimator_env_renders_depth_and_the_driver_is_the_policy():
    cfg = _cfg(estimator=POLICY_HEAD)
    assert stage_env_config(cfg, "estimator").render_depth
    tr = _estimator(cfg)
    env, driver = tr.envs[0], tr.drivers[0]
    obs = env.reset()
    assert obs["depth"].any()
    done = torch.ones(env.num_envs, dtype=torch.bool)
    with torch.no_grad():
        expected = tr.model.act(obs, tr.model.initial_state(env.num_envs, "cpu"), True)
        action, anchors, z_p = driver.step(obs, done)
    assert torch.equal(action, expected.mean) and torch.equal(z_p, expected.state["h_prop"])
    assert torch.equal(anchors["vel"], expected.anchors["vel"])


@pytest.mark.parametrize("driver", ["policy", "excitation"])
def test_a_velocity_head_fit_moves_only_that_head_and_fits_its_batch(driver):
    est = dataclasses.replace(POLICY_HEAD, driver=driver, learning_rate=3e-3)
    tr = _estimator(_cfg(estimator=est))
    before = {n: p.detach().clone() for n, p in tr.model.named_parameters()}
    seq, done_prev, h0, stats = tr.collect()
    n_steps = EST.num_steps * EST.num_envs
    assert seq["z_p"].shape[:2] == seq["vel_b"].shape[:2] == (EST.num_steps, EST.num_envs)
    with torch.no_grad():  # the recorded z_p is what the velocity head read at those steps
        err = (tr.model.anchor_heads["vel"](seq["z_p"]) - seq["vel_b"]).norm(dim=-1)
    assert float(err.mean()) == pytest.approx(stats["anchor/vel_error"], rel=1e-5)
    losses = [tr._fit_velocity_head(seq, done_prev, h0) for _ in range(30)]
    first, last = (sums["loss/vel"] / count for sums, count in (losses[0], losses[-1]))
    assert losses[0][1] == POLICY_HEAD.num_epochs * min(POLICY_HEAD.num_mini_batches, n_steps)
    assert last < 0.5 * first
    changed = {n for n, p in tr.model.named_parameters() if not torch.equal(before[n], p)}
    assert changed and all(n.startswith("anchor_heads.vel.") for n in changed)


def test_estimator_driver_and_fit_are_checked():
    with pytest.raises(ConfigError, match="driver"):
        EstimatorConfig(driver="teacher")
    with pytest.raises(ConfigError, match="fit"):
        EstimatorConfig(fit="heads")
    with pytest.raises(ConfigError, match="restart"):
        EstimatorConfig(driver="policy", restart=False)


class _RecordingTeacher:
    """Wraps a teacher: remembers where the robot was and what it answered at each call."""

    def __init__(self, teacher, env):
        self.teacher, self.env = teacher, env
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def __call__(self):
        out = self.teacher()
        self.calls.append((self.env.base_pos_w.clone(), out.clone()))
        return out


def test_dagger_labels_come_from_the_teacher_at_the_students_states():
    cfg = _cfg(dagger=dataclasses.replace(DAG, beta_start=0.0, beta_end=0.0, student_noise=0.0))
    tr = _dagger(cfg)
    tr.teacher = _RecordingTeacher(tr.teacher, tr.env)
    positions = []
    real_step = tr.env.step

    def step(action):  # the executed action is the student's (beta = 0)
        positions.append(tr.env.base_pos_w.clone())
        out = tr.model.act(tr.obs, tr.state, deterministic=True)
        torch.testing.assert_close(action, out.mean)
        return real_step(action)

    tr.env.step = step
    tr.collect()
    roll = tr.buffer[-1]
    assert len(tr.teacher.calls) == DAG.num_steps
    for t, (pos, label) in enumerate(tr.teacher.calls):
        torch.testing.assert_close(roll["labels"][t], label)
        torch.testing.assert_close(pos, positions[t])  # labelled where the student stood


def test_overshoot_multiplies_only_the_yaw_rates_at_the_limit():
    a_max = torch.tensor([[1.0, 0.5, 0.8]] * 4)
    label = torch.tensor([[1.0, 0.5, 0.8], [0.3, -0.5, -0.8], [0.2, 0.1, 0.79], [0.0, 0.0, -0.2]])
    out = overshoot_turns(label, a_max, 2.0)
    torch.testing.assert_close(out[:, :2], label[:, :2])
    torch.testing.assert_close(out[:, 2], torch.tensor([1.6, -1.6, 0.79, -0.2]))
    assert overshoot_turns(label, a_max, 1.0) is label


def test_overshot_labels_are_stored_and_the_teacher_executes_its_own_action():
    cfg = _cfg(dagger=dataclasses.replace(DAG, beta_start=1.0, beta_end=1.0, turn_overshoot=2.0))
    tr = _dagger(cfg)
    tr.teacher = _RecordingTeacher(tr.teacher, tr.env)
    limits, executed = [], []
    real_step = tr.env.step

    def step(action):
        limits.append(tr.env.a_max.clone())
        executed.append(action.clone())
        return real_step(action)

    tr.env.step = step
    tr.collect()
    labels = tr.buffer[-1]["labels"]
    at_limit = 0
    for t, (_, label) in enumerate(tr.teacher.calls):
        torch.testing.assert_close(executed[t], label)  # beta = 1: the teacher's own action
        torch.testing.assert_close(labels[t], overshoot_turns(label, limits[t], 2.0))
        at_limit += int((label[:, 2].abs() >= limits[t][:, 2] * (1 - 1e-4)).sum())
    assert at_limit > 0  # the smoke episodes start with turns at the limit


def test_a_turn_overshoot_below_one_is_a_config_error():
    with pytest.raises(ConfigError, match="turn_overshoot"):
        DaggerConfig(turn_overshoot=0.5)


def test_dagger_builds_the_field_teacher_with_the_configured_rules():
    tr = _dagger(_cfg())
    assert (tr.teacher.hold_radius, tr.teacher.behind) == (0.12, 2.5)
    old = _dagger(_cfg(dagger=dataclasses.replace(DAG, teacher_hold_radius=0.0, teacher_behind=4.0)))
    assert old.teacher.hold_radius is None and old.teacher.behind == 4.0
    assert tr.teacher.contact_behind is None
    early = _dagger(_cfg(dagger=dataclasses.replace(DAG, teacher_contact_behind=1.5)))
    assert early.teacher.contact_behind == 1.5
    away = _dagger(_cfg(dagger=dataclasses.replace(DAG, teacher_escape=0.45)))
    assert away.teacher.escape == (0.18, 0.45)  # from the footprint's half-width


def test_an_escape_clearance_inside_the_footprint_is_a_config_error():
    with pytest.raises(ConfigError, match="footprint_half_width"):
        _cfg(dagger=dataclasses.replace(DAG, teacher_escape=0.1))


def test_dagger_teacher_commits_to_the_executed_turn_when_asked():
    cfg = _cfg(dagger=dataclasses.replace(DAG, teacher_follows_student=True, beta_start=0.0,
                                          beta_end=0.0, student_noise=0.0))  # fmt: skip
    tr = _dagger(cfg)
    followed = []
    real = tr.teacher.follow
    tr.teacher.follow = lambda a: (followed.append(a.clone()), real(a))
    executed = []
    real_step = tr.env.step
    tr.env.step = lambda a: (executed.append(a.clone()), real_step(a))[1]
    tr.collect()
    assert len(followed) == DAG.num_steps
    for f, e in zip(followed, executed):
        torch.testing.assert_close(f, e)


def test_dagger_moves_the_curricula_only_once_beta_is_at_most_curriculum_beta():
    # beta 1, 0.5, 0 over three rollouts; the teacher's episodes (beta 1) must not promote
    dag = dataclasses.replace(DAG, beta_iterations=2, curriculum_beta=0.5)
    tr = _dagger(_cfg(dagger=dag))
    moved = []
    real = tr.env.terrain_curriculum.update
    tr.env.terrain_curriculum.update = lambda ids, *a: (moved.append(tr.iteration), real(ids, *a))
    for it in range(3):
        tr.iteration = it
        tr.env.state.time_limit[:] = tr.env.state.episode_steps + 2  # every episode ends
        tr.collect()
    assert sorted(set(moved)) == [1, 2]
    with pytest.raises(ConfigError, match="curriculum_beta"):
        DaggerConfig(curriculum_beta=1.5)


def test_dagger_does_not_touch_the_critic_and_fits_the_labels():
    tr = _dagger(_cfg(dagger=dataclasses.replace(DAG, learning_rate=3e-3)))
    critic = {n: p.detach().clone() for n, p in tr.model.critic.named_parameters()}
    tr.collect()
    first = tr.update()["loss/imitation"]
    for _ in range(15):
        last = tr.update()["loss/imitation"]
    assert last < first
    for n, p in tr.model.critic.named_parameters():
        assert torch.equal(critic[n], p), n
    assert len(actor_parameters(tr.model)) > 0


def test_dagger_learning_rate_falls_linearly_over_the_budget_to_its_end_scale():
    dag = dataclasses.replace(DAG, iterations=4, learning_rate=1e-3, learning_rate_end_scale=0.25)
    tr = _dagger(_cfg(dagger=dag))
    tr.collect()
    seen = []
    for it in (0, 2, 4):  # by iterations without a time budget
        tr.iteration = it
        tr.update()
        seen.append(tr.optimizer.param_groups[0]["lr"])
    assert seen == pytest.approx([1e-3, 6.25e-4, 2.5e-4])
    tr.max_time_s, tr.elapsed_s = 100.0, 50.0  # by the time budget when there is one
    assert tr.learning_rate == pytest.approx(6.25e-4)
    with pytest.raises(ConfigError, match="learning_rate_end_scale"):
        DaggerConfig(learning_rate_end_scale=0.0)


def test_collision_weights_cover_the_steps_before_a_contact_in_the_same_episode():
    collided = torch.tensor([0, 0, 0, 1, 0, 0, 0, 1], dtype=torch.bool)[:, None]
    done = torch.tensor([0, 0, 0, 0, 1, 0, 0, 0], dtype=torch.bool)[:, None]
    w = collision_weights(collided, done, horizon=2, weight=3.0)[:, 0]
    # steps 2, 3 lead into the contact at 3; step 4 ends the episode; 6, 7 lead into 7
    assert w.tolist() == [1.0, 1.0, 4.0, 4.0, 1.0, 1.0, 4.0, 4.0]
    assert collision_weights(collided, done, horizon=1, weight=3.0)[:, 0].tolist() == [
        1.0, 1.0, 1.0, 4.0, 1.0, 1.0, 1.0, 4.0
    ]  # fmt: skip


def test_dagger_weights_the_steps_before_a_collision():
    cfg = _cfg(dagger=dataclasses.replace(DAG, collision_weight=4.0, collision_horizon=3))
    tr = _dagger(cfg)
    real_step, steps = tr.env.step, []

    def step(action):  # env 1 touches an obstacle at step 4 of the rollout
        out = real_step(action)
        hit = torch.zeros(tr.env.num_envs)
        hit[1] = float(len(steps) == 4)
        out[4]["terms"]["collision"] = hit
        steps.append(bool(tr.env.last_collided.any()))
        return out

    tr.env.step = step
    tr.collect()
    roll = tr.buffer[-1]
    assert not any(steps)  # no contact of its own: the weights below come from the one above
    assert roll["weight"][:, 1].tolist() == [1.0, 1.0, 5.0, 5.0, 5.0, 1.0]
    assert bool((roll["weight"][:, 0] == 1.0).all())
    # the imitation loss is the weighted mean of the per-step errors
    ids = torch.arange(tr.env.num_envs)
    loss_w = tr._loss(roll, ids)[1]["loss/imitation"]
    loss_1 = tr._loss({**roll, "weight": torch.ones_like(roll["weight"])}, ids)[1]["loss/imitation"]
    obs = {k: v.float() for k, v in roll["obs"].items()}
    obs["depth_seq"] = roll["depth_seq"].float()
    ev = tr.model.evaluate(obs, roll["state0"], roll["done_prev"], roll["labels"], values=False)
    err = ((ev.mean - roll["labels"]).square() * tr.weights).sum(-1)
    torch.testing.assert_close(loss_1, err.mean())
    torch.testing.assert_close(loss_w, (err * roll["weight"]).sum() / roll["weight"].sum())


def test_dagger_weights_the_steps_where_the_route_leads_away_from_the_goal():
    dag = dataclasses.replace(DAG, detour_weight=2.0, collision_weight=4.0, collision_horizon=1)
    tr = _dagger(_cfg(dagger=dag))
    real_step, calls = tr.env.step, []

    def away(carrot):  # env 0's route leads away from the goal at steps 1 and 2
        calls.append(None)
        flags = torch.zeros(tr.env.num_envs, dtype=torch.bool)
        flags[0] = len(calls) in (2, 3)
        return flags

    def step(action):  # env 0 touches an obstacle at step 2
        out = real_step(action)
        hit = torch.zeros(tr.env.num_envs)
        hit[0] = float(len(calls) == 3)
        out[4]["terms"]["collision"] = hit
        return out

    tr.teacher._leads_away, tr.env.step = away, step
    stats = tr.collect()
    assert tr.buffer[-1]["weight"][:, 0].tolist() == [1.0, 3.0, 7.0, 1.0, 1.0, 1.0]
    assert bool((tr.buffer[-1]["weight"][:, 1:] == 1.0).all())
    assert stats["dagger/detour_steps"] == pytest.approx(2 / (6 * tr.env.num_envs))
    with pytest.raises(ConfigError, match="field teacher"):
        dataclasses.replace(DAG, detour_weight=1.0, teacher="explorer")
    with pytest.raises(ConfigError, match="detour_weight"):
        dataclasses.replace(DAG, detour_weight=-1.0)


def test_compact_depth_replay_equals_the_full_windows():
    tr = _dagger(_cfg())
    tr.collect()
    roll = tr.buffer[-1]
    nf = tr.obs["depth"].shape[1]
    seq = roll["depth_seq"].float()
    t_len = roll["labels"].shape[0]
    # rebuild (T, B, 8, H, W) windows from the compact sequence by the env's own rule
    from guide.networks.sequence import depth_window_index

    idx = depth_window_index(roll["done_prev"], nf)
    env_ids = torch.arange(seq.shape[1]).view(1, -1, 1)
    full = seq.transpose(0, 1)[env_ids, idx]
    obs = {k: v.float() for k, v in roll["obs"].items()}
    obs_c = dict(obs, depth_seq=seq)
    obs_f = dict(obs, depth=full)
    args = (roll["state0"], roll["done_prev"], roll["labels"])
    a = tr.model.evaluate(obs_c, *args, values=False)
    b = tr.model.evaluate(obs_f, *args, values=False)
    assert a.values is None and a.mean.shape == (t_len, seq.shape[1], 3)
    torch.testing.assert_close(a.mean, b.mean, rtol=1e-5, atol=1e-6)


def test_ppo_stage_starts_from_the_warm_start_weights_with_the_critic_warm_up(tmp_path):
    cfg = _cfg(stages=("dagger", "ppo"),
               ppo=dataclasses.replace(SMOKE.ppo, critic_warmup_iterations=1),
               runner=dataclasses.replace(SMOKE.runner, iterations=1))  # fmt: skip
    result = run_recipe(cfg, tmp_path)
    dagger = load_checkpoint(tmp_path / "dagger.pt")
    ppo = load_checkpoint(tmp_path / "last.pt")
    assert dagger["complete"] and ppo["iteration"] == 1 and not result.stopped
    # one critic-only iteration: everything but the critic (and log_std, reset to the
    # warm-start std) is still the DAgger stage's result
    for name, v in ppo["model"].items():
        if name == "log_std":
            torch.testing.assert_close(v.exp(), torch.full((3,), cfg.ppo.warm_start_std))
        elif not name.startswith("critic."):
            assert torch.equal(v, dagger["model"][name]), name
    assert any(not torch.equal(v, dagger["model"][n]) for n, v in ppo["model"].items()
               if n.startswith("critic."))  # fmt: skip


def test_ppo_with_the_estimator_frozen_moves_the_actor_only(tmp_path):
    cfg = _cfg(stages=("dagger", "ppo"),
               ppo=dataclasses.replace(SMOKE.ppo, freeze_estimator=True),
               runner=dataclasses.replace(SMOKE.runner, iterations=1))  # fmt: skip
    run_recipe(cfg, tmp_path)
    dagger = load_checkpoint(tmp_path / "dagger.pt")["model"]
    ppo = load_checkpoint(tmp_path / "last.pt")["model"]
    env = make_env(cfg.env, num_envs=1, seed=0)
    model = _model(cfg, env)
    names = {id(p): n for n, p in model.named_parameters()}
    frozen = {names[id(p)] for p in estimator_parameters(model)}
    assert frozen and all(torch.equal(ppo[n], dagger[n]) for n in frozen)
    moved = [n for n in names.values() if n not in frozen and not n.startswith("critic.")
             and n != "log_std" and not torch.equal(ppo[n], dagger[n])]  # fmt: skip
    assert moved  # the policy gradient reached the rest of the actor


def test_dagger_with_the_estimator_frozen_moves_the_actor_only():
    tr = _dagger(_cfg(dagger=dataclasses.replace(DAG, freeze_estimator=True)))
    est = {id(p) for p in estimator_parameters(tr.model)}
    critic = {id(p) for p in tr.model.critic.parameters()}
    before = {n: p.detach().clone() for n, p in tr.model.named_parameters()}
    tr.iterate()
    moved = {id(p) for n, p in tr.model.named_parameters() if not torch.equal(before[n], p)}
    assert est and not moved & est and not moved & critic
    assert moved  # the imitation loss reached the rest of the actor


def test_recipe_resume_skips_complete_stages(tmp_path):
    cfg = _cfg(stages=("estimator", "dagger"))
    run_recipe(cfg, tmp_path)
    est = load_checkpoint(tmp_path / "estimator.pt")
    assert est["complete"] and est["stage"] == "estimator"
    again = run_recipe(cfg, tmp_path, resume=True)
    assert again.history == {} and again.checkpoint == tmp_path / "dagger.pt"
