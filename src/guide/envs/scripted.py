"""Scripted (privileged) policies for demos, tests and sanity baselines.

:class:`RouteFollower` drives every env along the shortest route from its spawn to its goal
on the true map, reading the true base pose: pure pursuit over string-pulled waypoints, then a
heading alignment at the goal. ``guide eval --baseline oracle`` runs it. It is an oracle (it sees the map and
its own pose), not a navigation policy; ``random_actions`` is the other end of the scale.
"""

from __future__ import annotations

import numpy as np
import torch

from guide.envs.observations import wrap_angle
from guide.robot.kinematics import invariant_atan2


class RouteFollower:
    """Pure pursuit along per-env shortest routes on the true map, batched over envs.

    Planning (per reset, per env): the 8-connected shortest grid path of
    ``Layout.geodesic_path`` on the free space inflated by the largest of ``plan_radii`` that
    still connects spawn and goal (shortest paths hug corners; more clearance keeps the body
    off the walls), string-pulled by line of sight with ``clearance``. Control (batched): turn
    towards the current waypoint and walk when aligned, then hold position and turn to the goal
    heading within ``final_radius``.

    Args:
        env: a ``NavEnv`` (its world layouts, tiles, spawn / goal poses and base state).
        speed: cruise speed [m/s].
        yaw_gain: yaw-rate command per rad of bearing error [1/s].
        clearance: radius of the string-pulling line-of-sight test [m].
        reach: distance at which a waypoint counts as reached [m].
        final_radius: distance to the goal below which the final approach starts [m].
        plan_radii: footprint radii tried in turn for the grid path [m].
    """

    def __init__(
        self,
        env,
        speed: float = 1.0,
        yaw_gain: float = 2.0,
        clearance: float = 0.4,
        reach: float = 0.35,
        final_radius: float = 0.6,
        plan_radii: tuple[float, ...] = (0.5, 0.4, 0.3),
    ) -> None:
        self.env = env
        self.speed = float(speed)
        self.yaw_gain = float(yaw_gain)
        self.clearance = float(clearance)
        self.reach = float(reach)
        self.final_radius = float(final_radius)
        self.plan_radii = tuple(plan_radii)
        n = env.num_envs
        self.routes = torch.zeros(n, 1, 2, device=env.device)
        self.lengths = torch.ones(n, dtype=torch.long, device=env.device)
        self.index = torch.zeros(n, dtype=torch.long, device=env.device)
        self.replan(torch.arange(n, device=env.device))

    def plan(self, i: int) -> np.ndarray:
        """Waypoints ``(P, 2)`` (tile xy [m], ending at the goal) for env ``i``."""
        env = self.env
        lay = env.world.layouts[int(env.tile[i])]
        spawn = env.spawn_l[i, :2].cpu().numpy().astype(np.float64)
        goal = env.goal_l[i, :2].cpu().numpy().astype(np.float64)
        path = None
        for radius in self.plan_radii:
            try:
                cand = lay.geodesic_path(spawn, goal, radius=radius, resolution=0.1)
            except ValueError:
                continue
            # a start / goal inside the inflation margin joins its nearest free cell, possibly
            # through a wall: accept only a path whose every segment is clear
            if bool(np.all(lay.line_of_sight(cand[:-1], cand[1:]))):
                path = cand
                break
        if path is None:  # unreachable (idle env): aim straight at the goal
            return goal[None]
        keep = [0]  # string pulling: jump to the farthest point still in sight
        while keep[-1] < len(path) - 1:
            k = keep[-1]
            sight = np.flatnonzero(lay.line_of_sight(path[k], path[k + 1 :], radius=self.clearance))
            keep.append(k + 1 + (int(sight.max()) if sight.size else 0))
        return path[keep[1:]]

    def replan(self, env_ids: torch.Tensor) -> None:
        """Recompute the routes of envs ``env_ids`` (call after they reset)."""
        ids = env_ids.tolist()
        if not ids:
            return
        plans = {i: self.plan(i) for i in ids}
        longest = max(max(len(p) for p in plans.values()), self.routes.shape[1])
        if longest > self.routes.shape[1]:
            pad = self.routes[:, -1:].expand(-1, longest - self.routes.shape[1], -1)
            self.routes = torch.cat([self.routes, pad], dim=1)
        for i, p in plans.items():
            t = torch.as_tensor(p, dtype=torch.float32, device=self.env.device)
            self.routes[i, : len(p)] = t
            self.routes[i, len(p) :] = t[-1]
            self.lengths[i] = len(p)
            self.index[i] = 0

    def __call__(self) -> torch.Tensor:
        """``(N, 3)`` raw twist commands for the current base states, within each env's
        ``a_max``. Call :meth:`replan` for the envs that were reset."""
        env = self.env
        rows = torch.arange(env.num_envs, device=env.device)
        xy = env.world.to_tile(env.tile, env.base_pos_w[:, :2])
        yaw = env.base_yaw
        last = self.lengths - 1
        for _ in range(4):  # advance past reached waypoints (at most a few per step)
            d = torch.linalg.vector_norm(self.routes[rows, self.index] - xy, dim=-1)
            self.index = torch.where(
                (d < self.reach) & (self.index < last), self.index + 1, self.index
            )
        delta = self.routes[rows, self.index] - xy
        c, s = torch.cos(yaw), torch.sin(yaw)
        dx, dy = c * delta[:, 0] + s * delta[:, 1], -s * delta[:, 0] + c * delta[:, 1]
        dist = torch.hypot(dx, dy)
        bearing = invariant_atan2(dy, dx)  # per env, whatever N
        align = torch.clamp(torch.cos(bearing), min=0.0).square().square()
        vx = self.speed * align * torch.clamp(dist / 0.8, max=1.0)
        vy = (0.8 * dy).clamp(-0.3, 0.3) * align
        wz = self.yaw_gain * bearing
        # final approach: body-frame P control on the goal position and heading
        final = (self.index == last) & (dist < self.final_radius)
        heading_err = wrap_angle(env.goal_l[:, 2] - yaw)
        vx = torch.where(final, (1.5 * dx).clamp(-0.4, 0.4), vx)
        vy = torch.where(final, (1.5 * dy).clamp(-0.3, 0.3), vy)
        wz = torch.where(final, 1.5 * heading_err, wz)
        action = torch.stack([vx, vy, wz], dim=-1)
        return torch.maximum(torch.minimum(action, env.a_max), -env.a_max)  # no overspeed


def random_actions(n: int, generator: torch.Generator, scale: float = 1.0) -> torch.Tensor:
    """``(n, 3)`` Gaussian raw twists with standard deviation ``scale`` (m/s, rad/s)."""
    return scale * torch.randn(n, 3, generator=generator)
