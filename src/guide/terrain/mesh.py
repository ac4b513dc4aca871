"""Triangle meshes of axis-aligned obstacle boxes (for ray casting), vectorised over boxes."""

from __future__ import annotations

import numpy as np

# Box corners: 0..3 at zmin counter-clockwise from (xmin, ymin), 4..7 the same at zmax.
# Triangles wind counter-clockwise seen from outside (normals point out of the box).
_TOP_AND_SIDES = np.array(
    [
        [4, 5, 6], [4, 6, 7],  # +z
        [0, 1, 5], [0, 5, 4],  # -y
        [1, 2, 6], [1, 6, 5],  # +x
        [2, 3, 7], [2, 7, 6],  # +y
        [3, 0, 4], [3, 4, 7],  # -x
    ],
    dtype=np.int32,
)  # fmt: skip
_BOTTOM = np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int32)  # -z


def boxes_to_mesh(
    boxes: np.ndarray,
    floor: tuple[float, float, float, float] | None = None,
    bottoms: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of ``boxes`` plus an optional floor rectangle at z = 0.

    Args:
        boxes: ``(K, 6)`` ``[xmin, ymin, xmax, ymax, zmin, zmax]`` [m].
        floor: ``(xmin, ymin, xmax, ymax)`` [m] of an upward-facing floor quad, or None.
        bottoms: also emit each box's bottom face (hidden on a floor; off by default).

    Returns:
        ``vertices (V, 3) float32`` [m] and ``faces (F, 3) int32``, outward-facing
        counter-clockwise winding; ``V = 8K (+4)``, ``F = 10K (12K with bottoms) (+2)``.
    """
    b = np.asarray(boxes, dtype=np.float32).reshape(-1, 6)
    x0, y0, x1, y1, z0, z1 = (b[:, k] for k in range(6))
    xs = np.stack([x0, x1, x1, x0, x0, x1, x1, x0], 1)
    ys = np.stack([y0, y0, y1, y1, y0, y0, y1, y1], 1)
    zs = np.stack([z0, z0, z0, z0, z1, z1, z1, z1], 1)
    verts = np.stack([xs, ys, zs], -1).reshape(-1, 3)
    tri = np.concatenate([_TOP_AND_SIDES, _BOTTOM]) if bottoms else _TOP_AND_SIDES
    faces = (tri[None] + 8 * np.arange(len(b), dtype=np.int32)[:, None, None]).reshape(-1, 3)
    if floor is not None:
        fx0, fy0, fx1, fy1 = (float(v) for v in floor)
        fv = np.array([[fx0, fy0, 0], [fx1, fy0, 0], [fx1, fy1, 0], [fx0, fy1, 0]], np.float32)
        ff = np.array([[0, 1, 2], [0, 2, 3]], np.int32) + len(verts)
        verts = np.concatenate([verts, fv])
        faces = np.concatenate([faces, ff])
    return verts.astype(np.float32), faces.astype(np.int32)
