"""``NavEnv``: goal-initialized visual navigation for the Lite3 over N parallel envs.

One policy step (0.1 s) of :meth:`NavEnv.step`:

1. check the raw action ``(N, 3)`` (shape; NaN/inf -> ValueError naming the envs, or a zero
   twist when ``invalid_action="zero"``);
2. command filter (EMA, per-step change limit, magnitude clip; per-env ``a_max``, ``da_max``);
3. locomotion: 20 sub-steps at 200 Hz (``LocomotionBackend``);
4. progress bookkeeping: Euclidean and cell (maze hops / geodesic) distances, best-so-far;
5. terminations (success after the hold time, fall) and truncation (time limit);
6. rewards (sparse and dense groups, every term logged);
7. reset the finished envs (curricula, new spawn / goal);
8. render depth + preprocess for every env and assemble the observations.

Frames: world ``_w``, tile-local ``_l`` (world minus the tile's corner), body ``_b``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from guide.config.env import REWARD_GROUPS, EnvConfig
from guide.contracts import PROPRIO_SLICES, observation_shapes
from guide.envs import observations as O
from guide.envs import terminations as T
from guide.envs.curriculum import GoalCurriculum, TerrainCurriculum, level_of_row, maze_columns
from guide.envs.episodes import EpisodeSpec
from guide.envs.rewards import RewardContext, compute_rewards, reward_table
from guide.envs.world import GoalFields, make_layout, tile_seed, unique_layouts
from guide.robot.collision import CollisionMap
from guide.robot.command import filter_command
from guide.terrain import build_world

log = logging.getLogger(__name__)

#: Resolution of the goal distance fields [m] (the 0.05 m occupancy pooled x2).
FIELD_RESOLUTION = 0.1


class NavEnv:
    """Batched goal-initialized navigation env (see the module docstring for one step).

    Args:
        cfg: the env config (terrain, camera, depth noise, locomotion, rewards, filter, curricula).
        num_envs: N parallel envs.
        seed: run seed; every random component derives its own generator from it.
        device: torch device of every tensor.
        episodes: optional fixed episodes (see :meth:`set_episodes`); curricula are then off.

    Implements ``guide.contracts.EpisodeEnv``. Attributes:
        num_envs, device, obs_shapes {key: shape without N} (``guide.contracts.
        observation_shapes(cfg)``, keys and units in ``guide.contracts.OBSERVATIONS``),
        step_dt (0.1 s), max_episode_steps (600), reward_groups ("sparse", "dense").

    Privileged state (read-only for baselines, evaluation and plots; all ``(N, ...)``):
        ``tile`` (long), ``world`` (``TerrainWorld``), ``spawn_l`` / ``goal_l`` tile-local
        ``[x, y, yaw]``, ``base_pos_w`` (N, 3), ``base_rot_w`` (N, 3, 3), ``base_yaw``,
        ``lin_vel_b``, ``foot_contacts``, ``cmd`` (filtered command), ``a_max``, ``da_max``,
        ``episode_steps``, ``d_euc`` / ``d_euc_best`` / ``d_euc0`` and the cell-distance
        counterparts, ``last_collided``, ``reached``; fixed-episode mode: ``active``,
        ``episode_index``, ``num_fixed_episodes``, ``episodes_finished``.
    """

    reward_groups: tuple[str, ...] = REWARD_GROUPS

    def __init__(
        self,
        cfg: EnvConfig,
        num_envs: int = 64,
        seed: int = 0,
        device: str | torch.device = "cpu",
        episodes: Sequence[EpisodeSpec] | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not isinstance(cfg, EnvConfig):
            raise ValueError(f"cfg must be an EnvConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.num_envs = int(num_envs)
        self.device = torch.device(device)
        self.seed = int(seed)
        self.step_dt = cfg.step_dt
        self.max_episode_steps = cfg.max_episode_steps
        from guide.robot.kinematics import standing_height

        self._stand_height = float(standing_height())
        self._hold_needed = max(1, int(math.ceil(cfg.success_hold_s / cfg.step_dt - 1e-9)))
        self._post_success_steps = int(math.ceil(cfg.success_truncate_s / cfg.step_dt - 1e-9))
        self._rewards = reward_table(cfg.reward)
        n, dev = num_envs, self.device
        self._gen = torch.Generator(device=dev).manual_seed(self.seed)
        self.obs_shapes: dict[str, tuple[int, ...]] = observation_shapes(cfg)
        self.terrain_curriculum = TerrainCurriculum(cfg.curriculum, n, dev, self._gen)
        self.goal_curriculum = GoalCurriculum(cfg.curriculum, n)
        self._episodes: list[EpisodeSpec] | None = None
        self._alloc_state()
        if episodes is not None:
            self.set_episodes(episodes)
        else:
            self._build(self._curriculum_layouts(), grid_shape=self._grid_shape())
            self.reset()

    # ------------------------------------------------------------------ construction
    def _grid_shape(self) -> tuple[int, int]:
        c = self.cfg.curriculum
        return (c.terrain_levels, c.terrain_columns)

    def _curriculum_layouts(self) -> list[Any]:
        c = self.cfg.curriculum
        kinds = ["maze" if m else "cluttered" for m in maze_columns(c)]
        return [
            make_layout(
                kinds[col],
                level_of_row(row, c.terrain_levels),
                tile_seed(self.seed, row, col, c.terrain_columns),
                self.cfg.terrain,
            )
            for row in range(c.terrain_levels)
            for col in range(c.terrain_columns)
        ]

    def _build(self, layouts: list[Any], grid_shape: tuple[int, int] | None) -> None:
        """(Re)build the world, its collision map, the locomotion backend and the renderer."""
        from guide.robot.surrogate import SurrogateLocomotion
        from guide.sensors.backends import make_depth_noise, make_renderer

        cfg, n, dev = self.cfg, self.num_envs, self.device
        self.world = build_world(layouts, cfg.terrain, dev, grid_shape=grid_shape)
        radius = cfg.terrain.robot_radius
        if self._episodes is None:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 11]))
            self.goals = GoalFields.for_tiles(
                self.world.layouts,
                cfg.goals_per_tile,
                rng,
                FIELD_RESOLUTION,
                radius,
                dev,
                clearance=cfg.spawn_clearance,
            )
        else:
            self.goals = GoalFields.for_goals(
                self.world.layouts,
                self._episode_tile,
                np.array([ep.goal[:2] for ep in self._episodes]),
                FIELD_RESOLUTION,
                radius,
                dev,
                clearance=cfg.spawn_clearance,
            )
        self.tile = torch.zeros(n, dtype=torch.long, device=dev)
        self.collision = CollisionMap.from_world(self.world, self.tile)
        if cfg.locomotion_backend == "mujoco":
            from guide.robot.mujoco_backend import MujocoLocomotion

            self.locomotion = MujocoLocomotion(
                cfg.mujoco, n, dev, self.seed, self.collision, world=self.world
            )
        else:
            self.locomotion = SurrogateLocomotion(cfg.locomotion, n, dev, self.seed, self.collision)
        loco_dt = self.locomotion.dt * self.locomotion.substeps
        if abs(loco_dt - self.step_dt) > 1e-9 or self.locomotion.substeps != cfg.prop_high_frames:
            raise ValueError(
                f"the {cfg.locomotion_backend} backend steps {self.locomotion.substeps} x "
                f"{self.locomotion.dt} s per policy step; the env expects {cfg.prop_high_frames} "
                f"x {cfg.locomotion.dt} s (EnvConfig.locomotion)"
            )
        self.renderer = (
            make_renderer(cfg.camera, self.world, dev, cfg.depth_backend)
            if cfg.render_depth
            else None
        )
        self.depth_noise = make_depth_noise(
            cfg.depth_noise, n, self.seed + 7, dev, cfg.camera.far, cfg.depth_backend
        )
        self._occ = self.world.occupancy
        self._explore_offsets = O.disk_offsets(cfg.explore_radius / self._map_cell, dev)

    @property
    def _map_cell(self) -> float:
        return self.cfg.terrain.size / self.cfg.terrain.critic_map_size

    def _alloc_state(self) -> None:
        n, dev, f32 = self.num_envs, self.device, torch.float32
        cc = self.cfg.command

        def zeros(*shape: int, dtype: torch.dtype = f32) -> torch.Tensor:
            return torch.zeros(shape, dtype=dtype, device=dev)

        self.spawn_l = zeros(n, 3)  # tile-local spawn pose [x, y, yaw]
        self.goal_l = zeros(n, 3)  # tile-local goal pose
        self.goal0 = zeros(n, 3)  # goal in the spawn body frame (constant per episode)
        self.goal_id = zeros(n, dtype=torch.long)  # index into self.goals
        self.cmd = zeros(n, 3)  # filtered command a_{t-1}
        self.a_max = self._draw(cc.a_max_low, cc.a_max_high, n)
        self.da_max = self._draw(cc.da_max_low, cc.da_max_high, n)
        self.episode_steps = zeros(n, dtype=torch.long)
        self.time_limit = torch.full((n,), self.max_episode_steps, dtype=torch.long, device=dev)
        self.hold_steps = zeros(n, dtype=torch.long)
        self.d_euc0, self.d_euc_best, self.d_euc = zeros(n), zeros(n), zeros(n)
        self.d_cell0, self.d_cell_best, self.d_cell = zeros(n), zeros(n), zeros(n)
        self.explored = zeros(n, *self.obs_shapes["critic_maps"][1:])
        self.active = torch.ones(n, dtype=torch.bool, device=dev)
        self.episode_index = torch.full((n,), -1, dtype=torch.long, device=dev)
        # episode metrics
        self.path_length = zeros(n)
        self.min_distance = zeros(n)
        self.any_collision = zeros(n, dtype=torch.bool)
        self.returns = {g: zeros(n) for g in REWARD_GROUPS}
        self._prev_xy_l = zeros(n, 2)
        self.invalid_action_count = 0
        self._obs: dict[str, torch.Tensor] = {}
        self.base_pos_w = zeros(n, 3)
        self.base_rot_w = torch.eye(3, device=dev).repeat(n, 1, 1)
        self.base_yaw = zeros(n)
        self.lin_vel_b = zeros(n, 3)
        self.foot_contacts = torch.ones((n, 4), dtype=torch.bool, device=dev)
        self.reachable = zeros(n, dtype=torch.bool)
        self.last_collided = zeros(n, dtype=torch.bool)  # the body touched a wall last step
        self._success = zeros(n, dtype=torch.bool)
        self.reached = zeros(n, dtype=torch.bool)  # success seen this episode
        self.arrival_steps = zeros(n, dtype=torch.long)  # step of the first success

    def _draw(self, low: Sequence[float], high: Sequence[float], m: int) -> torch.Tensor:
        lo = torch.tensor(low, dtype=torch.float32, device=self.device)
        hi = torch.tensor(high, dtype=torch.float32, device=self.device)
        return lo + (hi - lo) * torch.rand((m, 3), generator=self._gen, device=self.device)

    # ------------------------------------------------------------------ fixed episodes
    def set_episodes(self, episodes: Sequence[EpisodeSpec]) -> dict[str, torch.Tensor]:
        """Switch to fixed-episode mode and reset every env; returns the first observations.

        The world is rebuilt from the distinct ``(kind, level, seed)`` of ``episodes`` (one tile
        each, in first-seen order); curricula are off. Env ``i`` plays episodes ``i, i + N, ...``;
        ``extras["episode"]["episode_index"]`` says which episode each ended record belongs to.
        An env with none left goes idle (``active`` False: zero command, no rewards, no records).
        """
        episodes = list(episodes)
        if not episodes:
            raise ValueError("set_episodes needs at least one EpisodeSpec")
        for k, ep in enumerate(episodes):
            if not isinstance(ep, EpisodeSpec):
                raise ValueError(f"episodes[{k}] is a {type(ep).__name__}, not an EpisodeSpec")
        layouts, index = unique_layouts([ep.layout_key for ep in episodes], self.cfg.terrain)
        for k, ep in enumerate(episodes):
            for name in ("spawn", "goal"):
                xy = np.asarray(getattr(ep, name)[:2])
                lay = layouts[index[ep.layout_key]]
                if np.any(xy < 0) or np.any(xy >= lay.size) or lay.lookup(lay.occupancy, xy):
                    raise ValueError(
                        f"episodes[{k}].{name} {tuple(xy)} is outside the tile or in an obstacle"
                    )
        self._episodes = episodes
        self._episode_tile = [index[ep.layout_key] for ep in episodes]
        self._next_episode = 0
        self._build(layouts, grid_shape=None)
        self.active[:] = True
        return self.reset()

    @property
    def fixed_episodes(self) -> bool:
        """True in fixed-episode mode."""
        return self._episodes is not None

    @property
    def num_fixed_episodes(self) -> int:
        """Number of episodes given to :meth:`set_episodes` (0 outside fixed-episode mode)."""
        return 0 if self._episodes is None else len(self._episodes)

    @property
    def episodes_finished(self) -> bool:
        """Fixed-episode mode: every episode has been played to its end."""
        return self._episodes is not None and not bool(self.active.any())

    # ------------------------------------------------------------------ reset
    def reset(self) -> dict[str, torch.Tensor]:
        """Start a new episode in every env; returns the observations (histories filled with
        the first frame repeated). In fixed-episode mode this restarts the episode list."""
        if self._episodes is not None:
            self._next_episode = 0
            self.active[:] = True
        ids = torch.arange(self.num_envs, device=self.device)
        self._reset_envs(ids)
        if self._episodes is None and self.cfg.randomize_first_time_limit:
            # legged_gym-style desync: the first episodes end at random times, so resets (and
            # the long-horizon states each rollout sees) spread out instead of coming in bursts
            self.time_limit = torch.randint(
                1, self.max_episode_steps + 1, (self.num_envs,), generator=self._gen,
                device=self.device,
            )  # fmt: skip
        self._obs = self._observe(ids, None)
        return self._obs

    def observations(self) -> dict[str, torch.Tensor]:
        """The latest observations (what the last ``reset`` / ``step`` returned)."""
        return self._obs

    def _assign_tiles(self, ids: torch.Tensor) -> None:
        if self._episodes is None:
            self.tile[ids] = self.terrain_curriculum.tile[ids]
            return
        m = ids.numel()
        nxt = self._next_episode + torch.arange(m)
        have = nxt < len(self._episodes)
        self._next_episode += int(have.sum())
        ep_idx = torch.where(have, nxt, torch.full_like(nxt, -1)).to(self.device)
        self.episode_index[ids] = ep_idx
        self.active[ids] = have.to(self.device)
        # idle envs keep a valid tile (and the last spawn) but are never reported again
        tiles = [
            self._episode_tile[int(e)] if e >= 0 else int(self.tile[i])
            for i, e in zip(ids.tolist(), ep_idx.tolist())
        ]
        self.tile[ids] = torch.tensor(tiles, dtype=torch.long, device=self.device)

    def _sample_poses(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Goal ids ``(M,)`` and tile-local spawn / goal poses ``(M, 3)`` for the envs ``ids``."""
        m, dev = ids.numel(), self.device
        if self._episodes is not None:
            spawn = self.spawn_l[ids].clone()  # idle envs stand at their last spawn ...
            goal = spawn.clone()  # ... with the goal there
            goal_ids = self.goal_id[ids].clone()
            for k, e in enumerate(self.episode_index[ids].tolist()):
                if e >= 0:
                    spawn[k] = torch.tensor(self._episodes[e].spawn, device=dev)
                    goal[k] = torch.tensor(self._episodes[e].goal, device=dev)
                    goal_ids[k] = e
            return goal_ids, spawn, goal
        low, high = self.goal_curriculum.range()
        goal_ids, spawn_xy = self.goals.sample(self.tile[ids], low, high, self._gen)
        yaws = (torch.rand((m, 2), generator=self._gen, device=dev) * 2.0 - 1.0) * math.pi
        spawn = torch.cat([spawn_xy, yaws[:, :1]], dim=-1)
        goal = torch.cat([self.goals.goal_xy[goal_ids], yaws[:, 1:]], dim=-1)
        return goal_ids, spawn, goal

    def _reset_envs(self, ids: torch.Tensor) -> None:
        """Reset the state of envs ``ids (M,)``: tile, spawn / goal, distances, locomotion."""
        if ids.numel() == 0:
            return
        cfg = self.cfg
        self._assign_tiles(ids)
        self.collision.env_tile = self.tile
        goal_ids, spawn, goal = self._sample_poses(ids)
        self.goal_id[ids] = goal_ids
        self.spawn_l[ids], self.goal_l[ids] = spawn, goal
        self.goal0[ids] = O.relative_pose(goal[:, :2], goal[:, 2], spawn[:, :2], spawn[:, 2])
        d_euc = torch.linalg.vector_norm(goal[:, :2] - spawn[:, :2], dim=-1)
        d_cell = self.goals.distance(goal_ids, spawn[:, :2])
        d_cell = torch.where(torch.isfinite(d_cell), d_cell, d_euc)
        self.d_euc0[ids] = self.d_euc_best[ids] = self.d_euc[ids] = d_euc
        self.d_cell0[ids] = self.d_cell_best[ids] = self.d_cell[ids] = d_cell
        self.min_distance[ids] = d_euc
        self.cmd[ids] = 0.0
        if cfg.command.resample_on_reset:
            m = ids.numel()
            self.a_max[ids] = self._draw(cfg.command.a_max_low, cfg.command.a_max_high, m)
            self.da_max[ids] = self._draw(cfg.command.da_max_low, cfg.command.da_max_high, m)
        self.episode_steps[ids] = 0
        self.time_limit[ids] = self.max_episode_steps
        self.hold_steps[ids] = 0
        self.path_length[ids] = 0.0
        self.any_collision[ids] = False
        self.last_collided[ids] = False
        self.reached[ids] = False
        self.arrival_steps[ids] = 0
        for g in REWARD_GROUPS:
            self.returns[g][ids] = 0.0
        self._prev_xy_l[ids] = spawn[:, :2]
        fresh = torch.zeros_like(self.explored[ids])
        self.explored[ids] = O.mark_explored(
            fresh, spawn[:, :2], self._map_cell, self._explore_offsets
        )
        pose_w = torch.cat([self.world.to_world(self.tile[ids], spawn[:, :2]), spawn[:, 2:3]], -1)
        self.locomotion.reset(ids, pose_w)

    # ------------------------------------------------------------------ step
    def step(
        self, action: torch.Tensor
    ) -> tuple[
        dict[str, torch.Tensor],
        dict[str, torch.Tensor],
        torch.Tensor,
        torch.Tensor,
        dict[str, Any],
    ]:
        """Advance every env one policy step (0.1 s) under the raw twist ``action (N, 3)``
        ``[vx, vy, wz]`` (body frame; m/s, m/s, rad/s).

        Returns ``(obs, rewards, terminated, truncated, extras)``: ``obs`` as
        :attr:`obs_shapes`; ``rewards`` {"sparse": (N,), "dense": (N,)}; ``terminated`` (N,)
        bool (success or fall); ``truncated`` (N,) bool (time limit); ``extras`` with
        ``terms`` {name: (N,)} (weighted), ``time_outs`` (= truncated), ``episode``
        {metric: (M,)} of the M episodes that ended, ``log`` {name: float}. Finished envs
        are reset inside; ``obs`` is then their new episode's first observation.
        """
        raw, n_invalid = self._check_action(action)
        cmd_prev = self.cmd
        cmd = filter_command(raw, cmd_prev, self.cfg.command.alpha, self.da_max, self.a_max)
        cmd = torch.where(self.active[:, None], cmd, torch.zeros_like(cmd))
        t_ep = self.episode_steps.float() * self.step_dt
        ls = self.locomotion.step(cmd, t_ep)
        self.cmd = cmd
        self.episode_steps += 1
        xy_l = self.world.to_tile(self.tile, ls.base_pos_w[:, :2])
        ctx, done_info = self._progress(ls, xy_l, cmd, cmd_prev, raw)
        groups, terms = compute_rewards(ctx, self.cfg.reward, self._rewards)
        terminated, truncated = done_info
        inactive = ~self.active
        if bool(inactive.any()):  # idle envs (fixed-episode mode): nothing to report
            for g in groups.values():
                g.masked_fill_(inactive, 0.0)
            for v in terms.values():
                v.masked_fill_(inactive, 0.0)
            terminated, truncated = terminated & self.active, truncated & self.active
        for g in REWARD_GROUPS:
            self.returns[g] += groups[g]
        done = terminated | truncated
        if self._episodes is not None:
            # idle envs run out their clock silently and are restarted (still idle) on timeout
            done = done | (inactive & (self.episode_steps >= self.max_episode_steps))
        ids = done.nonzero().flatten()
        episode = self._finish(ids, terminated, truncated, ctx)
        self._reset_envs(ids)
        self._obs = self._observe(ids, ls)
        extras = {
            "terms": terms,
            "time_outs": truncated.clone(),
            "episode": episode,
            "log": self._log(n_invalid),
        }
        return self._obs, groups, terminated, truncated, extras

    def _check_action(self, action: Any) -> tuple[torch.Tensor, int]:
        a = torch.as_tensor(action)
        if a.shape != (self.num_envs, 3):
            raise ValueError(
                f"action must have shape ({self.num_envs}, 3) = (num_envs, [vx, vy, wz]), got "
                f"{tuple(a.shape)}"
            )
        if a.dtype.is_complex or not (a.dtype.is_floating_point or a.dtype == torch.long):
            raise ValueError(f"action must be a real float tensor, got dtype {a.dtype}")
        a = a.to(device=self.device, dtype=torch.float32)
        finite = torch.isfinite(a).all(dim=-1)
        if bool(finite.all()):
            return a, 0
        bad = (~finite).nonzero().flatten().tolist()
        if self.cfg.invalid_action == "raise":
            raise ValueError(
                f"non-finite action (NaN/inf) for envs {bad[:16]}{' ...' if len(bad) > 16 else ''}"
                f" ({len(bad)} of {self.num_envs}); set EnvConfig.invalid_action='zero' to "
                "replace them by a zero twist"
            )
        self.invalid_action_count += len(bad)
        return torch.where(finite[:, None], a, torch.zeros_like(a)), len(bad)

    def _progress(
        self,
        ls: Any,
        xy_l: torch.Tensor,
        cmd: torch.Tensor,
        cmd_prev: torch.Tensor,
        raw: torch.Tensor,
    ) -> tuple[RewardContext, tuple[torch.Tensor, torch.Tensor]]:
        """Distances, terminations and the reward context; updates the best-so-far state."""
        cfg = self.cfg
        all_ids = torch.arange(self.num_envs, device=self.device)
        d_euc = torch.linalg.vector_norm(self.goal_l[:, :2] - xy_l, dim=-1)
        d_cell = self.goals.distance(self.goal_id, xy_l)
        d_cell = torch.where(torch.isfinite(d_cell), d_cell, self.d_cell)  # inside a wall: hold
        yaw_err = O.wrap_angle(self.goal_l[:, 2] - ls.yaw)
        reachable = self._reachable(xy_l, d_euc, all_ids)
        within = T.within_goal(d_euc, yaw_err, cfg.success_distance, cfg.success_heading)
        self.hold_steps = T.update_hold(self.hold_steps, within)
        success = T.success(self.hold_steps, self._hold_needed)
        fell = ls.fell.bool()
        terminated = fell | (success if cfg.terminate_on_success else torch.zeros_like(success))
        truncated = T.time_out(self.episode_steps, self.time_limit, terminated)
        if not cfg.terminate_on_success and self._post_success_steps > 0:
            held = T.success(self.hold_steps, self._hold_needed + self._post_success_steps)
            truncated = truncated | (held & ~terminated)
        gravity_b = ls.frames[:, -1, PROPRIO_SLICES["gravity_b"]]
        ctx = RewardContext(
            complete=success & ~fell,
            fell=fell,
            collided=ls.collided.bool(),
            d_euc=d_euc,
            d_euc_best=self.d_euc_best,
            d_euc0=self.d_euc0,
            d_cell=d_cell,
            d_cell_best=self.d_cell_best,
            d_cell0=self.d_cell0,
            yaw_error=yaw_err,
            reachable=reachable,
            cmd=cmd,
            cmd_prev=cmd_prev,
            raw_action=raw,
            a_max=self.a_max,
            lin_vel_b=ls.lin_vel_b,
            ang_vel_b=ls.ang_vel_b,
            gravity_b=gravity_b,
            joint_acc=ls.joint_acc,
            torques=ls.torques,
            maze=self.world.tile_is_maze[self.tile],
        )
        # bookkeeping after the context captured the previous bests (progress pays once)
        self.d_euc, self.d_cell = d_euc, d_cell
        self.d_euc_best = torch.minimum(self.d_euc_best, d_euc)
        self.d_cell_best = torch.minimum(self.d_cell_best, d_cell)
        self.min_distance = torch.minimum(self.min_distance, d_euc)
        self.path_length += torch.linalg.vector_norm(xy_l - self._prev_xy_l, dim=-1)
        self._prev_xy_l = xy_l
        self.any_collision |= ctx.collided
        self.last_collided = ctx.collided.clone()
        self.reachable = reachable
        self._success = success & ~fell
        first = self._success & ~self.reached
        self.arrival_steps = torch.where(first, self.episode_steps, self.arrival_steps)
        self.reached = self.reached | self._success
        O.mark_explored(self.explored, xy_l, self._map_cell, self._explore_offsets)
        self._last = ls
        return ctx, (terminated, truncated)

    def _reachable(
        self, xy_l: torch.Tensor, d_euc: torch.Tensor, ids: torch.Tensor | None
    ) -> torch.Tensor:
        """``I_soft`` / ``I_reach`` (M,) bool of envs ``ids`` (None = all) at tile-local
        ``xy_l (M, 2)``: the goal is nearer than ``sigma_soft`` and in line of sight. The
        line-of-sight test only runs for the near envs."""
        ids = torch.arange(self.num_envs, device=self.device) if ids is None else ids
        out = d_euc < self.cfg.reward.sigma_soft
        near = out.nonzero().flatten()
        if near.numel():
            env = ids[near]
            out[near] = O.line_of_sight(
                self._occ,
                self.tile[env],
                xy_l[near],
                self.goal_l[env, :2],
                self.world.resolution,
                self.cfg.los_samples,
            )
        return out

    def _finish(
        self,
        ids: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        ctx: RewardContext,
    ) -> dict[str, torch.Tensor]:
        """Episode records of the envs ``ids`` that ended; updates the curricula."""
        report = ids[self.active[ids]] if ids.numel() else ids
        succ = self.reached[report]
        steps = self.episode_steps[report].float()
        arrival = self.arrival_steps[report].float() * self.step_dt
        progress = 1.0 - self.d_cell_best[report] / torch.clamp(self.d_cell0[report], min=1e-6)
        episode = {
            "success": succ.float(),
            "fell": ctx.fell[report].float(),
            "timeout": truncated[report].float(),
            "duration_s": steps * self.step_dt,
            "arrival_time_s": torch.where(
                succ, arrival, torch.full_like(steps, self.cfg.episode_length_s)
            ),
            "collided": self.any_collision[report].float(),
            "final_distance": ctx.d_euc[report],
            "min_distance": self.min_distance[report],
            "initial_distance": self.d_euc0[report],
            "path_length": self.path_length[report],
            "progress": progress.clamp(0.0, 1.0),
            "level": self.world.tile_levels[self.tile[report]],
            "maze": self.world.tile_is_maze[self.tile[report]].float(),
            "return_sparse": self.returns["sparse"][report],
            "return_dense": self.returns["dense"][report],
            "episode_index": self.episode_index[report].float(),
        }
        if self._episodes is None and report.numel():
            self.terrain_curriculum.update(report, succ, episode["progress"])
            self.goal_curriculum.update(succ)
        return episode

    # ------------------------------------------------------------------ observations
    def _update_base_state(self, ls: Any) -> None:
        """Privileged base state after a step; reset envs stand still at their spawn."""
        if ls is not None:
            self.base_pos_w = ls.base_pos_w
            self.base_rot_w = ls.base_rot_w
            self.base_yaw = ls.yaw
            self.lin_vel_b = ls.lin_vel_b
            self.foot_contacts = ls.contacts.bool()

    def _place_at_spawn(self, ids: torch.Tensor) -> None:
        """Base state of freshly reset envs ``ids``: standing at the spawn pose, at rest."""
        if ids.numel() == 0:
            return
        for name in ("base_pos_w", "base_rot_w", "base_yaw", "lin_vel_b", "foot_contacts"):
            setattr(self, name, getattr(self, name).clone())
        spawn = self.spawn_l[ids]
        xy_w = self.world.to_world(self.tile[ids], spawn[:, :2])
        z = torch.full_like(xy_w[:, :1], self._stand_height)
        self.base_pos_w[ids] = torch.cat([xy_w, z], dim=-1)
        c, s = torch.cos(spawn[:, 2]), torch.sin(spawn[:, 2])
        rot = torch.zeros((ids.numel(), 3, 3), device=self.device)
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        self.base_rot_w[ids] = rot
        self.base_yaw[ids] = spawn[:, 2]
        self.lin_vel_b[ids] = 0.0
        self.foot_contacts[ids] = True

    def _observe(self, reset_ids: torch.Tensor, ls: Any) -> dict[str, torch.Tensor]:
        """Assemble every observation group; envs ``reset_ids`` get fresh, repeated histories."""
        from guide.sensors import preprocess_depth

        cfg = self.cfg
        self._update_base_state(ls)
        self._place_at_spawn(reset_ids)
        if self.renderer is not None:
            depth_m = self.renderer.render(self.base_pos_w, self.base_rot_w, self.tile)
            depth = preprocess_depth(depth_m, cfg.camera, self.depth_noise)
        else:
            depth = torch.zeros(
                (self.num_envs, *self.obs_shapes["depth"][1:]), device=self.device
            )
        if ls is None:  # full reset: every history is the first frame repeated
            frame = self.locomotion.observe(self.episode_steps.float() * self.step_dt)
            prop_low = frame[:, None].repeat(1, cfg.prop_low_frames, 1)
            prop_high = frame[:, None].repeat(1, cfg.prop_high_frames, 1)
            depth_hist = depth[:, None].repeat(1, cfg.depth_frames, 1, 1)
        else:
            prop_high = ls.frames[:, -cfg.prop_high_frames :].clone()
            prop_low = O.push_frame(self._obs["prop_low"], ls.frames[:, -1])
            depth_hist = O.push_frame(self._obs["depth"], depth)
            if reset_ids.numel():
                frame = self.locomotion.observe(self.episode_steps.float() * self.step_dt)
                f = frame[reset_ids, None]
                prop_low[reset_ids] = f.expand(-1, cfg.prop_low_frames, -1)
                prop_high[reset_ids] = f.expand(-1, cfg.prop_high_frames, -1)
                depth_hist[reset_ids] = depth[reset_ids, None].expand(-1, cfg.depth_frames, -1, -1)
        xy_l = self.world.to_tile(self.tile, self.base_pos_w[:, :2])
        goal_b = O.relative_pose(self.goal_l[:, :2], self.goal_l[:, 2], xy_l, self.base_yaw)
        spawn_b = O.relative_pose(self.spawn_l[:, :2], self.spawn_l[:, 2], xy_l, self.base_yaw)
        if ls is None:
            reachable = self._reachable(xy_l, torch.linalg.vector_norm(goal_b[:, :2], dim=-1), None)
        else:  # unchanged since _progress except for the envs that were just reset
            reachable = self.reachable.clone()
            if reset_ids.numel():
                d = torch.linalg.vector_norm(goal_b[reset_ids, :2], dim=-1)
                reachable[reset_ids] = self._reachable(xy_l[reset_ids], d, reset_ids)
        critic_vec = O.critic_vector(
            prop_low[:, -1],
            self.lin_vel_b,
            reachable,
            goal_b,
            spawn_b,
            self.a_max,
            self.da_max,
            self.foot_contacts,
        )
        maps = torch.stack([self.world.critic_maps[self.tile], self.explored], dim=1)
        return {
            "prop_low": prop_low,
            "prop_high": prop_high,
            "depth": depth_hist,
            "goal0": self.goal0.clone(),
            "critic_vec": critic_vec,
            "critic_maps": maps,
            "vel_b": self.lin_vel_b.clone(),
            "goal_b": goal_b,
            "spawn_b": spawn_b,
        }

    # ------------------------------------------------------------------ checkpoints
    _STATE = (
        "tile", "goal_id", "spawn_l", "goal_l", "goal0", "cmd", "a_max", "da_max", "episode_steps",
        "time_limit",
        "hold_steps", "d_euc0", "d_euc_best", "d_euc", "d_cell0", "d_cell_best", "d_cell",
        "explored", "active", "episode_index", "path_length", "min_distance", "any_collision",
        "_prev_xy_l", "base_pos_w", "base_rot_w", "base_yaw", "lin_vel_b", "foot_contacts",
        "reachable", "_success", "reached", "arrival_steps", "last_collided",
    )  # fmt: skip

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-for-bit: env tensors, histories, generators,
        curricula, and the locomotion / depth-noise state (tensors only; ``torch.save`` it,
        ``torch.load(weights_only=True)`` reads it back). The goal fields are not stored: they
        are rebuilt identically from the seed at construction."""
        return {
            "num_envs": self.num_envs,
            "tensors": {k: getattr(self, k).clone() for k in self._STATE},
            "returns": {g: v.clone() for g, v in self.returns.items()},
            "obs": {k: v.clone() for k, v in self._obs.items()},
            "generator": self._gen.get_state(),
            "terrain_row": self.terrain_curriculum.row.clone(),
            "goal_curriculum": self.goal_curriculum.state_dict(),
            "next_episode": getattr(self, "_next_episode", 0),
            "invalid_action_count": self.invalid_action_count,
            "locomotion": _tensor_state(self.locomotion),
            "depth_noise": _tensor_state(self.depth_noise),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (same config, ``num_envs`` and episode list)."""
        if int(state["num_envs"]) != self.num_envs:
            raise ValueError(
                f"env state is for {state['num_envs']} envs, this env has {self.num_envs}"
            )
        for k, v in state["tensors"].items():
            if k == "tile":  # shared with the collision map: copy in place
                self.tile.copy_(v)
            else:
                setattr(self, k, v.to(self.device).clone())
        self.returns = {g: v.to(self.device).clone() for g, v in state["returns"].items()}
        self._obs = {k: v.to(self.device).clone() for k, v in state["obs"].items()}
        self._gen.set_state(state["generator"].cpu())  # generator states are CPU byte tensors
        self.terrain_curriculum.row.copy_(state["terrain_row"])
        self.goal_curriculum.load_state_dict(state["goal_curriculum"])
        self._next_episode = int(state["next_episode"])
        self.invalid_action_count = int(state["invalid_action_count"])
        _load_tensor_state(self.locomotion, state["locomotion"])
        _load_tensor_state(self.depth_noise, state["depth_noise"])
        self.collision.env_tile = self.tile

    def _log(self, n_invalid: int) -> dict[str, float]:
        """Scalars for the logger: curriculum state (mean level overall and per kind, in
        [0, 1]), the goal range, and the number of invalid actions replaced this step."""
        levels = self.world.tile_levels[self.tile]
        maze = self.world.tile_is_maze[self.tile]
        out = {
            "curriculum/terrain_level": float(levels.mean()),
            "curriculum/goal_distance_max": self.goal_curriculum.high,
            "curriculum/goal_success_rate": self.goal_curriculum.last_rate,
            "invalid_actions": float(n_invalid),
        }
        for name, mask in (("maze", maze), ("cluttered", ~maze)):
            if bool(mask.any()):
                out[f"curriculum/terrain_level_{name}"] = float(levels[mask].mean())
        return out


def _tensor_state(obj: Any) -> dict[str, Any]:
    """Public tensor attributes of ``obj`` (and tensor fields of its dataclass attributes),
    cloned: the state of a backend without a ``state_dict`` of its own. Private (``_``)
    attributes are taken to be constants derived from the config and seed (e.g. noise tables)."""
    if hasattr(obj, "state_dict"):
        return {"__state_dict__": obj.state_dict()}
    out: dict[str, Any] = {}
    for name, value in vars(obj).items():
        if name.startswith("_"):
            continue
        if isinstance(value, torch.Tensor):
            out[name] = value.clone()
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            for f in dataclasses.fields(value):
                v = getattr(value, f.name)
                if isinstance(v, torch.Tensor):
                    out[f"{name}.{f.name}"] = v.clone()
    return out


def _load_tensor_state(obj: Any, state: dict[str, Any]) -> None:
    """Inverse of :func:`_tensor_state` (copies in place where shapes match)."""
    if "__state_dict__" in state:
        obj.load_state_dict(state["__state_dict__"])
        return
    for key, value in state.items():
        owner, _, name = key.rpartition(".")
        target = getattr(obj, owner) if owner else obj
        if target is None:  # a dataclass attribute that is unset here (e.g. a cached plan)
            continue
        current = getattr(target, name)
        if isinstance(current, torch.Tensor) and current.shape == value.shape:
            current.copy_(value)
        else:
            setattr(target, name, value.to(current.device).clone())
