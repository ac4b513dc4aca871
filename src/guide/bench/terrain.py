"""Terrain figures: the per-tile cost of the layout pipeline, and the curriculum world build.

Per tile kind (``maze``, ``cluttered``: the nested level) and difficulty of
``cfg.terrain_levels`` (keyed by level x 100, ``"0"`` and ``"100"`` by default), on tiles of
the preset's ``TerrainConfig`` cycled over ``cfg.terrain_layouts`` seeds; each figure is the
median per-call time of :func:`~guide.bench.harness.time_call` [ms]:

- ``generate``: ``generate_layout(kind, level, seed)`` (boxes and the 0.05 m occupancy);
- ``critic_map``: a fresh tile's 60 x 60 critic map (its derived-map cache emptied first);
- ``mesh``: the tile's triangle mesh with the floor (never cached);
- ``distance_field_first``: a fresh tile's first geodesic field at the env's goal-field
  resolution (clearance, free mask and graph included: what a new tile costs);
- ``distance_field``: one more field on the tile's cached graph (a new goal on a known tile);
- ``spawn_goal``: ``sample_spawn_goal`` of one pair 2-8 m apart on a tile with cached maps.

``terrain_world_s`` (keyed by tiles) builds the preset's curriculum world as the env does:
every tile of ``terrain_levels x terrain_columns`` generated, then ``build_world`` [s].
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from guide.bench.harness import FIGURES, TERRAIN_KINDS, RunContext, put


def _fresh(layout: Any) -> Any:
    """``layout`` with its derived maps (occupancy pyramids, clearance, graphs) forgotten, so
    the next query pays a new tile's cost."""
    layout._cache.clear()
    return layout


def tile_calls(ctx: RunContext, kind: str, level: float) -> dict[str, Callable[[], Any]]:
    """``{figure name: one call}`` of the per-tile figures of ``kind`` at ``level``: the
    fresh-tile calls cycle over tiles whose caches they empty, the cached ones over a second
    set of the same tiles warmed here."""
    from guide.envs.build import FIELD_RESOLUTION
    from guide.terrain import generate_layout

    cfg = ctx.train_cfg.env.terrain
    seeds = [10_000 + ctx.cfg.seed * 1000 + i for i in range(ctx.cfg.terrain_layouts)]
    rng = np.random.default_rng(ctx.cfg.seed)

    def field(lay: Any, offset: float) -> Any:
        return lay.distance_field(np.full(2, lay.size / 2 + offset), resolution=FIELD_RESOLUTION)

    def spawn_goal(lay: Any) -> Any:
        return lay.sample_spawn_goal(rng, 1, 2.0, 8.0)

    warm = [generate_layout(kind, level, s, cfg) for s in seeds]
    for lay in warm:
        field(lay, 0.0)
        spawn_goal(lay)
    next_seed = itertools.cycle(seeds).__next__
    next_fresh = itertools.cycle([generate_layout(kind, level, s, cfg) for s in seeds]).__next__
    next_warm = itertools.cycle(warm).__next__
    return {
        "generate": lambda: generate_layout(kind, level, next_seed(), cfg),
        "critic_map": lambda: _fresh(next_fresh()).critic_map(),
        "mesh": lambda: next_warm().mesh(),
        "distance_field_first": lambda: field(_fresh(next_fresh()), 0.0),
        "distance_field": lambda: field(next_warm(), 1.0),
        "spawn_goal": lambda: spawn_goal(next_warm()),
    }


def measure(ctx: RunContext) -> None:
    """Fill the per-tile figures ``terrain_<name>_ms[kind][level %]`` and
    ``terrain_world_s[tiles]``."""
    if any(FIGURES[k].family == "terrain" and FIGURES[k].nested for k in ctx.results):
        for kind in TERRAIN_KINDS:
            for level in ctx.cfg.terrain_levels:
                for name, call in tile_calls(ctx, kind, level).items():
                    key = f"terrain_{name}_ms"
                    if key in ctx.results:
                        t = ctx.timing(call).median_s
                        put(ctx.results, key, round(100 * level), 1e3 * t, sub=kind)
    if "terrain_world_s" in ctx.results:
        world(ctx)


def world(ctx: RunContext) -> None:
    """Fill ``terrain_world_s[tiles]``: the preset's curriculum layouts and world."""
    from guide.envs.curriculum import curriculum_layouts
    from guide.terrain import build_world

    env_cfg = ctx.train_cfg.env
    grid = (env_cfg.curriculum.terrain_levels, env_cfg.curriculum.terrain_columns)

    def one() -> None:
        layouts = curriculum_layouts(env_cfg, ctx.cfg.seed)
        build_world(layouts, env_cfg.terrain, ctx.device, grid_shape=grid)

    put(ctx.results, "terrain_world_s", grid[0] * grid[1], ctx.timing(one).median_s)
