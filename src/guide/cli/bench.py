"""``guide bench``: measure every hot path at several sizes; print a table, write JSON.

    guide bench [--json FILE] [--sizes 64 256 1024] [--quick] [--device cpu|cuda]
                [--only KEY_OR_FAMILY ...] [--preset cpu] [--repeats 5] [--threads 2] [--list]

The flags are the fields of :class:`Args` (tyro); those of
:class:`guide.bench.config.BenchConfig` carry no prefix (``--sizes``, ``--train-sizes``,
``--actor-batches``, ``--mujoco-sizes``, ``--repeats``, ``--only``, ...), lists as separate
words (``--sizes 64 256``). ``--quick`` (about two minutes on 2 cores) starts from the
``quick`` preset -- sizes 64 256 (whole training iterations at 64), 3 repeats, short loops --
instead of ``full``; explicit options override either, and ``--sizes`` without
``--train-sizes`` sets both. With ``--device cuda`` the default sizes are 256 1024 2048.
``--list`` prints the figure keys. See docs/performance.md for what each figure means.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from typing import Annotated

import tyro

from guide.bench import FIGURES, format_table, get_bench_config, run_benchmarks, save_results
from guide.bench.config import BenchConfig
from guide.bench.harness import resolve_only
from guide.config.base import check_device_name, require_device

log = logging.getLogger(__name__)

CUDA_SIZES = (256, 1024, 2048)
"""Default ``--sizes`` with ``--device cuda`` (the paper trains 2,048 envs on one GPU)."""


@dataclasses.dataclass(frozen=True)
class Args:
    """Measure every hot path at several sizes; print a table, write JSON."""

    bench: Annotated[BenchConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=BenchConfig
    )
    """What is measured and how (flags without a prefix; defaults from the ``full`` or, with
    --quick, the ``quick`` preset)."""
    json: str | None = None
    """Write the figures to this JSON file."""
    list: bool = False
    """Print the figure keys and exit."""


@dataclasses.dataclass(frozen=True)
class _Defaults:
    """The flags that choose the defaults of the others (read first, the rest ignored; the
    values of ``--sizes`` are checked by the second pass)."""

    quick: bool = False
    device: str = "cpu"
    sizes: tuple[str, ...] | None = None


def default_config(quick: bool, device: str, sizes_given: bool) -> BenchConfig:
    """The harness settings before the explicit flags: the ``quick`` or ``full`` preset on
    ``device``, at :data:`CUDA_SIZES` on CUDA (full, without ``--sizes``); with ``--sizes``
    the whole-iteration figures follow it."""
    cfg = dataclasses.replace(get_bench_config("quick" if quick else "full"), device=device)
    if device.startswith("cuda") and not quick and not sizes_given:
        cfg = dataclasses.replace(cfg, sizes=CUDA_SIZES)  # the GPU path at paper scale
    if sizes_given:
        cfg = dataclasses.replace(cfg, train_sizes=None)  # follow --sizes
    return cfg


def parse(argv: list[str] | None = None) -> Args:
    """``guide bench``'s arguments: the defaults (:func:`default_config`) from ``--quick``,
    ``--device`` and ``--sizes``, then every flag over them. tyro exits 2 on a malformed
    command line (0 on --help); a bad device name or value raises ConfigError."""
    argv = list(sys.argv[1:] if argv is None else argv)
    early = [a for a in argv if a not in ("-h", "--help")]  # the help is the second pass's
    first, _ = tyro.cli(_Defaults, args=early, prog="guide bench", return_unknown_args=True)
    check_device_name(first.device)  # the one message of a bad device, before BenchConfig's
    base = default_config(first.quick, first.device, first.sizes is not None)
    return tyro.cli(Args, args=argv, prog="guide bench", default=Args(bench=base))


def main(argv: list[str] | None = None) -> int:
    """Run ``guide bench``; returns the exit status."""
    args = parse(argv)
    if args.list:
        for key, fig in FIGURES.items():
            print(f"{key:<34} [{fig.unit}] by {fig.keyed_by}: {fig.text}")
        return 0
    cfg = args.bench
    require_device(cfg.device)
    resolve_only(cfg.only)  # unknown keys fail before anything is built
    results = run_benchmarks(cfg)
    print(format_table(results))
    if args.json:
        path = save_results(results, args.json)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
