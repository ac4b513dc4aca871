"""``guide export --checkpoint CKPT --out policy.onnx``: a checkpoint's actor as one ONNX graph.

Loads the policy with ``guide.workflows.factory.load_policy``, exports it with
:func:`guide.deploy.export_onnx` (recurrent state as explicit inputs / outputs, metadata
embedded, onnxruntime-vs-torch self-check) and prints a one-line summary. Run the result with
``guide.deploy.GuidePolicyRunner``.

``--out`` is a ``.onnx`` file, or a directory (an existing one, or a path ending in ``/``) that
receives ``<checkpoint stem>.onnx``. The checkpoint itself, or any existing file that is not an
ONNX model, is refused (nothing is written); an existing ``.onnx`` export is replaced.

The flags are the fields of :class:`Args` (tyro); those of
:class:`guide.config.deploy.ExportConfig` carry no prefix: ``--opset`` (>= 17),
``--parity-tolerance`` (the self-check's largest ``|onnxruntime - torch|``), ``--parity-steps``,
``--parity-seed``.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Annotated

import tyro

from guide.config.base import ConfigError
from guide.config.deploy import ExportConfig

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Args:
    """Export a trained GUIDE actor to ONNX with embedded metadata."""

    checkpoint: Path
    """Checkpoint file from guide train."""
    out: str
    """Output .onnx file, or a directory (existing, or ending in /) for <checkpoint stem>.onnx."""
    export: Annotated[ExportConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=ExportConfig
    )
    """How the graph is written and checked (flags without a prefix: --opset,
    --parity-tolerance, --parity-steps, --parity-seed)."""


def parse(argv: list[str] | None = None) -> Args:
    """``guide export``'s arguments; tyro exits 2 on a malformed command line (0 on --help)."""
    return tyro.cli(Args, args=argv, prog="guide export")


def resolve_out(out: str, checkpoint: Path) -> Path:
    """The file ``--out`` names: ``<out>/<checkpoint stem>.onnx`` for a directory; ConfigError
    (exit 2) when it is not a ``.onnx`` name, is the checkpoint, or is an existing non-ONNX
    file."""
    from guide.deploy.export import ONNX_SUFFIX, check_out_path

    path = Path(out)
    if out.endswith(("/", os.sep)) or path.is_dir():
        path = path / f"{checkpoint.stem}{ONNX_SUFFIX}"
    if path.exists() and os.path.samefile(path, checkpoint):
        raise ConfigError(f"--out {path} is the input checkpoint; give a new {ONNX_SUFFIX} file")
    if path.suffix.lower() != ONNX_SUFFIX:
        raise ConfigError(
            f"--out {out} must be a {ONNX_SUFFIX} file or a directory, got "
            f"suffix {path.suffix or '(none)'!r}"
        )
    try:
        return check_out_path(path)
    except (FileExistsError, IsADirectoryError) as err:
        raise ConfigError(f"--out: {err}") from err


def main(argv: list[str] | None = None) -> int:
    """Run ``guide export``; returns the exit status."""
    args = parse(argv)
    if not args.checkpoint.is_file():
        raise ConfigError(f"no checkpoint at {args.checkpoint}")
    out = resolve_out(args.out, args.checkpoint)
    from guide.deploy.export import export_onnx
    from guide.workflows.factory import load_policy

    model, cfg = load_policy(args.checkpoint, "cpu")
    meta = export_onnx(model, cfg, out, args.export)
    size_kb = out.stat().st_size / 1024
    print(
        f"wrote {out} ({size_kb:.0f} KiB): variant {meta['variant']}, "
        f"anchors {','.join(meta['anchors']['names']) or '-'}, "
        f"{len(meta['state'])} state tensors, parity {meta['parity']['max_scaled_diff']:.1e}, "
        f"git {meta['git_hash'][:12]}{'+dirty' if meta['git_dirty'] else ''}"
    )
    return 0
