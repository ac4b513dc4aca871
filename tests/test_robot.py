"""Lite3 constants, leg kinematics, the trot gait generator and the collision map."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from guide.config.base import ConfigError
from guide.config.robot import GaitConfig, LocomotionConfig
from guide.robot import kinematics as K
from guide.robot import lite3
from guide.robot.backend import JOINT_NAMES, PROPRIO_DIM, PROPRIO_SLICES
from guide.robot.collision import CollisionMap
from guide.robot.gait import TROT_OFFSETS, TrotGait


# --- Lite3 constants ---------------------------------------------------------------------------
def test_lite3_mass_and_geometry_consistent():
    assert lite3.TOTAL_MASS == pytest.approx(11.9, abs=0.1)
    assert lite3.LEG_MASS == pytest.approx(0.55 + 0.86 + 0.153 + 0.02)
    np.testing.assert_allclose(np.abs(lite3.HIP_OFFSETS_B[:, :2]), [[0.1745, 0.062]] * 4)
    # hips inside the torso box, left legs on +y, front legs on +x
    (x0, x1), (y0, y1), _ = lite3.TORSO_BOX
    assert np.all((lite3.HIP_OFFSETS_B[:, 0] > x0) & (lite3.HIP_OFFSETS_B[:, 0] < x1))
    assert np.all((lite3.HIP_OFFSETS_B[:, 1] > y0) & (lite3.HIP_OFFSETS_B[:, 1] < y1))
    assert list(np.sign(lite3.HIP_OFFSETS_B[:, 1])) == list(lite3.LEG_SIDE)
    assert list(np.sign(lite3.HIP_OFFSETS_B[:, 0])) == list(lite3.LEG_FRONT)
    assert np.all(lite3.JOINT_LOWER < lite3.DEFAULT_JOINT_POS)
    assert np.all(lite3.DEFAULT_JOINT_POS < lite3.JOINT_UPPER)


def test_standing_height_follows_from_default_pose_by_fk():
    feet = K.nominal_feet_b(dtype=torch.float64)
    hip, knee = lite3.DEFAULT_LEG_POSE[1], lite3.DEFAULT_LEG_POSE[2]
    # analytic sagittal chain: z = -L1 cos(hip) - L2 cos(hip - knee) (phi1 = -hip, phi2 = -knee)
    z = -lite3.THIGH_LENGTH * math.cos(-hip) - lite3.SHANK_LENGTH * math.cos(-hip - knee)
    np.testing.assert_allclose(feet[:, 2].numpy(), z, atol=1e-12)
    h = K.standing_height()
    assert h == pytest.approx(-z + lite3.FOOT_RADIUS)
    assert 0.32 <= h <= 0.37  # base ~0.32-0.37 m in a typical standing pose
    # feet straight under the hips (x) and out by the thigh offset (y) at HipX = 0
    np.testing.assert_allclose(feet[:, 0], lite3.HIP_OFFSETS_B[:, 0], atol=0.02)
    np.testing.assert_allclose(
        feet[:, 1], lite3.HIP_OFFSETS_B[:, 1] + lite3.LEG_SIDE * lite3.THIGH_OFFSET_Y, atol=1e-12
    )


def test_proprio_layout():
    assert PROPRIO_DIM == 46
    expected = {
        "t_ep": (0, 1),
        "a_prev": (1, 4),
        "ang_vel_b": (4, 7),
        "gravity_b": (7, 10),
        "q": (10, 22),
        "dq": (22, 34),
        "q_target_prev": (34, 46),
    }
    assert list(PROPRIO_SLICES) == list(expected)
    for name, (a, b) in expected.items():
        assert (PROPRIO_SLICES[name].start, PROPRIO_SLICES[name].stop) == (a, b)
    assert JOINT_NAMES[:4] == ("FL_HipX", "FL_HipY", "FL_Knee", "FR_HipX")
    assert len(JOINT_NAMES) == 12 and JOINT_NAMES[-1] == "HR_Knee"


# --- kinematics --------------------------------------------------------------------------------
def _random_q(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = K.joint_limits(torch.zeros(1, dtype=torch.float64))
    return lo + (hi - lo) * torch.rand(n, 12, generator=g, dtype=torch.float64)


def _below_hip(q: torch.Tensor) -> torch.Tensor:
    legs = q.reshape(-1, 4, 3)
    zp = -lite3.THIGH_LENGTH * torch.cos(-legs[..., 1]) - lite3.SHANK_LENGTH * torch.cos(
        -legs[..., 1] - legs[..., 2]
    )
    return zp < 0


def test_fk_zero_pose_is_leg_straight_down():
    feet = K.foot_positions_b(torch.zeros(12, dtype=torch.float64))
    expected = lite3.HIP_OFFSETS_B + np.stack(
        [np.zeros(4), lite3.LEG_SIDE * lite3.THIGH_OFFSET_Y, np.full(4, -0.41012)], 1
    )
    np.testing.assert_allclose(feet.numpy(), expected, atol=1e-12)
    # HipY axis (0, -1, 0): a positive HipY swings the foot forward (+x)
    q = torch.zeros(12, dtype=torch.float64)
    q[1] = 0.2
    assert K.foot_positions_b(q)[0, 0] > lite3.HIP_X
    # HipX axis (-1, 0, 0): a positive HipX of the left leg swings its foot towards -y... up to
    # the thigh offset: rotation about -x moves a point below the hip towards -y
    q = torch.zeros(12, dtype=torch.float64)
    q[0] = 0.3
    assert K.foot_positions_b(q)[0, 1] < lite3.HIP_Y + lite3.THIGH_OFFSET_Y


def test_ik_of_fk_is_identity_within_limits():
    q = _random_q(20000)
    ok = _below_hip(q).all(-1)  # the walking branch (foot below the hip in the leg plane)
    assert ok.float().mean() > 0.6
    q = q[ok]
    q_back = K.leg_ik(K.foot_positions_b(q), clamp=False)
    torch.testing.assert_close(q_back, q, atol=1e-9, rtol=0)
    # clamped IK agrees inside the limits, too
    torch.testing.assert_close(K.leg_ik(K.foot_positions_b(q)), q, atol=1e-9, rtol=0)


def test_fk_of_ik_reaches_targets_and_clamps_unreachable():
    g = torch.Generator().manual_seed(1)
    feet = K.nominal_feet_b(dtype=torch.float64).expand(500, 4, 3).clone()
    feet += (torch.rand(500, 4, 3, generator=g, dtype=torch.float64) - 0.5) * 0.1
    torch.testing.assert_close(K.foot_positions_b(K.leg_ik(feet)), feet, atol=1e-9, rtol=0)
    far = K.nominal_feet_b(dtype=torch.float64).clone()
    far[:, 2] = -1.0  # 1 m below the hip: out of reach
    q = K.leg_ik(far)
    assert torch.isfinite(q).all()
    lo, hi = K.joint_limits(q)
    assert ((q >= lo) & (q <= hi)).all()
    assert torch.isnan(K.leg_ik(far, clamp=False)).any()


def test_jacobian_matches_autograd():
    q = _random_q(6, seed=3)
    jac = K.foot_jacobian_b(q)
    full = torch.autograd.functional.jacobian(lambda x: K.foot_positions_b(x).sum(0), q)
    full = full.permute(2, 0, 1, 3).reshape(6, 4, 3, 4, 3)
    per_leg = torch.stack([full[:, leg, :, leg, :] for leg in range(4)], dim=1)
    torch.testing.assert_close(jac, per_leg, atol=1e-12, rtol=0)


def test_kinematics_bad_shapes():
    with pytest.raises(ValueError, match="12"):
        K.foot_positions_b(torch.zeros(3, 10))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 3\)"):
        K.leg_ik(torch.zeros(3, 3))


# --- gait --------------------------------------------------------------------------------------
def _walk_gait(vx: float, seconds: float, dt: float = 0.005, window: int = 20):
    """Drive the gait open-loop along +x at vx (perfect tracking)."""
    gait = TrotGait(GaitConfig(), "cpu", torch.float64)
    state = gait.initial_state(torch.zeros(1, 3, dtype=torch.float64))
    twist = torch.tensor([[vx, 0.0, 0.0]], dtype=torch.float64)
    x = 0.0
    feet, contacts, stance, phases, freqs = [], [], [], [], []
    for _ in range(int(round(seconds / (window * dt)))):
        xs = x + vx * dt * torch.arange(1, window + 1, dtype=torch.float64)
        base_xy = torch.stack([xs, torch.zeros_like(xs)], -1)[None]
        state, plan = gait.plan(
            state, base_xy, torch.zeros(1, window, dtype=torch.float64),
            twist[:, None].expand(1, window, 3), twist, dt,
        )  # fmt: skip
        x = float(xs[-1])
        feet.append(plan.foot_w[0])
        contacts.append(plan.contacts[0])
        stance.append(plan.stance[0])
        phases.append(plan.phase[0])
        freqs.append(plan.frequency[0])
    return gait, torch.cat(feet), torch.cat(contacts), torch.cat(stance), torch.cat(freqs)


def test_trot_pattern_diagonal_pairs_and_duty():
    _, feet, contacts, stance, _ = _walk_gait(0.6, 3.0)
    steady = slice(200, None)  # after the activity ramp
    assert TROT_OFFSETS == (0.0, 0.5, 0.5, 0.0)
    # diagonal pairs (FL, HR) and (FR, HL) move together, the pairs alternate
    assert torch.equal(stance[steady, 0], stance[steady, 3])
    assert torch.equal(stance[steady, 1], stance[steady, 2])
    assert torch.equal(stance[steady, 0], ~stance[steady, 1])
    assert stance[steady].float().mean() == pytest.approx(0.5, abs=0.03)
    assert torch.equal(contacts[steady], stance[steady])
    # swing clearance reaches the configured height; stance feet on the floor
    lift = feet[steady, :, 2] - lite3.FOOT_RADIUS
    assert float(lift.max()) == pytest.approx(GaitConfig().swing_height, rel=0.02)
    assert float(lift[stance[steady]].abs().max()) == 0.0


def test_stance_feet_fixed_in_world_and_feet_advance():
    _, feet, _, stance, _ = _walk_gait(0.8, 3.0)
    same_stance = stance[1:] & stance[:-1]
    moved = (feet[1:] - feet[:-1]).norm(dim=-1)
    assert float(moved[same_stance].max()) < 1e-12
    # every foot travels with the base: 0.8 m/s x 3 s ~= 2.4 m (less the start-up ramp)
    travelled = feet[-1, :, 0] - feet[0, :, 0]
    assert torch.all(travelled > 1.8) and torch.all(travelled < 2.6)


def test_raibert_landing_straddles_the_hip():
    """At constant speed a foot lands ahead of its nominal point by ~v T_stance / 2."""
    vx = 0.8
    gait, feet, _, stance, freqs = _walk_gait(vx, 3.0)
    t_stance = GaitConfig().duty / float(freqs[-1])
    touchdown = stance[1:] & ~stance[:-1]
    k, leg = torch.nonzero(touchdown[300:], as_tuple=True)
    k = k + 301
    base_x = vx * 0.005 * (k + 1).to(torch.float64)  # the base x at that sub-step
    ahead = feet[k, leg, 0] - base_x - gait.nominal_xy_b[leg, 0]
    torch.testing.assert_close(ahead, torch.full_like(ahead, vx * t_stance / 2), atol=2e-3, rtol=0)


def test_frequency_rises_with_speed_and_standing_keeps_feet_down():
    gait = TrotGait(GaitConfig())
    f = gait.frequency(torch.tensor([[0.0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [1.5, 0.8, 0.8]]))
    assert torch.all(f[1:] > f[:-1]) and float(f[-1]) <= GaitConfig().freq_max
    _, feet, contacts, _, _ = _walk_gait(0.0, 1.0)
    assert contacts.all()
    assert float((feet[:, :, 2] - lite3.FOOT_RADIUS).abs().max()) == 0.0


def test_gait_window_too_long_is_an_error():
    gait = TrotGait(GaitConfig(freq_max=3.5))
    state = gait.initial_state(torch.zeros(1, 3))
    k = 40  # 0.2 s > a 0.143 s phase
    with pytest.raises(ValueError, match="shorter than a swing"):
        gait.plan(state, torch.zeros(1, k, 2), torch.zeros(1, k), torch.zeros(1, k, 3),
                  torch.zeros(1, 3), 0.005)  # fmt: skip


def test_closed_loop_step_gives_joint_targets_near_default():
    gait = TrotGait(GaitConfig())
    state = gait.initial_state(torch.zeros(2, 3))
    pos = torch.tensor([[0.0, 0.0, gait.stand_height]] * 2)
    rot = torch.eye(3).expand(2, 3, 3)
    state, plan, q = gait.step(state, pos, rot, torch.zeros(2, 3), torch.zeros(2, 3), 0.02)
    assert q.shape == (2, 12) and plan.foot_w.shape == (2, 1, 4, 3)
    torch.testing.assert_close(q, K.default_joint_pos().expand(2, 12), atol=1e-4, rtol=0)


def test_config_validation():
    with pytest.raises(ConfigError, match="duty"):
        GaitConfig(duty=0.95)
    with pytest.raises(ConfigError, match="outlast one policy step"):
        LocomotionConfig(gait=GaitConfig(freq_max=6.0))
    with pytest.raises(ConfigError, match="multiple of control_decimation"):
        LocomotionConfig(substeps=18)
    with pytest.raises(ConfigError, match="lag_tau"):
        LocomotionConfig(lag_tau=(0.3, 0.1))


# --- collision map -----------------------------------------------------------------------------
def _map(env_tile=(0, 1)) -> CollisionMap:
    occ = torch.zeros(2, 40, 60, dtype=torch.bool)  # 2 m x 3 m tiles at 0.05 m
    occ[0, 10:12, 20:30] = True  # tile 0: cells y in [0.5, 0.6), x in [1.0, 1.5)
    occ[1, 30:40, 0:5] = True
    origins = torch.tensor([[0.0, 0.0], [10.0, -5.0]])
    return CollisionMap(occ, origins, 0.05, torch.tensor(env_tile))


def test_collision_map_queries_known_cells():
    cm = _map()
    pts = torch.tensor(
        [
            [[1.01, 0.51], [1.49, 0.59], [0.99, 0.55], [1.2, 0.61], [-0.01, 1.0], [3.1, 1.0]],
            [[10.01, -3.49], [10.26, -3.2], [10.1, -3.6], [10.1, -3.01], [11.0, -5.01], [12.0, -4.0]],
        ]
    )  # fmt: skip
    occ = cm.occupied(pts)
    assert occ.tolist() == [
        [True, True, False, False, True, True],  # inside, inside, left of, above, outside x2
        [True, False, False, True, True, False],
    ]
    # a subset of envs, and moving env 1 onto tile 0
    assert cm.occupied(pts[1:], torch.tensor([1])).tolist() == [occ[1].tolist()]
    cm.env_tile = torch.tensor([0, 0])
    assert cm.occupied(pts[:1].expand(2, -1, -1)).tolist() == [occ[0].tolist()] * 2
    with pytest.raises(ValueError, match="env_tile entries"):
        cm.env_tile = torch.tensor([0, 2])
    with pytest.raises(ValueError, match="one row per env"):
        cm.occupied(torch.zeros(3, 5, 2))


def test_clearance_is_a_lower_bound_of_the_true_distance():
    cm = _map((0,))
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(1, 2000, 2, generator=g) * torch.tensor([3.0, 2.0])
    clear = cm.clearance(pts)[0]
    # exact distance to the obstacle rectangle [1.0, 1.5] x [0.5, 0.6] or to the tile edge
    x, y = pts[0, :, 0], pts[0, :, 1]
    dx = torch.clamp(torch.maximum(1.0 - x, x - 1.5), min=0)
    dy = torch.clamp(torch.maximum(0.5 - y, y - 0.6), min=0)
    true = torch.minimum(torch.hypot(dx, dy), torch.stack([x, 3 - x, y, 2 - y]).amin(0))
    assert torch.all(clear <= true + 1e-6)
    assert torch.all(clear >= true - 0.08)  # tight to a cell diagonal


def test_collision_map_from_world_like_object():
    class World:
        occupancy = torch.zeros(1, 20, 20, dtype=torch.bool)
        tile_origins = torch.zeros(1, 2)
        resolution = 0.05

    cm = CollisionMap.from_world(World(), torch.zeros(3, dtype=torch.long))
    assert cm.num_envs == 3 and cm.resolution == 0.05
