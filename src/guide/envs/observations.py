"""Observation terms of NavEnv as pure batched functions (no env state, no Python loops).

Frames: ``_w`` world, ``_l`` tile-local (world minus the tile's corner), ``_b`` body (x forward,
y left). Poses are ``[x, y, yaw]`` with yaw counter-clockwise from +x [m, m, rad].
"""

from __future__ import annotations

import math

import torch

# the critic vector's layout is part of the contract; re-exported here for the env's readers
from guide.contracts import CRITIC_VEC_DIM as CRITIC_VEC_DIM
from guide.contracts import CRITIC_VEC_SLICES as CRITIC_VEC_SLICES


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap angles to [-pi, pi) [rad], any shape."""
    return torch.remainder(a + math.pi, 2.0 * math.pi) - math.pi


def relative_pose(
    target_xy: torch.Tensor, target_yaw: torch.Tensor, base_xy: torch.Tensor, base_yaw: torch.Tensor
) -> torch.Tensor:
    """A target pose expressed in the base's body frame.

    Args:
        target_xy: (N, 2) target position, any planar frame [m].
        target_yaw: (N,) target yaw in that frame [rad].
        base_xy: (N, 2) base position in the same frame [m].
        base_yaw: (N,) base yaw in the same frame [rad].

    Returns:
        (N, 3) ``[x_b, y_b, yaw_b]``: target position in the body frame [m] and the wrapped
        yaw difference ``target_yaw - base_yaw`` [rad].
    """
    d = target_xy - base_xy
    c, s = torch.cos(base_yaw), torch.sin(base_yaw)
    x_b = c * d[:, 0] + s * d[:, 1]
    y_b = -s * d[:, 0] + c * d[:, 1]
    return torch.stack([x_b, y_b, wrap_angle(target_yaw - base_yaw)], dim=-1)


def push_frame(history: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
    """Append ``frame`` (N, ...) as the newest entry of ``history`` (N, K, ...).

    Returns a *new* tensor (the oldest entry dropped), so observations handed out earlier are
    never modified in place.
    """
    return torch.cat([history[:, 1:], frame.unsqueeze(1)], dim=1)


def push_frames(history: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """Append ``frames`` (N, M, ...) (oldest first) to ``history`` (N, K, ...), K >= M; new tensor."""
    m = frames.shape[1]
    return torch.cat([history[:, m:], frames], dim=1)


def grid_index(
    xy_l: torch.Tensor, resolution: float, shape: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Row (y) and column (x) indices of tile-local points on a grid with corner at (0, 0).

    Args:
        xy_l: (..., 2) tile-local points [m].
        resolution: cell size [m].
        shape: grid ``(H, W)``; indices are clamped into it.

    Returns:
        ``(rows, cols)`` long tensors of shape ``(...)``.
    """
    col = torch.floor(xy_l[..., 0] / resolution).long().clamp_(0, shape[1] - 1)
    row = torch.floor(xy_l[..., 1] / resolution).long().clamp_(0, shape[0] - 1)
    return row, col


def lookup(
    grids: torch.Tensor, grid_ids: torch.Tensor, xy_l: torch.Tensor, resolution: float
) -> torch.Tensor:
    """Read per-env grid values at tile-local points.

    Args:
        grids: (G, H, W) stack of grids (rows = y, cols = x), corner at tile-local (0, 0).
        grid_ids: (N,) long, which grid each env reads.
        xy_l: (N, P, 2) or (N, 2) tile-local points [m].
        resolution: grid cell size [m].

    Returns:
        (N, P) or (N,) values (points outside the grid read the nearest border cell).
    """
    row, col = grid_index(xy_l, resolution, (grids.shape[1], grids.shape[2]))
    if row.dim() == 2:
        return grids[grid_ids[:, None], row, col]
    return grids[grid_ids, row, col]


def line_of_sight(
    occupancy: torch.Tensor,
    tile_ids: torch.Tensor,
    a_l: torch.Tensor,
    b_l: torch.Tensor,
    resolution: float,
    samples: int,
) -> torch.Tensor:
    """Whether the straight segment a -> b crosses no occupied cell, for every env at once.

    Args:
        occupancy: (T, H, W) bool occupancy of the tiles (rows = y, cols = x).
        tile_ids: (N,) long tile of each env.
        a_l: (N, 2) segment start, tile-local [m].
        b_l: (N, 2) segment end, tile-local [m].
        resolution: occupancy cell size [m].
        samples: points sampled uniformly on the segment (both ends included).

    Returns:
        (N,) bool. Exact for segments shorter than ``samples * resolution``; longer segments
        are sampled more sparsely (callers only test segments up to a few metres).
    """
    t = torch.linspace(0.0, 1.0, samples, device=a_l.device, dtype=a_l.dtype)
    pts = a_l[:, None, :] + (b_l - a_l)[:, None, :] * t[None, :, None]
    return ~lookup(occupancy, tile_ids, pts, resolution).any(dim=1)


def disk_offsets(radius_cells: float, device: torch.device | str) -> torch.Tensor:
    """(K, 2) integer (row, col) offsets of the cells within ``radius_cells`` of a centre cell."""
    r = int(math.floor(radius_cells))
    ar = torch.arange(-r, r + 1, device=device)
    dr, dc = torch.meshgrid(ar, ar, indexing="ij")
    keep = (dr**2 + dc**2) <= radius_cells**2 + 1e-9
    return torch.stack([dr[keep], dc[keep]], dim=-1)


def mark_explored(
    explored: torch.Tensor, xy_l: torch.Tensor, cell_size: float, offsets: torch.Tensor
) -> torch.Tensor:
    """Mark the map cells near each base as explored (in place) and return ``explored``.

    Args:
        explored: (N, Hm, Wm) float 0/1 explored-region map (rows = y, cols = x), corner (0, 0).
        xy_l: (N, 2) tile-local base positions [m].
        cell_size: map cell size [m] (12 m / 60 = 0.2 m).
        offsets: (K, 2) long cell offsets from :func:`disk_offsets`.
    """
    n, hm, wm = explored.shape
    row, col = grid_index(xy_l, cell_size, (hm, wm))
    rr = (row[:, None] + offsets[None, :, 0]).clamp_(0, hm - 1)
    cc = (col[:, None] + offsets[None, :, 1]).clamp_(0, wm - 1)
    flat = explored.view(n, hm * wm)
    flat.scatter_(1, rr * wm + cc, 1.0)
    return explored


def critic_vector(
    frame: torch.Tensor,
    lin_vel_b: torch.Tensor,
    reachable: torch.Tensor,
    goal_b: torch.Tensor,
    spawn_b: torch.Tensor,
    a_max: torch.Tensor,
    da_max: torch.Tensor,
    contacts: torch.Tensor,
) -> torch.Tensor:
    """The privileged critic vector of the paper's Appendix C, in the order of
    ``guide.contracts.CRITIC_VEC_FIELDS`` (:data:`CRITIC_VEC_SLICES`).

    ``[p_t (46), v_b (3), I_reach (1), g_t (3), s_t (3), a_max (3), da_max (3), contacts (4)]``
    -> (N, 66) float32.
    """
    return torch.cat(
        [
            frame,
            lin_vel_b,
            reachable.float()[:, None],
            goal_b,
            spawn_b,
            a_max,
            da_max,
            contacts.float(),
        ],
        dim=-1,
    )
