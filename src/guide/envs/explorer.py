"""A mapping-and-planning explorer: plans only on what the camera has seen so far.

:class:`ExplorerPlanner` is the classical answer to goal-initialized navigation with a known
pose: build an occupancy map from the depth frames, plan to the goal treating unknown space as
free, replan as the map fills in. It reads the *true* base pose (so it is privileged in
localisation, not in the map) and the policy's own depth frames; its decisions depend only on
the observation history, so a recurrent student can in principle reproduce them (a realizable
DAgger teacher) and it is the mapping baseline of ``guide eval --baseline explorer``.

Per step, batched over envs:

1. **Map**: every depth pixel of the newest frame is lifted to 3-D with the camera model and
   the true pose; points higher than ``obstacle_height`` above the floor mark their cell
   occupied; each image column marks the cells along its ray free up to its nearest obstacle
   (or its farthest floor point). Cells are ``resolution`` (0.1 m); the tile is 12 m.
2. **Plan** (every ``replan_every`` steps and after a reset): the cost-to-go to the goal on a
   ``plan_resolution`` grid (0.2 m) whose cells are blocked when they hold an occupied cell or
   touch one (footprint inflation); unknown cells are free. Computed by min-plus relaxation
   over 8 neighbours, all envs at once, until it converges.
3. **Steer**: rays of up to ``lookahead`` around the base on the fine map, each cut at its
   first point within ``clearance`` of a known obstacle; pure pursuit toward the ray point with
   the lowest cost-to-go (or the goal itself when it is in sight).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torch.nn.functional as F

from guide.envs.teachers import pursue

UNKNOWN, FREE, OCCUPIED = 0, 1, 2
"""Cell states of :attr:`ExplorerPlanner.map`."""


class ExplorerPlanner:
    """Map from depth, plan with unknown = free, pursue (see the module docstring).

    Each map cell keeps an evidence score: +``HIT`` per depth point on it, -1 per column ray
    passing through it, clamped to ``[SCORE_MIN, SCORE_MAX]``; it is occupied at ``HIT`` or
    more.

    Args:
        env: a ``NavEnv``; its camera config, true base pose and latest observations are read.
        resolution: map cell [m].
        plan_resolution: planning cell [m] (a multiple of ``resolution``).
        replan_every: policy steps between two plans.
        obstacle_height: points higher than this above the floor are obstacles [m] ...
        tilt_slope: ... plus this per metre of range (body roll / pitch) [m/m].
        clearance: clearance from known obstacles a steering ray keeps [m].
        lookahead, num_angles, ray_step: steering rays [m, count, m].
        speed, yaw_gain: pursuit gains (see :func:`guide.envs.teachers.pursue`).
        max_iterations: cap of the relaxation sweeps per plan.
    """

    HIT, SCORE_MIN, SCORE_MAX = 3, -6, 12

    def __init__(
        self,
        env,
        resolution: float = 0.1,
        plan_resolution: float = 0.2,
        replan_every: int = 5,
        obstacle_height: float = 0.15,
        tilt_slope: float = 0.08,
        clearance: float = 0.4,
        lookahead: float = 1.5,
        num_angles: int = 36,
        ray_step: float = 0.125,
        speed: float = 0.8,
        yaw_gain: float = 2.0,
        max_iterations: int = 400,
    ) -> None:
        self.env = env
        self.res = float(resolution)
        self.factor = int(round(plan_resolution / resolution))
        if self.factor < 1 or abs(self.factor * resolution - plan_resolution) > 1e-9:
            raise ValueError("plan_resolution must be a multiple of resolution")
        self.replan_every = int(replan_every)
        self.obstacle_height = float(obstacle_height)
        self.tilt_slope = float(tilt_slope)
        self.clearance = float(clearance)
        self.speed, self.yaw_gain = float(speed), float(yaw_gain)
        self.max_iterations = int(max_iterations)
        dev, n = env.device, env.num_envs
        size = env.cfg.terrain.size
        self.cells = int(round(size / self.res))
        if self.cells % self.factor:
            raise ValueError("the tile must hold a whole number of planning cells")
        self.score = torch.zeros((n, self.cells, self.cells), dtype=torch.int16, device=dev)
        self.seen = torch.zeros((n, self.cells, self.cells), dtype=torch.bool, device=dev)
        pc = self.cells // self.factor
        self.cost = torch.full((n, pc, pc), math.inf, device=dev)
        self.since_plan = torch.full((n,), self.replan_every, dtype=torch.long, device=dev)
        self._pixel_rays(env.cfg.camera)
        radii = torch.arange(1, int(round(lookahead / ray_step)) + 1, device=dev) * ray_step
        angles = torch.arange(num_angles, device=dev) * (2 * math.pi / num_angles)
        self._offsets = torch.stack(
            [torch.cos(angles)[:, None] * radii, torch.sin(angles)[:, None] * radii], -1
        )
        from guide.robot.kinematics import standing_height

        self._base_height = float(standing_height())
        self._inflate = int(math.ceil(self.clearance / self.res))
        self._blocked_fine: torch.Tensor | None = None

    # ------------------------------------------------------------------ camera
    def _pixel_rays(self, cam) -> None:
        """Body-frame direction (for unit z-depth) of every pixel of the pooled frame, and
        each column's planar azimuth."""
        dev = self.env.device
        rows, cols, pool = cam.out_height, cam.out_width, cam.pool
        v = (torch.arange(rows, device=dev) + 0.5) * pool + (cam.height - cam.crop_height) / 2
        u = (torch.arange(cols, device=dev) + 0.5) * pool + (cam.width - cam.crop_width) / 2
        yc = (cam.width / 2 - u) / cam.fx  # left
        zc = (cam.height / 2 - v) / cam.fy  # up
        p = math.radians(cam.pitch_deg)
        xc = torch.ones(rows, cols, device=dev)
        y = yc[None].expand(rows, cols)
        z = zc[:, None].expand(rows, cols)
        # rotate by the nose-down pitch about body y: x' = c x + s z, z' = -s x + c z
        self._dir = torch.stack(
            [math.cos(p) * xc + math.sin(p) * z, y, -math.sin(p) * xc + math.cos(p) * z], -1
        )  # (rows, cols, 3)
        self._cam_pos = torch.tensor(cam.pos_b, device=dev)
        self._near, self._far = float(cam.near), float(cam.far)
        self._col_azimuth = torch.atan(yc)  # (cols,)

    # ------------------------------------------------------------------ state
    def reset(self, done: torch.Tensor) -> None:
        """Forget the maps of the envs whose episode restarted."""
        d = done.to(torch.bool)
        if bool(d.any()):
            self.score[d] = 0
            self.seen[d] = False
            self.since_plan[d] = self.replan_every

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The maps and plans (for exact resume)."""
        return {"score": self.score, "seen": self.seen, "cost": self.cost,
                "since_plan": self.since_plan}  # fmt: skip

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Inverse of :meth:`state_dict`."""
        self.score, self.seen = state["score"].clone(), state["seen"].clone()
        self.cost = state["cost"].clone()
        self.since_plan = state["since_plan"].clone()
        self._blocked_fine = None

    # ------------------------------------------------------------------ mapping
    def _pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        env = self.env
        return env.world.to_tile(env.tile, env.base_pos_w[:, :2]), env.base_yaw

    def _cell_index(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ij = torch.floor(xy / self.res).long()
        inside = ((ij >= 0) & (ij < self.cells)).all(-1)
        ij = ij.clamp(0, self.cells - 1)
        return ij[..., 1] * self.cells + ij[..., 0], inside

    def integrate(self, depth: torch.Tensor) -> None:
        """Add the newest frames ``depth (N, 30, 43)`` (policy scale [-0.5, 0.5]) to the maps."""
        n = depth.shape[0]
        metres = (depth + 0.5) * (self._far - self._near) + self._near
        pts = metres[..., None] * self._dir + self._cam_pos  # (N, rows, cols, 3) body frame
        height = pts[..., 2] + self._base_height
        rng = torch.hypot(pts[..., 0], pts[..., 1])
        # the body rolls and pitches a few degrees while trotting: a far floor point can read
        # tens of centimetres high, so the height threshold grows with range
        thresh = self.obstacle_height + self.tilt_slope * rng
        hit = (height > thresh) & (metres < self._far - 0.05)
        xy, yaw = self._pose()
        c, s = torch.cos(yaw)[:, None, None], torch.sin(yaw)[:, None, None]
        wx = xy[:, 0, None, None] + c * pts[..., 0] - s * pts[..., 1]
        wy = xy[:, 1, None, None] + s * pts[..., 0] + c * pts[..., 1]
        # free space: along each column's ray up to its nearest obstacle or farthest floor point
        r_obs = torch.where(hit, rng, torch.full_like(rng, math.inf)).amin(1)  # (N, cols)
        floor = (height <= thresh) & (metres < self._far - 0.05)
        r_floor = torch.where(floor, rng, torch.zeros_like(rng)).amax(1)
        r_free = torch.minimum(r_obs - 0.15, torch.maximum(r_floor, torch.full_like(r_floor, 0.3)))
        steps = torch.arange(1, int(self._far / self.res) + 1, device=depth.device) * self.res
        az = yaw[:, None] + self._col_azimuth  # (N, cols)
        fx = xy[:, 0, None, None] + torch.cos(az)[..., None] * steps
        fy = xy[:, 1, None, None] + torch.sin(az)[..., None] * steps
        free = steps <= r_free[..., None]  # (N, cols, S)
        flat = self.score.view(-1)
        base = torch.arange(n, device=depth.device) * self.cells**2
        idx, inside = self._cell_index(torch.stack([fx, fy], -1))
        miss = (idx + base[:, None, None])[free & inside]
        idx, inside = self._cell_index(torch.stack([wx, wy], -1))
        hits = (idx + base[:, None, None])[hit & inside]
        # evidence: a hit counts HIT, a ray passing through -1 (flying pixels at occlusion
        # edges are hit once and then seen through; walls are hit again and again)
        flat.index_put_((miss,), torch.full_like(miss, -1, dtype=flat.dtype), accumulate=True)
        flat.index_put_((hits,), torch.full_like(hits, self.HIT, dtype=flat.dtype), accumulate=True)
        self.score.clamp_(self.SCORE_MIN, self.SCORE_MAX)
        self.seen.view(-1)[miss] = True
        self.seen.view(-1)[hits] = True
        self._blocked_fine = None

    @property
    def occupied(self) -> torch.Tensor:
        """``(N, H, W)`` bool: cells with enough obstacle evidence."""
        return self.score >= self.HIT

    @property
    def map(self) -> torch.Tensor:
        """``(N, H, W)`` uint8: UNKNOWN (never seen), FREE or OCCUPIED."""
        out = torch.where(self.seen, FREE, UNKNOWN).to(torch.uint8)
        return torch.where(self.occupied, OCCUPIED, out).to(torch.uint8)

    # ------------------------------------------------------------------ planning
    def _blocked(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(N, H, W)`` bool fine cells within ``clearance`` of a known obstacle, and within
        half of it (what a ray keeps clear of when the base is already inside the first)."""
        if self._blocked_fine is None:
            occ = self.occupied.float()[:, None]
            out = []
            for r in (self._inflate, max(1, self._inflate // 2)):
                k = 2 * r + 1
                m = F.max_pool2d(occ, (k, 1), 1, (r, 0))
                out.append(F.max_pool2d(m, (1, k), 1, (0, r))[:, 0] > 0)
            self._blocked_fine = (out[0], out[1])
        return self._blocked_fine

    def plan(self, ids: torch.Tensor) -> None:
        """Recompute the cost-to-go [m] of envs ``ids`` on the planning grid."""
        if ids.numel() == 0:
            return
        env, f = self.env, self.factor
        occ = self.occupied[ids].float()[:, None]
        coarse = F.max_pool2d(occ, f, f)  # a planning cell holding an obstacle
        blocked = F.max_pool2d(coarse, 3, 1, 1)[:, 0] > 0  # ... or touching one
        pc = blocked.shape[-1]
        goal = env.goal_l[ids, :2]
        gij = torch.floor(goal / (self.res * f)).long().clamp(0, pc - 1)
        rows = torch.arange(ids.numel(), device=goal.device)
        blocked[rows, gij[:, 1], gij[:, 0]] = False
        cost = torch.full(blocked.shape, math.inf, device=goal.device)
        cost[rows, gij[:, 1], gij[:, 0]] = 0.0
        step = self.res * f
        diag = step * math.sqrt(2.0)
        shifts = [(dy, dx, diag if dy and dx else step)
                  for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]  # fmt: skip
        inf_pad = math.inf
        for it in range(self.max_iterations):
            padded = F.pad(cost, (1, 1, 1, 1), value=inf_pad)
            best = cost
            for dy, dx, w in shifts:
                nb = padded[:, 1 + dy : 1 + dy + pc, 1 + dx : 1 + dx + pc]
                best = torch.minimum(best, nb + w)
            best = torch.where(blocked, torch.full_like(best, math.inf), best)
            best[rows, gij[:, 1], gij[:, 0]] = 0.0
            if it % 8 == 7 and torch.equal(best, cost):
                break
            cost = best
        self.cost[ids] = cost

    def _cost_at(self, xy: torch.Tensor) -> torch.Tensor:
        """Cost-to-go at tile points ``xy (N, ..., 2)`` (inf outside the tile)."""
        n = xy.shape[0]
        pc = self.cost.shape[-1]
        ij = torch.floor(xy / (self.res * self.factor)).long()
        inside = ((ij >= 0) & (ij < pc)).all(-1)
        ij = ij.clamp(0, pc - 1)
        flat = ij[..., 1] * pc + ij[..., 0]
        shape = (n,) + (1,) * (xy.dim() - 2)
        base = torch.arange(n, device=xy.device).view(shape) * pc * pc
        c = self.cost.view(-1).take(base + flat)
        return torch.where(inside, c, torch.full_like(c, math.inf))

    # ------------------------------------------------------------------ policy
    @torch.no_grad()
    def __call__(self, obs: Mapping[str, torch.Tensor] | None = None) -> torch.Tensor:
        """``(N, 3)`` raw twists from the latest observation (default: the env's)."""
        env = self.env
        obs = env.observations() if obs is None else obs
        self.integrate(obs["depth"][:, -1])
        due = (self.since_plan >= self.replan_every).nonzero().flatten()
        self.plan(due)
        self.since_plan[due] = 0
        self.since_plan += 1
        xy, _ = self._pose()
        pts = xy[:, None, None] + self._offsets  # (N, A, R, 2)
        idx, inside = self._cell_index(pts)
        wide, narrow = (b.view(env.num_envs, -1) for b in self._blocked())
        here, _ = self._cell_index(xy)
        # already within the clearance of an obstacle: keep to the narrower margin
        blocked = torch.where(wide.gather(1, here[:, None]), narrow, wide)
        ok = inside & ~blocked.gather(1, idx.flatten(1)).view(idx.shape)
        ok = torch.cumprod(ok.to(torch.uint8), dim=-1).bool()
        cost = torch.where(ok, self._cost_at(pts), torch.full(ok.shape, math.inf, device=xy.device))
        cost = cost.flatten(1)
        best = cost.argmin(1)
        rows = torch.arange(env.num_envs, device=xy.device)
        carrot = pts.flatten(1, 2)[rows, best]
        found = torch.isfinite(cost[rows, best])
        # nothing clear around (hemmed in by inflation): the lowest-cost point regardless
        first = torch.where(ok[..., 0], self._cost_at(pts[:, :, 0]), torch.full_like(ok[..., 0], 1e9, dtype=torch.float32))
        fallback = first.argmin(1)
        carrot = torch.where(found[:, None], carrot, pts[:, :, 0][rows, fallback])
        goal = env.goal_l[:, :2]
        d_goal = torch.linalg.vector_norm(goal - xy, dim=-1)
        frac = torch.linspace(0.0, 1.0, 12, device=xy.device)
        seg = xy[:, None] + frac[None, :, None] * (goal - xy)[:, None]
        sidx, sin_ = self._cell_index(seg)
        clear = (sin_ & ~blocked.gather(1, sidx)).all(-1)
        visible = clear & (d_goal < self._offsets[0, -1, 0])
        carrot = torch.where(visible[:, None], goal, carrot)
        action, _ = pursue(env, carrot, visible, self.speed, self.yaw_gain)
        return action
