"""``NavEnv``: goal-initialized visual navigation for the Lite3 over N parallel envs.

One policy step (0.1 s) of :meth:`NavEnv.step`:

1. check the raw action ``(N, 3)`` (shape; NaN/inf -> ValueError naming the envs, or a zero
   twist when ``invalid_action="zero"``);
2. command filter (EMA, per-step change limit, magnitude clip; per-env ``a_max``, ``da_max``);
3. locomotion: 20 sub-steps at 200 Hz (``LocomotionBackend``);
4. progress bookkeeping: Euclidean and cell (maze hops / geodesic) distances, best-so-far;
5. terminations (success after the hold time, fall) and truncation (time limit);
6. rewards (sparse and dense groups, every term logged);
7. reset the finished envs (curricula or the fixed-episode queue, new spawn / goal);
8. render depth + preprocess for every env and assemble the observations.

This module orchestrates: per-env tensors ``state.EpisodeState`` (``env.state``; read-only
views such as ``env.base_pos_w``), steps 4-6 and the episode records ``terms.EpisodeTerms``,
step 8 ``observations.ObservationBuilder``, fixed episodes ``episodes.EpisodeSchedule``, the
world-dependent parts ``build.build_parts`` (modules of ``guide.envs``).

Frames: world ``_w``, tile-local ``_l`` (world minus the tile's corner), body ``_b``.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Sequence
from typing import Any

import torch

from guide import streams
from guide.config.env import REWARD_GROUPS, EnvConfig
from guide.contracts import observation_shapes
from guide.envs import observations as O
from guide.envs.actions import check_action
from guide.envs.build import build_parts
from guide.envs.curriculum import (
    GoalCurriculum,
    LazyLog,
    TerrainCurriculum,
    curriculum_layouts,
    curriculum_log,
)
from guide.envs.episodes import EpisodeSchedule, EpisodeSpec
from guide.envs.rewards import RewardContext
from guide.envs.state import EpisodeState, EpisodeStateViews, load_tensor_state, tensor_state
from guide.robot.command import filter_command

MAX_SEED = 2**63
"""Seeds are integers in ``[0, MAX_SEED)`` (what every generator and hash of the env takes)."""

StepResult = tuple[
    dict[str, torch.Tensor], dict[str, torch.Tensor], torch.Tensor, torch.Tensor, dict[str, Any]
]
"""``(obs, rewards, terminated, truncated, extras)`` of :meth:`NavEnv.step`."""


class NavEnv(EpisodeStateViews):
    """Batched goal-initialized navigation env (see the module docstring for one step).

    Args:
        cfg: the env config (terrain, camera, depth noise, locomotion, rewards, filter, curricula).
        num_envs: N parallel envs.
        seed: run seed in [0, 2**63); every random component derives its own generator from
            it (fixed-episode mode: each episode its own streams, :mod:`guide.streams`).
        device: torch device of every tensor.
        episodes: optional fixed episodes (see :meth:`set_episodes`); curricula are then off.

    Raises:
        ValueError: ``num_envs`` < 1, ``seed`` outside [0, 2**63), ``cfg`` not an EnvConfig.

    Implements ``guide.contracts.EpisodeEnv``. Attributes:
        num_envs, device, obs_shapes {key: shape without N} (``guide.contracts.
        observation_shapes(cfg)``, keys and units in ``guide.contracts.OBSERVATIONS``),
        step_dt (0.1 s), max_episode_steps (600), reward_groups ("sparse", "dense"); ``state``
        (EpisodeState).

    Privileged state (read-only views of ``state`` for baselines, evaluation and plots; all
    ``(N, ...)``, see :class:`guide.envs.state.EpisodeState`): ``tile`` (long), ``world``
    (``TerrainWorld``), ``spawn_l`` / ``goal_l`` tile-local ``[x, y, yaw]``, ``base_pos_w``
    (N, 3), ``base_rot_w`` (N, 3, 3), ``base_yaw``, ``lin_vel_b``, ``foot_contacts``, ``cmd``
    (filtered command), ``a_max``, ``da_max``, ``episode_steps``, ``d_euc`` / ``d_euc_best`` /
    ``d_euc0`` and the cell-distance counterparts, ``last_collided``, ``reached``; fixed-episode
    mode: ``active``, ``episode_index``, ``episode_specs``, ``num_fixed_episodes``,
    ``episodes_finished``, :meth:`truncate_next_step`.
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
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not (
            0 <= seed < MAX_SEED
        ):
            raise ValueError(f"seed must be an integer in [0, 2**63), got {seed!r}")
        self.cfg = cfg
        self.num_envs = n = int(num_envs)
        self.device = dev = torch.device(device)
        self.seed = int(seed)
        self._stream_key = streams.seed_key(self.seed)
        self.step_dt = cfg.step_dt
        self.max_episode_steps = cfg.max_episode_steps
        from guide.robot.kinematics import standing_height

        self._stand_height = float(standing_height())
        self._gen = torch.Generator(device=dev).manual_seed(self.seed)
        self._draw_bounds: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
        self.obs_shapes: dict[str, tuple[int, ...]] = observation_shapes(cfg)
        self.terrain_curriculum = TerrainCurriculum(cfg.curriculum, n, dev, self._gen)
        self.goal_curriculum = GoalCurriculum(cfg.curriculum, n)
        self._schedule: EpisodeSchedule | None = None
        self.curricula = True
        """Ended episodes move the curricula (terrain rows, goal range); a trainer whose
        episodes another policy drove (DAgger while the teacher acts) turns it off."""
        cc = cfg.command
        a_max = self._draw(cc.a_max_low, cc.a_max_high, n)
        da_max = self._draw(cc.da_max_low, cc.da_max_high, n)
        self.state = EpisodeState.allocate(
            n, dev, self.obs_shapes["critic_maps"][1:], a_max, da_max, self.max_episode_steps,
            REWARD_GROUPS,
        )  # fmt: skip
        self.invalid_action_count = 0
        self._obs: dict[str, torch.Tensor] = {}
        if episodes is not None:
            self.set_episodes(episodes)
        else:
            grid = (cfg.curriculum.terrain_levels, cfg.curriculum.terrain_columns)
            self._build(curriculum_layouts(cfg, self.seed), grid_shape=grid)
            self.reset()

    # ------------------------------------------------------------------ construction
    def _build(self, layouts: list[Any], grid_shape: tuple[int, int] | None) -> None:
        """(Re)build the world-dependent parts (:func:`guide.envs.build.build_parts`)."""
        self.state.tile = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        p = build_parts(self.cfg, layouts, grid_shape, self.state.tile, self.seed, self._schedule)
        self.world, self.goals, self.collision = p.world, p.goals, p.collision
        self.locomotion, self.renderer, self.depth_noise = p.locomotion, p.renderer, p.depth_noise
        self.terms, self.observer = p.terms, p.observer

    def _draw(
        self, low: Sequence[float], high: Sequence[float], m: int, u: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``(m, 3)`` uniform in [low, high) per axis: of the uniforms ``u (m, 3)`` in [0, 1)
        when given, else drawn from the env's generator."""
        # the bounds are made on the device once (a host-to-device copy per reset is a sync)
        key = (tuple(low), tuple(high))
        if key not in self._draw_bounds:
            self._draw_bounds[key] = (
                torch.tensor(low, dtype=torch.float32, device=self.device),
                torch.tensor(high, dtype=torch.float32, device=self.device),
            )
        lo, hi = self._draw_bounds[key]
        if u is None:
            u = torch.rand((m, 3), generator=self._gen, device=self.device)
        return lo + (hi - lo) * u

    # ------------------------------------------------------------------ fixed episodes
    def set_episodes(self, episodes: Sequence[EpisodeSpec]) -> dict[str, torch.Tensor]:
        """Switch to fixed-episode mode and reset every env; returns the first observations.

        The world is rebuilt from the distinct ``(kind, level, seed)`` of ``episodes`` (one tile
        each, in first-seen order); curricula are off. Env ``i`` plays episodes ``i, i + N, ...``;
        ``extras["episode"]["episode_index"]`` says which episode each ended record belongs to.
        An env with none left goes idle (``active`` False: zero command, no rewards, no records).
        Each episode's randomness (command limits, locomotion, depth noise) is keyed by ``(seed,
        episode index)`` and every per-env state restarts with it, so an episode plays the same
        whatever ``num_envs`` and whichever env slot plays it (:mod:`guide.streams`).
        """
        self._schedule = EpisodeSchedule(episodes, self.cfg.terrain)
        self._build(self._schedule.layouts, grid_shape=None)
        self.state.active[:] = True
        return self.reset()

    @property
    def fixed_episodes(self) -> bool:
        """True in fixed-episode mode."""
        return self._schedule is not None

    @property
    def num_fixed_episodes(self) -> int:
        """Number of episodes given to :meth:`set_episodes` (0 outside fixed-episode mode)."""
        return 0 if self._schedule is None else len(self._schedule)

    @property
    def episode_specs(self) -> tuple[EpisodeSpec, ...]:
        """The episodes given to :meth:`set_episodes`, in order (empty outside that mode);
        ``episode_index`` and ``extras["episode"]["episode_index"]`` index it."""
        return () if self._schedule is None else self._schedule.episodes

    @property
    def episodes_finished(self) -> bool:
        """Fixed-episode mode: every episode has been played to its end."""
        return self._schedule is not None and not bool(self.state.active.any())

    def truncate_next_step(self, mask: torch.Tensor) -> None:
        """End the episodes of the envs in ``mask (N,) bool`` as time-outs at the next
        :meth:`step` unless they terminate in it (their episode clock jumps to
        ``max_episode_steps - 1``; the evaluation's deployment-mode halts)."""
        mask = torch.as_tensor(mask, device=self.device)
        if mask.shape != (self.num_envs,) or mask.dtype != torch.bool:
            raise ValueError(f"mask must be a ({self.num_envs},) bool tensor, got {mask.dtype} "
                             f"{tuple(mask.shape)}")  # fmt: skip
        self.state.episode_steps[mask] = self.max_episode_steps - 1

    # ------------------------------------------------------------------ reset
    def reset(self) -> dict[str, torch.Tensor]:
        """Start a new episode in every env; returns the observations (histories filled with
        the first frame repeated). In fixed-episode mode this restarts the episode list."""
        if self._schedule is not None:
            self._schedule.next = 0
            self.state.active[:] = True
        ids = torch.arange(self.num_envs, device=self.device)
        self._reset_envs(ids)
        if self._schedule is None and self.cfg.randomize_first_time_limit:
            # legged_gym-style desync: the first episodes end at random times, so resets (and
            # the long-horizon states each rollout sees) spread out instead of coming in bursts
            self.state.time_limit = torch.randint(
                1, self.max_episode_steps + 1, (self.num_envs,), generator=self._gen,
                device=self.device,
            )  # fmt: skip
        self._obs = self._observe(ids, None)
        return self._obs

    def observations(self) -> dict[str, torch.Tensor]:
        """The latest observations (what the last ``reset`` / ``step`` returned)."""
        return self._obs

    def _sample_poses(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Goal ids ``(M,)`` and tile-local spawn / goal poses ``(M, 3)`` for the envs ``ids``."""
        if self._schedule is not None:
            return self._schedule.poses(ids, self.state)
        low, high = self.goal_curriculum.range()
        goal_ids, spawn_xy = self.goals.sample(self.state.tile[ids], low, high, self._gen)
        u = torch.rand((ids.numel(), 2), generator=self._gen, device=self.device)
        yaws = (u * 2.0 - 1.0) * math.pi
        spawn = torch.cat([spawn_xy, yaws[:, :1]], dim=-1)
        goal = torch.cat([self.goals.goal_xy[goal_ids], yaws[:, 1:]], dim=-1)
        return goal_ids, spawn, goal

    def _reset_envs(self, ids: torch.Tensor) -> None:
        """Reset the state of envs ``ids (M,)``: tile, spawn / goal, distances, locomotion."""
        if ids.numel() == 0:
            return
        s, cc = self.state, self.cfg.command
        if self._schedule is None:
            s.tile[ids] = self.terrain_curriculum.tile[ids]
        else:
            self._schedule.assign(ids, s)
        # the collision map reads s.tile itself (a view of it since _build; written in place)
        goal_ids, spawn, goal = self._sample_poses(ids)
        goal0 = O.relative_pose(goal[:, :2], goal[:, 2], spawn[:, :2], spawn[:, 2])
        d_euc = torch.linalg.vector_norm(goal[:, :2] - spawn[:, :2], dim=-1)
        d_cell = self.goals.distance(goal_ids, spawn[:, :2])
        d_cell = torch.where(torch.isfinite(d_cell), d_cell, d_euc)
        s.start(ids, goal_ids, spawn, goal, goal0, d_euc, d_cell, self.max_episode_steps)
        loco_keys = None
        if self._schedule is not None:
            loco_keys = self._start_streams(ids)
        elif cc.resample_on_reset:
            s.a_max[ids] = self._draw(cc.a_max_low, cc.a_max_high, ids.numel())
            s.da_max[ids] = self._draw(cc.da_max_low, cc.da_max_high, ids.numel())
        self.terms.start_explored(s, ids, spawn[:, :2])
        pose_w = torch.cat([self.world.to_world(s.tile[ids], spawn[:, :2]), spawn[:, 2:3]], -1)
        if loco_keys is None:
            self.locomotion.reset(ids, pose_w)
        else:
            self.locomotion.reset(ids, pose_w, episode_keys=loco_keys)

    def _start_streams(self, ids: torch.Tensor) -> torch.Tensor | None:
        """Fixed-episode mode: start the episodes' own random streams in envs ``ids (M,)``
        (keyed by the episode index, :mod:`guide.streams`, so an episode draws the same
        in any env slot and batch): the command limits ``a_max`` / ``da_max`` (drawn at every
        episode start, whatever ``resample_on_reset``), the depth noise's seed (its frame
        counter restarts). Returns the locomotion keys ``(M,)``, or None for a backend that does
        not take them (``episode_keyed`` False: its own per-env streams)."""
        s, cc, key = self.state, self.cfg.command, self._stream_key
        ep = s.episode_index[ids]
        u = streams.uniforms(streams.episode_keys(key, ep, "command"), 6)
        s.a_max[ids] = self._draw(cc.a_max_low, cc.a_max_high, ids.numel(), u[:, :3])
        s.da_max[ids] = self._draw(cc.da_max_low, cc.da_max_high, ids.numel(), u[:, 3:])
        self.depth_noise.reseed(ids, streams.episode_keys(key, ep, "depth") >> 1)
        if not self.locomotion.episode_keyed:
            return None
        return streams.episode_keys(key, ep, "locomotion")

    # ------------------------------------------------------------------ step
    def step(self, action: torch.Tensor) -> StepResult:
        """Advance every env one policy step (0.1 s) under the raw twist ``action (N, 3)``
        ``[vx, vy, wz]`` (body frame; m/s, m/s, rad/s).

        Returns ``(obs, rewards, terminated, truncated, extras)``: ``obs`` as
        :attr:`obs_shapes`; ``rewards`` {"sparse": (N,), "dense": (N,)}; ``terminated`` (N,)
        bool (success or fall); ``truncated`` (N,) bool (time limit); ``extras`` with
        ``terms`` {name: (N,)} (weighted), ``time_outs`` (= truncated), ``episode``
        {metric: (M,)} of the M episodes that ended, ``log`` a mapping {name: float} (computed
        when read: reading it is a host sync; the runner reads the rollout's last). Finished envs
        are reset inside; ``obs`` is then their new episode's first observation.
        """
        s = self.state
        raw, n_invalid = check_action(action, self.num_envs, self.device, self.cfg.invalid_action)
        self.invalid_action_count += n_invalid
        cmd_prev = s.cmd
        cmd = filter_command(raw, cmd_prev, self.cfg.command.alpha, s.da_max, s.a_max)
        cmd = torch.where(s.active[:, None], cmd, torch.zeros_like(cmd))
        ls = self.locomotion.step(cmd, s.episode_steps.float() * self.step_dt)
        s.cmd = cmd
        s.episode_steps += 1
        xy_l = self.world.to_tile(s.tile, ls.base_pos_w[:, :2])
        ctx, groups, terms, terminated, truncated = self.terms.step(s, ls, xy_l, cmd, cmd_prev, raw)
        done = terminated | truncated
        if self._schedule is not None:
            # idle envs run out their clock silently and are restarted (still idle) on timeout
            done = done | (~s.active & (s.episode_steps >= self.max_episode_steps))
        ids = done.nonzero().flatten()
        episode = self._finish(ids, truncated, ctx)
        self._reset_envs(ids)
        self._obs = self._observe(ids, ls)
        extras = {
            "terms": terms,
            "time_outs": truncated.clone(),
            "episode": episode,
            "log": self._log(n_invalid),
        }
        return self._obs, groups, terminated, truncated, extras

    def _finish(
        self, ids: torch.Tensor, truncated: torch.Tensor, ctx: RewardContext
    ) -> dict[str, torch.Tensor]:
        """Episode records of the envs ``ids`` that ended; updates the curricula."""
        report, episode = self.terms.record(self.state, ids, truncated, ctx)
        if self._schedule is None and self.curricula and report.numel():
            succ = self.state.reached[report]
            self.terrain_curriculum.update(report, succ, episode["progress"])
            self.goal_curriculum.update(succ)
        return episode

    def _observe(self, reset_ids: torch.Tensor, ls: Any) -> dict[str, torch.Tensor]:
        """Assemble every observation group (``ls`` None: a full reset); envs ``reset_ids`` get
        fresh, repeated histories and stand at their spawn."""
        s = self.state
        if ls is not None:
            s.set_base(ls)
        if reset_ids.numel():
            xy_w = self.world.to_world(s.tile[reset_ids], s.spawn_l[reset_ids, :2])
            s.place_at_spawn(reset_ids, xy_w, self._stand_height)
        depth = self.observer.render(self.renderer, self.depth_noise, s)
        first = None
        if ls is None or reset_ids.numel():
            first = self.locomotion.observe(s.episode_steps.float() * self.step_dt)
        frames = None if ls is None else ls.frames
        reachable = functools.partial(self.terms.reachable, s)
        return self.observer.build(s, depth, frames, first, reset_ids, self._obs, reachable)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-for-bit: env tensors, histories, generators,
        curricula, and the locomotion / depth-noise state (tensors only; ``torch.save`` it,
        ``torch.load(weights_only=True)`` reads it back). The goal fields are not stored: they
        are rebuilt identically from the seed at construction."""
        return {
            "num_envs": self.num_envs,
            "tensors": self.state.tensors(),
            "returns": {g: v.clone() for g, v in self.state.returns.items()},
            "obs": {k: v.clone() for k, v in self._obs.items()},
            "generator": self._gen.get_state(),
            "terrain_row": self.terrain_curriculum.row.clone(),
            "goal_curriculum": self.goal_curriculum.state_dict(),
            "next_episode": 0 if self._schedule is None else self._schedule.next,
            "invalid_action_count": self.invalid_action_count,
            "locomotion": tensor_state(self.locomotion),
            "depth_noise": tensor_state(self.depth_noise),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (same config, ``num_envs`` and episode list)."""
        if int(state["num_envs"]) != self.num_envs:
            raise ValueError(
                f"env state is for {state['num_envs']} envs, this env has {self.num_envs}"
            )
        self.state.load_tensors(state["tensors"], self.device)
        self.state.returns = {g: v.to(self.device).clone() for g, v in state["returns"].items()}
        self._obs = {k: v.to(self.device).clone() for k, v in state["obs"].items()}
        self._gen.set_state(state["generator"].cpu())  # generator states are CPU byte tensors
        self.terrain_curriculum.row.copy_(state["terrain_row"])
        self.goal_curriculum.load_state_dict(state["goal_curriculum"])
        if self._schedule is not None:
            self._schedule.next = int(state["next_episode"])
        self.invalid_action_count = int(state["invalid_action_count"])
        load_tensor_state(self.locomotion, state["locomotion"])
        load_tensor_state(self.depth_noise, state["depth_noise"])
        self.collision.env_tile = self.state.tile

    def _log(self, n_invalid: int) -> LazyLog:
        """Scalars for the logger: curriculum state and the invalid actions replaced this step,
        as of this step; computed (a host sync) only when read."""
        w, tile = self.world, self.state.tile
        levels, maze = w.tile_levels[tile], w.tile_is_maze[tile]
        goal = self.goal_curriculum
        high, rate, invalid = goal.high, goal.last_rate, float(n_invalid)
        return LazyLog(lambda: curriculum_log(levels, maze, high, rate, invalid_actions=invalid))
