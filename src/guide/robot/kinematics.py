"""Batched Lite3 leg kinematics in torch (any device, any leading batch shape).

Conventions (see :mod:`guide.robot.lite3`): joint vector ``q (..., 12)`` in proprio order
(FL, FR, HL, HR) x (HipX, HipY, Knee) [rad]; foot positions ``(..., 4, 3)`` are the foot sphere
centres in the body frame [m]. With the joint axes of Lite3 the leg is, per leg with side sign
``s`` (+1 left) and ``alpha = -HipX``, ``phi1 = -HipY``, ``phi2 = -Knee`` (rotations about +x / +y)::

    x' = -L1 sin(phi1) - L2 sin(phi1 + phi2)          (sagittal plane of the leg)
    z' = -L1 cos(phi1) - L2 cos(phi1 + phi2)
    p  = hip + Rx(alpha) @ (x', s * d, z')

with ``d`` the thigh offset. :func:`leg_ik` inverts this analytically on the branch used for
walking (knee backward, foot below the hip in the rolled leg plane, ``z' < 0``).
"""

from __future__ import annotations

import math

import torch

from guide.robot import lite3

_L1 = lite3.THIGH_LENGTH
_L2 = lite3.SHANK_LENGTH
_D = lite3.THIGH_OFFSET_Y


def invariant_atan2(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``atan2(y, x)`` [rad] whose value for an element does not depend on the tensor's size
    or the element's position (within 1 ulp of ``torch.atan2``; ``atan2(0, 0) = 0``).

    ``torch.atan2`` on a CPU computes the elements of full SIMD vectors with one routine and
    the remainder with another, so a batch of envs would give an env other angles than the env
    alone; ``atan`` applies one routine to every element (its remainder is a partial vector).
    """
    q = torch.atan(y / x).nan_to_num_(nan=0.0)
    return q + torch.copysign(torch.signbit(x).to(q.dtype) * math.pi, y)


_CACHE: dict[tuple[str, torch.device, torch.dtype], torch.Tensor] = {}
_SOURCES = {
    "side": lite3.LEG_SIDE,
    "hips": lite3.HIP_OFFSETS_B,
    "lower": lite3.JOINT_LOWER,
    "upper": lite3.JOINT_UPPER,
}


def _const(name: str, ref: torch.Tensor) -> torch.Tensor:
    """A Lite3 constant as a tensor on ``ref``'s device and dtype (cached: hot path)."""
    key = (name, ref.device, ref.dtype)
    out = _CACHE.get(key)
    if out is None:
        out = torch.as_tensor(_SOURCES[name], dtype=ref.dtype, device=ref.device)
        _CACHE[key] = out
    return out


def _consts(ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return _const("side", ref), _const("hips", ref)


def _check_q(q: torch.Tensor) -> torch.Tensor:
    if q.shape[-1] != lite3.NUM_JOINTS:
        raise ValueError(f"joint tensor must end in 12 (4 legs x 3 joints), got {tuple(q.shape)}")
    return q.reshape(*q.shape[:-1], lite3.NUM_LEGS, 3)


def foot_positions_b(q: torch.Tensor) -> torch.Tensor:
    """Forward kinematics: foot sphere centres in the body frame.

    Args:
        q: ``(..., 12)`` joint angles [rad], proprio order.
    Returns:
        ``(..., 4, 3)`` foot centres [m], body frame (legs FL, FR, HL, HR).
    """
    legs = _check_q(q)
    side, hips = _consts(q)
    alpha, phi1, phi2 = -legs[..., 0], -legs[..., 1], -legs[..., 2]
    s1, c1 = torch.sin(phi1), torch.cos(phi1)
    s12, c12 = torch.sin(phi1 + phi2), torch.cos(phi1 + phi2)
    xp = -_L1 * s1 - _L2 * s12
    zp = -_L1 * c1 - _L2 * c12
    yp = side * _D
    ca, sa = torch.cos(alpha), torch.sin(alpha)
    return torch.stack([xp, yp * ca - zp * sa, yp * sa + zp * ca], dim=-1) + hips


def foot_jacobian_b(q: torch.Tensor) -> torch.Tensor:
    """Analytic Jacobian of :func:`foot_positions_b` per leg.

    Args:
        q: ``(..., 12)`` joint angles [rad].
    Returns:
        ``(..., 4, 3, 3)``: ``J[..., leg, i, j] = d foot_i / d q_j`` [m/rad], body frame, for the
        three joints ``j`` (HipX, HipY, Knee) of that leg.
    """
    legs = _check_q(q)
    side, _ = _consts(q)
    alpha, phi1, phi2 = -legs[..., 0], -legs[..., 1], -legs[..., 2]
    s1, c1 = torch.sin(phi1), torch.cos(phi1)
    s12, c12 = torch.sin(phi1 + phi2), torch.cos(phi1 + phi2)
    xp = -_L1 * s1 - _L2 * s12
    zp = -_L1 * c1 - _L2 * c12
    yp = side * _D
    ca, sa = torch.cos(alpha), torch.sin(alpha)
    py = yp * ca - zp * sa
    pz = yp * sa + zp * ca
    zero = torch.zeros_like(xp)
    # d/d alpha of Rx(alpha) v = (0, -p_z, p_y); chain rule with alpha = -HipX etc.
    d_hipx = torch.stack([zero, pz, -py], dim=-1)

    def rot(dx: torch.Tensor, dz: torch.Tensor) -> torch.Tensor:
        # Rx(alpha) @ (dx, 0, dz), negated because phi = -joint
        return -torch.stack([dx, -dz * sa, dz * ca], dim=-1)

    d_hipy = rot(zp, -xp)  # d(x', z')/d phi1 = (z', -x')
    d_knee = rot(-_L2 * c12, _L2 * s12)  # d(x', z')/d phi2
    return torch.stack([d_hipx, d_hipy, d_knee], dim=-1)


def leg_ik(foot_b: torch.Tensor, clamp: bool = True) -> torch.Tensor:
    """Analytic inverse kinematics on the walking branch (knee backward, foot below the hip).

    Args:
        foot_b: ``(..., 4, 3)`` desired foot centres in the body frame [m].
        clamp: pull unreachable targets onto the workspace boundary and clip the result to the
            joint limits (what a controller does); ``False`` returns NaN where unreachable.
    Returns:
        ``(..., 12)`` joint angles [rad], proprio order. ``leg_ik(foot_positions_b(q)) == q``
        for every ``q`` within the joint limits whose foot lies below the hip (``z' < 0``).
    """
    if foot_b.shape[-2:] != (lite3.NUM_LEGS, 3):
        raise ValueError(f"foot_b must be (..., 4, 3), got {tuple(foot_b.shape)}")
    side, hips = _consts(foot_b)
    rel = foot_b - hips
    px, py, pz = rel[..., 0], rel[..., 1], rel[..., 2]
    r2 = py * py + pz * pz
    d2 = _D * _D
    zp = -torch.sqrt(torch.clamp(r2 - d2, min=0.0) if clamp else r2 - d2)
    yp = side * _D
    # (py, pz) = Rx(alpha) (yp, zp): alpha is the signed angle from (yp, zp) to (py, pz)
    alpha = invariant_atan2(yp * pz - zp * py, yp * py + zp * pz)
    ell2 = px * px + zp * zp
    if clamp:
        lo, hi = (_L2 - _L1) ** 2 * (1 + 1e-9), (_L1 + _L2) ** 2 * (1 - 1e-9)
        ell2_c = torch.clamp(ell2, lo, hi)
        scale = torch.sqrt(ell2_c / torch.clamp(ell2, min=1e-12))
        px, zp, ell2 = px * scale, zp * scale, ell2_c
    cos_k = (ell2 - _L1 * _L1 - _L2 * _L2) / (2 * _L1 * _L2)
    if clamp:
        cos_k = torch.clamp(cos_k, -1.0, 1.0)
    phi2 = -torch.acos(cos_k)
    k1 = _L1 + _L2 * cos_k  # L1 + L2 cos(phi2)
    k2 = -_L2 * torch.sqrt(torch.clamp(1 - cos_k * cos_k, min=0.0))  # L2 sin(phi2), phi2 <= 0
    # phi1 = atan2(-px, -zp) - atan2(k2, k1), as one atan2
    phi1 = invariant_atan2(-px * k1 + zp * k2, -zp * k1 - px * k2)
    q = torch.stack([-alpha, -phi1, -phi2], dim=-1).reshape(*foot_b.shape[:-2], lite3.NUM_JOINTS)
    if clamp:
        lower, upper = joint_limits(foot_b)
        q = torch.maximum(torch.minimum(q, upper), lower)
    return q


def joint_limits(ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(lower (12,), upper (12,))`` joint limits [rad] with ``ref``'s dtype and device."""
    return _const("lower", ref), _const("upper", ref)


def default_joint_pos(device: torch.device | str = "cpu", dtype=torch.float32) -> torch.Tensor:
    """``(12,)`` standing joint angles [rad]."""
    return torch.as_tensor(lite3.DEFAULT_JOINT_POS, dtype=dtype, device=device)


def nominal_feet_b(device: torch.device | str = "cpu", dtype=torch.float32) -> torch.Tensor:
    """``(4, 3)`` foot centres of the default pose in the body frame [m] (FK of the default)."""
    return foot_positions_b(default_joint_pos(device, torch.float64)).to(dtype)


def standing_height() -> float:
    """Base height above the floor in the default pose [m]: ``-z_foot + foot radius`` by FK."""
    feet = nominal_feet_b(dtype=torch.float64)
    return float(-feet[:, 2].mean()) + lite3.FOOT_RADIUS
