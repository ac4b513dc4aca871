"""``guide bench``: measure every hot path at several sizes; print a table, write JSON.

    guide bench [--json FILE] [--sizes 64,256,1024] [--quick] [--device cpu|cuda]
                [--only KEY,...] [--preset cpu] [--repeats 5] [--threads 2] [--list]

``--quick`` (about two minutes on 2 cores) uses sizes 64,256 (whole training iterations at
64), 3 repeats and short loops; explicit options override it. ``--list`` prints the figure
keys. With ``--device cuda`` the default sizes are 256,1024,2048. See docs/performance.md for
what each figure means.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging

from guide.bench import FIGURES, format_table, get_bench_config, run_benchmarks, save_results
from guide.bench.harness import resolve_only
from guide.config.base import require_device

log = logging.getLogger(__name__)

CUDA_SIZES = (256, 1024, 2048)
"""Default ``--sizes`` with ``--device cuda`` (the paper trains 2,048 envs on one GPU)."""


def _int_list(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated positive integers, got {text!r}"
        ) from None
    if not vals or any(v < 1 for v in vals):
        raise argparse.ArgumentTypeError(
            f"expected comma-separated positive integers, got {text!r}"
        )
    return vals


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="guide bench",
        description="Measure every hot path at several sizes; print a table, write JSON.",
    )
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    p.add_argument("--sizes", type=_int_list, default=None, help="N values, e.g. 64,256,1024")
    p.add_argument("--train-sizes", type=_int_list, default=None,
                   help="N values of the whole-iteration figures (default: --sizes)")  # fmt: skip
    p.add_argument("--actor-batches", type=_int_list, default=None, help="default 1,2048")
    p.add_argument("--quick", action="store_true", help="small sizes, few repeats (~2 min)")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    p.add_argument("--only", default="", help="comma-separated figure keys (see --list)")
    p.add_argument("--preset", default=None, help="training preset measured (default: cpu)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats per figure")
    p.add_argument("--threads", type=int, default=None, help="torch threads (0: default)")
    p.add_argument("--depth-threads", type=int, default=None, help="threads per depth launch")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--list", action="store_true", help="print the figure keys and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.list:
        for key, fig in FIGURES.items():
            print(f"{key:<34} [{fig.unit}] by {fig.keyed_by}: {fig.text}")
        return 0
    require_device(args.device)
    only = tuple(k for k in args.only.split(",") if k.strip())
    resolve_only(only)  # unknown keys fail before anything is built
    cfg = get_bench_config("quick" if args.quick else "full")
    changes = {
        "sizes": args.sizes,
        "train_sizes": args.train_sizes,
        "actor_batches": args.actor_batches,
        "preset": args.preset,
        "repeats": args.repeats,
        "threads": args.threads,
        "depth_threads": args.depth_threads,
        "seed": args.seed,
    }
    if args.device.startswith("cuda") and args.sizes is None and not args.quick:
        changes["sizes"] = CUDA_SIZES  # the GPU path at paper scale
    changes = {k: v for k, v in changes.items() if v is not None}
    if args.sizes is not None and args.train_sizes is None:
        changes["train_sizes"] = None  # follow --sizes
    cfg = dataclasses.replace(cfg, device=args.device, only=only, **changes)
    results = run_benchmarks(cfg)
    print(format_table(results))
    if args.json:
        path = save_results(results, args.json)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
