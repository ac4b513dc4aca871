"""``guide demo``: the quick-start job (train on CPU for a bounded time, evaluate, report).

Every field of :class:`guide.workflows.demo.DemoConfig` is a flag, e.g.
``guide demo --out report --minutes 12 --settings cluttered-easy maze-easy``.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    import tyro

    from guide.workflows.demo import DemoConfig, run_demo

    cfg = tyro.cli(DemoConfig, args=list(sys.argv[1:] if argv is None else argv), prog="guide demo")
    report = run_demo(cfg)
    print(f"report written to {report}")
    return 0
