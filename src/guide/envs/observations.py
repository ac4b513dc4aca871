"""Observations of NavEnv: pure batched terms (no env state, no Python loops) and the
:class:`ObservationBuilder` that assembles the observation dict (actor and critic groups).

Frames: ``_w`` world, ``_l`` tile-local (world minus the tile's corner), ``_b`` body (x forward,
y left). Poses are ``[x, y, yaw]`` with yaw counter-clockwise from +x [m, m, rad].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

# the critic vector's layout is part of the contract; re-exported here for the env's readers
from guide.contracts import CRITIC_VEC_DIM as CRITIC_VEC_DIM
from guide.contracts import CRITIC_VEC_SLICES as CRITIC_VEC_SLICES
from guide.contracts import observation_shapes

if TYPE_CHECKING:
    from guide.config.env import EnvConfig
    from guide.envs.state import EpisodeState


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


Reachable = Callable[[torch.Tensor, torch.Tensor, "torch.Tensor | None"], torch.Tensor]
"""``reachable(xy_l (M, 2), d_euc (M,), ids (M,) | None) -> (M,) bool`` (``I_reach``)."""


class ObservationBuilder:
    """Assembles NavEnv's observation dict from its episode state.

    Actor: ``prop_low (N, 10, 46)`` / ``prop_high (N, 20, 46)`` proprio histories, ``depth
    (N, 8, 30, 43)`` history, ``goal0 (N, 3)``; critic: ``critic_vec (N, 66)``, ``critic_maps
    (N, 2, 60, 60)`` (the tile's critic map, the explored map); anchors: ``vel_b``, ``goal_b``,
    ``spawn_b`` (N, 3). Histories are newest-last; a reset env's are its first frame repeated.

    Args:
        cfg: the env config.
        world: the env's ``TerrainWorld`` (tile frames and critic maps).
    """

    def __init__(self, cfg: EnvConfig, world: Any) -> None:
        self.cfg = cfg
        self.world = world
        self.shapes = observation_shapes(cfg)

    def render(self, renderer: Any, noise: Any, state: EpisodeState) -> torch.Tensor:
        """``(N, 30, 43)`` preprocessed depth at the base poses (zeros without a renderer)."""
        from guide.sensors import preprocess_depth

        if renderer is not None:
            depth_m = renderer.render(state.base_pos_w, state.base_rot_w, state.tile)
            return preprocess_depth(depth_m, self.cfg.camera, noise)
        n = state.tile.shape[0]
        return torch.zeros((n, *self.shapes["depth"][1:]), device=state.tile.device)

    def build(
        self,
        state: EpisodeState,
        depth: torch.Tensor,
        frames: torch.Tensor | None,
        first_frame: torch.Tensor | None,
        reset_ids: torch.Tensor,
        prev: dict[str, torch.Tensor],
        reachable: Reachable,
    ) -> dict[str, torch.Tensor]:
        """The observation dict after a step, or after a full reset.

        Args:
            state: the env state (base already placed; read only).
            depth: ``(N, 30, 43)`` this step's preprocessed depth (:meth:`render`).
            frames: ``(N, 20, 46)`` the step's proprio frames, or None after a full reset.
            first_frame: ``(N, 46)`` the current frame without stepping (a reset's history
                filler); needed after a full reset or when ``reset_ids`` is not empty.
            reset_ids: ``(M,)`` envs reset in this step (fresh, repeated histories).
            prev: the previous observations (histories to push onto; unused on a full reset).
            reachable: ``I_reach`` of envs (recomputed for all on a full reset, else for the
                reset envs; the others keep ``state.reachable`` of the step).
        """
        cfg = self.cfg
        if frames is None:  # full reset: every history is the first frame repeated
            prop_low = first_frame[:, None].repeat(1, cfg.prop_low_frames, 1)
            prop_high = first_frame[:, None].repeat(1, cfg.prop_high_frames, 1)
            depth_hist = depth[:, None].repeat(1, cfg.depth_frames, 1, 1)
        else:
            prop_high = frames[:, -cfg.prop_high_frames :].clone()
            prop_low = push_frame(prev["prop_low"], frames[:, -1])
            depth_hist = push_frame(prev["depth"], depth)
            if reset_ids.numel():
                f = first_frame[reset_ids, None]
                prop_low[reset_ids] = f.expand(-1, cfg.prop_low_frames, -1)
                prop_high[reset_ids] = f.expand(-1, cfg.prop_high_frames, -1)
                depth_hist[reset_ids] = depth[reset_ids, None].expand(-1, cfg.depth_frames, -1, -1)
        s = state
        xy_l = self.world.to_tile(s.tile, s.base_pos_w[:, :2])
        goal_b = relative_pose(s.goal_l[:, :2], s.goal_l[:, 2], xy_l, s.base_yaw)
        spawn_b = relative_pose(s.spawn_l[:, :2], s.spawn_l[:, 2], xy_l, s.base_yaw)
        if frames is None:
            reach = reachable(xy_l, torch.linalg.vector_norm(goal_b[:, :2], dim=-1), None)
        else:  # unchanged since the step's progress except for the envs that were just reset
            reach = s.reachable.clone()
            if reset_ids.numel():
                d = torch.linalg.vector_norm(goal_b[reset_ids, :2], dim=-1)
                reach[reset_ids] = reachable(xy_l[reset_ids], d, reset_ids)
        critic_vec = critic_vector(
            prop_low[:, -1], s.lin_vel_b, reach, goal_b, spawn_b, s.a_max, s.da_max,
            s.foot_contacts,
        )  # fmt: skip
        maps = torch.stack([self.world.critic_maps[s.tile], s.explored], dim=1)
        return {
            "prop_low": prop_low,
            "prop_high": prop_high,
            "depth": depth_hist,
            "goal0": s.goal0.clone(),
            "critic_vec": critic_vec,
            "critic_maps": maps,
            "vel_b": s.lin_vel_b.clone(),
            "goal_b": goal_b,
            "spawn_b": spawn_b,
        }
