"""Where a result comes from: the git revision of the code that made it.

Ground floor (imports nothing of guide): checkpoints (``guide.rl``), ONNX metadata
(``guide.deploy``), benchmark results (``guide.bench``) and the workflows' reports and commits
(``guide.workflows``) all use these helpers.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

__all__ = ["git", "git_hash", "git_revision"]

_HERE = Path(__file__).resolve().parent


def git(*args: str, cwd: str | os.PathLike[str]) -> str:
    """``git <args>`` in ``cwd``; its stripped stdout.

    Raises:
        subprocess.CalledProcessError: git failed (e.g. ``cwd`` is not in a work tree).
        OSError: no git executable.
    """
    return subprocess.run(
        ["git", *args], cwd=cwd, check=True, capture_output=True, text=True, timeout=60
    ).stdout.strip()


def git_revision(path: str | os.PathLike[str] | None = None) -> tuple[str, bool]:
    """``(commit hash, dirty)`` of the git checkout holding ``path`` (default: this package).

    ``dirty`` means tracked files differ from the commit. Returns ``("unknown", False)`` outside
    a checkout or without git.
    """
    where = Path(path) if path is not None else _HERE
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10
        )
        if rev.returncode != 0:
            return "unknown", False
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return rev.stdout.strip(), bool(status.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return "unknown", False


def git_hash(path: str | os.PathLike[str] | None = None, short: bool = False) -> str:
    """:func:`git_revision` as one string: the hash (its first 12 characters with ``short``),
    ``"+dirty"`` appended when tracked files are modified; ``"unknown"`` outside git."""
    rev, dirty = git_revision(path)
    if rev == "unknown":
        return rev
    return (rev[:12] if short else rev) + ("+dirty" if dirty else "")
