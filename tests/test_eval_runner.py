"""The benchmark runner, the baselines and the eval CLI on small episode sets."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from guide.config.env import get_env_config
from guide.config.eval import SETTINGS, EvalConfig, get_setting
from guide.eval.controllers import ClassicalController, OracleController, PolicyController
from guide.eval.runner import evaluate_setting, make_eval_env, run_episodes, setting_episodes


def test_same_seed_same_episodes_and_seeds_disjoint():
    s = get_setting("maze-easy")
    a = setting_episodes(s, EvalConfig(layouts=2, episodes=6, seed=3))
    b = setting_episodes(s, EvalConfig(layouts=2, episodes=6, seed=3))
    c = setting_episodes(s, EvalConfig(layouts=2, episodes=6, seed=4))
    assert a == b and a != c
    assert len(a) == 6 and len({ep.layout_key for ep in a}) == 2
    assert all(ep.seed >= 1_000_000_000 for ep in a)  # never a training layout


def test_bad_sizes_rejected():
    with pytest.raises(ValueError, match="layouts"):
        setting_episodes(get_setting("maze-easy"), EvalConfig(layouts=4, episodes=2))


@pytest.mark.parametrize("name", list(SETTINGS))
def test_oracle_solves_sample_episodes(name):
    cfg = EvalConfig(layouts=1, episodes=2, num_envs=2, deployment_mode=False)
    metrics, log, _ = evaluate_setting(
        lambda env: OracleController(env), name, get_env_config("default"), cfg
    )
    assert metrics["sr"] == 100.0, log
    assert metrics["episodes"] == 2 and np.all(log["final_distance"] < 0.2)


def test_sr_is_arrival_within_the_radius_unless_the_pose_criterion_is_asked_for():
    """Default SR = first arrival within 0.2 m at any heading (the paper's SR); the training
    pose criterion (heading 0.5 rad held 0.5 s) can only take longer."""
    env_cfg = get_env_config("default")
    paper = EvalConfig(layouts=1, episodes=2, num_envs=2, deployment_mode=False)
    strict = dataclasses.replace(paper, success_heading=0.5, success_hold_s=0.5)
    env = make_eval_env(env_cfg, setting_episodes(get_setting("cluttered-easy"), paper), paper,
                        "cpu", seed=0)  # fmt: skip
    assert env.cfg.success_heading > np.pi and env.cfg.success_hold_s == 0.0
    runs = {}
    for name, cfg in (("paper", paper), ("strict", strict)):
        runs[name] = evaluate_setting(
            lambda env: OracleController(env), "cluttered-easy", env_cfg, cfg
        )[1]
    assert np.all(runs["paper"]["success"]) and np.all(runs["strict"]["success"])
    # the oracle turns to the goal yaw and holds only under the strict criterion
    assert np.all(runs["paper"]["duration_s"] < runs["strict"]["duration_s"])
    assert np.all(runs["paper"]["final_distance"] < 0.2)


def test_policy_eval_is_deterministic_and_reports_anchor_errors():
    from guide.config.rl import get_train_config
    from guide.workflows.factory import build_model

    tcfg = get_train_config("smoke")
    env_cfg = dataclasses.replace(tcfg.env, episode_length_s=2.0)
    cfg = EvalConfig(layouts=1, episodes=2, num_envs=2, timeout_s=2.0, deployment_mode=True)
    episodes = setting_episodes(get_setting("cluttered-easy"), cfg)
    env = make_eval_env(env_cfg, episodes, cfg, "cpu", seed=0)
    torch.manual_seed(0)
    model = build_model(tcfg, env.obs_shapes, env.reward_groups).eval()
    runs = []
    for _ in range(2):
        m, log, _ = evaluate_setting(
            lambda e: PolicyController(model, e.num_envs, e.device, deterministic=True),
            "cluttered-easy",
            env_cfg,
            cfg,
        )
        runs.append((m, log))
    (m1, l1), (m2, l2) = runs
    for key in l1:
        np.testing.assert_array_equal(l1[key], l2[key], err_msg=key)
    assert m1["mte_target_m"] is not None and m1["mte_velocity_mps"] is not None
    assert m1["fd_m"] is not None and np.all(np.isfinite(l1["fd"]))


def test_classical_baseline_dead_reckons_from_its_own_inputs():
    cfg = EvalConfig(layouts=1, episodes=2, num_envs=2, timeout_s=8.0, deployment_mode=False)
    env_cfg = get_env_config("default")
    episodes = setting_episodes(get_setting("cluttered-easy"), cfg)
    env = make_eval_env(env_cfg, episodes, cfg, "cpu", seed=0)
    ctrl = ClassicalController(env.cfg.camera, env.num_envs, env.device)
    log, _ = run_episodes(env, ctrl)
    # it walks, and its goal estimate stays close to the truth over a few seconds
    assert np.all(log["path_length"] > 1.0)
    mte = log["err_target_sum"].sum() / log["steps"].sum()
    assert mte < 0.5


def test_classical_baseline_calibrates_the_gyro_bias_at_its_reset_frame():
    from guide.config.sensors import CameraConfig
    from guide.contracts import PROPRIO_DIM, PROPRIO_SLICES

    ctrl = ClassicalController(CameraConfig(), 1, "cpu")
    f = torch.zeros(1, 20, PROPRIO_DIM)
    f[..., PROPRIO_SLICES["ang_vel_b"]] = torch.tensor([0.0, 0.0, 0.01])  # the bias alone
    for _ in range(20):  # 2 s standing still after the reset frame
        ctrl._integrate(f)
    assert float(ctrl.pose[0, 3]) == pytest.approx(0.01) and float(ctrl.pose[0, 2].abs()) < 1e-7


def test_run_episodes_needs_fixed_episodes():
    from guide.envs import make_env

    env = make_env(preset="smoke", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="fixed-episode mode"):
        run_episodes(env, OracleController(env))


def test_eval_cli_writes_json_and_tables(tmp_path, capsys):
    from guide.cli.main import main

    out = tmp_path / "o.json"
    rc = main(["eval", "--baseline", "oracle", "--setting", "maze-easy", "--layouts", "1",
               "--episodes", "1", "--num-envs", "1", "--json", str(out), "--plots", str(tmp_path)])  # fmt: skip
    assert rc == 0
    data = json.loads(out.read_text())
    assert data["maze-easy"]["sr"] == 100.0 and data["maze-easy"]["fd_m"] is None
    assert set(data["maze-easy"]) >= {"sr", "at_s", "cr", "mte_target_m", "fd_m", "episodes"}
    assert (tmp_path / "maze-easy_trajectories.png").exists()
    assert "| Oracle (shortest path) | 100.0 |" in capsys.readouterr().out
    assert (tmp_path / "maze-easy_episode.gif").exists()
    with pytest.raises(SystemExit):
        main(["eval", "--baseline", "oracle", "--setting", "nope"])
