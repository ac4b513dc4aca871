"""MuJoCo backend: MJCF vs kinematics, standing, tracking, frame conventions, walls, determinism."""

from __future__ import annotations

import io
import types

import mujoco
import numpy as np
import pytest
import torch

from guide.config.base import ConfigError
from guide.config.mujoco import MujocoConfig
from guide.robot import kinematics, lite3
from guide.robot.backend import PROPRIO_SLICES
from guide.robot.mujoco_backend import MujocoLocomotion, build_model

torch.set_num_threads(1)


def _run(backend: MujocoLocomotion, cmds: torch.Tensor):
    """Step ``cmds (T, N, 3)``; return the list of LocomotionSteps."""
    t = torch.zeros(backend.num_envs)
    out = []
    for c in cmds:
        out.append(backend.step(c, t))
        t = t + backend.dt * backend.substeps
    return out


def test_mjcf_matches_kinematics_and_joint_order():
    model = build_model(MujocoConfig())
    names = [model.joint(i).name for i in range(1, model.njnt)]
    assert tuple(names) == lite3.JOINT_NAMES
    assert abs(model.body_subtreemass[model.body("trunk").id] - lite3.TOTAL_MASS) < 1e-9
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    q = rng.uniform(lite3.JOINT_LOWER, lite3.JOINT_UPPER)
    data.qpos[3:7] = [1, 0, 0, 0]
    data.qpos[7:] = q
    mujoco.mj_kinematics(model, data)
    feet_mj = np.stack([data.site(f"{leg}_foot").xpos for leg in lite3.LEG_NAMES]) - data.qpos[:3]
    feet_fk = kinematics.foot_positions_b(torch.as_tensor(q)).numpy()
    np.testing.assert_allclose(feet_mj, feet_fk, atol=1e-9)


def test_stands_10s():
    b = MujocoLocomotion(None, 2, "cpu", seed=0)
    steps = _run(b, torch.zeros(100, 2, 3))
    assert not any(bool(s.fell.any()) for s in steps)
    last = steps[-1]
    assert torch.all(last.contacts)  # standing keeps all four feet down
    assert torch.all((last.base_pos_w[:, 2] > 0.25) & (last.base_pos_w[:, 2] < 0.36))
    assert float(last.base_pos_w[:, :2].norm(dim=-1).max()) < 0.05
    g = last.frames[:, -1, PROPRIO_SLICES["gravity_b"]]
    torch.testing.assert_close(g, torch.tensor([[0.0, 0.0, -1.0]] * 2), atol=0.03, rtol=0)


def _smooth_commands(seed: int, steps: int, n: int, limits) -> torch.Tensor:
    """Piecewise targets every 2 s, first-order smoothed (tau 0.5 s), within ``limits``."""
    gen = torch.Generator().manual_seed(seed)
    lim = torch.tensor(limits)
    out, c, tgt = [], torch.zeros(n, 3), torch.zeros(n, 3)
    for k in range(steps):
        if k % 20 == 0:
            tgt = (2 * torch.rand(n, 3, generator=gen) - 1) * lim
        c = c + (tgt - c) * 0.1 / 0.5
        out.append(c.clone())
    return torch.stack(out)


TRACK_LIMITS = (1.2, 0.6, 0.8)
"""The env's largest per-env command limits a_max (EnvConfig a_max_high)."""
TRACK_TOL = (0.10, 0.05, 0.10)
"""Stated tracking error: mean |1 s-average twist - 1 s-average command| [m/s, m/s, rad/s]
(measured 0.052, 0.022, 0.047 for this seed)."""


@pytest.mark.slow
def test_random_smooth_commands_60s_no_fall_and_tracking():
    n, steps = 4, 600
    cmds = _smooth_commands(3, steps, n, TRACK_LIMITS)
    b = MujocoLocomotion(None, n, "cpu", seed=0)
    out = _run(b, cmds)
    assert not any(bool(s.fell.any()) for s in out)
    twist = torch.stack([torch.cat((s.lin_vel_b[:, :2], s.ang_vel_b[:, 2:]), -1) for s in out])
    # 1 s windows (the gait oscillates within a step); skip the first 2 s of start-up
    tw = twist[20:].reshape(-1, 10, n, 3).mean(1)
    cw = cmds[20:].reshape(-1, 10, n, 3).mean(1)
    err = (tw - cw).abs().mean(dim=(0, 1))
    assert torch.all(err < torch.tensor(TRACK_TOL)), err


def test_frame_conventions_match_the_surrogate():
    from guide.config.robot import LocomotionConfig
    from guide.robot.surrogate import SurrogateLocomotion

    n = 3
    cmd = torch.tensor([[0.6, 0.0, 0.0], [0.0, 0.0, 0.6], [0.0, 0.0, -0.6]])
    mj = MujocoLocomotion(None, n, "cpu", seed=0)
    sg = SurrogateLocomotion(LocomotionConfig().noiseless(), n, "cpu", 0, None)
    sg.reset(torch.arange(n), torch.zeros(n, 3))
    out_mj = _run(mj, cmd.expand(20, n, 3))
    out_sg = _run(sg, cmd.expand(20, n, 3))
    f_mj = torch.cat([s.frames for s in out_mj[10:]], 1)  # (N, 200, 46), after start-up
    f_sg = torch.cat([s.frames for s in out_sg[10:]], 1)
    assert f_mj.shape == f_sg.shape
    for f in (f_mj, f_sg):
        sl = PROPRIO_SLICES
        # a_prev is the command, t_ep advances 5 ms per frame
        torch.testing.assert_close(f[:, -1, sl["a_prev"]], cmd)
        assert torch.allclose(f[:, 1:, 0] - f[:, :-1, 0], torch.tensor(0.005), atol=1e-5)
        # yaw-rate sign: CCW command -> positive gyro z
        wz = f[:, :, sl["ang_vel_b"]][..., 2].mean(1)
        assert wz[1] > 0.3 and wz[2] < -0.3 and abs(wz[0]) < 0.15
        # gravity roughly (0, 0, -1) while walking on flat ground
        g = f[:, :, sl["gravity_b"]].mean(1)
        assert torch.all(g[:, 2] < -0.97)
        # same joint order and sign: standing-like posture, HipY < 0 < Knee for every leg
        q = f[:, :, sl["q"]].mean(1).reshape(n, 4, 3)
        assert torch.all(q[..., 1] < -0.4) and torch.all(q[..., 2] > 1.0)
        assert torch.all(q[..., 0].abs() < 0.2)
    # the base moves forward under +vx in both
    assert out_mj[-1].base_pos_w[0, 0] > 0.5 and out_sg[-1].base_pos_w[0, 0] > 0.5
    # dq is the time derivative of q (sign and units) in the MuJoCo stream
    sl = PROPRIO_SLICES
    q, dq = f_mj[..., sl["q"]], f_mj[..., sl["dq"]]
    fd = (q[:, 2:] - q[:, :-2]) / 0.01
    corr = torch.corrcoef(torch.stack((fd.flatten(), dq[:, 1:-1].flatten())))[0, 1]
    assert corr > 0.9


def _wall_world(x_wall: float):
    boxes = np.array([[x_wall, -2.0, x_wall + 0.1, 2.0, 0.0, 1.5]], np.float32)
    return types.SimpleNamespace(boxes_w=boxes, box_tile=np.zeros(1, np.int64), num_tiles=1)


def test_wall_stops_robot_and_registers_collision():
    world = _wall_world(1.0)
    n = 2
    b = MujocoLocomotion(None, n, "cpu", seed=0, world=world)
    cmd = torch.tensor([[0.6, 0.0, 0.0], [-0.6, 0.0, 0.0]])  # env 1 walks away from the wall
    out = _run(b, cmd.expand(40, n, 3))
    collided = torch.stack([s.collided for s in out]).any(0)
    assert bool(collided[0]) and not bool(collided[1])
    x = torch.stack([s.base_pos_w[0, 0] for s in out])
    # the torso front is 0.28 m ahead of the base: the base stays behind the wall face
    assert float(x.max()) < 1.0 - 0.2
    assert float(out[-1].base_pos_w[1, 0]) < -1.5


def test_deterministic_per_seed():
    cfg = MujocoConfig(init_noise_q=0.05)
    cmd = torch.tensor([[0.5, 0.1, 0.3], [0.0, -0.2, -0.4]]).expand(5, 2, 3)
    a = _run(MujocoLocomotion(cfg, 2, "cpu", seed=7), cmd)
    b = _run(MujocoLocomotion(cfg, 2, "cpu", seed=7), cmd)
    c = _run(MujocoLocomotion(cfg, 2, "cpu", seed=8), cmd)
    for x, y in zip(a, b):
        assert torch.equal(x.frames, y.frames) and torch.equal(x.base_pos_w, y.base_pos_w)
    assert not torch.equal(a[-1].frames, c[-1].frames)


def test_bad_input_raises():
    with pytest.raises(ConfigError, match="kp"):
        MujocoConfig(kp=0.0)
    with pytest.raises(ConfigError, match="controller_decimation"):
        MujocoConfig(substeps_per_policy_step=10, controller_decimation=4)
    b = MujocoLocomotion(None, 2, "cpu", seed=0)
    with pytest.raises(ValueError, match="cmd must be"):
        b.step(torch.zeros(3, 3), torch.zeros(2))
    with pytest.raises(ValueError, match="env_ids"):
        b.reset(torch.tensor([5]), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="boxes"):
        build_model(MujocoConfig(), np.zeros((2, 5)))


def test_each_env_runs_on_its_own_tile_and_follows_env_tile_on_reset():
    # tile 0: a wall across x = 1.0; tile 1: its only box far away
    boxes = np.array([[1.0, -2.0, 1.1, 2.0, 0.0, 1.5], [-6.0, -6.0, -5.9, -5.9, 0.0, 1.5]])
    world = types.SimpleNamespace(
        boxes_w=boxes.astype(np.float32), box_tile=np.array([0, 1]), num_tiles=2
    )
    collision = types.SimpleNamespace(env_tile=torch.tensor([0, 1]))
    b = MujocoLocomotion(None, 2, "cpu", seed=0, collision=collision, world=world)
    cmd = torch.tensor([[0.6, 0.0, 0.0]] * 2)
    out = _run(b, cmd.expand(40, 2, 3))
    hit = torch.stack([s.collided for s in out]).any(0)
    assert bool(hit[0]) and not bool(hit[1])
    assert float(out[-1].base_pos_w[1, 0]) > 1.5  # env 1 walked through where tile 0 has a wall
    collision.env_tile = torch.tensor([0, 0])  # the curriculum moves env 1 onto tile 0
    b.reset(torch.tensor([1]), torch.zeros(1, 3))
    out = _run(b, cmd.expand(40, 2, 3))
    assert bool(torch.stack([s.collided for s in out])[:, 1].any())
    assert float(torch.stack([s.base_pos_w[1, 0] for s in out]).max()) < 0.8


def test_make_env_with_the_mujoco_backend_and_exact_resume():
    from guide.envs import make_env

    env = make_env("smoke", num_envs=2, seed=0, locomotion_backend="mujoco")
    assert isinstance(env.locomotion, MujocoLocomotion)
    env.reset()
    act = torch.tensor([[0.4, 0.0, 0.2], [0.3, 0.1, -0.2]])
    for _ in range(3):
        obs, rewards, terminated, truncated, extras = env.step(act)
    assert obs["prop_high"].shape == (2, 20, 46)
    assert torch.isfinite(obs["prop_high"]).all() and torch.isfinite(rewards["dense"]).all()
    torch.testing.assert_close(obs["prop_high"][:, -1], obs["prop_low"][:, -1])
    buf = io.BytesIO()
    torch.save(env.state_dict(), buf)
    buf.seek(0)
    other = make_env("smoke", num_envs=2, seed=0, locomotion_backend="mujoco")
    other.reset()
    other.load_state_dict(torch.load(buf, weights_only=True))
    for _ in range(2):
        oa, ob = env.step(act)[0], other.step(act)[0]
        for key in oa:
            assert torch.equal(oa[key], ob[key]), key


def test_roll_pitch_signs_from_gravity():
    from guide.robot.mujoco_controller import gravity_to_roll_pitch

    a = 0.3
    # nose down by a: body x tilts towards -z, gravity in the body frame gains +x
    pitch_down = torch.tensor([[np.sin(a), 0.0, -np.cos(a)]])
    # left side up by a: gravity in the body frame gains -y
    left_up = torch.tensor([[0.0, -np.sin(a), -np.cos(a)]])
    r, p = gravity_to_roll_pitch(pitch_down.float())
    assert abs(float(p) - a) < 1e-6 and abs(float(r)) < 1e-6
    r, p = gravity_to_roll_pitch(left_up.float())
    assert abs(float(r) - a) < 1e-6 and abs(float(p)) < 1e-6


def test_standing_torques_match_the_static_load_model():
    """At rest the servo torques carry the weight: sum of -J^T f over the legs, f = m g / 4."""
    b = MujocoLocomotion(MujocoConfig().noiseless(), 1, "cpu", seed=0)
    last = _run(b, torch.zeros(20, 1, 3))[-1]
    q = last.frames[0, -1, PROPRIO_SLICES["q"]].double()
    jac = kinematics.foot_jacobian_b(q)  # (4, 3, 3)
    tau_static = -(lite3.TOTAL_MASS * lite3.GRAVITY / 4) * jac[:, 2, :].reshape(12)
    tau = last.torques[0].double()
    # knees and hips carry the load within 15 % of the static model (the legs' own weight and
    # an uneven load split make up the rest)
    knee = slice(2, 12, 3)
    rel = (tau[knee] - tau_static[knee]).abs() / tau_static[knee].abs()
    assert torch.all(rel < 0.15), (tau, tau_static)
    assert float(tau.abs().max()) < 30.0


def test_state_dict_resumes_exactly():
    cmd = torch.tensor([[0.5, 0.1, 0.3], [0.0, -0.2, -0.4]]).expand(4, 2, 3)
    a = MujocoLocomotion(None, 2, "cpu", seed=3)
    _run(a, cmd)
    state = a.state_dict()
    first = _run(a, cmd)
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    b = MujocoLocomotion(None, 2, "cpu", seed=99)
    b.load_state_dict(torch.load(buf, weights_only=True))
    second = _run(b, cmd)
    for x, y in zip(first, second):
        assert torch.equal(x.frames, y.frames) and torch.equal(x.base_pos_w, y.base_pos_w)


def test_a_mixed_backend_steps_each_part_on_its_own_envs():
    """Envs [0, 2) on one surrogate and [2, 3) on another step exactly as the two would alone
    (the same keyed episodes, their own slices of the command)."""
    from guide.envs.mixed_locomotion import MixedLocomotion
    from guide.robot.surrogate import SurrogateLocomotion

    keys = torch.tensor([11, 12, 13])
    alone = [SurrogateLocomotion(None, 2, "cpu", 0), SurrogateLocomotion(None, 1, "cpu", 5)]
    mixed = MixedLocomotion(
        [SurrogateLocomotion(None, 2, "cpu", 0), SurrogateLocomotion(None, 1, "cpu", 5)]
    )
    pose = torch.tensor([[0.0, 0.0, 0.1], [1.0, 0.0, -0.2], [2.0, 1.0, 0.3]])
    order = torch.tensor([2, 0, 1])  # reset in another order: each part gets its own rows
    mixed.reset(order, pose[order], episode_keys=keys[order])
    alone[0].reset(torch.arange(2), pose[:2], episode_keys=keys[:2])
    alone[1].reset(torch.arange(1), pose[2:], episode_keys=keys[2:])
    cmd = torch.tensor([[0.5, 0.0, 0.2], [0.2, 0.1, 0.0], [0.8, -0.1, -0.3]])
    t = torch.zeros(3)
    for _ in range(3):
        got = mixed.step(cmd, t)
        want = [alone[0].step(cmd[:2], t[:2]), alone[1].step(cmd[2:], t[2:])]
        for f in ("frames", "base_pos_w", "lin_vel_b", "collided"):
            assert torch.equal(getattr(got, f), torch.cat([getattr(w, f) for w in want])), f
        t = t + 0.1
    assert torch.equal(mixed.observe(t)[2], alone[1].observe(t[2:])[0])
    with pytest.raises(ValueError, match="backends"):
        mixed.load_state_dict({"parts": []})


def test_a_mixed_env_runs_surrogate_and_mujoco_side_by_side_and_resumes_exactly():
    from guide.envs import make_env
    from guide.envs.mixed_locomotion import MixedLocomotion
    from guide.robot.surrogate import SurrogateLocomotion

    env = make_env("smoke", num_envs=3, seed=0, locomotion_backend="mixed",
                   mixed_mujoco_share=0.34)  # fmt: skip
    assert isinstance(env.locomotion, MixedLocomotion)
    first, second = env.locomotion.parts
    assert isinstance(first, SurrogateLocomotion) and first.num_envs == 2
    assert isinstance(second, MujocoLocomotion) and second.num_envs == 1
    env.state.tile[2] = 1 - env.state.tile[2]  # the env writes tiles in place ...
    assert int(second.collision.env_tile[0]) == int(env.state.tile[2])  # ... its parts see it
    env.reset()
    act = torch.tensor([[0.4, 0.0, 0.2], [0.3, 0.1, -0.2], [0.5, 0.0, 0.0]])
    for _ in range(3):
        obs = env.step(act)[0]
    assert torch.isfinite(obs["prop_high"]).all()
    buf = io.BytesIO()
    torch.save(env.state_dict(), buf)
    buf.seek(0)
    other = make_env("smoke", num_envs=3, seed=0, locomotion_backend="mixed",
                     mixed_mujoco_share=0.34)  # fmt: skip
    other.load_state_dict(torch.load(buf, weights_only=True))
    for _ in range(2):
        oa, ob = env.step(act)[0], other.step(act)[0]
        for key in oa:
            assert torch.equal(oa[key], ob[key]), key
    with pytest.raises(ConfigError, match="mixed_mujoco_share"):
        make_env("smoke", num_envs=3, locomotion_backend="mixed", mixed_mujoco_share=1.0)


def test_a_policy_trained_on_mixed_backends_runs_on_the_surrogate_unless_told():
    import dataclasses

    from guide.config.rl import get_train_config
    from guide.workflows.factory import policy_env_config

    cfg = get_train_config("smoke")
    mixed = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, locomotion_backend="mixed"))
    assert policy_env_config(mixed).locomotion_backend == "surrogate"
    assert policy_env_config(cfg) is cfg.env
