"""``guide export --checkpoint CKPT --out policy.onnx``: a checkpoint's actor as one ONNX graph.

Loads the policy with ``guide.workflows.factory.load_policy``, exports it with
:func:`guide.deploy.export_onnx` (recurrent state as explicit inputs / outputs, metadata
embedded, onnxruntime-vs-torch self-check) and prints a one-line summary. Run the result with
``guide.deploy.GuidePolicyRunner``.

``--out`` is a ``.onnx`` file, or a directory (an existing one, or a path ending in ``/``) that
receives ``<checkpoint stem>.onnx``. The checkpoint itself, or any existing file that is not an
ONNX model, is refused (nothing is written); an existing ``.onnx`` export is replaced.
"""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="guide export",
        description="Export a trained GUIDE actor to ONNX with embedded metadata.",
    )
    p.add_argument(
        "--checkpoint", required=True, type=Path, help="checkpoint file from guide train"
    )
    p.add_argument(
        "--out",
        required=True,
        help="output .onnx file, or a directory (existing, or ending in /) for <stem>.onnx",
    )
    p.add_argument("--opset", type=int, default=17, help="ONNX opset (>= 17, default 17)")
    p.add_argument(
        "--tolerance",
        type=float,
        default=1e-5,
        help="max |onnxruntime - torch| allowed by the export self-check (default 1e-5)",
    )
    return p


def resolve_out(out: str, checkpoint: Path) -> Path:
    """The file ``--out`` names: ``<out>/<checkpoint stem>.onnx`` for a directory; SystemExit
    when it is not a ``.onnx`` name, is the checkpoint, or is an existing non-ONNX file."""
    from guide.deploy.export import ONNX_SUFFIX, check_out_path

    path = Path(out)
    if out.endswith(("/", os.sep)) or path.is_dir():
        path = path / f"{checkpoint.stem}{ONNX_SUFFIX}"
    if path.exists() and os.path.samefile(path, checkpoint):
        raise SystemExit(
            f"guide export: --out {path} is the input checkpoint; give a new {ONNX_SUFFIX} file"
        )
    if path.suffix.lower() != ONNX_SUFFIX:
        raise SystemExit(
            f"guide export: --out {out} must be a {ONNX_SUFFIX} file or a directory, got "
            f"suffix {path.suffix or '(none)'!r}"
        )
    try:
        return check_out_path(path)
    except (FileExistsError, IsADirectoryError) as err:
        raise SystemExit(f"guide export: --out: {err}") from err


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.checkpoint.is_file():
        raise SystemExit(f"guide export: no checkpoint at {args.checkpoint}")
    out = resolve_out(args.out, args.checkpoint)
    from guide.config.deploy import ExportConfig
    from guide.deploy.export import export_onnx
    from guide.workflows.factory import load_policy

    model, cfg = load_policy(args.checkpoint, "cpu")
    meta = export_onnx(
        model, cfg, out, ExportConfig(opset=args.opset, parity_tolerance=args.tolerance)
    )
    size_kb = out.stat().st_size / 1024
    print(
        f"wrote {out} ({size_kb:.0f} KiB): variant {meta['variant']}, "
        f"anchors {','.join(meta['anchors']['names']) or '-'}, "
        f"{len(meta['state'])} state tensors, parity {meta['parity']['max_scaled_diff']:.1e}, "
        f"git {meta['git_hash'][:12]}{'+dirty' if meta['git_dirty'] else ''}"
    )
    return 0
