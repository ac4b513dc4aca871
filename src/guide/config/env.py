"""Configs of the navigation environment (``guide.envs.NavEnv``) and its named presets.

Reward weights and parameters follow the paper's Appendix B table (Table "Complete reward terms
and coefficients"); the command filter follows Appendix A ("Output Command Processing"); the
curricula follow Appendix D ("Training Curriculum"). Units are SI (m, s, rad); a "step" is one
policy step of ``EnvConfig.step_dt`` = 0.1 s.
"""

from __future__ import annotations

import dataclasses
import math

from guide.config.base import ConfigError, select
from guide.config.mujoco import MujocoConfig
from guide.config.robot import LocomotionConfig
from guide.config.sensors import CameraConfig, DepthNoiseConfig
from guide.config.terrain import TerrainConfig

#: Names of the reward groups, in the order the env returns them.
REWARD_GROUPS: tuple[str, ...] = ("sparse", "dense")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Weights (coefficients) and parameters of every reward term (paper, Appendix B).

    A weight of 0 switches a term off (it is still logged, as zeros). The term functions live in
    ``guide.envs.rewards``; :meth:`weights` is the explicit name -> weight table the env uses.
    """

    # --- sparse group -------------------------------------------------------------------------
    position_reaching: float = 3.0
    """Weight of ``I_complete / (1 + (d / sigma_pos)^2)`` (sparse) [reward per success]."""
    heading_reaching: float = 1.5
    """Weight of ``I_complete / (1 + (psi / sigma_head)^2)`` (sparse) [reward per success]."""
    bad_termination: float = -1.0
    """Weight of ``I_bad`` (the robot fell) (sparse) [reward per fall]."""
    # --- dense group --------------------------------------------------------------------------
    euclidean_progress: float = 60.0
    """Weight of ``max(0, d_best - d) / d_0`` on the straight-line distance (dense) [1]."""
    cell_progress: float = 60.0
    """Weight of ``max(0, d_best - d) / d_0`` on the maze-cell distance (geodesic on clutter)."""
    near_goal_damping: float = 5.0
    """Weight of ``exp(-sum_i |a_i| / a_max_i) * I_soft`` (dense) [per step]."""
    no_motion: float = -5.0
    """Weight of ``I_static`` (still while farther than ``sigma_soft``) (dense) [per step]."""
    collision: float = -50.0
    """Weight of ``I_coll`` (the body touched an obstacle this step) (dense) [per step]."""
    command_overspeed: float = -2.5
    """Weight of ``sum_i max(|a_raw_i| - lambda a_max_i, 0)^2`` on the RAW action [s^2/m^2]
    (``|a_raw_i|`` read clipped at 10 ``a_max_i``, so the term is bounded for any action)."""
    command_rate: float = -0.05
    """Weight of ``||a_t - a_{t-1}||^2`` on the filtered command [per (m/s)^2]."""
    joint_acceleration: float = -2.5e-7
    """Weight of ``||qdd||^2`` [per (rad/s^2)^2]."""
    joint_torque: float = -2.0e-4
    """Weight of ``||tau||^2`` [per (N m)^2]."""
    lin_vel_z: float = -0.1
    """Weight of ``v_z^2`` (body frame) [per (m/s)^2]."""
    roll_pitch_ang_vel: float = -0.005
    """Weight of ``||omega_xy||^2`` (body frame) [per (rad/s)^2]."""
    orientation: float = -0.1
    """Weight of ``||g_xy||^2``, the horizontal part of the projected gravity (unit vector)."""
    # --- parameters ---------------------------------------------------------------------------
    sigma_pos: float = 0.5
    """Length scale of the position-reaching kernel [m]."""
    sigma_head: float = 0.5
    """Angle scale of the heading-reaching kernel [rad]."""
    sigma_soft: float = 2.0
    """Near-goal radius: damping applies (and no-motion does not) inside it [m]."""
    overspeed_lambda: float = 1.3
    """Overspeed starts at ``lambda * a_max`` per axis [1]."""
    static_lin_speed: float = 0.1
    """``I_static``: planar base speed below this counts as no motion [m/s]."""
    static_ang_speed: float = 0.2
    """``I_static``: and a yaw rate below this [rad/s]."""

    def weights(self) -> dict[str, float]:
        """The explicit term name -> weight table (same names as ``guide.envs.rewards``)."""
        return {
            "position_reaching": self.position_reaching,
            "heading_reaching": self.heading_reaching,
            "bad_termination": self.bad_termination,
            "euclidean_progress": self.euclidean_progress,
            "cell_progress": self.cell_progress,
            "near_goal_damping": self.near_goal_damping,
            "no_motion": self.no_motion,
            "collision": self.collision,
            "command_overspeed": self.command_overspeed,
            "command_rate": self.command_rate,
            "joint_acceleration": self.joint_acceleration,
            "joint_torque": self.joint_torque,
            "lin_vel_z": self.lin_vel_z,
            "roll_pitch_ang_vel": self.roll_pitch_ang_vel,
            "orientation": self.orientation,
        }


@dataclasses.dataclass(frozen=True)
class CommandFilterConfig:
    """The output command filter (EMA, change limit, magnitude clip), randomized per env.

    ``a_max`` and ``da_max`` are drawn uniformly per env and axis at construction (and again on
    every reset when ``resample_on_reset``); both are reported to the critic.
    """

    alpha: float = 0.2
    """EMA weight of the previous command, ``a~ = alpha a_prev + (1 - alpha) a_raw`` [1]."""
    a_max_low: tuple[float, float, float] = (0.8, 0.4, 0.6)
    """Lower bound of the per-env magnitude limit ``a_max`` for (vx, vy, wz) [m/s, m/s, rad/s]."""
    a_max_high: tuple[float, float, float] = (1.2, 0.6, 0.8)
    """Upper bound of ``a_max`` (the locomotion controller handles 1.5, 0.8, 0.8)."""
    da_max_low: tuple[float, float, float] = (0.15, 0.08, 0.15)
    """Lower bound of the per-env change limit ``da_max`` [m/s, m/s, rad/s per policy step]."""
    da_max_high: tuple[float, float, float] = (0.3, 0.15, 0.3)
    """Upper bound of ``da_max`` [m/s, m/s, rad/s per policy step]."""
    resample_on_reset: bool = True
    """Draw new ``a_max`` / ``da_max`` for an env at each of its resets."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha < 1.0:
            raise ConfigError(f"CommandFilterConfig.alpha must be in [0, 1), got {self.alpha}")
        for lo_name, hi_name in (("a_max_low", "a_max_high"), ("da_max_low", "da_max_high")):
            lo, hi = getattr(self, lo_name), getattr(self, hi_name)
            if len(lo) != 3 or len(hi) != 3 or not all(0 < a <= b for a, b in zip(lo, hi)):
                raise ConfigError(
                    f"CommandFilterConfig needs 3 values with 0 < {lo_name} <= {hi_name} per "
                    f"axis, got {lo} and {hi}"
                )


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
    """Terrain-level and goal-distance curricula (legged_gym-like tile grid).

    The world is a grid of ``terrain_levels`` rows (difficulty ``row / (rows - 1)``) by
    ``terrain_columns`` columns; the first ``round(maze_fraction * columns)`` columns are mazes,
    the others cluttered. Each env keeps its column and moves between rows.
    """

    terrain_levels: int = 10
    """Rows of the tile grid (difficulty levels) [count]."""
    terrain_columns: int = 4
    """Columns of the tile grid (layout variants per level) [count]."""
    maze_fraction: float = 0.5
    """Fraction of columns that are mazes (the rest are cluttered) [1]."""
    max_init_level: int = 2
    """Envs start on a row drawn uniformly in ``[0, max_init_level]`` [row]."""
    terrain: bool = True
    """Promote an env one row after a success, demote it one row after a failed episode."""
    demote_progress: float = 0.5
    """A failure demotes only if the best geodesic progress was below this fraction of d_0 [1]."""
    goal: bool = True
    """Grow the goal-distance range while the recent success rate is high."""
    goal_distance_init: tuple[float, float] = (1.0, 3.0)
    """Initial (min, max) spawn-goal geodesic distance [m]."""
    goal_distance_max: float = 12.0
    """Largest max distance the goal curriculum reaches [m]."""
    goal_distance_step: float = 0.5
    """Increase of the max distance at each promotion of the goal curriculum [m]."""
    goal_success_rate: float = 0.6
    """Promote the goal range when the success-rate average over ended episodes exceeds this."""
    goal_window: int = 200
    """Ended episodes between two checks of the goal curriculum, at least [episodes]."""
    goal_window_per_env: float = 2.0
    """... and at least this many per env (the window scales with ``num_envs``: 4,096 ended
    episodes at 2,048 envs, 200 at 64) [episodes per env]."""

    def __post_init__(self) -> None:
        if self.terrain_levels < 1 or self.terrain_columns < 1:
            raise ConfigError(
                "CurriculumConfig.terrain_levels and terrain_columns must be >= 1, got "
                f"{self.terrain_levels}, {self.terrain_columns}"
            )
        if not 0.0 <= self.maze_fraction <= 1.0:
            raise ConfigError(
                f"CurriculumConfig.maze_fraction must be in [0, 1], got {self.maze_fraction}"
            )
        low, high = self.goal_distance_init
        if not 0.0 <= low < high <= self.goal_distance_max:
            raise ConfigError(
                "CurriculumConfig needs 0 <= goal_distance_init[0] < goal_distance_init[1] <= "
                f"goal_distance_max, got {self.goal_distance_init}, {self.goal_distance_max}"
            )
        if self.goal_window < 1:
            raise ConfigError(f"CurriculumConfig.goal_window must be >= 1, got {self.goal_window}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything ``NavEnv`` needs; the sub-configs belong to their parts."""

    terrain: TerrainConfig = dataclasses.field(default_factory=TerrainConfig)
    """Tile geometry and layout generation (also the footprint radius ``robot_radius``)."""
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    """Depth camera model, mount and crop."""
    depth_noise: DepthNoiseConfig = dataclasses.field(default_factory=DepthNoiseConfig)
    """Synthetic depth noise (Gaussian, dropout, quantization)."""
    locomotion: LocomotionConfig = dataclasses.field(default_factory=LocomotionConfig)
    """The surrogate locomotion controller (sub-step, sub-steps per policy step, noise)."""
    locomotion_backend: str = "surrogate"
    """``"surrogate"`` (batched torch model, training) or ``"mujoco"`` (Lite3 rigid-body physics,
    sim-to-sim evaluation); both implement ``guide.robot.backend.LocomotionBackend``.
    ``"mixed"``: both side by side in one env (``mixed_mujoco_share`` of the envs on MuJoCo,
    ``guide.envs.mixed_locomotion``), for training; evaluation then defaults to the surrogate."""
    mixed_mujoco_share: float = 0.5
    """With ``locomotion_backend = "mixed"``: the share of the envs on MuJoCo (the last ones;
    at least one env on each backend)."""
    mujoco: MujocoConfig = dataclasses.field(default_factory=MujocoConfig)
    """The MuJoCo backend's physics and controller settings (used when selected)."""
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    """Reward weights and parameters."""
    command: CommandFilterConfig = dataclasses.field(default_factory=CommandFilterConfig)
    """Output command filter and its per-env randomization."""
    curriculum: CurriculumConfig = dataclasses.field(default_factory=CurriculumConfig)
    """Terrain and goal-distance curricula."""
    episode_length_s: float = 60.0
    """Time limit of an episode [s]; reaching it is a truncation, not a termination."""
    prop_low_frames: int = 10
    """Length of the 10 Hz proprio history ``prop_low`` [frames]."""
    depth_frames: int = 8
    """Length of the depth history [policy-step frames]."""
    success_distance: float = 0.2
    """Success needs the base within this distance of the goal [m]."""
    success_heading: float = 0.5
    """... and the yaw error below this [rad] ..."""
    success_hold_s: float = 0.5
    """... continuously for this long [s] (``T_hold``)."""
    terminate_on_success: bool = True
    """End the episode at success; False keeps it running (training presets, halt-rule evals).

    With termination, the per-step near-goal damping (+5 within 2 m) makes hovering short of
    the goal worth more than arriving (~5 / (1 - gamma) vs. one success step); running on, the
    robot that stays at the goal collects damping plus both reaching terms every step, so
    arriving is optimal. ``success_truncate_s`` keeps such episodes short."""
    randomize_first_time_limit: bool = False
    """Curriculum mode: the first episode of each env ends (as a truncation) after a uniform
    random number of steps, so the envs' episodes desynchronize (legged_gym); later episodes
    get the full ``episode_length_s``."""
    success_truncate_s: float = 0.0
    """With ``terminate_on_success`` False and > 0: end the episode as a *truncation* (its value
    is bootstrapped, as for a time-out) once success has been held this much longer than
    ``success_hold_s`` [s]; 0 runs to the time limit."""
    spawn_margin: float = 0.05
    """Spawns and goals keep the locomotion footprint's circumradius plus this from every
    obstacle [m], so the robot can turn in place where it starts and ends (see
    :attr:`spawn_clearance`)."""
    explore_radius: float = 1.0
    """Critic map cells within this distance of the base are marked explored [m]."""
    goals_per_tile: int = 32
    """Training goals per tile, each with its geodesic field precomputed at construction (so a
    reset runs no Dijkstra); a reset draws one of its tile's goals and a spawn in range."""
    los_samples: int = 48
    """Points sampled on the base-goal segment for the line-of-sight (reachable) test [count]."""
    invalid_action: str = "raise"
    """Non-finite actions: ``"raise"`` (ValueError naming the envs) or ``"zero"`` (zero twist,
    counted in ``extras["log"]["invalid_actions"]``)."""
    render_depth: bool = True
    """Render depth frames. False leaves ``depth`` at zeros (the far-plane value is not
    meaningful then): for stages that train only the proprio-driven estimator, about twice as
    fast per step."""
    depth_backend: str = "auto"
    """Depth renderer and noise backend: ``"extrusion"`` (Warp: closed-form rays against the
    tile's vertical boxes, exact for guide terrains, fastest on CPU), ``"warp"``
    (``wp.mesh_query_ray`` on the merged mesh BVH, the reference), ``"torch"`` (pure torch,
    no Warp: any device) or ``"auto"`` (torch on CUDA or without Warp, else extrusion;
    ``guide.sensors.backends``)."""

    @property
    def step_dt(self) -> float:
        """Policy step [s]: locomotion sub-step times sub-steps (0.005 s x 20 = 0.1 s)."""
        return self.locomotion.dt * self.locomotion.substeps

    @property
    def prop_high_frames(self) -> int:
        """Length of the 200 Hz proprio history ``prop_high``: one policy step (20 frames)."""
        return self.locomotion.substeps

    @property
    def spawn_clearance(self) -> float:
        """Clearance of spawn and goal points from obstacles [m]: the larger of the terrain's
        ``spawn_clearance`` and the footprint circumradius plus ``spawn_margin``."""
        x0, x1 = self.locomotion.footprint_x
        reach = math.hypot(max(abs(x0), abs(x1)), self.locomotion.footprint_half_width)
        return max(self.terrain.spawn_clearance, reach + self.spawn_margin)

    @property
    def max_episode_steps(self) -> int:
        """Episode time limit in policy steps (600 for 60 s at 0.1 s)."""
        return int(round(self.episode_length_s / self.step_dt))

    def __post_init__(self) -> None:
        if self.invalid_action not in ("raise", "zero"):
            raise ConfigError(
                f"EnvConfig.invalid_action must be 'raise' or 'zero', got {self.invalid_action!r}"
            )
        if self.locomotion_backend not in ("surrogate", "mujoco", "mixed"):
            raise ConfigError(
                "EnvConfig.locomotion_backend must be 'surrogate', 'mujoco' or 'mixed', got "
                f"{self.locomotion_backend!r}"
            )
        if not 0.0 < self.mixed_mujoco_share < 1.0:
            raise ConfigError(
                f"EnvConfig.mixed_mujoco_share must be in (0, 1), got {self.mixed_mujoco_share!r}"
            )
        if self.depth_backend not in ("auto", "extrusion", "warp", "torch"):
            raise ConfigError(
                "EnvConfig.depth_backend must be 'auto', 'extrusion', 'warp' or 'torch', got "
                f"{self.depth_backend!r}"
            )
        if self.episode_length_s <= 0:
            raise ConfigError(
                f"EnvConfig.episode_length_s must be > 0 [s], got {self.episode_length_s}"
            )
        if self.prop_low_frames < 1 or self.depth_frames < 1 or self.goals_per_tile < 1:
            raise ConfigError(
                "EnvConfig.prop_low_frames, depth_frames and goals_per_tile must be >= 1"
            )
        if self.success_truncate_s < 0:
            raise ConfigError(
                f"EnvConfig.success_truncate_s must be >= 0 [s], got {self.success_truncate_s}"
            )
        if self.success_distance <= 0 or self.success_heading <= 0 or self.success_hold_s < 0:
            raise ConfigError(
                "EnvConfig needs success_distance > 0 [m], success_heading > 0 [rad] and "
                "success_hold_s >= 0 [s]"
            )


ENV_PRESETS: dict[str, EnvConfig] = {
    "default": EnvConfig(),
    "smoke": EnvConfig(
        curriculum=CurriculumConfig(terrain_levels=2, terrain_columns=2, max_init_level=1),
        episode_length_s=20.0,
        goals_per_tile=8,
    ),
    # training presets: success does not end the episode (see terminate_on_success)
    # cpu-ppo (plain PPO on a CPU): a ~1M-sample budget. Departures from the paper, each measured (cluttered-easy SR
    # over 64 episodes; docs/training.md): 20 s episodes instead of 60 s (a failed 60 s episode
    # spends 50 s wandering off, 10x fewer episodes end per rollout); a collision weight of -10
    # instead of -50 (at -50 the touches of an untrained policy outweigh all progress; SR
    # 1.6 % -> 10.9 % in 15 min); goals 1-6 m from the start (the goal curriculum needs a 60 %
    # success rate to widen the initial 1-3 m, which an hour on a CPU does not reach, and the
    # benchmarks ask 2-6 m).
    "cpu-ppo": EnvConfig(
        curriculum=CurriculumConfig(
            terrain_levels=5, terrain_columns=4, max_init_level=1, goal_distance_init=(1.0, 6.0)
        ),
        reward=RewardConfig(collision=-10.0),
        episode_length_s=20.0,
        terminate_on_success=False,
        success_truncate_s=2.0,
        randomize_first_time_limit=True,
    ),
    # cpu (the staged recipe: estimator, DAgger, PPO): the paper's rewards and 60 s episodes
    # (the benchmark's length, so no stage sees an episode time the benchmark does not); goals
    # start 1-6 m away (the benchmarks ask 2-12 m; the goal curriculum widens it)
    "cpu": EnvConfig(
        curriculum=CurriculumConfig(
            terrain_levels=5, terrain_columns=4, max_init_level=1, goal_distance_init=(1.0, 6.0)
        ),
        terminate_on_success=False,
        success_truncate_s=2.0,
        randomize_first_time_limit=True,
    ),
    "paper": EnvConfig(
        curriculum=CurriculumConfig(terrain_levels=10, terrain_columns=20, max_init_level=3),
        goals_per_tile=24,
        terminate_on_success=False,
        success_truncate_s=2.0,
        randomize_first_time_limit=True,
    ),
}


def get_env_config(name: str) -> EnvConfig:
    """The preset ``name`` from :data:`ENV_PRESETS`; unknown names raise ConfigError."""
    return select(ENV_PRESETS, name, "env preset")
