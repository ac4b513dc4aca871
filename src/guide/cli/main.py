"""``guide <verb> [args]`` - dispatch to ``guide.cli.<verb>.main(argv)``.

Verbs are imported lazily so ``guide terrain`` does not pay for torch networks or Warp.
"""

from __future__ import annotations

import importlib
import logging
import sys

VERBS = {
    "train": "train a policy (PPO + Multi-Critic + spatial anchors)",
    "eval": "evaluate a checkpoint or a baseline on the benchmark settings",
    "export": "export a checkpoint's actor to ONNX with metadata",
    "bench": "measure throughput of every hot path",
    "terrain": "generate and render a maze / cluttered layout",
    "play": "roll out a policy or scripted commands and plot / render what the robot sees",
    "gait": "walk the Lite3 model and plot joint angles, contacts and base velocity",
    "demo": "the quick-start job: train on CPU for a bounded time, evaluate, write a report",
}


def _usage() -> str:
    width = max(map(len, VERBS))
    lines = ["usage: guide <verb> [options]   (guide <verb> --help for options)", "", "verbs:"]
    lines += [f"  {name:<{width}}  {text}" for name, text in VERBS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS:
        print(f"guide: unknown verb {verb!r}; valid verbs: {', '.join(VERBS)}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    module = importlib.import_module(f"guide.cli.{verb}")
    from guide.config.base import ConfigError

    try:
        return int(module.main(rest) or 0)
    except ConfigError as err:
        print(f"guide {verb}: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
