"""Depth camera throughput: rays/s and frames/s of both backends, and the noise pipeline's cost.

Usage::

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/bench_depth.py [--sizes 64 256 1024]
        [--threads 2] [--torch-threads T] [--seconds 2] [--json FILE]

Columns: wall time per render call, rays/s and frames/s from it, rays per CPU-second of the
process (all threads; the figure least disturbed by other processes on shared cores), the
cost of noise + preprocess_depth relative to one render, and (extrusion rows) the share of
pixels within 1 cm of the warp reference.

Scene: a 2 x 4 guide.terrain world (maze and cluttered tiles at level 1) when guide.terrain is
importable, else synthetic mazes / clutter (guide.sensors.testing). Poses: free cells of each
env's tile, 0.35 m high, random yaw, +-0.05 rad roll / pitch. Each figure is the best of
repeated timed loops of at least ``--seconds`` (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from functools import partial

import numpy as np
import torch

from guide.config.sensors import CameraConfig, DepthNoiseConfig
from guide.sensors.noise import DepthNoise
from guide.sensors.preprocess import preprocess_depth
from guide.sensors.renderer import DepthRenderer
from guide.sensors.testing import clutter_boxes, maze_boxes, random_poses, tiled_scene


def make_world():
    try:
        from guide.terrain import build_world, generate_layout

        specs = [("maze", 1.0, s) for s in range(4)] + [("cluttered", 1.0, s) for s in range(4)]
        layouts = [generate_layout(k, lv, s) for k, lv, s in specs]
        world = build_world(layouts, device="cpu", grid_shape=(2, 4))
        return world, layouts, "guide.terrain world 2x4 (4 maze + 4 cluttered, level 1)"
    except Exception as err:  # terrain missing or broken: synthetic scene
        tiles = [maze_boxes(8, s) for s in range(4)] + [clutter_boxes(26, s) for s in range(4)]
        return tiled_scene(tiles, cols=4), None, f"synthetic 8 tiles ({err.__class__.__name__})"


def make_poses(world, layouts, n, seed=0):
    _, rot, tiles = random_poses(n, 8, seed, cols=4)
    if layouts is None:
        pos, _, _ = random_poses(n, 8, seed, cols=4)
        return torch.as_tensor(pos), torch.as_tensor(rot), torch.as_tensor(tiles)
    rng = np.random.default_rng(seed)
    xy = np.empty((n, 2))
    for t in range(len(layouts)):
        ids = np.nonzero(tiles == t)[0]
        free = np.argwhere(layouts[t].free_mask(0.3))
        ij = free[rng.integers(len(free), size=len(ids))]
        xy[ids] = (ij[:, ::-1] + 0.5) * layouts[t].resolution + world.tile_origins_np[t]
    pos = np.concatenate([xy, np.full((n, 1), 0.35)], 1)
    return (torch.as_tensor(pos, dtype=torch.float32), torch.as_tensor(rot),
            torch.as_tensor(tiles))  # fmt: skip


def best_time(fn, seconds: float, sync=None) -> tuple[float, float]:
    """Best wall time per call [s] over repeated loops of >= 0.2 s, and the process CPU time
    per call [s] of that loop (all threads; robust to other processes sharing the cores)."""
    fn()
    best, best_cpu = float("inf"), float("inf")
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end or best == float("inf"):
        t, c = time.perf_counter(), time.process_time()
        reps = 0
        while reps < 3 or time.perf_counter() - t < 0.2:
            fn()
            reps += 1
        if sync:
            sync()
        wall = (time.perf_counter() - t) / reps
        if wall < best:
            best, best_cpu = wall, (time.process_time() - c) / reps
    return best, best_cpu


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--threads", type=int, default=2, help="CPU threads per launch")
    ap.add_argument(
        "--torch-threads",
        type=int,
        default=None,
        help="torch intra-op threads (default: --threads); preprocess_depth runs in torch",
    )
    ap.add_argument("--seconds", type=float, default=2.0, help="timing budget per figure [s]")
    ap.add_argument("--cuda-sizes", type=int, nargs="+", default=[256, 1024, 2048, 8192])
    ap.add_argument("--json", default=None, help="write the figures to this file")
    args = ap.parse_args(argv)

    torch_threads = args.torch_threads or args.threads
    torch.set_num_threads(torch_threads)
    cam = CameraConfig()
    world, layouts, scene_desc = make_world()
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"torch {torch.__version__} ({torch_threads} threads); Warp threads per launch "
          f"{args.threads}")  # fmt: skip
    print(f"scene: {scene_desc}; {cam.crop_height}x{cam.crop_width} rays per frame")
    res: dict = {
        "scene": scene_desc,
        "threads": args.threads,
        "torch_threads": torch_threads,
        "rays_per_frame": cam.crop_height * cam.crop_width,
    }
    hdr = f"{'device':6} {'backend':10} {'N':>6} {'ms/batch':>9} {'Mrays/s':>8} {'frames/s':>9} "
    hdr += f"{'Mrays/cpu-s':>12} {'noise+pre/render':>17} {'<=1cm %':>8}"
    print(hdr)
    for dev in devices:
        sizes = args.sizes if dev == "cpu" else args.cuda_sizes
        sync = torch.cuda.synchronize if dev == "cuda" else None
        rs = {b: DepthRenderer(cam, world, dev, backend=b, num_threads=args.threads)
              for b in ("warp", "extrusion")}  # fmt: skip
        for n in sizes:
            pos, rot, tiles = (x.to(dev) for x in make_poses(world, layouts, n))
            noise = DepthNoise(DepthNoiseConfig(), n, seed=0, device=dev, num_threads=args.threads)
            ref = rs["warp"].render(pos, rot, tiles)
            fast = rs["extrusion"].render(pos, rot, tiles)
            close = float(((fast - ref).abs() <= 0.01).float().mean()) * 100
            half = args.seconds / 2
            t_noise, c_noise = best_time(partial(noise, ref), half, sync)
            t_pre, c_pre = best_time(partial(preprocess_depth, ref, cam), half, sync)
            t_all, c_all = best_time(partial(preprocess_depth, ref, cam, noise), half, sync)
            for b, r in rs.items():
                t, cpu = best_time(partial(r.render, pos, rot, tiles), args.seconds, sync)
                res.setdefault(f"depth_render_cpu_ms/{dev}/{b}", {})[str(n)] = cpu * 1e3
                rays = n * r.rays_per_frame / t
                key = f"{dev}/{b}"
                res.setdefault(f"depth_rays_per_s/{key}", {})[str(n)] = rays
                res.setdefault(f"depth_frames_per_s/{key}", {})[str(n)] = n / t
                res.setdefault(f"depth_rays_per_cpu_s/{key}", {})[str(n)] = (
                    n * r.rays_per_frame / cpu
                )
                res.setdefault(f"depth_noise_pre_over_render/{key}", {})[str(n)] = t_all / t
                print(f"{dev:6} {b:10} {n:6d} {t * 1e3:9.2f} {rays / 1e6:8.2f} {n / t:9.0f} "
                      f"{n * r.rays_per_frame / cpu / 1e6:12.2f} {t_all / t:17.2f} "
                      f"{close if b == 'extrusion' else 100.0:8.2f}")  # fmt: skip
            res.setdefault(f"depth_extrusion_within_1cm_pct/{dev}", {})[str(n)] = close
            res.setdefault(f"depth_noise_ms/{dev}", {})[str(n)] = t_noise * 1e3
            res.setdefault(f"depth_preprocess_ms/{dev}", {})[str(n)] = t_pre * 1e3
            res.setdefault(f"depth_noise_preprocess_ms/{dev}", {})[str(n)] = t_all * 1e3
            res.setdefault(f"depth_noise_preprocess_cpu_ms/{dev}", {})[str(n)] = c_all * 1e3
            print(f"{dev:6} {'pipeline':10} {n:6d} wall ms: noise {t_noise * 1e3:.2f}, preprocess "
                  f"{t_pre * 1e3:.2f}, both {t_all * 1e3:.2f}; cpu ms: noise {c_noise * 1e3:.2f}, "
                  f"preprocess {c_pre * 1e3:.2f}, both {c_all * 1e3:.2f}")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
        print(f"wrote {args.json}")
    return res


if __name__ == "__main__":
    main()
