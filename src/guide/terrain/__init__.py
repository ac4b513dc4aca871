"""Seeded maze and cluttered tiles, their maps and queries, and worlds tiled from them.

``generate_layout(kind, level, seed)`` builds a :class:`Layout`; ``build_world(layouts, cfg,
device)`` packs many into a :class:`TerrainWorld` (torch tensors; torch is imported only
there). numpy / scipy only otherwise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from guide.terrain.generate import (
    KINDS,
    generate_layout,
    layout_from_boxes,
    maze_cells_for_level,
    maze_from_passages,
)
from guide.terrain.grid import GridGraph
from guide.terrain.layout import Layout, SpawnGoal
from guide.terrain.mesh import boxes_to_mesh

if TYPE_CHECKING:
    from guide.terrain.world import TerrainWorld, build_world, curriculum_layouts

__all__ = [
    "KINDS",
    "GridGraph",
    "Layout",
    "SpawnGoal",
    "TerrainWorld",
    "boxes_to_mesh",
    "build_world",
    "curriculum_layouts",
    "generate_layout",
    "layout_from_boxes",
    "maze_from_passages",
    "maze_cells_for_level",
]


def __getattr__(name: str) -> Any:
    # The world module imports torch; load it only when asked for.
    if name in ("TerrainWorld", "build_world", "curriculum_layouts"):
        from guide.terrain import world

        return getattr(world, name)
    raise AttributeError(f"module 'guide.terrain' has no attribute {name!r}")
