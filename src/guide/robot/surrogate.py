"""``SurrogateLocomotion``: a batched torch model of a tracking low-level locomotion controller.

One policy step = ``substeps`` (20) sub-steps of ``dt`` (0.005 s); the low-level controller
issues joint targets every ``control_decimation`` (4) sub-steps (50 Hz). Per step, vectorised
over envs and sub-steps:

1. **Base twist** (heading frame ``[vx, vy, wz]``): the per-env target ``gain * cmd + bias``
   is tracked by a first-order lag (time constant ``tau``) with per-axis acceleration limits --
   solved in closed form over the sub-steps -- plus Ornstein-Uhlenbeck tracking noise.
2. **Pose**: yaw and world xy integrate the twist (explicit Euler, yaw of the previous sub-step).
3. **Collisions**: the body footprint outline (torso + legs' reach, a rectangle of sample points)
   is tested against the occupancy grid (envs far from obstacles are skipped via a clearance
   field) at the end of every 50 Hz control block (<= 3 cm of travel at 1.5 m/s). Envs that
   would hit are re-simulated block by block: a move into an obstacle is reduced to its free
   axis-aligned part (sliding), the blocked velocity component is removed from the actual twist
   and the controller state, the step is flagged ``collided``, and an impact faster than
   ``fall_impact_speed`` is a fall.
4. **Body motion**: gait-induced roll (at the stepping frequency), pitch and height bobbing (at
   twice it), plus low-passed tilt from the base acceleration; rotation matrices, angular velocity
   from the Euler-angle rates.
5. **Legs**: :class:`guide.robot.gait.TrotGait` plans world foot positions around the *actual*
   base motion; joint positions are the IK of those feet from the actual base pose, joint
   velocities and accelerations their finite differences. Torques follow a stance-load model
   (weight and inertial force shared by the stance feet, mapped through the leg Jacobians) plus
   leg inertia and joint friction. Joint targets at each 50 Hz tick extrapolate the joint motion
   by one control period plus the PD error ``tau / kp`` the load needs.
6. **Sensors**: IMU angular velocity (with a per-env bias and white noise), projected gravity
   (noise), encoder positions and velocities (noise). The reset frame is the robot standing
   still, its gyro reading the bias with the error of a ``gyro_rest_s`` average.

Randomness is a pure function of ``(seed, global env id, episode index, sub-step counter)``:
per-episode parameters come from an integer hash, per-sub-step noise is read from a seeded
Gaussian table along a per-env, per-episode (offset, odd stride) walk. So a batch of envs gives
exactly what each env gives alone (``env_id_offset`` names the envs of a shard), with no global
RNG and no per-env Python loop. ``reset(..., episode_keys=...)`` replaces the (env id, episode
count) part by a key of the caller's (the env's fixed-episode mode keys it by the episode, so an
episode draws the same whichever env slot plays it).
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

import torch

from guide.config.robot import LocomotionConfig
from guide.robot import kinematics, lite3
from guide.robot.backend import PROPRIO_DIM, PROPRIO_SLICES, LocomotionStep
from guide.robot.collision import CollisionMap
from guide.robot.gait import GaitPlan, TrotGait
from guide.streams import backend_keys, mix32

log = logging.getLogger(__name__)

_M32 = 0xFFFFFFFF
_NOISE_ROWS = 1 << 16
# noise table channels
_CH_TWIST = slice(0, 3)
_CH_GYRO = slice(3, 6)
_CH_GRAV = slice(6, 9)
_CH_Q = slice(9, 21)
_CH_DQ = slice(21, 33)
_NOISE_CHANNELS = 33
# per-episode uniform draws
_U_TAU, _U_LIN, _U_YAW, _U_GAIN, _U_BIAS, _U_GYRO, _U_PHASE, _U_OFF, _U_STRIDE = (
    0,
    1,
    2,
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    12,
    13,
    14,
)
_U_BOB_AMP, _U_BOB_PHASE = 15, 16  # each column hashes on its own: adding these changed no other
_U_REST = slice(17, 20)  # the reset frame's gyro calibration error
_NUM_UNIFORMS = 20
# collision candidates, in order of preference: which of the block's (dx, dy, dyaw) each keeps.
# "slide 1" keeps the larger of |dx|, |dy| (resolved per env), "slide 2" the other one.
_CAND_TRANS = ("full", "slide1", "slide2", "full", "slide1", "slide2", "none", "none")
_CAND_ROT = (True, True, True, False, False, False, True, False)


def _hash_uniform(key: torch.Tensor, count: int) -> torch.Tensor:
    """``(M, count)`` uniforms in [0, 1) from int64 keys ``(M,)``; pure function of the key."""
    j = torch.arange(count, device=key.device, dtype=torch.int64)
    h = mix32(key[:, None] ^ mix32(j * 0x9E3779B1 & _M32 ^ 0x5BD1E995))
    return (h.to(torch.float64) / 4294967296.0).to(torch.float32)


def _lowpass_matrix(rho: float, k: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L (K, K), P (K,))`` with ``x_k = P_k x_0 + sum_j L_kj u_j`` for
    ``x_k = rho x_{k-1} + u_k`` (k = 1..K)."""
    idx = torch.arange(k, device=device, dtype=torch.float32)
    diff = idx[:, None] - idx[None, :]
    mat = torch.where(diff >= 0, rho ** diff.clamp(min=0), torch.zeros((), device=device))
    return mat, rho ** (idx + 1)


class SurrogateLocomotion:
    """Batched surrogate locomotion backend (implements ``LocomotionBackend``; its ``reset``
    also takes ``episode_keys``, declared by :attr:`episode_keyed`).

    Args:
        cfg: model parameters (``LocomotionConfig()`` if None).
        num_envs: ``N``.
        device: torch device.
        seed: run seed; every random quantity derives from it.
        collision: occupancy queries, or None for an open floor.
        env_id_offset: global id of env 0 (a shard of a larger batch draws the same randomness
            as the corresponding envs of the whole batch).
    """

    episode_keyed: bool = True
    """``reset`` takes ``episode_keys``: the randomness of an episode can be keyed by the caller."""

    def __init__(
        self,
        cfg: LocomotionConfig | None,
        num_envs: int,
        device: torch.device | str,
        seed: int,
        collision: CollisionMap | None = None,
        env_id_offset: int = 0,
    ) -> None:
        self.cfg = cfg = cfg or LocomotionConfig()
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = n = int(num_envs)
        self.device = dev = torch.device(device)
        self.dt = cfg.dt
        self.substeps = cfg.substeps
        self.seed = int(seed)
        if collision is not None and collision.num_envs != n:
            raise ValueError(
                f"collision.env_tile has {collision.num_envs} entries but num_envs is {n}"
            )
        self.collision = collision
        self.gait = TrotGait(cfg.gait, dev)
        f32 = dict(device=dev, dtype=torch.float32)
        self._env_ids = torch.arange(n, device=dev, dtype=torch.int64) + int(env_id_offset)
        gen = torch.Generator(device="cpu").manual_seed(self.seed)
        self._noise = torch.randn(_NOISE_ROWS, _NOISE_CHANNELS, generator=gen).to(dev)
        self._seed_key = int(mix32(torch.tensor([self.seed & _M32])).item())
        k = cfg.substeps
        rho_ou = math.exp(-cfg.dt / cfg.twist_noise_tau)
        self._ou_mat, self._ou_pow = _lowpass_matrix(rho_ou, k, dev)
        ou_in = math.sqrt(1 - rho_ou**2)
        self._ou_sigma = torch.tensor(
            [cfg.twist_noise_lin * ou_in, cfg.twist_noise_lin * ou_in, cfg.twist_noise_yaw * ou_in],
            **f32,
        )
        rho_tilt = math.exp(-cfg.dt / cfg.tilt_tau)
        self._tilt_mat, self._tilt_pow = _lowpass_matrix(rho_tilt, k, dev)
        self._tilt_in = 1 - rho_tilt
        self._steps_k = torch.arange(1, k + 1, **f32)
        self._footprint_b = self._footprint(dev)
        self._footprint_radius = float(torch.linalg.vector_norm(self._footprint_b, dim=-1).max())
        self._default_q = kinematics.default_joint_pos(dev)
        self._stand_h = self.gait.stand_height
        # constants of reset and of the collision path, made on the device once (a host to
        # device copy in the step would be a stream sync on a GPU)
        self._cand = _candidates(dev)
        self._bias_scale = torch.tensor([cfg.bias_lin, cfg.bias_lin, cfg.bias_yaw], **f32)
        self._gravity_down = torch.tensor([0.0, 0.0, -1.0], **f32)
        # --- state
        self.xy = torch.zeros(n, 2, **f32)
        self.yaw = torch.zeros(n, **f32)
        self.v_lag = torch.zeros(n, 3, **f32)
        self.ou = torch.zeros(n, 3, **f32)
        self.tilt = torch.zeros(n, 2, **f32)
        self.roll_pitch = torch.zeros(n, 2, **f32)
        self.height = torch.full((n,), self._stand_h, **f32)
        self.gait_state = self.gait.initial_state(torch.zeros(n, 3, **f32))
        self.q = self._default_q.expand(n, 12).clone()
        self.dq = torch.zeros(n, 12, **f32)
        self.tau = torch.zeros(n, 12, **f32)
        self.q_target = self._default_q.expand(n, 12).clone()
        self.step_count = torch.zeros(n, dtype=torch.int64, device=dev)
        self.episode = torch.full((n,), -1, dtype=torch.int64, device=dev)
        self.last_frame = torch.zeros(n, PROPRIO_DIM, **f32)
        self.contacts = torch.ones(n, 4, dtype=torch.bool, device=dev)
        self.last_plan: GaitPlan | None = None
        """The gait plan of the last step (per-sub-step feet and contacts), for plots."""
        # --- per-episode randomization
        self.lag_a = torch.ones(n, 1, **f32)
        self.acc_lim = torch.ones(n, 3, **f32)
        self.gain = torch.ones(n, 3, **f32)
        self.bias = torch.zeros(n, 3, **f32)
        self.gyro_bias = torch.zeros(n, 3, **f32)
        self.noise_off = torch.zeros(n, dtype=torch.int64, device=dev)
        self.noise_stride = torch.ones(n, dtype=torch.int64, device=dev)
        self.bob_amp = torch.full((n, 1), cfg.height_amplitude, **f32)
        self.bob_phase = torch.zeros(n, 1, **f32)
        self.reset(torch.arange(n, device=dev), torch.zeros(n, 3, **f32))

    # ------------------------------------------------------------------------------------------
    def _footprint(self, dev: torch.device) -> torch.Tensor:
        """``(P, 2)`` body-frame sample points on the outline of the footprint rectangle [m]."""
        c = self.cfg
        x0, x1 = c.footprint_x
        w = c.footprint_half_width
        nx = max(2, math.ceil((x1 - x0) / c.footprint_spacing) + 1)
        ny = max(2, math.ceil(2 * w / c.footprint_spacing) + 1)
        xs = torch.linspace(x0, x1, nx)
        ys = torch.linspace(-w, w, ny)[1:-1]
        pts = torch.cat(
            [
                torch.stack([xs, torch.full_like(xs, -w)], -1),
                torch.stack([xs, torch.full_like(xs, w)], -1),
                torch.stack([torch.full_like(ys, x0), ys], -1),
                torch.stack([torch.full_like(ys, x1), ys], -1),
            ]
        )
        return pts.to(dev)

    def _episode_key(self, ids: torch.Tensor) -> torch.Tensor:
        env = self._env_ids[ids]
        key = mix32((env * 0x27D4EB2F + self._seed_key) & _M32)
        return mix32(key ^ (self.episode[ids] * 0x165667B1 & _M32))

    def reset(
        self,
        env_ids: torch.Tensor,
        pose_w: torch.Tensor,
        episode_keys: torch.Tensor | None = None,
    ) -> None:
        """Place envs standing still at ``pose_w (M, 3) = [x, y, yaw]`` (world; m, rad).

        Draws the per-episode randomization (lag, acceleration limits, gains, biases, gait
        phase, height bob, noise stream) of those envs: from ``episode_keys (M,)`` (int64 in [0, 2^32))
        when given (a pure function of the key: the same for any env slot), else from
        ``(seed, global env id, the env's episode count)``.
        """
        ids = torch.as_tensor(env_ids, device=self.device).to(torch.long).reshape(-1)
        pose = torch.as_tensor(pose_w, device=self.device, dtype=torch.float32).reshape(-1, 3)
        if pose.shape[0] != ids.shape[0]:
            raise ValueError(f"pose_w must be ({ids.shape[0]}, 3), got {tuple(pose_w.shape)}")
        if ids.numel() == 0:
            return
        if bool(((ids < 0) | (ids >= self.num_envs)).any()):  # one host sync
            raise ValueError(f"env_ids must be in [0, {self.num_envs - 1}]")
        c = self.cfg
        m = ids.shape[0]
        self.episode[ids] += 1
        if episode_keys is None:
            key = self._episode_key(ids)
        else:
            key = backend_keys(episode_keys, m, self._seed_key, self.device)
        u = _hash_uniform(key, _NUM_UNIFORMS)

        def between(r: tuple[float, float], x: torch.Tensor) -> torch.Tensor:
            return r[0] + (r[1] - r[0]) * x

        tau = between(c.lag_tau, u[:, _U_TAU])
        self.lag_a[ids] = torch.exp(-c.dt / tau)[:, None]
        lin = between(c.lin_acc_max, u[:, _U_LIN])
        self.acc_lim[ids] = torch.stack([lin, lin, between(c.yaw_acc_max, u[:, _U_YAW])], -1)
        self.gain[ids] = 1 + c.gain_error * (2 * u[:, _U_GAIN] - 1)
        self.bias[ids] = self._bias_scale * (2 * u[:, _U_BIAS] - 1)
        self.gyro_bias[ids] = c.gyro_bias * (2 * u[:, _U_GYRO] - 1)
        self.noise_off[ids] = (u[:, _U_OFF] * _NOISE_ROWS).to(torch.int64) % _NOISE_ROWS
        self.noise_stride[ids] = 2 * (u[:, _U_STRIDE] * (_NOISE_ROWS // 2)).to(torch.int64) + 1
        bob = c.height_amplitude * between(c.height_amplitude_scale, u[:, _U_BOB_AMP])
        self.bob_amp[ids] = bob[:, None]
        self.bob_phase[ids] = (c.height_phase_jitter * (2 * u[:, _U_BOB_PHASE] - 1))[:, None]
        zeros3 = torch.zeros(m, 3, device=self.device)
        self.xy[ids] = pose[:, :2]
        self.yaw[ids] = _wrap(pose[:, 2])
        self.v_lag[ids] = zeros3
        self.ou[ids] = zeros3
        self.tilt[ids] = 0.0
        self.roll_pitch[ids] = 0.0
        self.height[ids] = self._stand_h
        self.gait_state.assign(ids, self.gait.initial_state(pose, phase=u[:, _U_PHASE]))
        q = self._default_q.expand(m, 12)
        contacts = torch.ones(m, 4, dtype=torch.bool, device=self.device)
        tau_j = self._stance_torques(
            q,
            torch.eye(3, device=self.device).expand(m, 3, 3),
            torch.zeros(m, 3, device=self.device),
            contacts,
        )
        self.q[ids] = q
        self.dq[ids] = 0.0
        self.tau[ids] = tau_j
        self.q_target[ids] = q + tau_j / c.kp
        self.contacts[ids] = contacts
        self.step_count[ids] = 0
        frame = torch.zeros(m, PROPRIO_DIM, device=self.device)
        rest_rate = self.gyro_bias[ids] + self._rest_error(u[:, _U_REST])  # calibrated at rest
        frame[:, PROPRIO_SLICES["ang_vel_b"]] = rest_rate
        frame[:, PROPRIO_SLICES["gravity_b"]] = self._gravity_down
        frame[:, PROPRIO_SLICES["q"]] = q
        frame[:, PROPRIO_SLICES["q_target_prev"]] = self.q_target[ids]
        self.last_frame[ids] = frame

    def _rest_error(self, u: torch.Tensor) -> torch.Tensor:
        """``(M, 3)`` error of the reset frame's gyro rate, the mean of ``gyro_rest_s`` of white
        gyro noise at standstill, from uniforms ``u (M, 3)`` (normals by the inverse CDF)."""
        c = self.cfg
        if c.gyro_rest_s <= 0 or c.gyro_noise <= 0:
            return torch.zeros_like(u)
        z = math.sqrt(2.0) * torch.erfinv((2 * u - 1).clamp(-1 + 1e-6, 1 - 1e-6))
        return c.gyro_noise * math.sqrt(c.dt / max(c.gyro_rest_s, c.dt)) * z

    def observe(self, t_ep: torch.Tensor) -> torch.Tensor:
        """``(N, 46)`` proprio frame of the current state with episode time ``t_ep (N,)`` [s]."""
        frame = self.last_frame.clone()
        frame[:, 0] = torch.as_tensor(t_ep, device=self.device, dtype=torch.float32)
        return frame

    @property
    def base_pos_w(self) -> torch.Tensor:
        """``(N, 3)`` current base position in the world [m]."""
        return torch.cat([self.xy, self.height[:, None]], dim=-1)

    # ------------------------------------------------------------------------------------------
    def _noise_rows(self, k: int) -> torch.Tensor:
        """``(N, K, C)`` standard-normal noise for the next ``K`` sub-steps of every env."""
        t = self.step_count[:, None] * self.substeps + torch.arange(k, device=self.device)
        rows = (self.noise_off[:, None] + self.noise_stride[:, None] * t) % _NOISE_ROWS
        return torch.index_select(self._noise, 0, rows.reshape(-1)).view(*rows.shape, -1)

    def _lag(
        self, v0: torch.Tensor, target: torch.Tensor, a: torch.Tensor, step: torch.Tensor, k: int
    ) -> torch.Tensor:
        """Closed form of the acceleration-limited first-order lag
        ``v_j = v_{j-1} + clip((1 - a) (target - v_{j-1}), -step, step)`` for ``j = 1..k``.

        Args: ``v0, target, step (M, 3)``, ``a (M, 1)``. Returns ``(M, k, 3)``. While
        ``(1 - a) |e| > step`` the error shrinks linearly by ``step``, then geometrically by ``a``.
        """
        e0 = target - v0
        thresh = step / (1 - a)  # |error| above which the limit is active
        mag, sgn = e0.abs(), torch.sign(e0)
        n_lim = torch.ceil(torch.clamp((mag - thresh) / step, min=0.0))[:, None]
        j = self._steps_k[None, :k, None]  # (1, k, 1)
        limited = mag[:, None] - j * step[:, None]
        knee = mag[:, None] - n_lim * step[:, None]
        # a^e as exp(e log a): torch.pow on a CPU takes another routine for the elements
        # past the last full SIMD vector (an env's result would depend on N)
        decayed = knee * torch.exp(torch.log(a[:, None]) * torch.clamp(j - n_lim, min=0.0))
        err = sgn[:, None] * torch.where(j <= n_lim, limited, decayed)
        return target[:, None] - err

    def _stance_torques(
        self,
        q: torch.Tensor,
        rot: torch.Tensor,
        acc_w: torch.Tensor,
        contacts: torch.Tensor,
    ) -> torch.Tensor:
        """Joint torques holding the stance load: ``-J^T f`` per stance leg.

        Args:
            q: ``(..., 12)`` joint angles [rad]; rot: ``(..., 3, 3)`` body -> world;
            acc_w: ``(..., 3)`` base acceleration in the world [m/s^2];
            contacts: ``(..., 4)`` bool.
        Returns: ``(..., 12)`` [N m].
        """
        force_w = lite3.TOTAL_MASS * acc_w
        force_w[..., 2] += lite3.TOTAL_MASS * lite3.GRAVITY
        n_c = contacts.sum(-1, keepdim=True).clamp(min=1).to(q.dtype)
        force_b = _rt_apply(rot, force_w)  # R^T F, (..., 3)
        share = contacts.to(q.dtype) / n_c  # (..., 4)
        jac = kinematics.foot_jacobian_b(q)  # (..., 4, 3, 3)
        # tau_j = -sum_i J_ij f_i with f = share * force_b per stance foot
        f = force_b[..., None, :, None]  # (..., 1, 3, 1)
        tau = -(jac * f).sum(-2) * share[..., None]  # (..., 4, 3)
        return tau.reshape(*q.shape)

    def _hit_envs(self, xy: torch.Tensor, yaw: torch.Tensor, vel_w: torch.Tensor) -> torch.Tensor:
        """``(H,)`` long envs whose footprint, on the free motion ``xy (N, K, 2)``, ``yaw
        (N, K)``, is in an obstacle at the end of some 50 Hz block. Broad phase: only envs
        nearer an obstacle than the footprint radius plus their travel ``|vel_w (N, K, 2)| dt``
        (plus two cells) can hit.

        On a CPU only those envs are tested (two host syncs: which are near, which hit); on a
        GPU every env's footprint is tested and masked by the broad phase (one sync, the
        same envs)."""
        c, kk = self.cfg, self.substeps
        travel = torch.linalg.vector_norm(vel_w, dim=-1).sum(1) * self.dt
        margin = self._footprint_radius + travel + 2 * self.collision.resolution
        near = self.collision.clearance(self.xy[:, None])[:, 0] < margin
        ends = slice(c.control_decimation - 1, kk, c.control_decimation)
        if self.device.type != "cpu":
            hit = self._footprint_hits(xy[:, ends], yaw[:, ends], None)
            return torch.nonzero(near & hit)[:, 0]
        risky = torch.nonzero(near)[:, 0]
        if not risky.numel():
            return risky
        hit = self._footprint_hits(xy[risky, ends], yaw[risky, ends], risky)
        return risky[hit]

    def _footprint_hits(
        self, xy: torch.Tensor, yaw: torch.Tensor, env_ids: torch.Tensor | None
    ) -> torch.Tensor:
        """``(M,)`` bool: the footprint at any of the poses ``xy (M, B, 2)``, ``yaw (M, B)``
        of envs ``env_ids`` (None: all) is in an obstacle."""
        cr, sr = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
        pts = self._footprint_b
        px = xy[..., None, 0] + cr * pts[:, 0] - sr * pts[:, 1]
        py = xy[..., None, 1] + sr * pts[:, 0] + cr * pts[:, 1]
        return self.collision.occupied(torch.stack([px, py], -1), env_ids).flatten(1).any(1)

    def _collide(
        self,
        ids: torch.Tensor,
        target: torch.Tensor,
        ou_traj: torch.Tensor,
        moving: torch.Tensor,
    ) -> tuple[torch.Tensor, ...]:
        """Re-simulate envs ``ids (M,)`` block by block (one block = one 50 Hz control period)
        with blocking and sliding.

        Each block's motion is proposed by the free model; if the footprint at the block's end
        pose is in an obstacle, the first free candidate among {full move, slide along the larger
        axis, slide along the other axis} x {with, without the rotation}, else standing still,
        is taken. The dropped world components are removed from the actual twist of the block
        and from the controller's velocity state at its end; their speed is the impact speed.

        Returns ``(v_lag (M,K,3), twist (M,K,3), xy (M,K,2), yaw (M,K), collided (M,),
        fell (M,))``.
        """
        dt, dec = self.dt, self.cfg.control_decimation
        v, xy, yaw = self.v_lag[ids], self.xy[ids], self.yaw[ids]
        a, step = self.lag_a[ids], self.acc_lim[ids] * dt
        tgt = target[ids]
        ou = ou_traj[ids] * moving[ids, None, None]
        tiles = self.collision.env_tile[ids]
        cand = self._cand
        out_v, out_tw, out_xy, out_yaw = [], [], [], []
        collided = torch.zeros(ids.shape[0], dtype=torch.bool, device=self.device)
        fell = torch.zeros(ids.shape[0], dtype=torch.bool, device=self.device)
        for b in range(self.substeps // dec):
            ou_blk = ou[:, b * dec : (b + 1) * dec]
            v_blk, tw, yaw_prev, vel_w, dxy, dyaw = self._propose_block(
                v, tgt, a, step, ou_blk, yaw
            )
            keep, choice, hit = self._choose_block(cand, xy, yaw, dxy, dyaw, tiles)
            moved = torch.cat([dxy, dyaw[:, None]], -1) != 0
            blocked = (1 - keep) * moved
            collided |= (choice != 0) | hit[:, 1, 3]
            vel_end = vel_w[:, -1] / dt  # world planar velocity at the block's end
            impact = torch.linalg.vector_norm(vel_end * blocked[:, :2], dim=-1)
            fell |= impact > self.cfg.fall_impact_speed
            v_blk, tw, xy_blk, yaw_blk = self._execute_block(
                v_blk, tw, vel_w, yaw_prev, xy, yaw, keep
            )
            v = v_blk[:, -1]
            xy, yaw = xy_blk[:, -1], yaw_blk[:, -1]
            out_v.append(v_blk)
            out_tw.append(tw)
            out_xy.append(xy_blk)
            out_yaw.append(yaw_blk)
        cat = [torch.cat(out, 1) for out in (out_v, out_tw, out_xy, out_yaw)]
        return (*cat, collided, fell)

    def _propose_block(
        self,
        v: torch.Tensor,
        tgt: torch.Tensor,
        a: torch.Tensor,
        step: torch.Tensor,
        ou_blk: torch.Tensor,
        yaw: torch.Tensor,
    ) -> tuple[torch.Tensor, ...]:
        """The free model's motion over one block from controller state ``v (M, 3)`` and yaw
        ``(M,)``: ``(v_blk (M, D, 3), twist (M, D, 3), yaw_prev (M, D), vel_w (M, D, 2)
        displacement per sub-step, dxy (M, 2), dyaw (M,))``."""
        dt = self.dt
        v_blk = self._lag(v, tgt, a, step, self.cfg.control_decimation)  # (M, D, 3)
        tw = v_blk + ou_blk
        yaw_blk = yaw[:, None] + torch.cumsum(tw[..., 2] * dt, dim=1)
        yaw_prev = torch.cat([yaw[:, None], yaw_blk[:, :-1]], dim=1)
        vel_w = _vel_w_of(tw, yaw_prev) * dt  # (M, D, 2) displacement per sub-step
        dxy, dyaw = vel_w.sum(1), yaw_blk[:, -1] - yaw  # (M, 2), (M,)
        return v_blk, tw, yaw_prev, vel_w, dxy, dyaw

    def _choose_block(
        self,
        cand: _Candidates,
        xy: torch.Tensor,
        yaw: torch.Tensor,
        dxy: torch.Tensor,
        dyaw: torch.Tensor,
        tiles: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The first free candidate move of a block from ``xy (M, 2)``, ``yaw (M,)`` with the
        proposed ``dxy (M, 2)``, ``dyaw (M,)``: ``(keep (M, 3)`` 1 = kept / 0 = blocked per
        ``[x, y, yaw]``, ``choice (M,)`` index into the candidates, ``hit (M, 2, 4)`` bool per
        rotation x translation``)``."""
        x_first = dxy[:, 0].abs() >= dxy[:, 1].abs()
        kx = torch.where(x_first[:, None], cand.trans_x, cand.trans_x_swap)  # (M, 4)
        ky = torch.where(x_first[:, None], cand.trans_y, cand.trans_y_swap)
        # footprint at the end pose of the 4 translations x 2 rotations
        pts = self._footprint_b  # (P, 2)
        yaws = torch.stack([yaw + dyaw, yaw], -1)  # (M, 2)
        cy, sy = torch.cos(yaws)[..., None], torch.sin(yaws)[..., None]
        rot_pts = torch.stack(
            [cy * pts[:, 0] - sy * pts[:, 1], sy * pts[:, 0] + cy * pts[:, 1]], -1
        )
        ends = xy[:, None] + torch.stack([kx * dxy[:, :1], ky * dxy[:, 1:]], -1)  # (M, 4, 2)
        world = ends[:, None, :, None] + rot_pts[:, :, None]  # (M, 2, 4, P, 2)
        hit = self.collision.occupied_in_tiles(world, tiles).any(-1)  # (M, 2, 4)
        free = ~hit[:, cand.rot, cand.trans]  # (M, 8) in order of preference
        free[:, -1] = True  # standing still is always possible
        choice = torch.argmax(free.to(torch.int8), dim=1)
        rows = torch.arange(xy.shape[0], device=xy.device)
        t = cand.trans[choice]
        keep = torch.stack([kx[rows, t], ky[rows, t], cand.rot_keep[choice]], -1)
        return keep, choice, hit

    def _execute_block(
        self,
        v_blk: torch.Tensor,
        tw: torch.Tensor,
        vel_w: torch.Tensor,
        yaw_prev: torch.Tensor,
        xy: torch.Tensor,
        yaw: torch.Tensor,
        keep: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The executed block, the blocked world components (``keep (M, 3)`` 0) removed from
        the twist and from the controller state at its end: ``(v_blk, twist, xy, yaw)`` over
        the block's sub-steps."""
        dt = self.dt
        vel_w = vel_w * keep[:, None, :2]
        yaw_blk = yaw[:, None] + torch.cumsum(tw[..., 2] * keep[:, None, 2] * dt, dim=1)
        xy_blk = xy[:, None] + torch.cumsum(vel_w, dim=1)
        tw_h = _heading_of(vel_w / dt, yaw_prev)
        tw = torch.cat([tw_h, (tw[..., 2] * keep[:, None, 2])[..., None]], -1)
        # controller state at the block's end loses the blocked components too
        v_end = v_blk[:, -1]
        v_w = _vel_w_of(v_end, yaw_blk[:, -1]) * keep[:, :2]
        v = torch.cat([_heading_of(v_w, yaw_blk[:, -1]), v_end[:, 2:] * keep[:, 2:]], -1)
        v_blk = torch.cat([v_blk[:, :-1], v[:, None]], dim=1)
        return v_blk, tw, xy_blk, yaw_blk

    # ------------------------------------------------------------------ step
    def step(self, cmd: torch.Tensor, t_ep: torch.Tensor) -> LocomotionStep:
        """Advance one policy step (``substeps`` x ``dt``) under the executed command.

        Args:
            cmd: ``(N, 3)`` filtered command ``[vx, vy, wz]`` in the body (heading) frame
                (m/s, m/s, rad/s).
            t_ep: ``(N,)`` episode time at the start of the step [s]; frame ``j`` carries
                ``t_ep + (j + 1) * dt``.
        Returns:
            :class:`LocomotionStep` (frames ``(N, 20, 46)``; everything else at the end of the
            step).
        """
        cmd, t_ep = self._step_inputs(cmd, t_ep)
        noise = self._noise_rows(self.substeps)  # (N, K, C)
        m = self._base_motion(cmd, noise)  # 1.-3.
        acc, tilt = self._tilt(m.v_lag)  # 4.
        new_gait, plan = self.gait.plan(self.gait_state, m.xy, m.yaw, m.twist, cmd, self.dt)
        roll, pitch, height = self._attitude(plan, tilt)
        rot = _rot_zyx(m.yaw, pitch, roll)  # (N, K, 3, 3)
        base_pos = torch.cat([m.xy, height[..., None]], dim=-1)
        omega_b = self._angular_velocity(roll, pitch, m.twist)
        q = self.gait.joint_targets(plan.foot_w, base_pos, rot)  # 5. (N, K, 12)
        q_prev = torch.cat([self.q[:, None], q[:, :-1]], dim=1)
        dq = (q - q_prev) / self.dt
        tau, dq_t, ddq_t = self._tick_torques(q, dq, acc, m.yaw, rot, plan.contacts)
        q_tgt = self._joint_targets(q, dq_t, tau)
        frames = self._frames(t_ep, cmd, noise, omega_b, rot, q, dq, q_tgt)  # 6.
        lin_vel_b = self._end_velocity(rot[:, -1], height, m)
        self._commit(m, tilt, roll, pitch, height, new_gait, plan, q, dq, tau, q_tgt, frames)
        return LocomotionStep(
            frames=frames,
            base_pos_w=base_pos[:, -1].contiguous(),
            base_rot_w=rot[:, -1].contiguous(),
            yaw=self.yaw,
            lin_vel_b=lin_vel_b,
            ang_vel_b=omega_b[:, -1].contiguous(),
            contacts=self.contacts,
            torques=self.tau,
            joint_acc=ddq_t[:, -1].contiguous(),
            collided=m.collided,
            fell=m.fell,
        )

    def _step_inputs(
        self, cmd: torch.Tensor, t_ep: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``cmd (N, 3)`` and ``t_ep (N,)`` as float32 on the device (shapes checked)."""
        n, dev = self.num_envs, self.device
        cmd = torch.as_tensor(cmd, device=dev, dtype=torch.float32)
        t_ep = torch.as_tensor(t_ep, device=dev, dtype=torch.float32).reshape(-1)
        if cmd.shape != (n, 3) or t_ep.shape != (n,):
            raise ValueError(
                f"step expects cmd ({n}, 3) and t_ep ({n},), got {tuple(cmd.shape)}, "
                f"{tuple(t_ep.shape)}"
            )
        return cmd, t_ep

    def _base_motion(self, cmd: torch.Tensor, noise: torch.Tensor) -> _Motion:
        """Stages 1-3: the base twist (lagged tracking of ``gain * cmd + bias`` plus OU
        noise), the pose it integrates to, and the collisions (blocking / sliding)."""
        c, dt, kk = self.cfg, self.dt, self.substeps
        # 1. base twist
        moving = (cmd.abs() > c.gait.move_cmd_threshold).any(-1).to(torch.float32)
        target = self.gain * cmd + self.bias * moving[:, None]
        drive = noise[..., _CH_TWIST] * self._ou_sigma
        ou_traj = self._ou_pow[None, :, None] * self.ou[:, None] + torch.matmul(self._ou_mat, drive)
        v_lag = self._lag(self.v_lag, target, self.lag_a, self.acc_lim * dt, kk)
        twist = v_lag + ou_traj * moving[:, None, None]
        # 2. pose (explicit Euler, the yaw of the previous sub-step)
        yaw = self.yaw[:, None] + torch.cumsum(twist[..., 2] * dt, dim=1)
        yaw_prev = torch.cat([self.yaw[:, None], yaw[:, :-1]], dim=1)
        cy, sy = torch.cos(yaw_prev), torch.sin(yaw_prev)
        vel_w = torch.stack(
            [cy * twist[..., 0] - sy * twist[..., 1], sy * twist[..., 0] + cy * twist[..., 1]], -1
        )
        xy = self.xy[:, None] + torch.cumsum(vel_w * dt, dim=1)
        # 3. collisions: the envs that would hit are re-simulated block by block
        collided = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        fell = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        if self.collision is not None:
            hit_ids = self._hit_envs(xy, yaw, vel_w)
            if hit_ids.numel():
                cv, ctw, cxy, cyaw, ccol, cfell = self._collide(hit_ids, target, ou_traj, moving)
                v_lag[hit_ids], twist[hit_ids], xy[hit_ids], yaw[hit_ids] = cv, ctw, cxy, cyaw
                collided[hit_ids] = ccol
                fell[hit_ids] = cfell
        return _Motion(v_lag, ou_traj, twist, xy, yaw, collided, fell)

    def _tilt(self, v_lag: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(acc (N, K, 3), tilt (N, K, 2))``: the heading-frame acceleration of the lagged
        twist (smooth: no tracking noise) and the low-passed roll / pitch it causes [rad]."""
        c = self.cfg
        v_lag_prev = torch.cat([self.v_lag[:, None], v_lag[:, :-1]], dim=1)
        acc = (v_lag - v_lag_prev) / self.dt
        a_fwd = acc[..., 0] - v_lag[..., 1] * v_lag[..., 2]
        a_lat = acc[..., 1] + v_lag[..., 0] * v_lag[..., 2]
        tilt_in = torch.stack([c.roll_per_acc * a_lat, -c.pitch_per_acc * a_fwd], -1)
        tilt = self._tilt_pow[None, :, None] * self.tilt[:, None] + torch.matmul(
            self._tilt_mat, tilt_in * self._tilt_in
        )
        return acc, tilt

    def _attitude(
        self, plan: GaitPlan, tilt: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(roll, pitch, height)`` (N, K) [rad, rad, m]: gait bobbing (roll at the stepping
        frequency, pitch and height at twice it) plus the tilt."""
        c = self.cfg
        act = plan.activity
        ang = 2 * math.pi * plan.phase
        roll = c.roll_amplitude * act * torch.sin(ang) + tilt[..., 0]
        pitch = c.pitch_amplitude * act * torch.sin(2 * ang) + tilt[..., 1]
        height = self._stand_h + self.bob_amp * act * torch.cos(2 * ang + self.bob_phase)
        return roll, pitch, height

    def _angular_velocity(
        self, roll: torch.Tensor, pitch: torch.Tensor, twist: torch.Tensor
    ) -> torch.Tensor:
        """``(N, K, 3)`` body angular velocity from the Euler-angle rates [rad/s]."""
        dt = self.dt
        roll_prev = torch.cat([self.roll_pitch[:, None, 0], roll[:, :-1]], dim=1)
        pitch_prev = torch.cat([self.roll_pitch[:, None, 1], pitch[:, :-1]], dim=1)
        droll, dpitch, dyaw = (roll - roll_prev) / dt, (pitch - pitch_prev) / dt, twist[..., 2]
        cr, sr, cp, sp = torch.cos(roll), torch.sin(roll), torch.cos(pitch), torch.sin(pitch)
        return torch.stack(
            [droll - dyaw * sp, dpitch * cr + dyaw * sr * cp, -dpitch * sr + dyaw * cr * cp], -1
        )

    def _tick_torques(
        self,
        q: torch.Tensor,
        dq: torch.Tensor,
        acc: torch.Tensor,
        yaw: torch.Tensor,
        rot: torch.Tensor,
        contacts: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Joint torques only where they are used: the sub-steps before each 50 Hz tick (3, 7,
        ...), whose last one (K - 1) is also the step's output. Returns ``(tau, dq_t, ddq_t)``
        ``(N, K / dec, 12)``: torques [N m] (stance load, leg inertia, friction; clipped),
        joint velocities and accelerations at the ticks."""
        c, dt = self.cfg, self.dt
        dec = c.control_decimation
        ticks = slice(dec - 1, self.substeps, dec)
        acc_t = acc[:, ticks]
        yaw_t = yaw[:, ticks]
        ca, sa = torch.cos(yaw_t), torch.sin(yaw_t)
        acc_w = torch.stack(
            [ca * acc_t[..., 0] - sa * acc_t[..., 1], sa * acc_t[..., 0] + ca * acc_t[..., 1],
             torch.zeros_like(ca)], -1,
        )  # fmt: skip
        dq_all = torch.cat([self.dq[:, None], dq], dim=1)  # sub-steps -1 .. K-1
        dq_t = dq_all[:, dec::dec]
        ddq_t = (dq_t - dq_all[:, dec - 1 : -1 : dec]) / dt  # joint accelerations at the ticks
        tau = self._stance_torques(q[:, ticks], rot[:, ticks], acc_w, contacts[:, ticks])
        tau = tau + c.leg_inertia * ddq_t + c.joint_damping * dq_t
        tau = torch.clamp(tau, -c.torque_limit, c.torque_limit)
        return tau, dq_t, ddq_t

    def _joint_targets(
        self, q: torch.Tensor, dq_t: torch.Tensor, tau: torch.Tensor
    ) -> torch.Tensor:
        """``(N, K / dec, 12)`` 50 Hz joint targets [rad] from the state just before each tick
        (sub-steps -1, 3, 7, ...): one control period of extrapolation plus the PD error
        ``tau / kp``, within the joint limits."""
        c = self.cfg
        dec = c.control_decimation
        ticks = slice(dec - 1, self.substeps, dec)
        q_ext = torch.cat([self.q[:, None], q[:, ticks][:, :-1]], dim=1)
        dq_ext = torch.cat([self.dq[:, None], dq_t[:, :-1]], dim=1)
        tau_ext = torch.cat([self.tau[:, None], tau[:, :-1]], dim=1)
        lower, upper = kinematics.joint_limits(q)
        q_tgt = q_ext + dq_ext * (dec * self.dt) + tau_ext / c.kp
        return torch.maximum(torch.minimum(q_tgt, upper), lower)

    def _frames(
        self,
        t_ep: torch.Tensor,
        cmd: torch.Tensor,
        noise: torch.Tensor,
        omega_b: torch.Tensor,
        rot: torch.Tensor,
        q: torch.Tensor,
        dq: torch.Tensor,
        q_tgt: torch.Tensor,
    ) -> torch.Tensor:
        """``(N, K, 46)`` proprio frames of the sub-steps: sensors with their noise."""
        c, kk = self.cfg, self.substeps
        grav_b = -rot[..., 2, :]  # R^T (0, 0, -1) = -(third row of R)
        frames = torch.empty(self.num_envs, kk, PROPRIO_DIM, device=self.device)
        frames[..., 0] = t_ep[:, None] + self._steps_k * self.dt
        frames[..., PROPRIO_SLICES["a_prev"]] = cmd[:, None]
        frames[..., PROPRIO_SLICES["ang_vel_b"]] = (
            omega_b + self.gyro_bias[:, None] + c.gyro_noise * noise[..., _CH_GYRO]
        )
        frames[..., PROPRIO_SLICES["gravity_b"]] = grav_b + c.gravity_noise * noise[..., _CH_GRAV]
        frames[..., PROPRIO_SLICES["q"]] = q + c.joint_pos_noise * noise[..., _CH_Q]
        frames[..., PROPRIO_SLICES["dq"]] = dq + c.joint_vel_noise * noise[..., _CH_DQ]
        q_tgt_sub = torch.repeat_interleave(q_tgt, c.control_decimation, dim=1)  # (N, K, 12)
        frames[..., PROPRIO_SLICES["q_target_prev"]] = q_tgt_sub
        return frames

    def _end_velocity(
        self, rot_last: torch.Tensor, height: torch.Tensor, m: _Motion
    ) -> torch.Tensor:
        """``(N, 3)`` true end-of-step body velocity [m/s]: the heading-frame twist plus the
        height rate, into the body frame."""
        kk = self.substeps
        vz = (height[:, -1] - (height[:, -2] if kk > 1 else self.height)) / self.dt
        vw_last = torch.cat([_vel_w_of(m.twist[:, -1], m.yaw[:, -1]), vz[:, None]], dim=-1)
        return _rt_apply(rot_last, vw_last)

    def _commit(
        self,
        m: _Motion,
        tilt: torch.Tensor,
        roll: torch.Tensor,
        pitch: torch.Tensor,
        height: torch.Tensor,
        new_gait: object,
        plan: GaitPlan,
        q: torch.Tensor,
        dq: torch.Tensor,
        tau: torch.Tensor,
        q_tgt: torch.Tensor,
        frames: torch.Tensor,
    ) -> None:
        """The state at the end of the step (last sub-step of every trajectory)."""
        self.xy = m.xy[:, -1].contiguous()
        self.yaw = _wrap(m.yaw[:, -1])
        self.v_lag = m.v_lag[:, -1].contiguous()
        self.ou = m.ou_traj[:, -1].contiguous()
        self.tilt = tilt[:, -1].contiguous()
        self.roll_pitch = torch.stack([roll[:, -1], pitch[:, -1]], -1)
        self.height = height[:, -1].contiguous()
        self.gait_state = new_gait
        self.q = q[:, -1].contiguous()
        self.dq = dq[:, -1].contiguous()
        self.tau = tau[:, -1].contiguous()
        self.q_target = q_tgt[:, -1].contiguous()
        self.contacts = plan.contacts[:, -1].contiguous()
        self.step_count += 1
        self.last_frame = frames[:, -1].clone()
        self.last_plan = plan


class _Motion(NamedTuple):
    """The base's planar motion over the K sub-steps of one step (after collisions)."""

    v_lag: torch.Tensor
    """(N, K, 3) the lagged (controller) twist, heading frame [m/s, m/s, rad/s]."""
    ou_traj: torch.Tensor
    """(N, K, 3) the tracking-noise (OU) state."""
    twist: torch.Tensor
    """(N, K, 3) the actual twist, heading frame."""
    xy: torch.Tensor
    """(N, K, 2) world position [m]."""
    yaw: torch.Tensor
    """(N, K) yaw (unwrapped) [rad]."""
    collided: torch.Tensor
    """(N,) bool: touched an obstacle in some block."""
    fell: torch.Tensor
    """(N,) bool: an impact faster than ``fall_impact_speed``."""


class _Candidates(NamedTuple):
    """The collision candidates of :data:`_CAND_TRANS` x :data:`_CAND_ROT` as tensors."""

    trans_x: torch.Tensor
    """(4,) x kept by the translations full, x-only, y-only, none."""
    trans_y: torch.Tensor
    """(4,) y kept by the same."""
    trans_x_swap: torch.Tensor
    """(4,) ``trans_x`` with the two slides swapped (``[0, 2, 1, 3]``: y is the larger axis)."""
    trans_y_swap: torch.Tensor
    """(4,) ``trans_y`` with the two slides swapped."""
    trans: torch.Tensor
    """(8,) long translation of each candidate."""
    rot: torch.Tensor
    """(8,) long: 0 = with the rotation, 1 = without."""
    rot_keep: torch.Tensor
    """(8,) float: 1 where the candidate keeps the rotation."""


def _candidates(dev: torch.device) -> _Candidates:
    t_idx = {"full": 0, "slide1": 1, "slide2": 2, "none": 3}
    trans_x, trans_y = [1.0, 1.0, 0.0, 0.0], [1.0, 0.0, 1.0, 0.0]  # full, x-only, y-only, none
    swap = [0, 2, 1, 3]
    return _Candidates(
        trans_x=torch.tensor(trans_x, device=dev),
        trans_y=torch.tensor(trans_y, device=dev),
        trans_x_swap=torch.tensor([trans_x[i] for i in swap], device=dev),
        trans_y_swap=torch.tensor([trans_y[i] for i in swap], device=dev),
        trans=torch.tensor([t_idx[t] for t in _CAND_TRANS], device=dev),
        rot=torch.tensor([0 if r else 1 for r in _CAND_ROT], device=dev),
        rot_keep=torch.tensor(_CAND_ROT, device=dev, dtype=torch.float32),
    )


def _wrap(a: torch.Tensor) -> torch.Tensor:
    """Angles ``a`` wrapped to [-pi, pi] [rad] (the same value for any batch size)."""
    return kinematics.invariant_atan2(torch.sin(a), torch.cos(a))


def _vel_w_of(twist: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """World planar velocity ``(..., 2)`` of a heading-frame twist ``(..., 3)`` at ``yaw (...)``."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    return torch.stack(
        [c * twist[..., 0] - s * twist[..., 1], s * twist[..., 0] + c * twist[..., 1]], -1
    )


def _rt_apply(rot: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R^T v`` for ``rot (..., 3, 3)``, ``v (..., 3)`` (explicit: no tiny batched matmuls)."""
    return (
        rot[..., 0, :] * v[..., 0:1] + rot[..., 1, :] * v[..., 1:2] + rot[..., 2, :] * v[..., 2:3]
    )


def _heading_of(vel_w: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Heading-frame planar velocity ``(..., 2)`` of world ``vel_w (..., 2)`` at ``yaw (...)``."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    return torch.stack(
        [c * vel_w[..., 0] + s * vel_w[..., 1], -s * vel_w[..., 0] + c * vel_w[..., 1]], -1
    )


def _rot_zyx(yaw: torch.Tensor, pitch: torch.Tensor, roll: torch.Tensor) -> torch.Tensor:
    """Body -> world rotation ``Rz(yaw) Ry(pitch) Rx(roll)``, shape ``(..., 3, 3)``."""
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    cp, sp = torch.cos(pitch), torch.sin(pitch)
    cr, sr = torch.cos(roll), torch.sin(roll)
    return torch.stack(
        [
            torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            torch.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )
