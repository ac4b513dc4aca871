"""Privileged, state-based teachers: what to command from *any* state (DAgger labels).

:class:`FieldTeacher` reads the env's geodesic distance field to the goal (the one the progress
reward already uses, ``NavEnv.goals``) and a clearance map of the true layout. Every step, for
every env at once, it casts ``angles x radii`` sample points around the base, keeps each ray up
to its first point closer to an obstacle than the clearance it asks for, and steers by pure
pursuit toward the visible point with the smallest geodesic distance to the goal: a local,
string-pulled shortest path recomputed from wherever the robot is. Unlike
:class:`guide.envs.scripted.RouteFollower` (a route planned once, at the spawn), it gives a
sensible label in states the student reached on its own (off the route, facing a wall, in a
dead end), which is what DAgger needs. No per-env Python work: gathers over ``(N, A, R)``.

:class:`ExcitationDriver` wraps it with randomized speeds, pauses, turns in place and random
twists held for a while (wall contacts, detours), so the rollouts that train the spatial-anchor
estimator cover the motions a learned policy makes, not only the teacher's clean ones.
"""

from __future__ import annotations

import math

import torch

from guide.envs.observations import relative_pose, wrap_angle
from guide.robot.kinematics import invariant_atan2


class FieldTeacher:
    """Pure pursuit toward the best visible point of the goal's geodesic field, batched.

    Args:
        env: a ``NavEnv`` (curriculum or fixed-episode mode); read, never modified.
        speed: cruise speed [m/s] (clipped by each env's ``a_max``).
        yaw_gain: yaw-rate command per rad of bearing error [1/s].
        lookahead: longest ray [m]; the carrot is at most this far.
        ray_step: spacing of the sample points along a ray [m].
        num_angles: rays around the base.
        clearance: clearance from obstacles a ray keeps [m] where the base has it (less where
            the base is already closer, never less than the field's footprint radius).
        final_radius: within this distance of a visible goal, the final approach starts [m].
        hold_radius: the final approach walks to the goal's position first (pursuit, as far
            away) and turns to the goal's heading only within this distance, holding the
            position; None: position and heading at once, from ``final_radius`` on (the
            explorer's approach, which needs lateral steps).
        behind: with the carrot more than this far behind the heading [rad], keep turning the
            way the env last turned (no flip-flop at +-pi); the direction is per-episode state
            (:meth:`reset`, :meth:`state_dict`).
        contact_behind: ... this far instead while the base is in contact
            (``env.last_collided``); None: ``behind`` everywhere.
        escape: ``(inner, outer)`` clearances [m]: nearer an obstacle than ``outer``, the label
            also steps away from it (down the clearance map's gradient, up to ``escape_speed``
            at ``inner``) and turns slower (a quarter of the rate at ``inner``), since a turn in
            place there swings the footprint's corners into it; None: no such rule. The
            teacher's own routes keep ``clearance`` and hardly come there; a student does.
        escape_speed: the step-away speed at ``inner`` clearance [m/s].
    """

    def __init__(
        self,
        env,
        speed: float = 1.0,
        yaw_gain: float = 2.0,
        lookahead: float = 2.0,
        ray_step: float = 0.125,
        num_angles: int = 36,
        clearance: float = 0.45,
        final_radius: float = 0.6,
        hold_radius: float | None = 0.12,
        behind: float = 2.5,
        contact_behind: float | None = None,
        escape: tuple[float, float] | None = None,
        escape_speed: float = 0.3,
    ) -> None:
        if escape is not None and not 0.0 <= escape[0] < escape[1]:
            raise ValueError(f"escape needs 0 <= inner < outer, got {escape}")
        self.env = env
        self.contact_behind = contact_behind
        self.escape = escape
        self.escape_speed = float(escape_speed)
        self.speed = float(speed)
        self.yaw_gain = float(yaw_gain)
        self.clearance = float(clearance)
        self.final_radius = float(final_radius)
        self.hold_radius = hold_radius
        self.behind = float(behind)
        self.turn = torch.zeros(env.num_envs, device=env.device)  # committed turn direction
        self.detour = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
        """``(N,)`` at the last call: the carrot lies more than 90 deg from the goal's direction
        (the route leads away from the goal: out of a dead end, round a wall)."""
        dev = env.device
        radii = torch.arange(1, int(round(lookahead / ray_step)) + 1, device=dev) * ray_step
        angles = torch.arange(num_angles, device=dev) * (2 * math.pi / num_angles)
        # (A, R, 2) offsets in the tile frame
        self._offsets = torch.stack(
            [torch.cos(angles)[:, None] * radii, torch.sin(angles)[:, None] * radii], -1
        )
        # the base and its four neighbours one grid cell away (the escape rule's gradient)
        self._probe = torch.tensor([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]],
                                   device=dev)  # fmt: skip
        self._world = None
        self._clear: torch.Tensor | None = None

    # ------------------------------------------------------------------ maps
    def _maps(self) -> torch.Tensor:
        """``(T, H, W)`` clearance [m] of every tile at the goal fields' resolution (rebuilt
        when the env rebuilt its world, e.g. after ``set_episodes``)."""
        env = self.env
        if self._world is not env.world or self._clear is None:
            res = env.goals.resolution
            import numpy as np

            maps = np.stack([lay.clearance(res) for lay in env.world.layouts])
            self._clear = torch.from_numpy(maps).to(env.device, torch.float32)
            self._world = env.world
        return self._clear

    def _lookup(self, xy: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor):
        """Geodesic distance and clearance at tile-local points ``xy (N, ..., 2)``; points
        outside the tile read inf / 0. (Flat gathers: several times faster than 3-index
        advanced indexing on CPU.)"""
        env = self.env
        clear = self._maps()
        res = env.goals.resolution
        n = clear.shape[-1]
        col = torch.floor(xy[..., 0] / res).long()
        row = torch.floor(xy[..., 1] / res).long()
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        cell = row.clamp(0, n - 1) * n + col.clamp(0, n - 1)
        shape = (-1,) + (1,) * (xy.dim() - 2)
        geo = env.goals.geo.view(-1).take(goal.view(shape) * (n * n) + cell).float()
        c = clear.view(-1).take(tile.view(shape) * (n * n) + cell)
        geo = geo.masked_fill(~inside, math.inf)
        return geo, c.masked_fill(~inside, 0.0)

    # ------------------------------------------------------------------ policy
    def carrot(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(carrot_xy (N, 2), goal_visible (N,))``: the pursuit target of every env (tile
        frame) and whether the goal itself is within the lookahead and in clear sight."""
        env = self.env
        xy = env.world.to_tile(env.tile, env.base_pos_w[:, :2])
        goal_xy = env.goal_l[:, :2]
        pts = xy[:, None, None] + self._offsets  # (N, A, R, 2)
        geo, clear = self._lookup(pts, env.tile, env.goal_id)
        _, here = self._lookup(xy[:, None], env.tile, env.goal_id)
        radius = env.goals.radius
        need = torch.clamp(here[:, 0] - 0.02, min=radius, max=self.clearance)  # (N,)
        ok = torch.isfinite(geo) & (clear >= need[:, None, None])
        ok = torch.cumprod(ok.to(torch.uint8), dim=-1).bool()  # a ray ends at its first miss
        cost = torch.where(ok, geo, torch.full_like(geo, math.inf)).flatten(1)
        best = cost.argmin(dim=1)
        found = torch.isfinite(cost.gather(1, best[:, None]))[:, 0]
        carrot = pts.flatten(1, 2)[torch.arange(env.num_envs, device=env.device), best]
        # no clear ray (the base is inside the inflated margin): step down the field instead
        geo_near = torch.where(
            torch.isfinite(geo[..., 0]), geo[..., 0], torch.full_like(geo[..., 0], 1e9)
        )
        first = pts[:, :, 0][torch.arange(env.num_envs, device=env.device), geo_near.argmin(1)]
        carrot = torch.where(found[:, None], carrot, first)
        # the goal in clear sight within the lookahead: aim at it directly
        d_goal = torch.linalg.vector_norm(goal_xy - xy, dim=-1)
        frac = torch.linspace(0.0, 1.0, 12, device=env.device)
        seg = xy[:, None] + frac[None, :, None] * (goal_xy - xy)[:, None]
        _, seg_clear = self._lookup(seg, env.tile, env.goal_id)
        sight = (seg_clear >= torch.clamp(need - 0.05, min=radius - 0.05)[:, None]).all(-1)
        visible = sight & (d_goal <= self._offsets[0, -1, 0])
        carrot = torch.where(visible[:, None], goal_xy, carrot)
        return carrot, visible

    def follow(self, executed: torch.Tensor, min_rate: float = 0.05) -> None:
        """Commit to the turn direction of the executed twists ``(N, 3)`` where they turned
        faster than ``min_rate`` [rad/s]. With a student acting, the label of a carrot more
        than ``behind`` away then turns the way the student turned, which it sees in its own
        action history, instead of a side it cannot tell (both ways round are as long)."""
        wz = executed[:, 2]
        self.turn = torch.where(wz.abs() > min_rate, torch.sign(wz), self.turn)

    def reset(self, done: torch.Tensor) -> None:
        """Forget the committed turn direction of the ``done (N,)`` envs."""
        self.turn = torch.where(done, torch.zeros_like(self.turn), self.turn)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"turn": self.turn.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.turn = state["turn"].to(self.turn)

    @torch.no_grad()
    def __call__(self) -> torch.Tensor:
        """``(N, 3)`` raw twists ``[vx, vy, wz]`` within each env's ``a_max``."""
        carrot, visible = self.carrot()
        self.detour = self._leads_away(carrot)
        behind: float | torch.Tensor = self.behind
        if self.contact_behind is not None:
            hit = self.env.last_collided
            behind = torch.where(hit, self.contact_behind, self.behind).to(carrot.dtype)
        action, self.turn = pursue(
            self.env, carrot, visible, self.speed, self.yaw_gain, self.final_radius,
            hold_radius=self.hold_radius, turn=self.turn, behind=behind,
        )  # fmt: skip
        if self.escape is not None:
            action = self._step_away(action)
        return action

    def _leads_away(self, carrot: torch.Tensor) -> torch.Tensor:
        """``(N,)``: the direction to ``carrot`` and the one to the goal are more than 90 deg
        apart (a negative dot product; the goal itself as carrot never is)."""
        env = self.env
        xy = env.world.to_tile(env.tile, env.base_pos_w[:, :2])
        return ((carrot - xy) * (env.goal_l[:, :2] - xy)).sum(-1) < 0

    def _step_away(self, action: torch.Tensor) -> torch.Tensor:
        """``action`` plus the escape rule (see ``escape``), within each env's ``a_max``."""
        env = self.env
        inner, outer = self.escape
        xy = env.world.to_tile(env.tile, env.base_pos_w[:, :2])
        h = env.goals.resolution
        _, c = self._lookup(xy[:, None] + h * self._probe, env.tile, env.goal_id)  # (N, 5)
        grad = torch.stack([c[:, 1] - c[:, 2], c[:, 3] - c[:, 4]], -1) / (2 * h)  # tile frame
        away = grad / torch.linalg.vector_norm(grad, dim=-1, keepdim=True).clamp(min=1e-6)
        deficit = ((outer - c[:, 0]) / (outer - inner)).clamp(0.0, 1.0)  # 0 clear .. 1 at inner
        away_b = relative_pose(xy + away, env.base_yaw, xy, env.base_yaw)[:, :2]
        lin = action[:, :2] + (self.escape_speed * deficit)[:, None] * away_b
        wz = action[:, 2] * (1.0 - 0.75 * deficit)
        out = torch.cat([lin, wz[:, None]], -1)
        return torch.maximum(torch.minimum(out, env.a_max), -env.a_max)


def pursue(
    env,
    carrot: torch.Tensor,
    final: torch.Tensor,
    speed: float = 1.0,
    yaw_gain: float = 2.0,
    final_radius: float = 0.6,
    hold_radius: float | None = None,
    turn: torch.Tensor | None = None,
    behind: float | torch.Tensor = 2.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pure pursuit of tile-frame points ``carrot (N, 2)`` from the env's true base pose:
    turn toward the carrot and walk when aligned. Where ``final (N,)`` (the carrot is the goal
    itself): with ``hold_radius`` None, nearer than ``final_radius`` P control on the goal
    position and heading at once; with ``hold_radius``, pursuit down to the goal position and
    P control (position held, heading turned) only nearer than ``hold_radius``.

    ``turn (N,)``: the committed turn direction (+-1, 0 for none; None: none anywhere); a
    carrot more than ``behind`` rad (a float or ``(N,)``) behind is turned to the committed
    side.

    Returns ``(action, turn)``: ``(N, 3)`` raw twists within each env's ``a_max`` and the
    direction each env turns now (the next step's ``turn``)."""
    xy = env.world.to_tile(env.tile, env.base_pos_w[:, :2])
    yaw = env.base_yaw
    delta = carrot - xy
    c, s = torch.cos(yaw), torch.sin(yaw)
    dx, dy = c * delta[:, 0] + s * delta[:, 1], -s * delta[:, 0] + c * delta[:, 1]
    dist = torch.hypot(dx, dy)
    bearing = invariant_atan2(dy, dx)  # per env, whatever N
    if turn is not None:
        flip = (bearing.abs() > behind) & (turn != 0) & (torch.sign(bearing) != turn)
        bearing = torch.where(flip, turn * bearing.abs(), bearing)
    align = torch.clamp(torch.cos(bearing), min=0.0).square().square()
    vx = speed * align * torch.clamp(dist / 0.8, max=1.0)
    vy = (0.8 * dy).clamp(-0.3, 0.3) * align
    wz = yaw_gain * bearing
    near = final & (dist < (final_radius if hold_radius is None else hold_radius))
    heading_err = wrap_angle(env.goal_l[:, 2] - yaw)
    vx = torch.where(near, (1.5 * dx).clamp(-0.4, 0.4), vx)
    vy = torch.where(near, (1.5 * dy).clamp(-0.3, 0.3), vy)
    wz = torch.where(near, 1.5 * heading_err, wz)
    action = torch.stack([vx, vy, wz], dim=-1)
    return torch.maximum(torch.minimum(action, env.a_max), -env.a_max), torch.sign(bearing)


class ExcitationDriver:
    """A randomized scripted driver for estimator data: :class:`FieldTeacher` segments mixed
    with pauses, turns in place and random twists, each held for a random time.

    Every env runs one segment at a time; when it ends, the next mode is drawn with
    ``probs`` over (teacher, pause, spin, twist) and lasts ``U(segment_s)``. Teacher segments
    scale the teacher's linear speed by ``U(speed_scale)``; twist segments hold a random
    ``[vx, vy, wz]`` (walking into walls now and then is intended: contacts and slips are part
    of what the estimator must see). All draws come from ``generator``.

    Args:
        env: a ``NavEnv``.
        generator: ``torch.Generator`` on the env's device.
        probs: mode probabilities (teacher, pause, spin, twist).
        segment_s: range of a segment's duration [s].
        speed_scale: range of the teacher's speed factor [1].
    """

    MODES = ("teacher", "pause", "spin", "twist")

    def __init__(
        self,
        env,
        generator: torch.Generator,
        probs: tuple[float, float, float, float] = (0.75, 0.1, 0.05, 0.1),
        segment_s: tuple[float, float] = (1.0, 4.0),
        speed_scale: tuple[float, float] = (0.3, 1.2),
    ) -> None:
        self.env = env
        self.teacher = FieldTeacher(env)
        self.gen = generator
        dev, n = env.device, env.num_envs
        self.probs = torch.tensor(probs, dtype=torch.float32, device=dev)
        self.steps = tuple(max(1, int(round(s / env.step_dt))) for s in segment_s)
        self.speed_scale = speed_scale
        self.mode = torch.zeros(n, dtype=torch.long, device=dev)
        self.left = torch.zeros(n, dtype=torch.long, device=dev)
        self.scale = torch.ones(n, device=dev)
        self.twist = torch.zeros(n, 3, device=dev)

    def _uniform(self, m: int, lo: float, hi: float, *shape: int) -> torch.Tensor:
        u = torch.rand((m, *shape), generator=self.gen, device=self.env.device)
        return lo + (hi - lo) * u

    def _new_segments(self, ids: torch.Tensor) -> None:
        m = ids.numel()
        dev = self.env.device
        self.mode[ids] = torch.multinomial(self.probs, m, replacement=True, generator=self.gen)
        lo, hi = self.steps
        self.left[ids] = torch.randint(lo, hi + 1, (m,), generator=self.gen, device=dev)
        self.scale[ids] = self._uniform(m, *self.speed_scale)
        lo3 = torch.tensor([-0.3, -0.3, -0.7], device=dev)
        hi3 = torch.tensor([1.0, 0.3, 0.7], device=dev)
        twist = lo3 + (hi3 - lo3) * self._uniform(m, 0.0, 1.0, 3)
        spin = torch.zeros_like(twist)
        spin[:, 2] = torch.sign(twist[:, 2]) * self._uniform(m, 0.3, 0.8)
        self.twist[ids] = torch.where((self.mode[ids] == 2)[:, None], spin, twist)

    @torch.no_grad()
    def __call__(self) -> torch.Tensor:
        """``(N, 3)`` raw twists within each env's ``a_max``."""
        ended = (self.left <= 0).nonzero().flatten()
        if ended.numel():
            self._new_segments(ended)
        self.left -= 1
        act = self.teacher()
        act = torch.cat([act[:, :2] * self.scale[:, None], act[:, 2:]], -1)
        mode = self.mode[:, None]
        act = torch.where(mode == 1, torch.zeros_like(act), act)
        act = torch.where(mode >= 2, self.twist, act)
        a_max = self.env.a_max
        return torch.maximum(torch.minimum(act, a_max), -a_max)
