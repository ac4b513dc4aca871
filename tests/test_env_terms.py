"""Pure env terms against hand-computed cases: command filter, rewards, observations, curricula."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from guide.config.base import ConfigError
from guide.config.env import CommandFilterConfig, CurriculumConfig, RewardConfig
from guide.envs import observations as O
from guide.envs import rewards as R
from guide.envs import terminations as T
from guide.envs.curriculum import GoalCurriculum, TerrainCurriculum, maze_columns
from guide.robot.command import filter_command

# --- command filter ---------------------------------------------------------------------------


def test_filter_command_hand_case_torch_and_numpy():
    raw = [[1.0, -1.0, 0.5]]
    prev = [[0.2, 0.0, 0.1]]
    alpha, da, amax = 0.5, [0.3, 0.2, 1.0], [0.45, 0.5, 0.25]
    # EMA: 0.5*prev + 0.5*raw = [0.6, -0.5, 0.3]; change [0.4, -0.5, 0.2] clipped to
    # [0.3, -0.2, 0.2] -> [0.5, -0.2, 0.3]; magnitude clip -> [0.45, -0.2, 0.25]
    expected = np.array([[0.45, -0.2, 0.25]])
    out_np = filter_command(np.array(raw), np.array(prev), alpha, np.array(da), np.array(amax))
    assert isinstance(out_np, np.ndarray)
    np.testing.assert_allclose(out_np, expected, atol=1e-12)
    out_t = filter_command(
        torch.tensor(raw), torch.tensor(prev), alpha, torch.tensor(da), torch.tensor(amax)
    )
    assert isinstance(out_t, torch.Tensor) and out_t.dtype == torch.float32
    np.testing.assert_allclose(out_t.numpy(), expected, atol=1e-6)


def test_filter_command_bounds_hold_per_env():
    g = torch.Generator().manual_seed(0)
    raw = torch.randn(256, 3, generator=g) * 5
    prev = torch.rand(256, 3, generator=g) * 0.4 - 0.2
    da = torch.rand(256, 3, generator=g) * 0.2 + 0.05
    amax = torch.rand(256, 3, generator=g) * 0.5 + 0.3
    out = filter_command(raw, prev, torch.full((256, 1), 0.3), da, amax)
    assert torch.all((out - prev).abs() <= da + 1e-6)
    assert torch.all(out.abs() <= amax + 1e-7)


def test_filter_command_alpha_zero_is_identity_inside_limits():
    raw = np.array([0.1, -0.05, 0.02])
    out = filter_command(raw, np.zeros(3), 0.0, np.ones(3), np.ones(3))
    np.testing.assert_allclose(out, raw)


# --- rewards ----------------------------------------------------------------------------------


def make_ctx(n: int = 2, **kw) -> R.RewardContext:
    z = torch.zeros(n)
    zb = torch.zeros(n, dtype=torch.bool)
    base = dict(
        complete=zb,
        fell=zb,
        collided=zb,
        d_euc=torch.full((n,), 5.0),
        d_euc_best=torch.full((n,), 5.0),
        d_euc0=torch.full((n,), 5.0),
        d_cell=torch.full((n,), 4.0),
        d_cell_best=torch.full((n,), 4.0),
        d_cell0=torch.full((n,), 4.0),
        yaw_error=z,
        reachable=zb,
        cmd=torch.zeros(n, 3),
        cmd_prev=torch.zeros(n, 3),
        raw_action=torch.zeros(n, 3),
        a_max=torch.ones(n, 3),
        lin_vel_b=torch.tensor([[0.5, 0.0, 0.0]]).repeat(n, 1),
        ang_vel_b=torch.zeros(n, 3),
        gravity_b=torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1),
        joint_acc=torch.zeros(n, 12),
        torques=torch.zeros(n, 12),
    )
    base.update(kw)
    return R.RewardContext(**base)


CFG = RewardConfig()


def test_reaching_terms_hand_case():
    ctx = make_ctx(
        complete=torch.tensor([True, False]),
        d_euc=torch.tensor([0.25, 0.1]),
        yaw_error=torch.tensor([-0.25, 0.0]),
    )
    # 1 / (1 + (0.25 / 0.5)^2) = 0.8 ; incomplete -> 0
    torch.testing.assert_close(R.position_reaching(ctx, CFG), torch.tensor([0.8, 0.0]))
    torch.testing.assert_close(R.heading_reaching(ctx, CFG), torch.tensor([0.8, 0.0]))
    groups, terms = R.compute_rewards(ctx, CFG)
    torch.testing.assert_close(terms["position_reaching"], torch.tensor([2.4, 0.0]))
    torch.testing.assert_close(terms["heading_reaching"], torch.tensor([1.2, 0.0]))
    torch.testing.assert_close(groups["sparse"], torch.tensor([3.6, 0.0]))


def test_bad_termination_and_collision():
    ctx = make_ctx(fell=torch.tensor([True, False]), collided=torch.tensor([False, True]))
    _, terms = R.compute_rewards(ctx, CFG)
    torch.testing.assert_close(terms["bad_termination"], torch.tensor([-1.0, 0.0]))
    torch.testing.assert_close(terms["collision"], torch.tensor([0.0, -50.0]))


def test_progress_pays_only_new_ground():
    # env 0 moved from best 5.0 to 4.5 (d0 = 5): 60 * 0.5 / 5 = 6; env 1 is at 4.8 but its best
    # is already 4.0 -> nothing.
    ctx = make_ctx(
        d_euc=torch.tensor([4.5, 4.8]),
        d_euc_best=torch.tensor([5.0, 4.0]),
        d_cell=torch.tensor([3.0, 3.0]),
        d_cell_best=torch.tensor([4.0, 3.0]),
    )
    _, terms = R.compute_rewards(ctx, CFG)
    torch.testing.assert_close(terms["euclidean_progress"], torch.tensor([6.0, 0.0]))
    torch.testing.assert_close(terms["cell_progress"], torch.tensor([15.0, 0.0]))


def test_near_goal_damping_and_no_motion():
    ctx = make_ctx(
        cmd=torch.tensor([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]),
        a_max=torch.tensor([[1.0, 1.0, 1.0], [0.5, 1.0, 1.0]]),
        reachable=torch.tensor([True, False]),
        d_euc=torch.tensor([1.0, 3.0]),
        lin_vel_b=torch.tensor([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]),
    )
    _, terms = R.compute_rewards(ctx, CFG)
    torch.testing.assert_close(
        terms["near_goal_damping"], torch.tensor([5.0 * math.exp(-0.5), 0.0])
    )
    # env 0 is still but inside sigma_soft -> no penalty; env 1 still and far -> -5
    torch.testing.assert_close(terms["no_motion"], torch.tensor([0.0, -5.0]))
    # turning in place is motion
    ctx2 = dataclasses.replace(ctx, ang_vel_b=torch.tensor([[0, 0, 0.0], [0, 0, 0.5]]))
    assert float(R.no_motion(ctx2, CFG)[1]) == 0.0


def test_overspeed_uses_raw_action_and_rate_uses_filtered():
    ctx = make_ctx(
        raw_action=torch.tensor([[2.0, 0.0, -1.0], [1.2, 0.0, 0.0]]),
        a_max=torch.tensor([[1.0, 1.0, 0.5], [1.0, 1.0, 1.0]]),
        cmd=torch.tensor([[0.3, 0.1, 0.0], [0.0, 0.0, 0.0]]),
        cmd_prev=torch.tensor([[0.1, 0.0, 0.2], [0.0, 0.0, 0.0]]),
    )
    _, terms = R.compute_rewards(ctx, CFG)
    # env0: (2 - 1.3)^2 + (1 - 0.65)^2 = 0.49 + 0.1225 ; env1: 1.2 < 1.3 -> 0
    torch.testing.assert_close(
        terms["command_overspeed"], torch.tensor([-2.5 * 0.6125, 0.0]), rtol=1e-5, atol=1e-6
    )
    # ||(0.2, 0.1, -0.2)||^2 = 0.09
    torch.testing.assert_close(
        terms["command_rate"], torch.tensor([-0.05 * 0.09, 0.0]), rtol=1e-5, atol=1e-7
    )


def test_regularization_terms_hand_case():
    ctx = make_ctx(
        n=1,
        joint_acc=torch.full((1, 12), 100.0),
        torques=torch.full((1, 12), 2.0),
        lin_vel_b=torch.tensor([[0.5, 0.0, 0.2]]),
        ang_vel_b=torch.tensor([[0.3, -0.4, 1.0]]),
        gravity_b=torch.tensor([[0.6, 0.0, -0.8]]),
    )
    _, terms = R.compute_rewards(ctx, CFG)
    torch.testing.assert_close(terms["joint_acceleration"], torch.tensor([-2.5e-7 * 12e4]))
    torch.testing.assert_close(terms["joint_torque"], torch.tensor([-2e-4 * 48.0]))
    torch.testing.assert_close(terms["lin_vel_z"], torch.tensor([-0.1 * 0.04]))
    torch.testing.assert_close(terms["roll_pitch_ang_vel"], torch.tensor([-0.005 * 0.25]))
    torch.testing.assert_close(terms["orientation"], torch.tensor([-0.1 * 0.36]))


def test_groups_are_sums_of_their_terms_and_zero_weight_is_off():
    ctx = make_ctx(collided=torch.tensor([True, True]), fell=torch.tensor([True, False]))
    cfg = dataclasses.replace(CFG, collision=0.0)
    groups, terms = R.compute_rewards(ctx, cfg)
    assert set(terms) == set(R.REWARD_TERMS) == set(cfg.weights())
    for g in ("sparse", "dense"):
        total = sum(terms[n] for n, (_, grp) in R.REWARD_TERMS.items() if grp == g)
        torch.testing.assert_close(groups[g], total)
    assert torch.all(terms["collision"] == 0)


# --- observations / terminations --------------------------------------------------------------


def test_relative_pose_hand_case():
    # base at (1, 1) facing +y; target at (1, 3) facing -x -> 2 m ahead, yaw +pi/2
    out = O.relative_pose(
        torch.tensor([[1.0, 3.0]]),
        torch.tensor([math.pi]),
        torch.tensor([[1.0, 1.0]]),
        torch.tensor([math.pi / 2]),
    )
    torch.testing.assert_close(out, torch.tensor([[2.0, 0.0, math.pi / 2]]), atol=1e-6, rtol=0)
    # target to the right of the base
    out = O.relative_pose(
        torch.tensor([[2.0, 0.0]]),
        torch.tensor([0.0]),
        torch.zeros(1, 2),
        torch.tensor([math.pi / 2]),
    )
    torch.testing.assert_close(out, torch.tensor([[0.0, -2.0, -math.pi / 2]]), atol=1e-6, rtol=0)


def test_wrap_angle():
    a = torch.tensor([0.0, 3 * math.pi / 2, -3 * math.pi / 2, 7.0])
    torch.testing.assert_close(
        O.wrap_angle(a), torch.tensor([0.0, -math.pi / 2, math.pi / 2, 7.0 - 2 * math.pi])
    )


def test_line_of_sight_and_lookup():
    occ = torch.zeros(2, 20, 20, dtype=torch.bool)
    occ[0, :, 10] = True  # a wall at x in [1.0, 1.1) on tile 0 (res 0.1)
    a = torch.tensor([[0.5, 0.5], [0.5, 0.5], [0.5, 0.5]])
    b = torch.tensor([[1.5, 0.5], [0.9, 1.5], [1.5, 0.5]])
    tiles = torch.tensor([0, 0, 1])
    los = O.line_of_sight(occ, tiles, a, b, 0.1, 48)
    assert los.tolist() == [False, True, True]
    vals = O.lookup(occ.float(), tiles, torch.tensor([[1.05, 0.3], [0.95, 0.3], [1.05, 0.3]]), 0.1)
    assert vals.tolist() == [1.0, 0.0, 0.0]


def test_mark_explored_disk():
    ex = torch.zeros(2, 60, 60)
    off = O.disk_offsets(1.0 / 0.2, "cpu")
    O.mark_explored(ex, torch.tensor([[6.1, 6.1], [0.0, 0.0]]), 0.2, off)
    # env 0: a full disk of radius 5 cells around cell (30, 30): 81 cells
    assert int(ex[0].sum()) == off.shape[0] == 81
    assert ex[0, 30, 35] == 1 and ex[0, 30, 36] == 0
    # env 1 at the corner: clamped, only the in-grid quarter survives (and no error)
    assert 0 < int(ex[1].sum()) < 81


def test_push_frame_returns_new_tensor():
    h = torch.zeros(2, 3, 4)
    new = O.push_frame(h, torch.ones(2, 4))
    assert new.data_ptr() != h.data_ptr() and h.sum() == 0
    assert new[:, -1].sum() == 8 and new[:, :2].sum() == 0


def test_success_hold_and_timeout():
    hold = torch.zeros(3, dtype=torch.long)
    within = T.within_goal(torch.tensor([0.1, 0.1, 0.5]), torch.tensor([0.1, 0.8, 0.0]), 0.2, 0.5)
    assert within.tolist() == [True, False, False]
    for _ in range(4):
        hold = T.update_hold(hold, within)
    assert hold.tolist() == [4, 0, 0]
    assert T.success(hold, 5).tolist() == [False, False, False]
    hold = T.update_hold(hold, within)
    assert T.success(hold, 5).tolist() == [True, False, False]
    term = torch.tensor([True, False, False])
    assert T.time_out(torch.tensor([600, 600, 599]), 600, term).tolist() == [False, True, False]


# --- curricula --------------------------------------------------------------------------------


def test_terrain_curriculum_promotes_demotes_and_wraps():
    cfg = CurriculumConfig(terrain_levels=3, terrain_columns=2, max_init_level=0)
    cur = TerrainCurriculum(cfg, 4, "cpu", torch.Generator().manual_seed(0))
    assert cur.row.tolist() == [0, 0, 0, 0] and cur.column.tolist() == [0, 1, 0, 1]
    assert maze_columns(cfg) == [True, False] and cur.is_maze.tolist() == [True, False] * 2
    ids = torch.tensor([0, 1, 2])
    cur.update(ids, torch.tensor([True, True, False]), torch.tensor([1.0, 1.0, 0.1]))
    assert cur.row.tolist() == [1, 1, 0, 0]
    cur.update(torch.tensor([0, 1]), torch.tensor([False, False]), torch.tensor([0.2, 0.9]))
    assert cur.row.tolist() == [0, 1, 0, 0]  # env 1 made enough progress: stays
    assert cur.tile.tolist() == [0, 3, 0, 1]
    cur.row[:] = 2
    cur.update(torch.tensor([0]), torch.tensor([True]), torch.tensor([1.0]))
    assert 0 <= int(cur.row[0]) <= 2


def test_goal_curriculum_grows_with_success():
    cfg = CurriculumConfig(goal_distance_init=(1.0, 3.0), goal_window=4, goal_distance_step=0.5)
    cur = GoalCurriculum(cfg)
    cur.update(torch.tensor([True, True, True]))
    assert cur.range() == (1.0, 3.0)
    cur.update(torch.tensor([True]))
    assert cur.range() == (1.0, 3.5)
    cur.update(torch.tensor([False, False, True, False]))
    assert cur.range() == (1.0, 3.5)
    with pytest.raises(ConfigError, match="goal_distance_init"):
        CurriculumConfig(goal_distance_init=(3.0, 1.0))


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="a_max_low"):
        CommandFilterConfig(a_max_low=(2.0, 0.4, 0.6))
    with pytest.raises(ConfigError, match="alpha"):
        CommandFilterConfig(alpha=1.0)
    with pytest.raises(ConfigError, match="maze_fraction"):
        CurriculumConfig(maze_fraction=1.5)


def test_env_config_round_trips_and_presets():
    from guide.config.base import from_dict, override, to_dict
    from guide.config.env import ENV_PRESETS, EnvConfig, get_env_config

    for name, cfg in ENV_PRESETS.items():
        assert from_dict(EnvConfig, to_dict(cfg)) == cfg, name
    cfg = override(get_env_config("default"), {"reward.collision": -10.0, "command.alpha": 0.5})
    assert cfg.reward.weights()["collision"] == -10.0 and cfg.command.alpha == 0.5
    assert cfg.step_dt == pytest.approx(0.1) and cfg.max_episode_steps == 600
    assert cfg.prop_high_frames == cfg.locomotion.substeps == 20
    with pytest.raises(ConfigError, match="invalid_action"):
        EnvConfig(invalid_action="ignore")
    with pytest.raises(ConfigError, match="valid env presets"):
        get_env_config("huge")
