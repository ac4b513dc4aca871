"""Terrain configuration: tile geometry, maze and clutter generation, footprint, world tiling.

Imports nothing else of guide. All lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

from guide.config.base import ConfigError


@dataclass(frozen=True)
class TerrainConfig:
    """Geometry of one 12 m x 12 m tile and how maze / cluttered layouts are generated."""

    size: float = 12.0
    """Side of the square tile [m]."""
    resolution: float = 0.05
    """Occupancy grid cell [m] (collisions, geodesic distance). Every box edge lies on it."""
    critic_resolution: float = 0.1
    """Cell of the critic's terrain map before downsampling [m] (paper: 0.1 m)."""
    critic_map_size: int = 60
    """Side of the downsampled critic map [cells] (paper: 60 x 60 over the tile)."""
    wall_thickness: float = 0.1
    """Maze wall and clutter wall thickness [m]; snapped to a multiple of 2 * resolution."""
    wall_height: float = 1.5
    """Height of every obstacle box [m]; >= 1 m so walls occlude depth."""
    border_thickness: float = 0.1
    """Thickness of the wall around the tile [m] (both kinds)."""
    maze_cells_easy: int = 4
    """Maze grid side (R = C) at level 0 [cells]."""
    maze_cells_hard: int = 8
    """Maze grid side (R = C) at level 1 [cells]; cell size = size / cells (1.5 m at 8)."""
    clutter_count_easy: int = 6
    """Number of clutter pieces (alleys, L-corners, pillars) attempted at level 0."""
    clutter_count_hard: int = 36
    """Number of clutter pieces attempted at level 1 (density rises linearly with level)."""
    clutter_weights: tuple[float, float, float] = (0.3, 0.35, 0.35)
    """Relative frequency of (alley, L-corner, pillar) pieces."""
    alley_length: tuple[float, float] = (2.0, 4.0)
    """Range of alley wall length [m]."""
    alley_width: tuple[float, float] = (0.8, 1.2)
    """Range of the free width between an alley's two walls [m]; lower end >= min_passage."""
    corner_arm: tuple[float, float] = (1.0, 2.5)
    """Range of each arm length of an L-shaped corner [m]."""
    pillar_side: tuple[float, float] = (0.2, 0.6)
    """Range of a square pillar's side [m]."""
    min_passage: float = 0.8
    """Smallest gap kept between two separate clutter pieces or a piece and the border [m];
    > 2 * robot_radius, which keeps the footprint-inflated free space connected."""
    clutter_attempts: int = 40
    """Placement attempts per requested clutter piece before giving up on it."""
    robot_radius: float = 0.3
    """Footprint radius used to inflate obstacles [m] (Lite3 torso half-diagonal ~0.30 m)."""
    spawn_clearance: float = 0.35
    """Clearance from any obstacle required at sampled spawn and goal points [m]
    (>= robot_radius)."""
    spawn_goal_tries: int = 32
    """Goal candidates tried per requested pair before sample_spawn_goal gives up."""
    tile_gap: float = 0.0
    """Gap between neighbouring tiles in a world [m]; 0 lets border walls touch."""

    def __post_init__(self) -> None:
        def pos(name: str) -> None:
            if not getattr(self, name) > 0:
                raise ConfigError(f"TerrainConfig.{name} must be > 0, got {getattr(self, name)}")

        for name in (
            "size",
            "resolution",
            "critic_resolution",
            "wall_thickness",
            "wall_height",
            "border_thickness",
            "robot_radius",
        ):
            pos(name)
        if self.critic_map_size < 1:
            raise ConfigError(
                f"TerrainConfig.critic_map_size must be >= 1, got {self.critic_map_size}"
            )
        for name in ("size", "critic_resolution"):
            ratio = getattr(self, name) / self.resolution
            if abs(ratio - round(ratio)) > 1e-6:
                raise ConfigError(
                    f"TerrainConfig.{name} ({getattr(self, name)}) must be a multiple of "
                    f"resolution ({self.resolution})"
                )
        if not 2 <= self.maze_cells_easy <= self.maze_cells_hard:
            raise ConfigError(
                "TerrainConfig needs 2 <= maze_cells_easy <= maze_cells_hard, got "
                f"{self.maze_cells_easy}, {self.maze_cells_hard}"
            )
        if not 0 <= self.clutter_count_easy <= self.clutter_count_hard:
            raise ConfigError(
                "TerrainConfig needs 0 <= clutter_count_easy <= clutter_count_hard, got "
                f"{self.clutter_count_easy}, {self.clutter_count_hard}"
            )
        if (
            len(self.clutter_weights) != 3
            or min(self.clutter_weights) < 0
            or sum(self.clutter_weights) <= 0
        ):
            raise ConfigError(
                "TerrainConfig.clutter_weights must be 3 non-negative numbers (alley, corner, "
                f"pillar) with a positive sum, got {self.clutter_weights}"
            )
        for name in ("alley_length", "alley_width", "corner_arm", "pillar_side"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ConfigError(f"TerrainConfig.{name} must be (lo, hi) with 0 < lo <= hi")
        if self.min_passage <= 2 * self.robot_radius:
            raise ConfigError(
                f"TerrainConfig.min_passage ({self.min_passage}) must exceed 2 * robot_radius "
                f"({2 * self.robot_radius}) or clutter could wall the robot in"
            )
        if self.alley_width[0] < self.min_passage:
            raise ConfigError(
                f"TerrainConfig.alley_width lower end ({self.alley_width[0]}) must be >= "
                f"min_passage ({self.min_passage})"
            )
        if self.spawn_clearance < self.robot_radius:
            raise ConfigError(
                f"TerrainConfig.spawn_clearance ({self.spawn_clearance}) must be >= robot_radius "
                f"({self.robot_radius})"
            )
        if self.tile_gap < 0:
            raise ConfigError(f"TerrainConfig.tile_gap must be >= 0, got {self.tile_gap}")
        if self.clutter_attempts < 1 or self.spawn_goal_tries < 1:
            raise ConfigError("TerrainConfig.clutter_attempts and spawn_goal_tries must be >= 1")
        cell = self.size / self.maze_cells_hard
        if cell - self.wall_thickness <= 2 * self.robot_radius:
            raise ConfigError(
                f"maze corridors ({cell - self.wall_thickness:.3f} m at {self.maze_cells_hard} "
                f"cells) must be wider than 2 * robot_radius ({2 * self.robot_radius} m)"
            )

    @property
    def grid_cells(self) -> int:
        """Occupancy grid side H = W [cells] (240 at 12 m / 0.05 m)."""
        return int(round(self.size / self.resolution))
