"""NavEnv end to end on the smoke preset: shapes, determinism, episodes, rewards, errors."""

from __future__ import annotations

import math

import pytest
import torch

from guide.config.base import ConfigError
from guide.envs import EpisodeSpec, make_env

N = 4


@pytest.fixture(scope="module")
def env():
    return make_env("smoke", num_envs=N, seed=0)


def drive_to_goal(obs: dict[str, torch.Tensor], gain: float = 1.5) -> torch.Tensor:
    """Scripted policy on the privileged goal_b: P-control of position and heading."""
    g = obs["goal_b"]
    return torch.stack([gain * g[:, 0], gain * g[:, 1], gain * g[:, 2]], dim=-1)


def test_shapes_and_dtypes(env):
    obs = env.reset()
    assert set(obs) == set(env.obs_shapes)
    expected = {
        "prop_low": (10, 46),
        "prop_high": (20, 46),
        "depth": (8, 30, 43),
        "goal0": (3,),
        "critic_vec": (66,),
        "critic_maps": (2, 60, 60),
        "vel_b": (3,),
        "goal_b": (3,),
        "spawn_b": (3,),
    }
    assert env.obs_shapes == expected
    for key, shape in expected.items():
        assert obs[key].shape == (N, *shape), key
        assert obs[key].dtype == torch.float32, key
    assert env.step_dt == pytest.approx(0.1) and env.reward_groups == ("sparse", "dense")
    obs, rew, term, trunc, extras = env.step(torch.zeros(N, 3))
    assert set(rew) == {"sparse", "dense"} and all(r.shape == (N,) for r in rew.values())
    assert term.dtype == torch.bool and trunc.dtype == torch.bool and term.shape == (N,)
    assert torch.equal(extras["time_outs"], trunc)
    assert all(v.shape == (N,) for v in extras["terms"].values())
    # histories: prop_high's last frame is prop_low's last; depth in [-0.5, 0.5]
    assert torch.equal(obs["prop_high"][:, -1], obs["prop_low"][:, -1])
    assert obs["depth"].min() >= -0.5 and obs["depth"].max() <= 0.5
    # the terms sum to the groups
    dense = sum(
        v
        for k, v in extras["terms"].items()
        if k not in ("position_reaching", "heading_reaching", "bad_termination")
    )
    torch.testing.assert_close(rew["dense"], dense)


def test_reset_fills_histories_with_first_frame(env):
    obs = env.reset()
    for key in ("prop_low", "prop_high", "depth"):
        first = obs[key][:, :1]
        assert torch.equal(obs[key], first.expand_as(obs[key])), key
    # spawn_b is zero at the spawn, goal_b equals goal0 before any motion
    torch.testing.assert_close(obs["spawn_b"], torch.zeros(N, 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(obs["goal_b"], obs["goal0"], atol=1e-5, rtol=0)


def test_random_rollout_finite_on_both_kinds():
    env = make_env("smoke", num_envs=6, seed=3, **{"episode_length_s": 4.0})
    assert bool(env.world.tile_is_maze.any()) and bool((~env.world.tile_is_maze).any())
    kinds = set(env.world.tile_is_maze[env.tile].tolist())
    assert kinds == {True, False}
    g = torch.Generator().manual_seed(0)
    obs = env.reset()
    ended = 0
    for _ in range(120):
        action = torch.randn(6, 3, generator=g) * 1.5
        obs, rew, term, trunc, extras = env.step(action)
        for key, v in obs.items():
            assert torch.isfinite(v).all(), key
        for key, v in rew.items():
            assert torch.isfinite(v).all(), key
        for key, v in extras["terms"].items():
            assert torch.isfinite(v).all(), key
        ended += int((term | trunc).sum())
        for key, v in extras["episode"].items():
            assert v.shape == (int((term | trunc).sum()),) and torch.isfinite(v).all(), key
    assert ended >= 6  # 4 s episodes over 12 s: everyone finished at least once


def test_same_seed_same_first_rollout():
    def rollout(seed):
        env = make_env("smoke", num_envs=3, seed=seed)
        g = torch.Generator().manual_seed(1)
        out = [env.reset()]
        rewards = []
        for _ in range(8):
            obs, rew, *_ = env.step(torch.randn(3, 3, generator=g))
            out.append(obs)
            rewards.append(rew["dense"])
        return out, torch.stack(rewards)

    a, ra = rollout(0)
    b, rb = rollout(0)
    c, _ = rollout(1)
    for oa, ob in zip(a, b):
        for key in oa:
            assert torch.equal(oa[key], ob[key]), key
    assert torch.equal(ra, rb)
    assert not torch.equal(a[0]["goal0"], c[0]["goal0"])


def empty_episode(spawn, goal, **kw):
    return EpisodeSpec("empty", 0.0, 7, spawn, goal, **kw)


def test_goal0_constant_while_goal_b_changes():
    env = make_env(
        "smoke", num_envs=1, seed=0, episodes=[empty_episode((3.0, 6.0, 0.0), (9.0, 6.0, 0.5))]
    )
    obs = env.observations()
    goal0, goal_b0 = obs["goal0"].clone(), obs["goal_b"].clone()
    torch.testing.assert_close(goal0, torch.tensor([[6.0, 0.0, 0.5]]), atol=1e-5, rtol=0)
    for _ in range(15):
        obs, *_ = env.step(torch.tensor([[0.8, 0.0, 0.0]]))
        assert torch.equal(obs["goal0"], goal0)
    assert float(obs["goal_b"][0, 0]) < float(goal_b0[0, 0]) - 0.5  # walked > 0.5 m towards it
    assert float(obs["spawn_b"][0, 0]) < -0.5  # the spawn is now behind
    # critic inputs: the documented vector layout and the two maps
    from guide.envs.observations import CRITIC_VEC_SLICES as S

    vec = obs["critic_vec"][0]
    torch.testing.assert_close(vec[slice(*S["goal_b"])], obs["goal_b"][0])
    torch.testing.assert_close(vec[slice(*S["spawn_b"])], obs["spawn_b"][0])
    torch.testing.assert_close(vec[slice(*S["lin_vel_b"])], obs["vel_b"][0])
    torch.testing.assert_close(vec[slice(*S["a_max"])], env.a_max[0])
    torch.testing.assert_close(vec[slice(*S["p_t"])], obs["prop_low"][0, -1])
    assert float(vec[slice(*S["reachable"])]) == 0.0  # the goal is still > 2 m away
    maps = obs["critic_maps"][0]
    torch.testing.assert_close(maps[0], env.world.critic_maps[env.tile[0]])
    # explored: 1 m around every visited point (0.2 m cells): around the spawn and the base now
    # (cell 8, 1.6-1.8 m: the base may step back a few mm from x = 3 m while it speeds up)
    assert float(maps[1, 30, 15]) == 1.0 and float(maps[1, 30, 8]) == 0.0
    assert float(maps[1, 30, 20]) == 1.0 and float(maps[1, 30, 45]) == 0.0


def test_scripted_policy_reaches_goal_and_gets_sparse_reward():
    env = make_env(
        "smoke", num_envs=1, seed=0, episodes=[empty_episode((3.0, 5.0, 0.0), (6.0, 6.0, 0.3))]
    )
    obs = env.observations()
    sparse_total, ended = 0.0, None
    for _ in range(150):
        obs_prev = obs
        obs, rew, term, trunc, extras = env.step(drive_to_goal(obs_prev))
        sparse_total += float(rew["sparse"][0])
        if bool(term[0] | trunc[0]):
            ended = (bool(term[0]), extras)
            break
    assert ended is not None and ended[0], "the scripted policy should terminate with success"
    ep = ended[1]["episode"]
    assert float(ep["success"][0]) == 1.0 and float(ep["final_distance"][0]) < 0.2
    assert float(ep["collided"][0]) == 0.0 and float(ep["episode_index"][0]) == 0
    # position and heading reaching: 3 / (1 + (d / 0.5)^2) + 1.5 / (1 + (psi / 0.5)^2) > 3.9
    assert sparse_total > 3.9
    assert float(ended[1]["terms"]["position_reaching"][0]) > 2.5
    assert env.episodes_finished


def test_training_success_runs_on_then_truncates():
    # training presets: success does not terminate; held 2 s longer it ends as a truncation
    env = make_env(
        "smoke",
        num_envs=1,
        seed=0,
        episodes=[empty_episode((3.0, 5.0, 0.0), (6.0, 6.0, 0.3))],
        terminate_on_success=False,
        success_truncate_s=2.0,
    )
    obs = env.observations()
    complete_steps, ended = 0, None
    for _ in range(200):
        obs_prev = obs
        obs, rew, term, trunc, extras = env.step(drive_to_goal(obs_prev))
        complete_steps += int(float(extras["terms"]["position_reaching"][0]) > 0)
        if bool(term[0] | trunc[0]):
            ended = (bool(term[0]), bool(trunc[0]), extras)
            break
    assert ended is not None and not ended[0] and ended[1], "success must end as a truncation"
    assert float(ended[2]["episode"]["success"][0]) == 1.0
    # the reaching terms paid on every step from success to the end: 2 s = 20 steps, + 1
    assert complete_steps == 21


def test_driving_into_a_wall_collides_and_is_penalized():
    # the border wall is at x = 11.9 m; the footprint reaches 0.31 m ahead of the base
    env = make_env(
        "smoke", num_envs=1, seed=0, episodes=[empty_episode((10.6, 6.0, 0.0), (3.0, 6.0, 0.0))]
    )
    collided, penalty = False, 0.0
    for _ in range(40):
        obs, rew, term, trunc, extras = env.step(torch.tensor([[1.0, 0.0, 0.0]]))
        if bool(extras["terms"]["collision"][0] < 0):
            collided = True
            penalty = float(extras["terms"]["collision"][0])
            break
    assert collided and penalty == pytest.approx(-50.0)
    assert float(env.world.to_tile(env.tile, env.base_pos_w[:, :2])[0, 0]) < 11.9 - 0.25


def test_timeout_is_truncation_not_termination():
    env = make_env("smoke", num_envs=2, seed=0, episode_length_s=1.0)
    env.reset()
    for k in range(10):
        obs, rew, term, trunc, extras = env.step(torch.zeros(2, 3))
        if k < 9:
            assert not bool(trunc.any())
    assert bool(trunc.all()) and not bool(term.any())
    assert torch.equal(extras["time_outs"], trunc)
    assert extras["episode"]["timeout"].tolist() == [1.0, 1.0]
    assert extras["episode"]["duration_s"].tolist() == pytest.approx([1.0, 1.0])
    # the returned observation is the new episode's first one
    assert torch.all(obs["prop_low"][:, -1, 0] == 0.0)


def test_progress_never_pays_twice():
    env = make_env(
        "smoke", num_envs=1, seed=0, episodes=[empty_episode((3.0, 6.0, 0.0), (9.0, 6.0, 0.0))]
    )
    total = 0.0
    plan = [0.8] * 12 + [-0.8] * 12 + [0.8] * 12
    for vx in plan:
        _, _, term, trunc, extras = env.step(torch.tensor([[vx, 0.0, 0.0]]))
        total += float(extras["terms"]["euclidean_progress"][0])
        assert float(extras["terms"]["euclidean_progress"][0]) >= 0.0
    d0, best = float(env.d_euc0[0]), float(env.d_euc_best[0])
    assert total == pytest.approx(60.0 * (d0 - best) / d0, rel=1e-4, abs=1e-4)
    assert best < d0 - 0.5


def test_bad_actions_raise_or_are_zeroed():
    env = make_env("smoke", num_envs=3, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
        env.step(torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"envs \[1\]"):
        env.step(torch.tensor([[0.0, 0.0, 0.0], [float("nan"), 0.0, 0.0], [0.1, 0.0, 0.0]]))
    state = env.cmd.clone()
    with pytest.raises(ValueError, match=r"envs \[0, 2\]"):
        env.step(torch.tensor([[float("inf"), 0, 0], [0.0, 0, 0], [0, float("-inf"), 0]]))
    assert torch.equal(env.cmd, state) and int(env.episode_steps.max()) == 0  # state untouched

    zero = make_env("smoke", num_envs=3, seed=0, invalid_action="zero")
    zero.reset()
    obs, rew, *_, extras = zero.step(torch.tensor([[float("nan"), 0, 0], [0.2, 0, 0], [0.2, 0, 0]]))
    assert extras["log"]["invalid_actions"] == 1.0 and zero.invalid_action_count == 1
    assert torch.equal(zero.cmd[0], torch.zeros(3)) and float(zero.cmd[1, 0]) > 0
    assert all(torch.isfinite(v).all() for v in obs.values())


def test_bad_config_and_episode_errors():
    with pytest.raises(ConfigError, match="valid env presets"):
        make_env("nope")
    with pytest.raises(ConfigError, match="no field"):
        make_env("smoke", num_envs=1, not_a_field=1)
    with pytest.raises(ValueError, match="kind"):
        EpisodeSpec("lava", 0.0, 0, (1.0, 1.0, 0.0), (2.0, 2.0, 0.0))
    with pytest.raises(ValueError, match="obstacle"):
        make_env("smoke", num_envs=1, episodes=[empty_episode((0.02, 6.0, 0.0), (5.0, 5.0, 0.0))])


@pytest.mark.parametrize("seed", [-1, 2**63, 2**70, 1.5, True, "0"])
def test_seed_outside_its_range_is_rejected_naming_it(seed):
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*63\), got"):
        make_env("smoke", num_envs=1, seed=seed)


def test_largest_seed_builds_an_env():
    env = make_env("smoke", num_envs=1, seed=2**63 - 1)
    obs, *_ = env.step(torch.zeros(1, 3))
    assert all(torch.isfinite(v).all() for v in obs.values())


def test_fixed_episodes_run_in_order_then_idle():
    eps = [empty_episode((3.0, 6.0, 0.0), (3.5 + k, 6.0, 0.0)) for k in range(3)]
    env = make_env("smoke", num_envs=2, seed=0, episodes=eps, episode_length_s=0.5)
    seen = []
    for _ in range(20):
        _, rew, term, trunc, extras = env.step(torch.zeros(2, 3))
        seen += extras["episode"]["episode_index"].long().tolist()
        if env.episodes_finished:
            break
    assert sorted(seen) == [0, 1, 2] and env.episodes_finished
    assert env.active.tolist() == [False, False]
    _, rew, *_ = env.step(torch.zeros(2, 3))
    assert float(rew["dense"].abs().sum()) == 0.0
    assert math.isclose(float(env.world.tile_levels.max()), 0.0)


def test_fixed_episode_api_truncate_next_step_and_read_only_state():
    eps = [empty_episode((3.0, 6.0, 0.0), (8.0 + k, 6.0, 0.0)) for k in range(3)]
    env = make_env("smoke", num_envs=2, seed=0, episodes=eps)
    assert env.episode_specs == tuple(eps) and make_env("smoke", num_envs=1).episode_specs == ()
    env.step(torch.zeros(2, 3))
    env.truncate_next_step(torch.tensor([False, True]))
    _, _, term, trunc, extras = env.step(torch.zeros(2, 3))
    assert trunc.tolist() == [False, True] and not bool(term.any())
    assert extras["episode"]["episode_index"].tolist() == [1.0]
    assert extras["episode"]["timeout"].tolist() == [1.0]
    assert env.episode_index.tolist() == [0, 2] and int(env.episode_steps[1]) == 0
    with pytest.raises(ValueError, match="bool"):
        env.truncate_next_step(torch.tensor([0, 1]))
    # the privileged state is a read-only view of env.state; checkpoint keys as before
    assert env.base_pos_w is env.state.base_pos_w
    assert env.tile.data_ptr() == env.collision.env_tile.data_ptr()  # shared, written in place
    with pytest.raises(AttributeError, match="read-only"):
        env.cmd = torch.zeros(2, 3)
    keys = list(env.state.tensors())
    assert len(keys) == 34 and {"_prev_xy_l", "_success", "tile", "last_collided"} <= set(keys)


def test_state_dict_resumes_bit_for_bit(tmp_path):
    env = make_env("smoke", num_envs=3, seed=2, episode_length_s=1.5)
    env.reset()
    g = torch.Generator().manual_seed(4)
    actions = [torch.randn(3, 3, generator=g) for _ in range(24)]
    for a in actions[:8]:
        env.step(a)
    torch.save(env.state_dict(), tmp_path / "env.pt")

    def run(e):
        out = []
        for a in actions[8:]:  # crosses episode ends (15-step episodes): resets are replayed too
            obs, rew, term, trunc, _ = e.step(a)
            out.append((obs, rew, term, trunc))
        return out

    first = run(env)
    other = make_env("smoke", num_envs=3, seed=2, episode_length_s=1.5)
    other.load_state_dict(torch.load(tmp_path / "env.pt", weights_only=True))
    second = run(other)
    for (o1, r1, t1, u1), (o2, r2, t2, u2) in zip(first, second):
        assert torch.equal(t1, t2) and torch.equal(u1, u2)
        for k in r1:
            assert torch.equal(r1[k], r2[k]), k
        for k in o1:
            assert torch.equal(o1[k], o2[k]), k
    with pytest.raises(ValueError, match="3 envs"):
        make_env("smoke", num_envs=2, seed=2).load_state_dict(env.state_dict())


def test_route_follower_solves_a_maze_episode():
    from guide.envs import sample_episodes
    from guide.envs.scripted import RouteFollower

    eps = sample_episodes("maze", 0.3, [5], 1, (4.0, 8.0), seed=1)
    env = make_env("smoke", num_envs=1, seed=0, episodes=eps, episode_length_s=40.0)
    follower = RouteFollower(env)
    for _ in range(400):
        _, _, term, trunc, extras = env.step(follower())
        if bool(term[0] | trunc[0]):
            break
    ep = extras["episode"]
    assert float(ep["success"][0]) == 1.0, ep
    # the geodesic route is longer than the straight line, and the walk follows it
    assert float(ep["path_length"][0]) >= float(ep["initial_distance"][0])


def test_play_cli_writes_png(tmp_path):
    from guide.cli.play import main

    out = tmp_path / "play.png"
    assert main(["--steps", "15", "--png", str(out), "--kind", "empty", "--preset", "smoke",
                 "--min-dist", "2", "--max-dist", "4"]) == 0  # fmt: skip
    assert out.stat().st_size > 10_000
    with pytest.raises(ConfigError, match="--steps must be >= 1, got 0"):
        main(["--steps", "0", "--png", str(out)])


def test_mujoco_backend_runs_the_same_env():
    env = make_env(
        "smoke",
        num_envs=1,
        seed=0,
        locomotion_backend="mujoco",
        episodes=[empty_episode((3.0, 6.0, 0.0), (8.0, 6.0, 0.0))],
    )
    for _ in range(8):
        obs, rew, term, trunc, extras = env.step(torch.tensor([[0.6, 0.0, 0.0]]))
    assert all(torch.isfinite(v).all() for v in obs.values())
    assert {k: tuple(v.shape[1:]) for k, v in obs.items()} == env.obs_shapes
    assert float(extras["terms"]["euclidean_progress"][0]) >= 0.0
    assert float(env.d_euc_best[0]) < 5.0 - 0.1  # it walked towards the goal


def test_failures_demote_terrain_level_and_tiles_follow():
    env = make_env(
        "smoke", num_envs=4, seed=1, episode_length_s=0.3, **{"curriculum.max_init_level": 1}
    )
    env.terrain_curriculum.row[:] = 1
    env.reset()
    start = env.world.tile_levels[env.tile].clone()
    assert torch.all(start == 1.0)
    for _ in range(3):  # one 3-step episode, standing still: no progress -> demoted
        *_, extras = env.step(torch.zeros(4, 3))
    assert extras["episode"]["progress"].tolist() == [0.0] * 4
    assert env.terrain_curriculum.row.tolist() == [0, 0, 0, 0]
    assert torch.equal(env.tile, env.terrain_curriculum.tile)
    assert torch.equal(env.collision.env_tile, env.tile)
    assert extras["log"]["curriculum/terrain_level"] == 0.0
    # the new episodes started on the new tiles: spawn inside the free space of that tile
    occ = env.world.occupancy[env.tile]
    ij = (env.spawn_l[:, :2] / env.world.resolution).long()
    assert not bool(occ[torch.arange(4), ij[:, 1], ij[:, 0]].any())


def test_depth_backends_agree_in_the_env():
    quiet = {
        "depth_noise.gaussian": False,
        "depth_noise.dropout": False,
        "depth_noise.quantize": False,
    }
    ep = [EpisodeSpec("maze", 0.5, 3, (1.0, 1.0, 0.7), (5.0, 5.0, 0.0))]
    a = make_env("smoke", num_envs=1, seed=0, episodes=ep, **quiet)
    b = make_env("smoke", num_envs=1, seed=0, episodes=ep, depth_backend="warp", **quiet)
    da, db = a.observations()["depth"], b.observations()["depth"]
    assert float((da - db).abs().max()) < 1e-3
    assert float(da.std()) > 0.05  # walls and floor in view, not a blank frame


def test_sample_episodes_deterministic_and_valid():
    from guide.envs import sample_episodes
    from guide.envs.world import make_layout

    a = sample_episodes("cluttered", 0.4, [11, 12], 3, (2.0, 5.0), seed=9)
    b = sample_episodes("cluttered", 0.4, [11, 12], 3, (2.0, 5.0), seed=9)
    c = sample_episodes("cluttered", 0.4, [11, 12], 3, (2.0, 5.0), seed=10)
    assert a == b and a != c and len(a) == 6
    assert [e.seed for e in a] == [11, 11, 11, 12, 12, 12]
    lay = make_layout("cluttered", 0.4, 11)
    for ep in a[:3]:
        d = lay.geodesic_distance(ep.spawn[:2], ep.goal[:2])
        assert 2.0 - 0.15 <= d <= 5.0 + 0.15  # sampled on the same footprint graph
        assert lay.free_mask()[lay.xy_to_cell(ep.spawn[:2])[0], lay.xy_to_cell(ep.spawn[:2])[1]]


def test_goal_fields_distances_and_spawn_sampling():
    import numpy as np

    from guide.envs.world import GoalFields, make_layout

    maze, clutter = make_layout("maze", 0.0, 4), make_layout("cluttered", 0.5, 4)
    gen = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    gf = GoalFields.for_tiles([maze, clutter], 4, rng, 0.1, 0.3, "cpu")
    assert gf.num_goals == 8 and gf.goal_tile.tolist() == [0] * 4 + [1] * 4
    tiles = torch.tensor([0, 1] * 20)
    goal_ids, spawn = gf.sample(tiles, 2.0, 5.0, gen)
    assert torch.equal(gf.goal_tile[goal_ids], tiles)
    d = gf.distance(goal_ids, spawn)
    for i in range(len(tiles)):
        lay = (maze, clutter)[int(tiles[i])]
        goal = gf.goal_xy[goal_ids[i]].numpy()
        geo = lay.geodesic_distance(spawn[i].numpy().astype(float), goal.astype(float))
        assert 2.0 - 0.2 <= geo <= 5.0 + 0.2  # sampled on the 0.1 m grid, checked at 0.05 m
        if lay is maze:  # maze: BFS hops between the maze cells
            hops = lay.cell_distance(spawn[i].numpy(), goal)
            assert float(d[i]) == float(hops)
        else:  # clutter: the geodesic field of the same 0.1 m grid (float16 storage)
            ref = lay.lookup(lay.distance_field(goal.astype(float), 0.3, 0.1), spawn[i].numpy())
            assert float(d[i]) == pytest.approx(float(ref), abs=0.01)
    # an impossible range relaxes to any reachable spawn >= 0.5 m from the goal
    goal_ids, spawn = gf.sample(torch.tensor([1, 1]), 50.0, 60.0, gen)
    geo = gf.geo[goal_ids, (spawn[:, 1] / 0.1).long(), (spawn[:, 0] / 0.1).long()].float()
    assert torch.all(geo >= 0.5) and torch.all(torch.isfinite(geo))


def test_spawns_leave_room_to_turn_in_place():
    # (with only the terrain's 0.35 m clearance, 11 collisions happen here)
    env = make_env("smoke", num_envs=64, seed=6)
    assert env.cfg.spawn_clearance > 0.357  # footprint circumradius (0.31, 0.18) + margin
    for _ in range(6):
        _, _, _, _, extras = env.step(torch.tensor([[0.0, 0.0, 0.8]]).repeat(64, 1))
        assert not bool(env.last_collided.any())
    assert float(extras["terms"]["collision"].sum()) == 0.0


def test_first_time_limits_desynchronize_episodes():
    env = make_env(
        "smoke", num_envs=8, seed=3, episode_length_s=2.0, randomize_first_time_limit=True
    )
    limits = env.time_limit.clone()
    assert bool((limits >= 1).all()) and bool((limits <= env.max_episode_steps).all())
    assert len(set(limits.tolist())) > 1  # spread out, not all at once
    ended_at = torch.full((8,), -1)
    for t in range(1, env.max_episode_steps + 1):
        _, _, term, trunc, _ = env.step(torch.zeros(8, 3))
        first = (term | trunc) & (ended_at < 0)
        ended_at[first] = t
    standing = ended_at > 0
    # standing still nothing terminates: each first episode is truncated at its own limit
    assert torch.equal(ended_at[standing], limits[standing])
    # later episodes get the full time limit
    assert bool((env.time_limit[standing] == env.max_episode_steps).all())
