"""Construction of NavEnv's world-dependent parts (built at construction, rebuilt by
``set_episodes``): the terrain world, the goal distance fields, the collision map, the
locomotion backend, the depth renderer and noise, the terms and the observation builder."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from guide.config.env import EnvConfig
from guide.envs.episodes import EpisodeSchedule
from guide.envs.observations import ObservationBuilder
from guide.envs.terms import EpisodeTerms
from guide.envs.world import GoalFields
from guide.robot.collision import CollisionMap
from guide.terrain import build_world

#: Resolution of the goal distance fields [m] (the 0.05 m occupancy pooled x2).
FIELD_RESOLUTION = 0.1


@dataclasses.dataclass
class EnvParts:
    """The world-dependent parts of one env (see :func:`build_parts`)."""

    world: Any
    """``TerrainWorld`` of the tiles."""
    goals: GoalFields
    """Goal candidates (curriculum) or the episodes' goals, with their distance fields."""
    collision: CollisionMap
    """Occupancy queries of the locomotion backend (``env_tile`` is the env's ``tile``)."""
    locomotion: Any
    """The ``LocomotionBackend`` (``EnvConfig.locomotion_backend``)."""
    renderer: Any
    """Depth renderer (``EnvConfig.depth_backend``), None with ``render_depth`` off."""
    depth_noise: Any
    """Per-env depth noise (its own seed)."""
    terms: EpisodeTerms
    observer: ObservationBuilder


def build_parts(
    cfg: EnvConfig,
    layouts: list[Any],
    grid_shape: tuple[int, int] | None,
    tile: torch.Tensor,
    seed: int,
    schedule: EpisodeSchedule | None,
) -> EnvParts:
    """Build the parts of an env of ``tile.shape[0]`` envs on the tiles ``layouts``.

    Args:
        cfg: the env config.
        layouts: the tiles' layouts (curriculum grid row-major, or the episodes' layouts).
        grid_shape: ``(levels, columns)`` of the curriculum grid, None for fixed episodes.
        tile: ``(N,)`` long: the env's tile tensor (shared with the collision map).
        seed: run seed (goal candidates, locomotion, depth noise).
        schedule: the fixed episodes (their goals are the goal fields), None for curricula.

    Raises:
        ValueError: the locomotion backend's step does not match ``cfg``.
    """
    from guide.sensors.backends import make_depth_noise, make_renderer

    n, dev = int(tile.shape[0]), tile.device
    world = build_world(layouts, cfg.terrain, dev, grid_shape=grid_shape)
    fields = dict(resolution=FIELD_RESOLUTION, radius=cfg.terrain.robot_radius, device=dev,
                  clearance=cfg.spawn_clearance)  # fmt: skip
    if schedule is None:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
        goals = GoalFields.for_tiles(world.layouts, cfg.goals_per_tile, rng, **fields)
    else:
        goals = GoalFields.for_goals(world.layouts, schedule.tile_of, schedule.goals_xy(), **fields)
    collision = CollisionMap.from_world(world, tile)
    locomotion = _locomotion(cfg, world, tile, seed, collision)
    loco_dt = locomotion.dt * locomotion.substeps
    if abs(loco_dt - cfg.step_dt) > 1e-9 or locomotion.substeps != cfg.prop_high_frames:
        raise ValueError(
            f"the {cfg.locomotion_backend} backend steps {locomotion.substeps} x "
            f"{locomotion.dt} s per policy step; the env expects {cfg.prop_high_frames} "
            f"x {cfg.locomotion.dt} s (EnvConfig.locomotion)"
        )
    renderer = (
        make_renderer(cfg.camera, world, dev, cfg.depth_backend) if cfg.render_depth else None
    )
    depth_noise = make_depth_noise(
        cfg.depth_noise, n, seed + 7, dev, cfg.camera.far, cfg.depth_backend
    )
    return EnvParts(
        world=world,
        goals=goals,
        collision=collision,
        locomotion=locomotion,
        renderer=renderer,
        depth_noise=depth_noise,
        terms=EpisodeTerms(cfg, world, goals, dev, idle_envs=schedule is not None),
        observer=ObservationBuilder(cfg, world),
    )


def _locomotion(
    cfg: EnvConfig, world: Any, tile: torch.Tensor, seed: int, collision: CollisionMap
) -> Any:
    """The ``LocomotionBackend`` of ``cfg.locomotion_backend`` on the envs of ``tile (N,)``;
    ``"mixed"``: the surrogate on the first envs and MuJoCo on the last ``mixed_mujoco_share``,
    each on its own collision view (a slice of ``tile``, written in place by the env)."""
    from guide.robot.surrogate import SurrogateLocomotion

    n, dev = int(tile.shape[0]), tile.device

    def mujoco(k: int, view: CollisionMap) -> Any:
        from guide.robot.mujoco_backend import MujocoLocomotion

        return MujocoLocomotion(cfg.mujoco, k, dev, seed, view, world=world)

    if cfg.locomotion_backend == "mujoco":
        return mujoco(n, collision)
    if cfg.locomotion_backend == "surrogate":
        return SurrogateLocomotion(cfg.locomotion, n, dev, seed, collision)
    from guide.envs.mixed_locomotion import MixedLocomotion

    if n < 2:
        raise ValueError(f"the mixed locomotion backend needs at least 2 envs, got {n}")
    k = min(max(int(round(n * cfg.mixed_mujoco_share)), 1), n - 1)
    first = SurrogateLocomotion(cfg.locomotion, n - k, dev, seed, collision.view(0, n - k))
    return MixedLocomotion([first, mujoco(k, collision.view(n - k, n))])
