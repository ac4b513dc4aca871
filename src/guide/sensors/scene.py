"""Static scenes the depth renderer casts rays against.

A scene is a flat floor at ``floor_z`` plus axis-aligned vertical boxes, split into tiles, and
the same geometry as one triangle mesh (world coordinates). :class:`BoxScene` is the minimal
container; :func:`as_scene` adapts a ``guide.terrain.TerrainWorld``, a ``guide.terrain.Layout``
or any object exposing the same fields.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

# Triangles of a box with corners indexed by (x, y, z) bits: i = xbit + 2*ybit + 4*zbit.
# Four sides and the top, outward winding; the bottom lies on the floor and is omitted.
_BOX_FACES = np.array(
    [
        [0, 4, 6], [0, 6, 2],  # x = xmin
        [1, 3, 7], [1, 7, 5],  # x = xmax
        [0, 1, 5], [0, 5, 4],  # y = ymin
        [2, 6, 7], [2, 7, 3],  # y = ymax
        [4, 5, 7], [4, 7, 6],  # z = zmax (top)
    ],
    dtype=np.int32,
)  # fmt: skip


def box_mesh(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of boxes ``(K, 6)`` = [xmin, ymin, xmax, ymax, zmin, zmax] [m].

    Returns ``vertices (8K, 3) float32`` and ``faces (10K, 3) int32`` (no bottom faces)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
    bits = np.arange(8)
    xs = np.where(bits & 1, b[:, None, 2], b[:, None, 0])
    ys = np.where(bits & 2, b[:, None, 3], b[:, None, 1])
    zs = np.where(bits & 4, b[:, None, 5], b[:, None, 4])
    verts = np.stack([xs, ys, zs], axis=-1).reshape(-1, 3).astype(np.float32)
    faces = (_BOX_FACES[None] + 8 * np.arange(len(b))[:, None, None]).reshape(-1, 3)
    return verts, faces.astype(np.int32)


def floor_mesh(
    tile_origins: np.ndarray, tile_size: float, floor_z: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """One upward-facing quad (2 triangles) per tile ``[origin, origin + tile_size]^2`` at
    height ``floor_z`` [m]. Returns ``vertices (4T, 3) float32`` and ``faces (2T, 3) int32``."""
    o = np.asarray(tile_origins, dtype=np.float64).reshape(-1, 2)
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64) * tile_size
    xy = o[:, None, :] + corners[None]
    verts = np.concatenate([xy, np.full(xy.shape[:2] + (1,), floor_z)], axis=-1)
    faces = (
        np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)[None]
        + 4 * np.arange(len(o))[:, None, None]
    )
    return verts.reshape(-1, 3).astype(np.float32), faces.reshape(-1, 3).astype(np.int32)


@dataclass(frozen=True)
class BoxScene:
    """Floor plus vertical boxes, in world coordinates, grouped into tiles."""

    vertices: np.ndarray
    """``(V, 3)`` float32 mesh vertices [m], world frame."""
    faces: np.ndarray
    """``(F, 3)`` int32 triangle vertex indices."""
    boxes_w: np.ndarray
    """``(K, 6)`` float32 boxes [xmin, ymin, xmax, ymax, zmin, zmax] [m], world frame."""
    box_tile: np.ndarray
    """``(K,)`` int64 tile index of each box."""
    tile_origins: np.ndarray
    """``(T, 2)`` float32 world xy of each tile's corner [m]."""
    floor_z: float = 0.0
    """Height of the flat floor [m]."""

    @property
    def num_tiles(self) -> int:
        """Number of tiles T."""
        return int(len(self.tile_origins))

    @property
    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices, faces)``."""
        return self.vertices, self.faces

    @classmethod
    def from_boxes(
        cls,
        boxes_w: np.ndarray,
        box_tile: np.ndarray | None = None,
        tile_origins: np.ndarray | None = None,
        tile_size: float = 12.0,
        floor_z: float = 0.0,
    ) -> BoxScene:
        """Scene of ``boxes_w (K, 6)`` [m] with a floor quad of side ``tile_size`` [m] under each
        tile; one tile at the origin when ``tile_origins`` is None."""
        boxes = np.asarray(boxes_w, dtype=np.float32).reshape(-1, 6)
        if tile_origins is None:
            tile_origins = np.zeros((1, 2), dtype=np.float32)
        origins = np.asarray(tile_origins, dtype=np.float32).reshape(-1, 2)
        tiles = (
            np.zeros(len(boxes), dtype=np.int64)
            if box_tile is None
            else np.asarray(box_tile, dtype=np.int64).reshape(-1)
        )
        bv, bf = box_mesh(boxes)
        fv, ff = floor_mesh(origins, tile_size, floor_z)
        verts = np.concatenate([fv, bv], axis=0)
        faces = np.concatenate([ff, bf + len(fv)], axis=0)
        return cls(verts, faces, boxes, tiles, origins, float(floor_z))


def _np(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def as_scene(world: Any) -> BoxScene:
    """Adapt ``world`` to a :class:`BoxScene`.

    Accepts a :class:`BoxScene`; a ``guide.terrain.Layout`` (``boxes`` and ``mesh()`` in tile
    coordinates, one tile at the origin); or any object with ``boxes_w``, ``box_tile``,
    ``tile_origins`` and a mesh given as ``mesh`` (a ``(vertices, faces)`` pair or a method
    returning one) or as ``vertices`` / ``faces`` attributes (e.g. ``TerrainWorld``).
    Raises ValueError naming the missing field otherwise.
    """
    if isinstance(world, BoxScene):
        return world
    floor_z = float(getattr(world, "floor_z", 0.0))
    if hasattr(world, "boxes_w"):
        boxes = _np(world.boxes_w).astype(np.float32).reshape(-1, 6)
        if not hasattr(world, "box_tile") or not hasattr(world, "tile_origins"):
            raise ValueError("world has boxes_w but lacks box_tile / tile_origins")
        tiles = _np(world.box_tile).astype(np.int64).reshape(-1)
        origins = _np(world.tile_origins).astype(np.float32).reshape(-1, 2)
    elif hasattr(world, "boxes"):  # a single Layout, tile coordinates
        boxes = _np(world.boxes).astype(np.float32).reshape(-1, 6)
        tiles = np.zeros(len(boxes), dtype=np.int64)
        origins = np.zeros((1, 2), dtype=np.float32)
    else:
        raise ValueError(
            f"cannot render {type(world).__name__}: expected a BoxScene, a TerrainWorld "
            "(boxes_w, box_tile, tile_origins, mesh) or a Layout (boxes, mesh())"
        )
    mesh = getattr(world, "mesh", None)
    if callable(mesh):
        mesh = mesh()
    if mesh is None and hasattr(world, "vertices") and hasattr(world, "faces"):
        mesh = (world.vertices, world.faces)
    if mesh is None:
        raise ValueError(f"{type(world).__name__} exposes no mesh (mesh or vertices/faces)")
    if isinstance(mesh, dict):
        mesh = (mesh["vertices"], mesh["faces"])
    verts = _np(mesh[0]).astype(np.float32).reshape(-1, 3)
    faces = _np(mesh[1]).astype(np.int32).reshape(-1, 3)
    if len(tiles) != len(boxes):
        raise ValueError(f"box_tile has {len(tiles)} entries for {len(boxes)} boxes")
    if len(tiles) and (tiles.min() < 0 or tiles.max() >= len(origins)):
        raise ValueError(f"box_tile must index tile_origins (0..{len(origins) - 1})")
    return BoxScene(verts, faces, boxes, tiles, origins, floor_z)
