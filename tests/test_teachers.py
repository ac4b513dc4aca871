"""Privileged teachers and the mapping explorer: what they command and what they see."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from guide.config.env import get_env_config
from guide.envs import make_env
from guide.envs.episodes import EpisodeSpec
from guide.envs.explorer import OCCUPIED, UNKNOWN, ExplorerPlanner
from guide.envs.teachers import ExcitationDriver, FieldTeacher

SMOKE = get_env_config("smoke")


def _fixed_env(spawn, goal, kind="empty", level=0.0, seed=0, n=1):
    cfg = dataclasses.replace(SMOKE, terminate_on_success=True, success_heading=3.2,
                              success_hold_s=0.0, episode_length_s=30.0)  # fmt: skip
    eps = [EpisodeSpec(kind, level, seed, tuple(spawn), tuple(goal))] * n
    return make_env(cfg, num_envs=n, seed=0, episodes=eps)


def _run(env, policy, steps):
    obs = env.observations()
    for _ in range(steps):
        obs, _, term, trunc, extras = env.step(policy(obs))
        if bool((term | trunc).any()):
            return extras["episode"]
    return None


def test_field_teacher_reaches_a_goal_behind_a_wall():
    # a maze: the goal is rarely in line of sight from the spawn
    env = _fixed_env((1.2, 1.2, 0.0), (10.8, 10.8, 0.0), kind="maze", level=0.0, seed=3)
    teacher = FieldTeacher(env)
    ep = _run(env, lambda obs: teacher(), 300)
    assert ep is not None and bool(ep["success"][0])


def test_field_teacher_respects_the_command_limits_and_aims_at_a_visible_goal():
    env = _fixed_env((3.0, 6.0, 0.0), (4.5, 6.0, 0.0))
    teacher = FieldTeacher(env)
    carrot, visible = teacher.carrot()
    assert bool(visible[0])
    torch.testing.assert_close(carrot[0], env.goal_l[0, :2])
    a = teacher()
    assert (a.abs() <= env.a_max + 1e-6).all() and a[0, 0] > 0  # walks forward to it


def test_field_teacher_walks_to_the_goal_before_turning_to_its_heading():
    # the goal 0.4 m ahead, its heading 90 degrees to the left
    env = _fixed_env((3.0, 6.0, 0.0), (3.4, 6.0, math.pi / 2))
    first = FieldTeacher(env)()[0]
    assert first[0] > 0.3 and abs(float(first[2])) < 0.05  # walks straight at it
    both = FieldTeacher(env, hold_radius=None)()[0]
    assert both[2] > 0.5  # the explorer's approach turns at once
    # within the hold radius: the position held, the heading turned
    env = _fixed_env((3.0, 6.0, 0.0), (3.08, 6.0, math.pi / 2))
    near = FieldTeacher(env)()[0]
    assert near[2] > 0.5 and abs(float(near[0])) <= 1.5 * 0.08 + 1e-6


def test_field_teacher_keeps_its_turn_direction_when_the_carrot_is_behind():
    # the goal straight behind, a hair to the left: bearing just under +pi
    env = _fixed_env((6.0, 6.0, 0.0), (4.5, 6.01, 0.0))
    teacher = FieldTeacher(env)
    assert teacher()[0, 2] > 0  # uncommitted: the shorter way, left
    teacher.turn.fill_(-1.0)
    assert teacher()[0, 2] < 0 and teacher.turn[0] == -1  # committed right: keeps turning right
    saved = teacher.state_dict()
    teacher.reset(torch.ones(1, dtype=torch.bool))
    assert teacher.turn[0] == 0 and teacher()[0, 2] > 0
    teacher.load_state_dict(saved)
    assert teacher.turn[0] == -1


def test_field_teacher_follows_the_executed_turn_where_it_turned():
    env = _fixed_env((6.0, 6.0, 0.0), (4.5, 6.01, 0.0))  # goal behind, a hair to the left
    teacher = FieldTeacher(env)
    teacher.follow(torch.tensor([[0.3, 0.0, -0.4]]))  # the student turned right
    assert teacher.turn[0] == -1 and teacher()[0, 2] < 0
    teacher.turn.fill_(-1.0)
    teacher.follow(torch.tensor([[0.3, 0.0, 0.01]]))  # no turn to speak of: commitment kept
    assert teacher.turn[0] == -1


def test_field_teacher_commits_earlier_in_contact_when_asked():
    env = _fixed_env((6.0, 6.0, 0.0), (4.5, 7.5, 0.0))  # goal 135 degrees to the left
    teacher = FieldTeacher(env, contact_behind=math.pi / 2)
    teacher.turn.fill_(-1.0)
    assert teacher()[0, 2] > 0  # free: 135 degrees is not behind, the label turns left
    env.last_collided[:] = True
    teacher.turn.fill_(-1.0)
    assert teacher()[0, 2] < 0  # in contact: committed right


def test_field_teacher_steps_away_from_a_wall_before_turning_when_asked():
    # facing along the tile's left wall, 0.25 m from it, the goal behind to the right
    near = _fixed_env((0.25, 6.0, math.pi / 2), (3.0, 3.0, 0.0))
    plain, escape = FieldTeacher(near)()[0], FieldTeacher(near, escape=(0.18, 0.4))()[0]
    assert plain[2] < -0.5 and abs(float(plain[1])) < 0.05  # turns in place
    assert escape[1] < -0.2  # ... steps right, away from the wall (+x in the tile frame)
    assert plain[2] < escape[2] < 0.0  # ... and turns the same way, slower
    clear = _fixed_env((0.6, 6.0, math.pi / 2), (3.0, 3.0, 0.0))  # farther than 0.4 m
    torch.testing.assert_close(FieldTeacher(clear, escape=(0.18, 0.4))(), FieldTeacher(clear)())
    with pytest.raises(ValueError, match="inner < outer"):
        FieldTeacher(clear, escape=(0.4, 0.18))


def test_field_teacher_flags_the_steps_where_its_route_leads_away_from_the_goal():
    open_ = _fixed_env((3.0, 6.0, 0.0), (9.0, 6.0, 0.0))  # nothing between
    teacher = FieldTeacher(open_)
    teacher()
    assert not bool(teacher.detour[0])
    # along a maze's edge, the goal two corners away: the route winds, partly away from it
    env = _fixed_env((1.2, 1.2, 0.0), (10.8, 1.2, 0.0), kind="maze", level=0.0, seed=0)
    teacher, flags = FieldTeacher(env), []

    def drive(obs):
        action = teacher()
        flags.append(bool(teacher.detour[0]))
        return action

    assert _run(env, drive, 300) is not None
    assert 0 < sum(flags) < len(flags) / 2


def test_excitation_driver_is_seeded_and_bounded():
    def actions(seed):
        env = make_env(SMOKE, num_envs=6, seed=0)
        gen = torch.Generator().manual_seed(seed)
        drv = ExcitationDriver(env, gen)
        out = []
        for _ in range(30):
            a = drv()
            assert (a.abs() <= env.a_max + 1e-6).all()
            out.append(a)
            env.step(a)
        return torch.stack(out), drv.mode.clone()

    a1, m1 = actions(5)
    a2, _ = actions(5)
    torch.testing.assert_close(a1, a2)
    assert len(set(m1.tolist())) >= 1


def test_explorer_maps_a_wall_in_front_and_nothing_behind_it():
    # empty walled tile, robot 2 m from the east border wall (x = 12), facing it
    env = _fixed_env((9.9, 6.0, 0.0), (2.0, 6.0, 0.0))
    planner = ExplorerPlanner(env)
    obs = env.observations()
    for _ in range(3):
        planner.integrate(obs["depth"][:, -1])
    m = planner.map[0].numpy()  # rows = y, cols = x, 0.1 m
    res = planner.res
    wall_cols = slice(int(11.6 / res), m.shape[1])
    rows = slice(int(5.6 / res), int(6.4 / res))
    assert (m[rows, wall_cols] == OCCUPIED).any()  # the border wall ahead is seen
    free_cols = slice(int(10.3 / res), int(11.4 / res))
    assert not (m[rows, free_cols] == OCCUPIED).any()  # the floor in between is not an obstacle
    assert (m[rows, : int(9.5 / res)] == UNKNOWN).all()  # nothing behind the robot is known


def test_explorer_plans_toward_the_goal_with_unknown_space_free():
    env = _fixed_env((2.0, 2.0, 0.0), (10.0, 10.0, 0.0))
    planner = ExplorerPlanner(env)
    planner(env.observations())
    cost = planner.cost[0]
    assert torch.isfinite(cost).float().mean() > 0.9  # only the seen border wall blocks
    near = planner._cost_at(torch.tensor([[[9.5, 9.5]]]))[0, 0]
    far = planner._cost_at(torch.tensor([[[2.5, 2.5]]]))[0, 0]
    assert near < far
    np.testing.assert_allclose(float(far), 7.5 * np.sqrt(2), atol=0.6)


def test_explorer_reaches_a_goal_in_a_maze():
    env = _fixed_env((1.2, 1.2, 0.0), (10.8, 10.8, 0.0), kind="maze", level=0.0, seed=3)
    planner = ExplorerPlanner(env)

    def act(obs):
        return planner(obs)

    ep = _run(env, act, 300)
    assert ep is not None and bool(ep["success"][0])
