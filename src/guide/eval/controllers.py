"""Controllers the benchmark runner can drive: a trained policy and two baselines.

Every controller is batched over the env's N envs and has the same two methods:

* ``reset(done (N,) bool)`` — forget the state of the envs whose episode restarted;
* ``act(obs) -> (action (N, 3), anchors | None)`` — the raw twist ``[vx, vy, wz]`` for the
  env's command filter, and the anchor predictions ``{"vel", "goal", "spawn"}`` (N, 3) each
  where the controller makes them (the policy, and the classical baseline's dead reckoning).

Baselines:

* :class:`OracleController` — privileged upper bound: the shortest path on the true,
  footprint-inflated map (8-connected Dijkstra from the goal, string-pulled by line of sight),
  followed by pure pursuit through the same command filter and locomotion model.
* :class:`ClassicalController` — a non-learned goal-initialized baseline with the policy's own
  inputs only: dead reckoning of the goal from the executed command history (``a_prev``) and the
  gyro yaw rate in the 200 Hz frames, plus depth-reactive obstacle avoidance with Bug-style wall
  following.
* :class:`ExplorerController` — mapping and planning: an occupancy map from the depth frames
  and the true pose, a cost-to-go with unknown space free, replanned as the map fills in.

:class:`DrivenEstimator` runs a policy's estimator along a baseline's trajectories.
"""

from __future__ import annotations

import math

import torch

from guide import streams
from guide.contracts import PROPRIO_SLICES
from guide.networks import odometry
from guide.robot.kinematics import invariant_atan2

POLICY_ROW_MULTIPLE = 64
""":class:`PolicyController` runs its model on a multiple of this many rows (batch
independence: a multiple of every CPU's SIMD loop width, and past the small-batch GEMM path)."""


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


class PolicyController:
    """A trained :class:`guide.networks.GuideActorCritic` with its recurrent state.

    Batch independence (an env's actions do not depend on ``num_envs``): the model runs on
    ``num_envs`` rounded up to a multiple of ``row_multiple`` rows (padded with copies of row
    0), since on a CPU matrix products of a few rows take another kernel (another summation
    order) and elementwise ops such as ``sigmoid`` or ``atan2`` another routine for the
    elements past the last full SIMD vector; with ``env`` given, a stochastic policy's action
    noise is keyed by ``(seed, episode index, step)`` of the env's fixed episodes
    (:mod:`guide.streams`), not drawn as one ``(N, 3)`` tensor.

    Args:
        model: the actor-critic (eval mode).
        num_envs: N.
        device: torch device.
        deterministic: use the mean action.
        generator: action-noise generator when not deterministic and ``env`` is None.
        env: the env in fixed-episode mode (its ``episode_index`` and ``episode_steps`` key the
            action noise), or None.
        seed: seed of the keyed action noise.
        row_multiple: the model's batch is a multiple of this (>= 1; 1: no padding).
    """

    def __init__(
        self,
        model,
        num_envs: int,
        device: torch.device | str,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        env=None,
        seed: int = 0,
        row_multiple: int = POLICY_ROW_MULTIPLE,
    ) -> None:
        if row_multiple < 1:
            raise ValueError(f"row_multiple must be >= 1, got {row_multiple}")
        self.model = model
        self.deterministic = deterministic
        self.generator = generator
        self.num_envs = int(num_envs)
        self.pad = -self.num_envs % int(row_multiple)
        self.env = env
        self.noise_key = None
        if env is not None and not deterministic:
            self.noise_key = streams.seed_key(seed)
        self.state = model.initial_state(self.num_envs + self.pad, device)

    def _padded(self, x: torch.Tensor, fill: torch.Tensor | None = None) -> torch.Tensor:
        if not self.pad:
            return x
        fill = x[:1].expand(self.pad, *x.shape[1:]) if fill is None else fill
        return torch.cat([x, fill.to(x.dtype)], dim=0)

    def reset(self, done: torch.Tensor) -> None:
        done = self._padded(done, torch.zeros(self.pad, dtype=done.dtype, device=done.device))
        self.state = self.model.reset_state(self.state, done)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor]):
        obs = {k: self._padded(v) for k, v in obs.items()}
        keyed = self.noise_key is not None
        out = self.model.act(
            obs, self.state, deterministic=self.deterministic or keyed, generator=self.generator
        )
        self.state = out.state
        n = self.num_envs
        action, anchors = out.action[:n], {k: v[:n] for k, v in out.anchors.items()}
        if keyed:
            action = action + self.model.log_std.exp() * self._action_noise()
        return action, anchors

    def _action_noise(self) -> torch.Tensor:
        """``(N, 3)`` standard normals of each env's (episode, step)."""
        env = self.env
        keys = streams.episode_keys(self.noise_key, env.episode_index, "action")
        return streams.normals(keys, 3, counter=env.episode_steps)


class OracleController:
    """Privileged upper bound: :class:`guide.envs.scripted.RouteFollower` (shortest path on the
    true, footprint-inflated map, string-pulled, followed by pure pursuit) through the same
    command filter and locomotion model. Keyword arguments go to the follower."""

    def __init__(self, env, **kwargs) -> None:
        from guide.envs.scripted import RouteFollower

        self.follower = RouteFollower(env, **kwargs)

    def reset(self, done: torch.Tensor) -> None:
        self.follower.replan(done.nonzero().flatten())

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor]):
        return self.follower(), None


class ExplorerController:
    """Mapping and planning from the policy's depth frames with the true pose:
    :class:`guide.envs.explorer.ExplorerPlanner` (occupancy from depth, cost-to-go with unknown
    space free, replanned as the map fills in). Keyword arguments go to the planner."""

    def __init__(self, env, **kwargs) -> None:
        from guide.envs.explorer import ExplorerPlanner

        self.planner = ExplorerPlanner(env, **kwargs)

    def reset(self, done: torch.Tensor) -> None:
        self.planner.reset(done)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor]):
        return self.planner(obs), None


class DrivenEstimator:
    """The estimator of a policy probed along another controller's trajectories: ``driver``
    acts, ``policy`` (a :class:`PolicyController`) only estimates the anchors (its recurrent
    state follows the driven episode). ``guide eval --drive oracle`` measures the anchors'
    MTE this way, independent of how well the policy itself navigates."""

    def __init__(self, policy: PolicyController, driver) -> None:
        self.policy, self.driver = policy, driver

    def reset(self, done: torch.Tensor) -> None:
        self.policy.reset(done)
        self.driver.reset(done)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor]):
        _, anchors = self.policy.act(obs)
        action, _ = self.driver.act(obs)
        return action, anchors


class ClassicalController:
    """Dead reckoning + depth-reactive Bug-style wall following, from the policy's inputs only.

    Dead reckoning integrates, at 200 Hz, the executed command ``a_prev`` (vx, vy) and the
    gyro's yaw rate of every proprio frame (the odometry prior's integration,
    ``guide.networks.odometry``, with the gyro's bias taken as the reset frame's rate, the
    standstill calibration the GUIDE prior has), so the goal estimate drifts as the real
    robot's tracking differs from its commands. Obstacles come from the depth rows above the
    horizon (no floor there): the nearest depth per image column. The robot turns toward the
    estimated goal and walks when that direction is open; when blocked it follows the obstacle
    on one side (the side away from the goal bearing) until it is closer to the goal than where
    it hit.

    Args:
        camera: the env's :class:`guide.config.sensors.CameraConfig`.
        num_envs, device: batch and device.
        v_max: cruise speed [m/s]; other gains are documented inline.
    """

    def __init__(
        self,
        camera,
        num_envs: int,
        device: torch.device | str,
        proprio_dt: float = 0.005,
        v_max: float = 0.7,
        stop_distance: float = 0.8,
        clear_distance: float = 1.3,
    ) -> None:
        self.cam = camera
        self.dt = proprio_dt
        self.v_max = v_max
        self.stop = stop_distance
        self.clear = clear_distance
        dev = torch.device(device)
        self.device = dev
        n = num_envs
        self.pose = torch.zeros((n, 4), device=dev)  # [x, y, yaw] in the spawn frame, gyro bias
        self.fresh = torch.ones(n, dtype=torch.bool, device=dev)
        self.follow = torch.zeros(n, dtype=torch.bool, device=dev)
        self.side = torch.ones(n, device=dev)  # +1: turn left around the obstacle
        self.hit_dist = torch.zeros(n, device=dev)
        # image geometry of the pooled 30 x 43 frame
        rows, cols = camera.out_height, camera.out_width
        pool = camera.pool
        fy = (camera.height / 2) / math.tan(math.radians(camera.vfov_deg / 2))
        fx = (camera.width / 2) / math.tan(math.radians(camera.hfov_deg / 2))
        v = (torch.arange(rows, device=dev) + 0.5) * pool + (camera.height - camera.crop_height) / 2
        u = (torch.arange(cols, device=dev) + 0.5) * pool + (camera.width - camera.crop_width) / 2
        elevation = -math.radians(camera.pitch_deg) - torch.atan((v - camera.height / 2) / fy)
        self.upper_rows = elevation > math.radians(2.0)  # rows that cannot see the floor
        if not bool(self.upper_rows.any()):
            raise ValueError("camera sees no row above the horizon; ClassicalController needs one")
        self.azimuth = torch.atan((camera.width / 2 - u) / fx)  # left positive [rad]

    def reset(self, done: torch.Tensor) -> None:
        d = done.to(torch.bool)
        self.pose[d] = 0.0
        self.fresh |= d
        self.follow &= ~d
        self.hit_dist[d] = 0.0

    def _integrate(self, prop_high: torch.Tensor) -> None:
        self.pose = odometry.integrate_step(
            self.pose, prop_high, self.fresh.float(), self.dt, gyro_bias=True
        )
        self.fresh[:] = False

    def _free_distance(self, depth: torch.Tensor) -> torch.Tensor:
        cam = self.cam
        metres = (depth + 0.5) * (cam.far - cam.near) + cam.near  # (N, 30, 43)
        return metres[:, self.upper_rows].amin(dim=1)  # (N, 43)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor]):
        self._integrate(obs["prop_high"])
        goal0 = obs["goal0"]
        x, y, yaw = self.pose[:, :3].unbind(-1)
        c, s = torch.cos(yaw), torch.sin(yaw)
        gx, gy = goal0[:, 0] - x, goal0[:, 1] - y
        g_b = torch.stack([c * gx + s * gy, -s * gx + c * gy, _wrap(goal0[:, 2] - yaw)], -1)
        dist = torch.linalg.vector_norm(g_b[:, :2], dim=-1)
        bearing = invariant_atan2(g_b[:, 1], g_b[:, 0])  # per env, whatever N

        free = self._free_distance(obs["depth"][:, -1])  # (N, C)
        az = self.azimuth
        front = free[:, az.abs() < math.radians(12)].amin(-1)
        # free distance in the goal's direction (nearest column; far if outside the view)
        col = torch.argmin((az[None] - bearing[:, None]).abs(), dim=-1)
        in_view = bearing.abs() < az.abs().max()
        toward = torch.where(
            in_view, free.gather(1, col[:, None])[:, 0], torch.full_like(dist, 5.0)
        )
        goal_open = toward > torch.minimum(dist, torch.full_like(dist, self.clear))

        # mode switches: blocked while heading to the goal -> follow; closer and open -> leave
        start = ~self.follow & (front < self.stop) & (dist > self.stop)
        self.side = torch.where(start, torch.where(bearing >= 0, 1.0, -1.0), self.side)
        self.hit_dist = torch.where(start, dist, self.hit_dist)
        self.follow |= start
        leave = self.follow & goal_open & in_view & (dist < self.hit_dist - 0.3)
        self.follow &= ~leave

        # go to goal
        wz_goal = (1.5 * bearing).clamp(-0.8, 0.8)
        vx_goal = self.v_max * torch.clamp(torch.cos(bearing), min=0.0) ** 2
        vx_goal = torch.where(front < self.stop, torch.zeros_like(vx_goal), vx_goal)
        vx_goal = vx_goal * torch.clamp(dist / 0.8, max=1.0)
        # wall following: turn away while blocked, walk while open, drift back to the wall side
        side_cols = (az * -self.side[:, None] > math.radians(15)).float()
        side_free = torch.where(side_cols > 0, free, torch.full_like(free, 5.0)).amin(-1)
        blocked = front < self.stop
        wz_follow = torch.where(
            blocked,
            0.8 * self.side,
            torch.where(side_free > self.clear, -0.4 * self.side, torch.zeros_like(dist)),
        )
        vx_follow = torch.where(blocked, torch.zeros_like(dist), torch.full_like(dist, 0.5))
        # final approach on the estimate: stop and turn to the goal yaw
        near = dist < 0.25
        vx = torch.where(near, 0.0, torch.where(self.follow, vx_follow, vx_goal))
        wz = torch.where(near, (1.5 * g_b[:, 2]).clamp(-0.8, 0.8),
                         torch.where(self.follow, wz_follow, wz_goal))  # fmt: skip
        vy = torch.where(near, (1.5 * g_b[:, 1]).clamp(-0.3, 0.3), torch.zeros_like(vx))
        vx = torch.where(near, (1.5 * g_b[:, 0]).clamp(-0.4, 0.4), vx)
        action = torch.stack([vx, vy, wz], -1)
        spawn_b = torch.stack([-(c * x + s * y), -(-s * x + c * y), _wrap(-yaw)], -1)
        vel = obs["prop_high"][:, -1, PROPRIO_SLICES["a_prev"]].clone()
        vel[:, 2] = 0.0  # the estimate of body velocity is the commanded planar twist, vz = 0
        return action, {"goal": g_b, "spawn": spawn_b, "vel": vel}
