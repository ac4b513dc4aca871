"""Progress, termination and episode-record terms of NavEnv over its :class:`EpisodeState`.

:class:`EpisodeTerms` is the glue between the env state and the pure terms: distances to the
goal (Euclidean and cell: maze hops / geodesic), best-so-far bookkeeping, the goal's
reachability (``I_reach``), success after the hold time, falls, the time limit and the
post-success truncation (:mod:`guide.envs.terminations`), the reward context and groups
(:mod:`guide.envs.rewards`), the explored map, and the records of the episodes that end.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from guide.config.env import EnvConfig
from guide.contracts import PROPRIO_SLICES
from guide.envs import observations as O
from guide.envs import terminations as T
from guide.envs.rewards import RewardContext, compute_rewards, reward_table
from guide.envs.state import EpisodeState


class EpisodeTerms:
    """The per-step terms of one env world.

    Args:
        cfg: the env config (success tolerance and hold, truncation, rewards, explored radius).
        world: the env's ``TerrainWorld`` (occupancy, tile frames, levels, kinds).
        goals: the env's ``GoalFields`` (cell distances to each goal).
        device: torch device of the env.
        idle_envs: envs can go idle (``state.active`` False: the fixed-episode mode); False
            (the curricula) skips the idle masks, every env being active.
    """

    def __init__(
        self, cfg: EnvConfig, world: Any, goals: Any, device: torch.device, idle_envs: bool = False
    ) -> None:
        self.cfg = cfg
        self.world = world
        self.goals = goals
        self.idle_envs = bool(idle_envs)
        self.hold_needed = max(1, int(math.ceil(cfg.success_hold_s / cfg.step_dt - 1e-9)))
        """Steps within the goal tolerance that make a success (``T_hold``, at least 1)."""
        self.post_success_steps = int(math.ceil(cfg.success_truncate_s / cfg.step_dt - 1e-9))
        """Steps after a success before the truncation (``terminate_on_success`` False)."""
        self.reward_table = reward_table(cfg.reward)
        self.map_cell = cfg.terrain.size / cfg.terrain.critic_map_size
        """Cell size of the critic / explored maps [m]."""
        self.explore_offsets = O.disk_offsets(cfg.explore_radius / self.map_cell, device)

    # ------------------------------------------------------------------ episode start
    def start_explored(self, state: EpisodeState, ids: torch.Tensor, xy_l: torch.Tensor) -> None:
        """Envs ``ids (M,)`` start a fresh explored map around tile-local ``xy_l (M, 2)``."""
        fresh = torch.zeros_like(state.explored[ids])
        state.explored[ids] = O.mark_explored(fresh, xy_l, self.map_cell, self.explore_offsets)

    def reachable(
        self,
        state: EpisodeState,
        xy_l: torch.Tensor,
        d_euc: torch.Tensor,
        ids: torch.Tensor | None,
    ) -> torch.Tensor:
        """``I_soft`` / ``I_reach`` (M,) bool of envs ``ids`` (None = all) at tile-local
        ``xy_l (M, 2)``: the goal is nearer than ``sigma_soft`` and in line of sight. The
        line-of-sight test runs for all M (``los_samples`` grid reads each; no host sync to
        pick the near ones) and counts for the near ones only."""
        tile = state.tile if ids is None else state.tile[ids]
        goal_xy = state.goal_l[:, :2] if ids is None else state.goal_l[ids, :2]
        near = d_euc < self.cfg.reward.sigma_soft
        los = O.line_of_sight(
            self.world.occupancy, tile, xy_l, goal_xy, self.world.resolution, self.cfg.los_samples
        )
        return near & los

    # ------------------------------------------------------------------ one step
    def step(
        self,
        state: EpisodeState,
        ls: Any,
        xy_l: torch.Tensor,
        cmd: torch.Tensor,
        cmd_prev: torch.Tensor,
        raw: torch.Tensor,
    ) -> tuple[RewardContext, dict[str, torch.Tensor], dict[str, torch.Tensor], torch.Tensor,
               torch.Tensor]:  # fmt: skip
        """Terms of the step that brought the base to tile-local ``xy_l (N, 2)``.

        Updates the state's bookkeeping (distances and bests, hold counter, metrics, explored
        map, returns) and returns ``(ctx, groups, terms, terminated, truncated)``: the reward
        context, the rewards {group: (N,)} and weighted terms {name: (N,)}, and (N,) bool
        terminations / truncations. Idle envs (fixed-episode mode) get zeros and never end.
        """
        ctx, terminated, truncated = self._progress(state, ls, xy_l, cmd, cmd_prev, raw)
        groups, terms = compute_rewards(ctx, self.cfg.reward, self.reward_table)
        if self.idle_envs:  # idle envs (fixed-episode mode): nothing to report (no host sync:
            inactive = ~state.active  # a mask of no idle env changes nothing)
            for g in groups.values():
                g.masked_fill_(inactive, 0.0)
            for v in terms.values():
                v.masked_fill_(inactive, 0.0)
            terminated, truncated = terminated & state.active, truncated & state.active
        for g, ret in state.returns.items():
            ret += groups[g]
        return ctx, groups, terms, terminated, truncated

    def _progress(
        self,
        state: EpisodeState,
        ls: Any,
        xy_l: torch.Tensor,
        cmd: torch.Tensor,
        cmd_prev: torch.Tensor,
        raw: torch.Tensor,
    ) -> tuple[RewardContext, torch.Tensor, torch.Tensor]:
        """Distances, terminations and the reward context; updates the best-so-far state."""
        s = state
        d_euc = torch.linalg.vector_norm(s.goal_l[:, :2] - xy_l, dim=-1)
        d_cell = self.goals.distance(s.goal_id, xy_l)
        d_cell = torch.where(torch.isfinite(d_cell), d_cell, s.d_cell)  # inside a wall: hold
        yaw_err = O.wrap_angle(s.goal_l[:, 2] - ls.yaw)
        reachable = self.reachable(s, xy_l, d_euc, None)
        terminated, truncated, success, fell = self._terminations(s, ls, d_euc, yaw_err)
        ctx = RewardContext(
            complete=success & ~fell,
            fell=fell,
            collided=ls.collided.bool(),
            d_euc=d_euc,
            d_euc_best=s.d_euc_best,
            d_euc0=s.d_euc0,
            d_cell=d_cell,
            d_cell_best=s.d_cell_best,
            d_cell0=s.d_cell0,
            yaw_error=yaw_err,
            reachable=reachable,
            cmd=cmd,
            cmd_prev=cmd_prev,
            raw_action=raw,
            a_max=s.a_max,
            lin_vel_b=ls.lin_vel_b,
            ang_vel_b=ls.ang_vel_b,
            gravity_b=ls.frames[:, -1, PROPRIO_SLICES["gravity_b"]],
            joint_acc=ls.joint_acc,
            torques=ls.torques,
            maze=self.world.tile_is_maze[s.tile],
        )
        self._bookkeep(s, ctx, xy_l, success & ~fell)
        return ctx, terminated, truncated

    def _terminations(
        self, s: EpisodeState, ls: Any, d_euc: torch.Tensor, yaw_err: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(terminated, truncated, success, fell)`` (N,) bool; advances the hold counter."""
        cfg = self.cfg
        within = T.within_goal(d_euc, yaw_err, cfg.success_distance, cfg.success_heading)
        s.hold_steps = T.update_hold(s.hold_steps, within)
        success = T.success(s.hold_steps, self.hold_needed)
        fell = ls.fell.bool()
        terminated = fell | (success if cfg.terminate_on_success else torch.zeros_like(success))
        truncated = T.time_out(s.episode_steps, s.time_limit, terminated)
        if not cfg.terminate_on_success and self.post_success_steps > 0:
            held = T.success(s.hold_steps, self.hold_needed + self.post_success_steps)
            truncated = truncated | (held & ~terminated)
        return terminated, truncated, success, fell

    def _bookkeep(
        self, s: EpisodeState, ctx: RewardContext, xy_l: torch.Tensor, success: torch.Tensor
    ) -> None:
        """State after the context captured the previous bests (progress pays once)."""
        s.d_euc, s.d_cell = ctx.d_euc, ctx.d_cell
        s.d_euc_best = torch.minimum(s.d_euc_best, ctx.d_euc)
        s.d_cell_best = torch.minimum(s.d_cell_best, ctx.d_cell)
        s.min_distance = torch.minimum(s.min_distance, ctx.d_euc)
        s.path_length += torch.linalg.vector_norm(xy_l - s.prev_xy_l, dim=-1)
        s.prev_xy_l = xy_l
        s.any_collision |= ctx.collided
        s.last_collided = ctx.collided.clone()
        s.reachable = ctx.reachable
        s.success = success
        first = s.success & ~s.reached
        s.arrival_steps = torch.where(first, s.episode_steps, s.arrival_steps)
        s.reached = s.reached | s.success
        O.mark_explored(s.explored, xy_l, self.map_cell, self.explore_offsets)

    # ------------------------------------------------------------------ episode end
    def record(
        self,
        state: EpisodeState,
        ids: torch.Tensor,
        truncated: torch.Tensor,
        ctx: RewardContext,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``(report (M,), episode {metric: (M,)})``: the active envs among the ended ``ids``
        and their episode records (call before the envs are reset)."""
        s, dt = state, self.cfg.step_dt
        # every env is active under the curricula: no mask (a host sync on a GPU)
        report = ids[s.active[ids]] if ids.numel() and self.idle_envs else ids
        succ = s.reached[report]
        steps = s.episode_steps[report].float()
        arrival = s.arrival_steps[report].float() * dt
        progress = 1.0 - s.d_cell_best[report] / torch.clamp(s.d_cell0[report], min=1e-6)
        tile = s.tile[report]
        episode = {
            "success": succ.float(),
            "fell": ctx.fell[report].float(),
            "timeout": truncated[report].float(),
            "duration_s": steps * dt,
            "arrival_time_s": torch.where(
                succ, arrival, torch.full_like(steps, self.cfg.episode_length_s)
            ),
            "collided": s.any_collision[report].float(),
            "final_distance": ctx.d_euc[report],
            "min_distance": s.min_distance[report],
            "initial_distance": s.d_euc0[report],
            "path_length": s.path_length[report],
            "progress": progress.clamp(0.0, 1.0),
            "level": self.world.tile_levels[tile],
            "maze": self.world.tile_is_maze[tile].float(),
            "return_sparse": s.returns["sparse"][report],
            "return_dense": s.returns["dense"][report],
            "episode_index": s.episode_index[report].float(),
        }
        return report, episode
