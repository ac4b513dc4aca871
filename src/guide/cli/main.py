"""``guide [--debug] <verb> [args]`` - dispatch to ``guide.cli.<verb>.main(argv)``.

Verbs are imported lazily so ``guide terrain`` does not pay for torch networks or Warp.

Errors (:mod:`guide.cli.errors`): the project's own errors -- ``ConfigError`` /
``DeviceError`` / ``CheckpointError`` / other ``ValueError`` of a bad argument, unreadable or
unwritable paths, a full disk, Ctrl-C -- print one line ``guide <verb>: <message>`` on stderr
and exit with

- 0: done;
- 1: the environment failed while working (disk full, another OS error, training diverged);
- 2: bad input (unknown verb / option / preset / field, value out of range, corrupt or
  mismatching checkpoint, unknown or absent device, unusable path, a run directory holding
  another run);
- 130: interrupted (``guide train`` saves its checkpoint first).

``--debug`` (before the verb or anywhere among its arguments) shows the traceback instead.
Other exceptions are bugs and always show theirs (exit 1).
"""

from __future__ import annotations

import importlib
import logging
import sys

from guide.cli.errors import USAGE, run_guarded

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
    lines = ["usage: guide [--debug] <verb> [options]   (guide <verb> --help for options)", "",
             "verbs:"]  # fmt: skip
    lines += [f"  {name:<{width}}  {text}" for name, text in VERBS.items()]
    lines += ["", "exit codes: 0 done, 1 environment failure (disk full, OS error, diverged),",
              "  2 bad input, 130 interrupted; --debug shows the traceback of an error"]  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS:
        print(f"guide: unknown verb {verb!r}; valid verbs: {', '.join(VERBS)}", file=sys.stderr)
        return USAGE
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    module = importlib.import_module(f"guide.cli.{verb}")
    return run_guarded(verb, module.main, rest, debug)


if __name__ == "__main__":
    raise SystemExit(main())
