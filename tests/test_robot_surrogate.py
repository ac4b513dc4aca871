"""SurrogateLocomotion: frames, tracking, standing, heading, collisions, determinism, egomotion."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from guide.config.robot import LocomotionConfig
from guide.robot import kinematics as K
from guide.robot import lite3
from guide.robot.backend import PROPRIO_SLICES, LocomotionBackend, LocomotionStep
from guide.robot.collision import CollisionMap
from guide.robot.surrogate import SurrogateLocomotion

S = PROPRIO_SLICES
NOISELESS = LocomotionConfig().noiseless()
JITTERED_BOB = dataclasses.replace(
    NOISELESS, height_amplitude_scale=(0.5, 2.0), height_phase_jitter=math.pi
)


def _run(loco, cmd, steps):
    t = torch.zeros(loco.num_envs)
    outs = []
    for _ in range(steps):
        outs.append(loco.step(cmd, t))
        t = t + loco.dt * loco.substeps
    return outs


def _twist(out: LocomotionStep) -> torch.Tensor:
    return torch.cat([out.lin_vel_b[:, :2], out.ang_vel_b[:, 2:]], dim=-1)


def test_implements_protocol_and_step_shapes():
    loco = SurrogateLocomotion(None, 3, "cpu", 0)
    assert isinstance(loco, LocomotionBackend)
    out = loco.step(torch.tensor([[0.5, 0.0, 0.2]] * 3), torch.zeros(3))
    shapes = {
        "frames": (3, 20, 46),
        "base_pos_w": (3, 3),
        "base_rot_w": (3, 3, 3),
        "yaw": (3,),
        "lin_vel_b": (3, 3),
        "ang_vel_b": (3, 3),
        "contacts": (3, 4),
        "torques": (3, 12),
        "joint_acc": (3, 12),
        "collided": (3,),
        "fell": (3,),
    }
    for name, shape in shapes.items():
        assert tuple(getattr(out, name).shape) == shape, name
    assert out.contacts.dtype == torch.bool and out.collided.dtype == torch.bool
    assert loco.observe(torch.full((3,), 0.1)).shape == (3, 46)
    with pytest.raises(ValueError, match="cmd"):
        loco.step(torch.zeros(2, 3), torch.zeros(3))
    with pytest.raises(ValueError, match="pose_w"):
        loco.reset(torch.tensor([0, 1]), torch.zeros(3, 3))


def test_frames_hold_the_documented_quantities_in_order():
    n = 2
    loco = SurrogateLocomotion(NOISELESS, n, "cpu", 0)
    cmd = torch.tensor([[0.8, 0.1, 0.3], [0.0, -0.4, -0.5]])
    outs = _run(loco, cmd, 8)
    t_start = 0.7
    out = loco.step(cmd, torch.full((n,), t_start))
    f = out.frames
    assert f.shape == (n, 20, 46)
    # t_ep of each sub-step, a_prev = the executed command
    expected_t = t_start + 0.005 * torch.arange(1, 21)
    torch.testing.assert_close(f[..., 0], expected_t.expand(n, 20))
    torch.testing.assert_close(f[..., S["a_prev"]], cmd[:, None].expand(n, 20, 3))
    # ang_vel_b (noiseless) is the true angular velocity; gravity is a unit vector mostly -z
    torch.testing.assert_close(f[:, -1, S["ang_vel_b"]], out.ang_vel_b)
    g = f[..., S["gravity_b"]]
    torch.testing.assert_close(g.norm(dim=-1), torch.ones(n, 20))
    assert torch.all(g[..., 2] < -0.99)
    torch.testing.assert_close(f[:, -1, S["gravity_b"]], -out.base_rot_w[:, 2, :])
    # q within the joint limits; dq is the sub-step derivative of q
    q, dq = f[..., S["q"]], f[..., S["dq"]]
    lo, hi = K.joint_limits(q)
    assert torch.all((q >= lo) & (q <= hi))
    prev_q = outs[-1].frames[:, -1, S["q"]]
    fd = (q - torch.cat([prev_q[:, None], q[:, :-1]], 1)) / 0.005
    torch.testing.assert_close(dq, fd, atol=2e-3, rtol=1e-3)
    # joint targets are held for each 4-sub-step (50 Hz) control period and lead q
    qt = f[..., S["q_target_prev"]]
    for blk in range(5):
        block = qt[:, 4 * blk : 4 * blk + 4]
        torch.testing.assert_close(block, block[:, :1].expand_as(block))
    assert not torch.equal(qt[:, 0], qt[:, 4])
    assert float((qt - q).abs().max()) < 0.5
    # observe() repeats the newest frame with the given time
    obs = loco.observe(torch.tensor([2.0, 3.0]))
    torch.testing.assert_close(obs[:, 1:], f[:, -1, 1:])
    torch.testing.assert_close(obs[:, 0], torch.tensor([2.0, 3.0]))


def test_constant_twist_is_tracked():
    cmds = torch.tensor(
        [[1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.6], [0.8, -0.3, 0.4], [-0.5, 0.2, -0.3]]
    )
    n = cmds.shape[0]
    # noiseless: converges to the command (first-order lag); the body-frame twist carries the
    # small gait-induced roll / pitch, so compare the mean over the last 2 s
    outs = _run(SurrogateLocomotion(NOISELESS, n, "cpu", 0), cmds, 40)
    mean = torch.stack([_twist(o) for o in outs[20:]]).mean(0)
    torch.testing.assert_close(mean, cmds, atol=5e-3, rtol=0)
    torch.testing.assert_close(_twist(outs[-1]), cmds, atol=2e-2, rtol=0)
    # randomized: the mean twist settles at gain * cmd + bias, within the tracking error model
    cfg = LocomotionConfig()
    loco = SurrogateLocomotion(cfg, n, "cpu", 1)
    outs = _run(loco, cmds, 60)
    mean = torch.stack([_twist(o) for o in outs[20:]]).mean(0)
    model = loco.gain * cmds + loco.bias
    assert torch.all((loco.gain - 1).abs() <= cfg.gain_error)
    # the mean of 4 s of OU noise (std sigma, correlation time tau) has std ~ sigma sqrt(2 tau / 4)
    sigma = torch.tensor([cfg.twist_noise_lin, cfg.twist_noise_lin, cfg.twist_noise_yaw])
    tol = 3.0 * sigma * (2.0 * cfg.twist_noise_tau / 4.0) ** 0.5 + 0.01
    assert torch.all((mean - model).abs() <= tol), (mean - model, tol)
    bias = torch.tensor([cfg.bias_lin, cfg.bias_lin, cfg.bias_yaw])
    err_bound = cfg.gain_error * cmds.abs() + bias + tol
    assert torch.all((mean - cmds).abs() <= err_bound)


def test_zero_command_stays_put_in_default_pose():
    n = 3
    loco = SurrogateLocomotion(None, n, "cpu", 2)
    pose = torch.tensor([[1.0, 2.0, 0.3], [5.0, -1.0, -2.0], [0.0, 0.0, 3.0]])
    loco.reset(torch.arange(n), pose)
    outs = _run(loco, torch.zeros(n, 3), 30)
    out = outs[-1]
    torch.testing.assert_close(out.base_pos_w[:, :2], pose[:, :2], atol=1e-6, rtol=0)
    torch.testing.assert_close(out.yaw, pose[:, 2], atol=1e-6, rtol=0)
    torch.testing.assert_close(out.base_pos_w[:, 2], torch.full((n,), K.standing_height()))
    q = torch.stack([o.frames[..., S["q"]] for o in outs]).reshape(-1, 12)
    assert float((q - K.default_joint_pos()).abs().max()) < 0.03  # encoder noise 0.005 rad
    assert all(bool(o.contacts.all()) for o in outs)
    # the stance load is shared by four feet: knee torques hold ~1/4 of the weight
    assert torch.all(out.torques.abs() < 10) and torch.all(out.torques.abs().amax(-1) > 1)


def test_yaw_rate_integrates_to_heading_change():
    wz = 0.5
    loco = SurrogateLocomotion(NOISELESS, 1, "cpu", 0)
    outs = _run(loco, torch.tensor([[0.0, 0.0, wz]]), 30)
    # discrete first-order lag (no acceleration limit active at this command):
    # heading(M) = wz dt (M - a (1 - a^M) / (1 - a)), a = exp(-dt / tau)
    tau, dt, m = NOISELESS.lag_tau[0], 0.005, 30 * 20
    a = math.exp(-dt / tau)
    expected = wz * dt * (m - a * (1 - a**m) / (1 - a))
    assert float(outs[-1].yaw) == pytest.approx(expected, abs=1e-4)
    # the gyro's yaw rate (noiseless) integrates to the same heading (up to the tilt coupling)
    rates = torch.cat([o.frames[0, :, S["ang_vel_b"]][:, 2] for o in outs])
    assert float(rates.sum() * dt) == pytest.approx(expected, abs=2e-3)
    # and a forward command integrates along the heading: x(M) by the same lag formula
    loco = SurrogateLocomotion(NOISELESS, 1, "cpu", 0)
    loco.reset(torch.tensor([0]), torch.tensor([[1.0, 1.0, math.pi / 2]]))
    outs = _run(loco, torch.tensor([[0.3, 0.0, 0.0]]), 30)
    dist = 0.3 * dt * (m - a * (1 - a**m) / (1 - a))
    torch.testing.assert_close(
        outs[-1].base_pos_w[0, :2], torch.tensor([1.0, 1.0 + dist]), atol=1e-4, rtol=0
    )


def _wall_map(n: int) -> CollisionMap:
    occ = torch.zeros(1, 240, 240, dtype=torch.bool)
    occ[0, :, 60:62] = True  # a wall x in [3.0, 3.1) across the tile
    return CollisionMap(occ, torch.zeros(1, 2), 0.05, torch.zeros(n, dtype=torch.long))


def test_collisions_block_motion_slide_and_flag():
    # the geometry of blocking and sliding, without tracking noise turning the robot
    cfg = LocomotionConfig().noiseless()
    loco = SurrogateLocomotion(cfg, 3, "cpu", 0, collision=_wall_map(3))
    loco.reset(torch.arange(3), torch.tensor([[1.5, 6.0, 0.0], [1.5, 4.0, 0.5], [1.0, 9.0, 0.0]]))
    cmd = torch.tensor([[0.6, 0.0, 0.0], [0.6, 0.0, 0.0], [0.0, 0.6, 0.0]])  # env 2: parallel
    outs = _run(loco, cmd, 40)
    x = torch.stack([o.base_pos_w[:, 0] for o in outs])
    front = cfg.footprint_x[1]
    # env 0 walks into the wall head-on: stopped with its footprint at the wall face
    assert float(x[:, 0].max()) <= 3.0 - front + 1e-6
    assert float(x[-1, 0]) == pytest.approx(3.0 - front, abs=0.02)
    collided = torch.stack([o.collided for o in outs])
    assert collided[:, 0].any() and collided[-1, 0]
    assert not collided[:5, 0].any()  # not before reaching the wall
    # env 1 at 0.5 rad to the wall: blocked in x, keeps sliding along +y
    y1 = torch.stack([o.base_pos_w[:, 1] for o in outs])[:, 1]
    assert collided[:, 1].any()
    assert float(y1[-1] - y1[-10]) > 0.05
    corner = front * math.cos(0.5) + cfg.footprint_half_width * math.sin(0.5)
    assert float(x[:, 1].max()) <= 3.0 - corner + 0.02
    # env 2 walks parallel to the wall: no collision; a slow approach is no fall
    assert not collided[:, 2].any()
    assert not torch.stack([o.fell for o in outs]).any()
    # the blocked velocity component is gone from the measured twist
    assert float(outs[-1].lin_vel_b[0, 0].abs()) < 0.1  # noise level, not the 0.6 m/s asked


def test_fast_impact_is_a_fall():
    cfg = LocomotionConfig(fall_impact_speed=0.8)
    loco = SurrogateLocomotion(cfg, 2, "cpu", 0, collision=_wall_map(2))
    loco.reset(torch.arange(2), torch.tensor([[1.0, 6.0, 0.0], [2.0, 3.0, 0.0]]))
    outs = _run(loco, torch.tensor([[1.5, 0.0, 0.0], [0.4, 0.0, 0.0]]), 40)
    fell = torch.stack([o.fell for o in outs])
    assert fell[:, 0].any() and not fell[:, 1].any()
    assert torch.stack([o.collided for o in outs])[:, 1].any()


def test_deterministic_per_seed():
    cmd = torch.tensor([[0.7, 0.2, -0.3], [0.0, 0.0, 0.5]])

    def frames(seed):
        return torch.cat(
            [o.frames for o in _run(SurrogateLocomotion(None, 2, "cpu", seed), cmd, 5)]
        )

    a, b, c = frames(3), frames(3), frames(4)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def test_batched_equals_per_env():
    n = 4
    cmds = torch.tensor([[1.0, 0.0, 0.2], [0.0, 0.5, -0.4], [0.0, 0.0, 0.0], [-0.6, -0.3, 0.7]])
    poses = torch.tensor([[1.0, 6.0, 0.0], [2.0, 2.0, 1.0], [4.0, 4.0, -1.0], [1.5, 8.0, 0.2]])
    batch = SurrogateLocomotion(None, n, "cpu", 7, collision=_wall_map(n))
    batch.reset(torch.arange(n), poses)
    outs = _run(batch, cmds, 25)
    for i in range(n):
        single = SurrogateLocomotion(None, 1, "cpu", 7, collision=_wall_map(1), env_id_offset=i)
        single.reset(torch.tensor([0]), poses[i : i + 1])
        for ob, os_ in zip(outs, _run(single, cmds[i : i + 1], 25)):
            # float32 rounding of batched kernels, amplified by 1 / dt in dq
            torch.testing.assert_close(ob.frames[i : i + 1], os_.frames, atol=1e-4, rtol=1e-5)
            torch.testing.assert_close(ob.base_pos_w[i : i + 1], os_.base_pos_w, atol=1e-5, rtol=0)
            assert torch.equal(ob.collided[i : i + 1], os_.collided)
    assert torch.stack([o.collided for o in outs])[:, 0].any()  # env 0 reached the wall


def test_reset_redraws_randomization_per_episode():
    loco = SurrogateLocomotion(None, 2, "cpu", 0)
    gain0 = loco.gain.clone()
    loco.reset(torch.tensor([1]), torch.zeros(1, 3))
    assert torch.equal(loco.gain[0], gain0[0]) and not torch.equal(loco.gain[1], gain0[1])


def test_reset_frame_gyro_is_a_standstill_calibration_of_the_bias():
    n = 4000
    keys = torch.arange(n, dtype=torch.int64)
    rates = {}
    for rest_s in (1.0, 0.0):
        loco = SurrogateLocomotion(dataclasses.replace(LocomotionConfig(), gyro_rest_s=rest_s),
                                   n, "cpu", 0)  # fmt: skip
        loco.reset(torch.arange(n), torch.zeros(n, 3), episode_keys=keys)
        rates[rest_s] = loco.observe(torch.zeros(n))[:, S["ang_vel_b"]]
        err = rates[rest_s] - loco.gyro_bias
        if rest_s == 0.0:  # no standstill: the exact bias
            assert torch.equal(err, torch.zeros_like(err))
            continue
        want = loco.cfg.gyro_noise * math.sqrt(loco.cfg.dt / rest_s)  # 0.0014 rad/s
        assert abs(float(err.std()) / want - 1) < 0.05 and abs(float(err.mean())) < 0.1 * want
        assert float(loco.gyro_bias.abs().max()) > 5 * want  # far better than no calibration
    # the error is the episode's: the same key, the same reading, in any env slot
    loco = SurrogateLocomotion(None, 2, "cpu", 0)
    loco.reset(torch.arange(2), torch.zeros(2, 3), episode_keys=keys[[7, 3]])
    assert torch.equal(loco.observe(torch.zeros(2))[:, S["ang_vel_b"]], rates[1.0][[7, 3]])


def test_height_bob_drawn_per_episode_and_carried_by_the_legs():
    """A jittered bob: amplitude and phase offset per episode (the default: fixed); the legs
    carry it (test_joints_follow_the_actual_base_motion runs with it too)."""
    h = NOISELESS.height_amplitude
    assert torch.all(SurrogateLocomotion(NOISELESS, 8, "cpu", 0).bob_amp == h)
    loco = SurrogateLocomotion(JITTERED_BOB, 64, "cpu", 0)
    amp, phase = loco.bob_amp.clone(), loco.bob_phase.clone()
    assert 0.5 * h <= float(amp.min()) < float(amp.max()) <= 2 * h
    assert float(phase.abs().max()) <= math.pi and float(phase.std()) > 1.0
    loco.reset(torch.tensor([0]), torch.zeros(1, 3))
    assert amp[0] != loco.bob_amp[0] and torch.equal(amp[1:], loco.bob_amp[1:])
    cmd = torch.tensor([[0.8, 0.0, 0.0]]).expand(64, 3)
    heights = torch.stack([out.base_pos_w[:, 2] for out in _run(loco, cmd, 20)][10:])
    spread = heights.std(0)  # per env: the bob's amplitude differs
    assert float(spread.max()) > 2 * float(spread.min())


def _ridge_r2(x_tr, y_tr, x_te, y_te, lam=1e-2):
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-6
    a = torch.cat([(x_tr - mu) / sd, torch.ones(len(x_tr), 1)], 1).double()
    b = torch.cat([(x_te - mu) / sd, torch.ones(len(x_te), 1)], 1).double()
    eye = torch.eye(a.shape[1], dtype=torch.float64)
    w = torch.linalg.solve(a.T @ a + lam * len(a) * eye, a.T @ y_tr.double())
    y_te = y_te.double()
    return 1 - ((b @ w - y_te) ** 2).sum(0) / ((y_te - y_te.mean(0)) ** 2).sum(0)


def test_egomotion_recoverable_but_position_not_leaked():
    """Ridge on the 20 x 46 high-frequency frames: body velocity R^2 > 0.9 on held-out
    random-command rollouts, while world x, y cannot be regressed (R^2 ~ 0 or below)."""
    n, steps = 64, 150
    loco = SurrogateLocomotion(None, n, "cpu", 3)
    g = torch.Generator().manual_seed(5)
    spawn = torch.rand(n, 3, generator=g) * torch.tensor([12.0, 12.0, 2 * math.pi])
    loco.reset(torch.arange(n), spawn)
    limits = torch.tensor([1.5, 0.8, 0.8])
    cmd = torch.zeros(n, 3)
    xs, vel, pos = [], [], []
    t = torch.zeros(n)
    for _ in range(steps):
        change = torch.rand(n, generator=g) < 0.08  # a new random command every ~1.2 s
        cmd = torch.where(change[:, None], (torch.rand(n, 3, generator=g) * 2 - 1) * limits, cmd)
        out = loco.step(cmd, t)
        t = t + 0.1
        xs.append(out.frames.reshape(n, -1))
        vel.append(torch.cat([out.lin_vel_b[:, :2], out.ang_vel_b[:, 2:]], -1))
        pos.append(out.base_pos_w[:, :2])
    x, v, p = (torch.stack(z, 1)[:, 5:] for z in (xs, vel, pos))
    tr, te = slice(0, 48), slice(48, n)  # held-out envs (own commands and spawns)

    def flat(z):
        return z.reshape(-1, z.shape[-1])

    r2_vel = _ridge_r2(flat(x[tr]), flat(v[tr]), flat(x[te]), flat(v[te]))
    assert torch.all(r2_vel > 0.9), r2_vel
    # the frames carry more than the command: the command alone explains less
    r2_cmd = _ridge_r2(flat(x[tr][..., 1:4]), flat(v[tr]), flat(x[te][..., 1:4]), flat(v[te]))
    assert float(r2_vel[0]) > float(r2_cmd[0]) + 0.1
    r2_pos = _ridge_r2(flat(x[tr]), flat(p[tr]), flat(x[te]), flat(p[te]))
    assert torch.all(r2_pos < 0.2), r2_pos


def test_standing_torques_hold_the_weight():
    """Standing still: each foot carries m g / 4, so tau = -J(q)^T (0, 0, m g / 4) per leg."""
    loco = SurrogateLocomotion(NOISELESS, 2, "cpu", 0)
    out = _run(loco, torch.zeros(2, 3), 3)[-1]
    q = K.default_joint_pos(dtype=torch.float64)
    jac = K.foot_jacobian_b(q)  # (4, 3, 3)
    force = torch.tensor([0.0, 0.0, lite3.TOTAL_MASS * lite3.GRAVITY / 4], dtype=torch.float64)
    expected = -(jac * force[None, :, None]).sum(-2).reshape(12)
    torch.testing.assert_close(out.torques, expected.float().expand(2, 12), atol=2e-3, rtol=0)
    # PD targets sit below the standing pose by tau / kp (the load's tracking error)
    qt = out.frames[:, -1, S["q_target_prev"]]
    torch.testing.assert_close(
        qt, (q + expected / NOISELESS.kp).float().expand(2, 12), atol=1e-3, rtol=0
    )


def test_joint_motion_stays_smooth_under_command_steps():
    """Random command steps (every 0.5 s) must not make feet or joints jump."""
    n = 32
    loco = SurrogateLocomotion(NOISELESS, n, "cpu", 0)
    g = torch.Generator().manual_seed(0)
    limits = torch.tensor(lite3.COMMAND_LIMITS)
    t = torch.zeros(n)
    peak = torch.zeros(())
    for i in range(40):
        if i % 5 == 0:
            cmd = (torch.rand(n, 3, generator=g) * 2 - 1) * limits
        out = loco.step(cmd, t)
        peak = torch.maximum(peak, out.frames[..., S["dq"]].abs().max())
    assert float(peak) < 2 * lite3.MAX_JOINT_SPEED  # ~25-35 rad/s at 1.5 m/s, no spikes
    assert torch.all(out.torques.abs() <= LocomotionConfig().torque_limit)


@pytest.mark.parametrize("cfg", [NOISELESS, JITTERED_BOB], ids=["bob", "jittered-bob"])
def test_joints_follow_the_actual_base_motion(cfg):
    """FK of the reported joints, placed at the actual base pose, keeps stance feet fixed in the
    world (also while a wall blocks the base) and puts them on the floor."""
    loco = SurrogateLocomotion(cfg, 2, "cpu", 0, collision=_wall_map(2))
    loco.reset(torch.arange(2), torch.tensor([[2.2, 6.0, 0.3], [5.0, 3.0, -1.0]]))
    cmd = torch.tensor([[0.8, 0.2, 0.3], [0.5, -0.3, -0.4]])
    t = torch.zeros(2)
    prev_feet, prev_stance, blocked, checked = None, None, False, 0
    for _ in range(30):
        out = loco.step(cmd, t)
        blocked |= bool(out.collided[0])
        q = out.frames[:, -1, S["q"]]
        feet_b = K.foot_positions_b(q)  # (2, 4, 3)
        feet_w = out.base_pos_w[:, None] + (out.base_rot_w[:, None] @ feet_b[..., None])[..., 0]
        stance = loco.last_plan.stance.all(dim=1)  # in stance for the whole step
        floor = feet_w[..., 2][loco.last_plan.stance[:, -1]]
        torch.testing.assert_close(
            floor, torch.full_like(floor, lite3.FOOT_RADIUS), atol=1e-4, rtol=0
        )
        if prev_feet is not None:
            both = stance & prev_stance
            moved = (feet_w - prev_feet).norm(dim=-1)[both]
            checked += int(both.sum())
            if both.any():
                assert float(moved.max()) < 1e-3
        prev_feet, prev_stance = feet_w, loco.last_plan.stance[:, -1]
    assert blocked  # env 0 walked into the wall on the way
    assert checked > 20
