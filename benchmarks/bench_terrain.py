"""Layout generation time per tile: maps + mesh + distance fields, maze / cluttered, easy / hard.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_terrain.py [--seeds 10] [--json FILE]

Per (kind, level) and seed it times, on a fresh layout: generate_layout (boxes + 0.05 m
occupancy), critic_map (0.1 m -> 60 x 60), mesh (with floor), the first distance field at
0.05 m (includes building the footprint graph) and at 0.1 m, then a cached distance field at
each resolution (what an episode reset pays), sample_spawn_goal for one pair, and
build_world for a 10 x 4 curriculum grid. Prints medians in milliseconds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from guide.terrain import build_world, curriculum_layouts, generate_layout

SETTINGS = (("maze", 0.0), ("maze", 1.0), ("cluttered", 0.0), ("cluttered", 1.0))


def _ms(fn) -> tuple[float, object]:
    t = time.perf_counter()
    out = fn()
    return (time.perf_counter() - t) * 1e3, out


def bench(seeds: int) -> dict:
    results: dict = {}
    for kind, level in SETTINGS:
        rows: dict[str, list[float]] = {}
        for seed in range(seeds):
            t_gen, lay = _ms(lambda: generate_layout(kind, level, 1000 + seed))  # noqa: B023
            goal = np.array([6.0, 6.0])
            timings = {
                "generate": t_gen,
                "critic_map": _ms(lay.critic_map)[0],
                "mesh": _ms(lay.mesh)[0],
                "field_first_0.05": _ms(lambda: lay.distance_field(goal))[0],  # noqa: B023
                "field_first_0.1": _ms(lambda: lay.distance_field(goal, resolution=0.1))[0],  # noqa: B023
                "field_0.05": _ms(lambda: lay.distance_field(goal + 1))[0],  # noqa: B023
                "field_0.1": _ms(lambda: lay.distance_field(goal + 1, resolution=0.1))[0],  # noqa: B023
            }
            rng = np.random.default_rng(seed)
            timings["spawn_goal_0.1"] = _ms(
                lambda: lay.sample_spawn_goal(rng, 1, 2.0, 8.0, resolution=0.1)  # noqa: B023
            )[0]
            timings["tile_total"] = sum(
                timings[k] for k in ("generate", "critic_map", "mesh", "field_first_0.05")
            )
            for k, v in timings.items():
                rows.setdefault(k, []).append(v)
        results[f"{kind}@{level:g}"] = {k: float(np.median(v)) for k, v in rows.items()}
    t_world, world = _ms(
        lambda: build_world(curriculum_layouts(10, 4, seed=0), device="cpu", grid_shape=(10, 4))
    )
    results["build_world_10x4_ms"] = t_world
    results["build_world_10x4_triangles"] = int(len(world.faces))
    return results


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10, help="layouts per (kind, level)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = p.parse_args()
    res = bench(args.seeds)
    keys = list(next(iter(v for v in res.values() if isinstance(v, dict))).keys())
    print(f"median ms over {args.seeds} seeds (noisy: shared CPU)")
    print(f"{'setting':<14}" + "".join(f"{k:>17}" for k in keys))
    for name, row in res.items():
        if isinstance(row, dict):
            print(f"{name:<14}" + "".join(f"{row[k]:>17.2f}" for k in keys))
    print(
        f"build_world 10x4 curriculum grid: {res['build_world_10x4_ms']:.0f} ms, "
        f"{res['build_world_10x4_triangles']} triangles"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
