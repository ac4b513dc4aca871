"""Run the whole benchmark suite (``guide bench``) and keep its JSON under benchmarks/results/.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/run_all.py            # full: N = 64, 256, 1024
    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/run_all.py --quick    # ~2 min on 2 quiet cores
    .venv/bin/python benchmarks/run_all.py --device cuda --sizes 256 1024 2048

Every option is ``guide bench``'s (see ``guide bench --help``). Without ``--json`` the result
goes to ``benchmarks/results/<UTC date>[-quick][-cuda].json``. A part's breakdown is its
family: ``guide bench --only env`` (``guide bench --list``).
"""

from __future__ import annotations

import datetime
import logging
import sys
from pathlib import Path

from guide.cli.bench import main as bench_main

RESULTS = Path(__file__).resolve().parent / "results"


def default_path(argv: list[str]) -> Path:
    """``results/<UTC date>[-quick][-cuda].json`` for these ``guide bench`` arguments."""
    date = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    name = date + ("-quick" if "--quick" in argv else "")
    dev = ""
    for i, a in enumerate(argv):
        if a == "--device" and i + 1 < len(argv):
            dev = argv[i + 1]
        elif a.startswith("--device="):
            dev = a.split("=", 1)[1]
    if dev.startswith("cuda"):
        name += "-cuda"
    return RESULTS / f"{name}.json"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not any(a == "--json" or a.startswith("--json=") for a in argv):
        argv += ["--json", str(default_path(argv))]
    return bench_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
