"""Occupancy-grid collision queries for the locomotion backends.

A :class:`CollisionMap` holds the tiles' occupancy grids (rows = y, cols = x, cell (0, 0)'s corner
at the tile origin) and which tile each env walks on. Points outside their env's tile count as
occupied (every tile has a border wall, so nothing legal is ever out there).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from scipy import ndimage


class CollisionMap:
    """Batched point-in-obstacle queries against per-tile occupancy grids.

    Args:
        occupancy: ``(T, H, W)`` bool, True = obstacle; rows along world y, columns along x.
        tile_origins: ``(T, 2)`` world xy of each tile's cell (0, 0) corner [m].
        resolution: grid cell size [m].
        env_tile: ``(N,)`` long, the tile index of each env.
    """

    def __init__(
        self,
        occupancy: torch.Tensor,
        tile_origins: torch.Tensor,
        resolution: float,
        env_tile: torch.Tensor,
    ) -> None:
        if occupancy.dim() != 3:
            raise ValueError(f"occupancy must be (T, H, W), got {tuple(occupancy.shape)}")
        tiles = occupancy.shape[0]
        if tile_origins.shape != (tiles, 2):
            raise ValueError(
                f"tile_origins must be ({tiles}, 2) to match occupancy, got "
                f"{tuple(tile_origins.shape)}"
            )
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0 [m], got {resolution}")
        self.device = occupancy.device
        self.occupancy = occupancy.to(torch.bool)
        self._flat = self.occupancy.reshape(-1)
        self.tile_origins = tile_origins.to(device=self.device, dtype=torch.float32)
        self.resolution = float(resolution)
        self.num_tiles, self.height, self.width = (int(s) for s in occupancy.shape)
        self._clearance = self._clearance_field().reshape(-1)
        self._env_tile = torch.zeros(0, dtype=torch.long, device=self.device)
        self.env_tile = env_tile

    @classmethod
    def from_world(cls, world: Any, env_tile: torch.Tensor) -> CollisionMap:
        """Build from a ``guide.terrain.TerrainWorld`` (its ``occupancy``, ``tile_origins`` and
        grid resolution) and the ``(N,)`` tile index of each env."""
        occ = torch.as_tensor(world.occupancy)
        origins = torch.as_tensor(world.tile_origins, dtype=torch.float32, device=occ.device)
        res = getattr(world, "resolution", None)
        if res is None:
            cfg = getattr(world, "cfg", None)
            res = getattr(cfg, "resolution", None)
        if res is None:
            layouts = getattr(world, "layouts", None)
            if layouts:
                res = layouts[0].resolution
        if res is None:
            raise ValueError("world has no grid resolution (world.resolution / world.cfg)")
        return cls(occ, origins, float(res), env_tile)

    @property
    def env_tile(self) -> torch.Tensor:
        """``(N,)`` long tile index of each env (settable, e.g. when the curriculum moves it)."""
        return self._env_tile

    @env_tile.setter
    def env_tile(self, value: torch.Tensor) -> None:
        value = torch.as_tensor(value, device=self.device).to(torch.long).reshape(-1)
        if value.numel() and (int(value.min()) < 0 or int(value.max()) >= self.num_tiles):
            raise ValueError(
                f"env_tile entries must be in [0, {self.num_tiles - 1}], got range "
                f"[{int(value.min())}, {int(value.max())}]"
            )
        self._env_tile = value

    @property
    def num_envs(self) -> int:
        return int(self._env_tile.shape[0])

    def view(self, start: int, stop: int) -> CollisionMap:
        """The same map for envs ``[start, stop)`` only: its ``env_tile`` is a view of this
        one's (in-place writes to either show in both); grids and fields are shared."""
        if not 0 <= start < stop <= self.num_envs:
            raise ValueError(f"envs [{start}, {stop}) are not within [0, {self.num_envs})")
        part = copy.copy(self)
        part._env_tile = self._env_tile[start:stop]
        return part

    def _clearance_field(self) -> torch.Tensor:
        """``(T, H, W)`` lower bound of the distance from any point of a cell to the nearest
        obstacle cell or the tile edge [m] (Euclidean distance transform of the free cells)."""
        occ = self.occupancy.cpu().numpy()
        padded = np.pad(occ, ((0, 0), (1, 1), (1, 1)), constant_values=True)
        dist = np.stack([ndimage.distance_transform_edt(~tile) for tile in padded])[:, 1:-1, 1:-1]
        # centre-to-centre distance minus half a cell diagonal on both ends
        lower = np.clip(dist * self.resolution - np.sqrt(2.0) * self.resolution, 0.0, None)
        return torch.as_tensor(lower, dtype=torch.float32, device=self.device)

    def _cells(self, xy_w: torch.Tensor, tiles: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        extra = xy_w.dim() - 2
        t = tiles.view(-1, *([1] * extra))
        origin = self.tile_origins[tiles].view(-1, *([1] * extra), 2)
        cell = torch.floor((xy_w - origin) / self.resolution).to(torch.long)
        col, row = cell[..., 0], cell[..., 1]
        inside = (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        flat = (t * self.height + row.clamp(0, self.height - 1)) * self.width + col.clamp(
            0, self.width - 1
        )
        return flat, inside

    def _tiles(self, xy_w: torch.Tensor, env_ids: torch.Tensor | None) -> torch.Tensor:
        tiles = self._env_tile if env_ids is None else self._env_tile[env_ids]
        if xy_w.shape[-1] != 2 or xy_w.dim() < 2 or xy_w.shape[0] != tiles.shape[0]:
            raise ValueError(
                f"xy_w must be ({tiles.shape[0]}, ..., 2) (one row per env), got "
                f"{tuple(xy_w.shape)}"
            )
        return tiles

    def clearance(self, xy_w: torch.Tensor, env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """Lower bound of the distance from world points to the nearest obstacle [m].

        Args:
            xy_w: ``(N, ..., 2)`` world xy [m] (first dim = envs, or the envs ``env_ids``).
            env_ids: optional ``(M,)`` long subset of envs.
        Returns:
            ``(N, ...)`` float32, 0 in or next to obstacles and outside the tile.
        """
        flat, inside = self._cells(xy_w, self._tiles(xy_w, env_ids))
        return torch.where(inside, self._clearance[flat], torch.zeros((), device=self.device))

    def occupied(self, xy_w: torch.Tensor, env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """Whether world points lie in an obstacle cell of their env's tile.

        Args:
            xy_w: ``(N, ..., 2)`` world xy [m]; the first dim indexes envs (all envs, or the
                envs ``env_ids`` in that order).
            env_ids: optional ``(M,)`` long subset of envs that ``xy_w``'s first dim refers to.
        Returns:
            ``(N, ...)`` bool, True where occupied or outside the tile.
        """
        return self.occupied_in_tiles(xy_w, self._tiles(xy_w, env_ids))

    def occupied_in_tiles(self, xy_w: torch.Tensor, tiles: torch.Tensor) -> torch.Tensor:
        """:meth:`occupied` with the tile of each row given directly: ``xy_w (M, ..., 2)``,
        ``tiles (M,)`` long (no validation; the hot loop of the backends)."""
        flat, inside = self._cells(xy_w, tiles)
        return self._flat[flat] | ~inside
