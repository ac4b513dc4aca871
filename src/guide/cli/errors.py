"""The one place that turns an error of a ``guide <verb>`` into a line on stderr and an exit code.

Exit codes (:data:`EXIT_CODES`):

- 0: done.
- 1: the environment failed while working: the disk filled up (``ENOSPC``, torch's
  ``inline_container.cc ... unexpected pos`` when saving), another OS error, training stopped
  on a non-finite loss (``guide train``).
- 2: bad input: an unknown verb / option / preset / field, a value out of range, a corrupt or
  mismatching checkpoint, a device that is not one or that this machine lacks (CUDA asked for
  without CUDA), a path that cannot be read or written (missing, a directory, read-only), a
  run directory that holds another run.
- 130: interrupted (Ctrl-C / SIGTERM); ``guide train`` saves its checkpoint first.

Without ``--debug`` the message is one line, ``guide <verb>: <what went wrong>``; with it the
error propagates with its traceback. Errors that are not the project's own (a bug) always
propagate with their traceback (exit 1).
"""

from __future__ import annotations

import errno
import sys
from collections.abc import Callable

__all__ = [
    "EXIT_CODES",
    "FAILURE",
    "INTERRUPTED",
    "OK",
    "USAGE",
    "classify",
    "one_line",
    "run_guarded",
]

OK, FAILURE, USAGE, INTERRUPTED = 0, 1, 2, 130
EXIT_CODES = {
    OK: "done",
    FAILURE: "the environment failed while working (disk full, OS error, training diverged)",
    USAGE: "bad input (option, value, checkpoint, device, path, occupied run directory)",
    INTERRUPTED: "interrupted (Ctrl-C / SIGTERM)",
}

_PATH_ERRORS = (
    FileNotFoundError,
    PermissionError,
    IsADirectoryError,
    NotADirectoryError,
    FileExistsError,
)
_DISK_FULL = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC))
_TORCH_WRITE = ("inline_container.cc", "PytorchStreamWriter failed writing")
_NO_CUDA = ("Torch not compiled with CUDA enabled", "Found no NVIDIA driver", "no CUDA GPUs")


def one_line(text: str) -> str:
    """A multi-line message on one line (``"a:\\n  b\\n  c"`` -> ``"a: b; c"``)."""
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    out = lines[0] if lines else ""
    for line in lines[1:]:
        out += (" " if out.endswith(":") else "; ") + line
    return out


def _os_message(err: OSError) -> str:
    text = err.strerror or str(err)
    names = [n for n in (err.filename, err.filename2) if n is not None]
    return f"{text}: {' -> '.join(map(str, names))}" if names else text


def classify(err: BaseException) -> tuple[int, str] | None:
    """``(exit code, one-line message)`` of an error of the project's own kinds, else None
    (a bug: let its traceback show)."""
    if isinstance(err, KeyboardInterrupt):
        return INTERRUPTED, one_line(str(err)) or "interrupted"
    if isinstance(err, _PATH_ERRORS):
        return USAGE, _os_message(err)
    if isinstance(err, OSError):
        if err.errno in _DISK_FULL:
            return FAILURE, f"the disk is full ({_os_message(err)})"
        return FAILURE, _os_message(err)
    if isinstance(err, ValueError):  # ConfigError, DeviceError, CheckpointError among them
        return USAGE, one_line(str(err))
    text = str(err)
    if isinstance(err, RuntimeError) and any(s in text for s in _TORCH_WRITE):
        return FAILURE, (
            "writing a checkpoint failed, the disk is probably full "
            f"(torch: {one_line(text)[:200]})"
        )
    if isinstance(err, (RuntimeError, AssertionError)) and any(s in text for s in _NO_CUDA):
        return USAGE, f"CUDA requested but torch.cuda.is_available() is False ({text})"
    from guide.rl.runner import TrainingStopped

    if isinstance(err, TrainingStopped):
        return FAILURE, text
    return None


def run_guarded(verb: str, run: Callable[[list[str]], int | None], argv: list[str],
                debug: bool = False) -> int:  # fmt: skip
    """``run(argv)``'s exit status; the project's errors become ``guide <verb>: <message>`` on
    stderr and their exit code (:func:`classify`), or propagate with ``debug``."""
    try:
        return int(run(argv) or 0)
    except (Exception, KeyboardInterrupt) as err:
        found = classify(err)
        if found is None or debug:
            raise
        code, message = found
        print(f"guide {verb}: {message}", file=sys.stderr)
        return code
