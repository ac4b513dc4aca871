"""Scripted (privileged) policies for demos, tests and sanity baselines.

:class:`RouteFollower` drives every env along the geodesic route from its spawn to its goal
(``Layout.geodesic_path``), reading the true base pose: a pure-pursuit controller on a
look-ahead point, then a heading alignment at the goal. It is an oracle (it sees the map and
its own pose), not a navigation policy; ``random_actions`` is the other end of the scale.
"""

from __future__ import annotations

import numpy as np
import torch

from guide.envs.observations import wrap_angle


class RouteFollower:
    """Pure pursuit along per-env geodesic routes, batched over envs.

    Args:
        env: a ``NavEnv`` (its world layouts, tiles, spawn / goal poses and base state).
        lookahead: distance along the route of the pursued point [m].
        speed: forward speed command on straight segments [m/s].
        yaw_gain: yaw-rate command per rad of bearing error [1/s].
    """

    def __init__(
        self, env, lookahead: float = 0.6, speed: float = 0.8, yaw_gain: float = 2.0
    ) -> None:
        self.env = env
        self.lookahead = float(lookahead)
        self.speed = float(speed)
        self.yaw_gain = float(yaw_gain)
        self.routes = torch.zeros(env.num_envs, 1, 2, device=env.device)
        self.lengths = torch.ones(env.num_envs, dtype=torch.long, device=env.device)
        self.replan(torch.arange(env.num_envs, device=env.device))

    def replan(self, env_ids: torch.Tensor) -> None:
        """Recompute the routes of envs ``env_ids`` (call after they reset)."""
        env = self.env
        routes = [r for r in self.routes]  # list of (P, 2) tensors
        lengths = self.lengths.clone()
        for i in env_ids.tolist():
            lay = env.world.layouts[int(env.tile[i])]
            spawn = env.spawn_l[i, :2].cpu().numpy().astype(np.float64)
            goal = env.goal_l[i, :2].cpu().numpy().astype(np.float64)
            try:
                path = lay.geodesic_path(spawn, goal)
            except ValueError:  # unreachable (idle env): aim straight at the goal
                path = np.stack([spawn, goal])
            routes[i] = torch.as_tensor(path, dtype=torch.float32, device=env.device)
            lengths[i] = len(path)
        pmax = max(len(r) for r in routes)
        padded = torch.zeros(env.num_envs, pmax, 2, device=env.device)
        for i, r in enumerate(routes):
            padded[i, : len(r)] = r
            padded[i, len(r) :] = r[-1]
        self.routes, self.lengths = padded, lengths

    def __call__(self) -> torch.Tensor:
        """``(N, 3)`` raw twist commands for the current base states, within each env's
        ``a_max``. Call :meth:`replan` for the envs that were reset."""
        env = self.env
        xy = env.world.to_tile(env.tile, env.base_pos_w[:, :2])
        yaw = env.base_yaw
        d = torch.linalg.vector_norm(self.routes - xy[:, None], dim=-1)  # (N, P)
        nearest = d.argmin(dim=1)
        steps = int(round(self.lookahead / env.world.resolution))
        target_idx = torch.minimum(nearest + steps, self.lengths - 1)
        target = self.routes[torch.arange(env.num_envs, device=env.device), target_idx]
        delta = target - xy
        bearing = wrap_angle(torch.atan2(delta[:, 1], delta[:, 0]) - yaw)
        to_goal = torch.linalg.vector_norm(env.goal_l[:, :2] - xy, dim=-1)
        align = torch.clamp(torch.cos(bearing), min=0.0) ** 2
        vx = self.speed * align * torch.clamp(to_goal / 0.5, max=1.0)
        wz = self.yaw_gain * bearing
        # at the goal: hold position and turn to the goal heading
        at_goal = to_goal < 0.15
        c, s = torch.cos(yaw), torch.sin(yaw)
        g = env.goal_l[:, :2] - xy
        gx, gy = c * g[:, 0] + s * g[:, 1], -s * g[:, 0] + c * g[:, 1]
        heading_err = wrap_angle(env.goal_l[:, 2] - yaw)
        # after touching a wall: back off while turning towards the route
        vx = torch.where(env.last_collided, torch.full_like(vx, -0.3), vx)
        vx = torch.where(at_goal, 1.5 * gx, vx)
        vy = torch.where(at_goal, 1.5 * gy, torch.zeros_like(vx))
        wz = torch.where(at_goal, 1.5 * heading_err, wz)
        action = torch.stack([vx, vy, wz], dim=-1)
        return torch.maximum(torch.minimum(action, env.a_max), -env.a_max)  # no overspeed


def random_actions(n: int, generator: torch.Generator, scale: float = 1.0) -> torch.Tensor:
    """``(n, 3)`` Gaussian raw twists with standard deviation ``scale`` (m/s, rad/s)."""
    return scale * torch.randn(n, 3, generator=generator)
