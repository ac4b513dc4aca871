"""``TerrainWorld``: many tiles packed into one world, legged_gym-style curriculum grid.

Tile ``(row, col)`` has its corner at world ``(row * pitch, col * pitch)`` with
``pitch = size + tile_gap``: rows (x) are difficulty levels, columns (y) kinds / variants, as in
legged_gym's terrain curriculum. Layouts stay tile-local; ``tile_origins`` maps them to world.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from guide.config.terrain import TerrainConfig
from guide.terrain.generate import KINDS, check_layout_args, generate_layout
from guide.terrain.layout import Layout
from guide.terrain.mesh import boxes_to_mesh


@dataclass(frozen=True, eq=False)
class TerrainWorld:
    """Tiles of one world and everything the sensors, robot and env need from them."""

    layouts: tuple[Layout, ...]
    """The T tile-local layouts, row-major over ``grid_shape`` (tile id = row * cols + col)."""
    grid_shape: tuple[int, int]
    """``(rows, cols)`` of the tile grid; rows = curriculum levels."""
    tile_size: float
    """Tile side [m]."""
    pitch: float
    """Distance between neighbouring tile corners [m] (tile_size + tile_gap)."""
    resolution: float
    """Occupancy cell side [m]."""
    tile_origins_np: np.ndarray
    """``(T, 2) float64`` world xy [m] of each tile's corner."""
    tile_origins: torch.Tensor
    """``(T, 2) float32`` on ``device``: the same origins as a tensor."""
    tile_rc: torch.Tensor
    """``(T, 2) long`` (row, col) of each tile, on ``device``."""
    tile_levels: torch.Tensor
    """``(T,) float32`` difficulty level of each tile, on ``device``."""
    tile_kinds: tuple[str, ...]
    """Kind (``"maze"`` / ``"cluttered"``) of each tile."""
    tile_is_maze: torch.Tensor
    """``(T,) bool`` on ``device``."""
    occupancy: torch.Tensor
    """``(T, H, W) bool`` tile occupancy at ``resolution`` on ``device`` (rows = y)."""
    critic_maps: torch.Tensor
    """``(T, 60, 60) float32`` critic occupancy maps on ``device``."""
    vertices: np.ndarray
    """``(V, 3) float32`` merged mesh vertices, world coordinates [m] (boxes + one floor)."""
    faces: np.ndarray
    """``(F, 3) int32`` merged mesh triangles (outward CCW)."""
    boxes_w: np.ndarray
    """``(K, 6) float32`` every obstacle box in world coordinates [m]."""
    box_tile: np.ndarray
    """``(K,) int32`` tile id of each world box."""
    device: torch.device
    """Device of the tensors."""

    @property
    def num_tiles(self) -> int:
        """Number of tiles T."""
        return len(self.layouts)

    @property
    def world_extent(self) -> tuple[float, float]:
        """World size ``(x, y)`` [m] covered by the tiles (from the origin)."""
        rows, cols = self.grid_shape
        return (rows - 1) * self.pitch + self.tile_size, (cols - 1) * self.pitch + self.tile_size

    def tile_index(self, row: int | torch.Tensor, col: int | torch.Tensor) -> int | torch.Tensor:
        """Tile id ``row * cols + col`` (ints or long tensors; rows/cols are clamped)."""
        rows, cols = self.grid_shape
        if isinstance(row, torch.Tensor) or isinstance(col, torch.Tensor):
            r = torch.as_tensor(row, device=self.device).clamp(0, rows - 1)
            c = torch.as_tensor(col, device=self.device).clamp(0, cols - 1)
            return (r * cols + c).long()
        if not (0 <= row < rows and 0 <= col < cols):
            raise ValueError(f"tile (row {row}, col {col}) outside the {rows} x {cols} grid")
        return int(row) * cols + int(col)

    def to_world(self, tile_ids: torch.Tensor, xy_tile: torch.Tensor) -> torch.Tensor:
        """World xy ``(N, 2)`` of tile-local points ``xy_tile (N, 2)`` [m] in ``tile_ids (N,)``."""
        return xy_tile + self.tile_origins[tile_ids].to(xy_tile.dtype)

    def to_tile(self, tile_ids: torch.Tensor, xy_w: torch.Tensor) -> torch.Tensor:
        """Tile-local xy ``(N, 2)`` of world points ``xy_w (N, 2)`` [m] in ``tile_ids (N,)``."""
        return xy_w - self.tile_origins[tile_ids].to(xy_w.dtype)


def curriculum_layouts(
    num_rows: int,
    num_cols: int,
    kinds: Sequence[str] = KINDS,
    seed: int = 0,
    cfg: TerrainConfig | None = None,
    level_range: tuple[float, float] = (0.0, 1.0),
) -> list[Layout]:
    """Layouts of a curriculum grid, row-major: row r has level
    ``lo + (hi - lo) * r / (num_rows - 1)``, column c has kind ``kinds[c % len(kinds)]``, and
    every tile its own seed derived from ``(seed, r, c)``."""
    if num_rows < 1 or num_cols < 1:
        raise ValueError(f"need num_rows, num_cols >= 1, got {num_rows} x {num_cols}")
    if not kinds:
        raise ValueError(f"kinds must name at least one of {KINDS}")
    lo, hi = level_range
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"level_range must satisfy 0 <= lo <= hi <= 1, got {level_range}")
    out = []
    seeds = np.random.SeedSequence(int(seed)).generate_state(num_rows * num_cols, dtype=np.uint32)
    for r in range(num_rows):
        level = lo + (hi - lo) * (r / (num_rows - 1) if num_rows > 1 else 0.0)
        for c in range(num_cols):
            kind = kinds[c % len(kinds)]
            check_layout_args(kind, level, 0)
            out.append(generate_layout(kind, level, int(seeds[r * num_cols + c]), cfg))
    return out


def build_world(
    layouts: Sequence[Layout],
    cfg: TerrainConfig | None = None,
    device: str | torch.device = "cpu",
    grid_shape: tuple[int, int] | None = None,
) -> TerrainWorld:
    """Pack tile-local ``layouts`` (row-major) into one world.

    Args:
        layouts: T layouts, all with the same size and resolution.
        cfg: gives ``tile_gap`` (default: the first layout's config).
        device: where the tensors live.
        grid_shape: ``(rows, cols)`` with rows * cols == T (default ``(1, T)``).
    """
    layouts = tuple(layouts)
    if not layouts:
        raise ValueError("build_world needs at least one layout")
    cfg = layouts[0].config if cfg is None else cfg
    rows, cols = (1, len(layouts)) if grid_shape is None else tuple(int(v) for v in grid_shape)
    if rows * cols != len(layouts):
        raise ValueError(f"grid_shape {grid_shape} does not hold {len(layouts)} layouts")
    size, res = layouts[0].size, layouts[0].resolution
    for k, lay in enumerate(layouts):
        if lay.size != size or lay.resolution != res or lay.shape != layouts[0].shape:
            raise ValueError(
                f"layout {k} has size {lay.size} m / resolution {lay.resolution} m; all layouts "
                f"of a world must match layout 0 ({size} m / {res} m)"
            )
    device = torch.device(device)
    pitch = size + cfg.tile_gap
    t = len(layouts)
    rc = np.stack(np.divmod(np.arange(t), cols), 1)
    origins = rc.astype(np.float64) * pitch  # x = row * pitch, y = col * pitch
    boxes_w = np.concatenate([lay.boxes for lay in layouts]).astype(np.float32)
    box_tile = np.concatenate(
        [np.full(len(lay.boxes), k, dtype=np.int32) for k, lay in enumerate(layouts)]
    )
    boxes_w[:, [0, 2]] += origins[box_tile, 0:1].astype(np.float32)
    boxes_w[:, [1, 3]] += origins[box_tile, 1:2].astype(np.float32)
    ext_x, ext_y = (rows - 1) * pitch + size, (cols - 1) * pitch + size
    vertices, faces = boxes_to_mesh(boxes_w, floor=(0.0, 0.0, ext_x, ext_y))
    occ = torch.from_numpy(np.stack([lay.occupancy for lay in layouts])).to(device)
    critic = torch.from_numpy(np.stack([lay.critic_map() for lay in layouts])).to(device)
    return TerrainWorld(
        layouts=layouts,
        grid_shape=(rows, cols),
        tile_size=size,
        pitch=pitch,
        resolution=res,
        tile_origins_np=origins,
        tile_origins=torch.as_tensor(origins, dtype=torch.float32, device=device),
        tile_rc=torch.as_tensor(rc, dtype=torch.long, device=device),
        tile_levels=torch.tensor(
            [lay.level for lay in layouts], dtype=torch.float32, device=device
        ),
        tile_kinds=tuple(lay.kind for lay in layouts),
        tile_is_maze=torch.tensor([lay.kind == "maze" for lay in layouts], device=device),
        occupancy=occ,
        critic_maps=critic,
        vertices=vertices,
        faces=faces,
        boxes_w=boxes_w,
        box_tile=box_tile,
        device=device,
    )
