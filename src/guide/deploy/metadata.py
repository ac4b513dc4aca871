"""The metadata an exported GUIDE policy carries inside its ONNX file.

Everything a robot needs to feed the graph correctly travels with it, as one JSON document in
the model's ``metadata_props`` under the key :data:`METADATA_KEY` (a few headline fields are
also copied to their own ``guide.*`` keys so tools such as Netron show them). The document
(format :data:`FORMAT`) holds:

- ``guide_version``, ``git_hash``, ``git_dirty``, ``variant``, ``created_utc``;
- ``inputs`` / ``outputs``: graph tensor names and shapes in call order (batch 1);
- ``state``: one entry per recurrent state tensor, ``{"name", "input", "output", "shape",
  "batch_dim", "init"}`` (``init`` is the nested-list initial value of ``initial_state(1)``);
- ``observation``: ``proprio_dim`` (46), ``proprio_slices`` {name: [start, stop]} in frame
  order, ``joint_order`` (12 names), ``order`` of the actor inputs, the goal convention;
- ``timing``: ``control_dt`` (0.1 s), ``proprio_dt`` (0.005 s), ``substeps`` (20);
- ``history``: ``prop_low`` (10), ``prop_high`` (20), ``depth`` (8) frames;
- ``camera``: the simulation camera model (``CameraConfig`` as a dict: FOV, resolution,
  mount, crop, near / far, output size) and ``depth_output`` ``[30, 43]``;
- ``command_filter``: ``alpha``, ``da_max`` (3,), ``a_max`` (3,) of the onboard filter;
- ``action`` / ``anchors``: names and units of the twist and the anchor predictions;
- ``halt_radius`` (m), ``network`` (the ``NetworkConfig`` as a dict), ``parity`` (the export
  self-check: max |onnx - torch| and the tolerance).

This module needs only ``json`` (and ``guide.contracts``) and, to write or read from a file,
``onnx``; the runner reads the same document through onnxruntime (it parses the file with
``onnx`` only to check that every weight is finite).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

from guide.contracts import HISTORY_KEYS

METADATA_KEY = "guide"
"""``metadata_props`` key holding the JSON document."""

FORMAT = "guide-policy/1"
"""Format tag of the document; bumped on incompatible changes."""

REQUIRED_KEYS = (
    "format",
    "guide_version",
    "git_hash",
    "variant",
    "inputs",
    "outputs",
    "state",
    "observation",
    "timing",
    "history",
    "camera",
    "depth_output",
    "command_filter",
    "action",
    "anchors",
    "halt_radius",
)
"""Top-level keys every document must have."""

HEADLINE_KEYS = ("variant", "git_hash", "guide_version", "format")
"""Fields also stored as their own ``guide.<name>`` metadata_props entries."""


def validate_metadata(meta: Mapping[str, Any]) -> dict[str, Any]:
    """Check a metadata document and return it as a plain dict.

    Raises:
        ValueError: a required key is missing, the format tag is not :data:`FORMAT`, or a
            field has the wrong shape (names the field and what is expected).
    """
    if not isinstance(meta, Mapping):
        raise ValueError(f"policy metadata must be a JSON object, got {type(meta).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise ValueError(
            f"policy metadata lacks {missing}; was the file written by guide.deploy.export_onnx?"
        )
    if meta["format"] != FORMAT:
        raise ValueError(f"policy metadata format {meta['format']!r} is not supported ({FORMAT!r})")
    hist = meta["history"]
    for k in HISTORY_KEYS:
        if not isinstance(hist.get(k), int) or hist[k] < 1:
            raise ValueError(f"metadata history.{k} must be a positive int, got {hist.get(k)!r}")
    cf = meta["command_filter"]
    for k, n in (("alpha", None), ("da_max", 3), ("a_max", 3)):
        if k not in cf:
            raise ValueError(f"metadata command_filter lacks {k!r}")
        if n is not None and len(cf[k]) != n:
            raise ValueError(f"metadata command_filter.{k} must have {n} entries, got {cf[k]!r}")
    for entry in meta["state"]:
        for k in ("name", "input", "output", "shape", "batch_dim", "init"):
            if k not in entry:
                raise ValueError(f"metadata state entry {entry.get('name')!r} lacks {k!r}")
    if len(meta["depth_output"]) != 2:
        raise ValueError(f"metadata depth_output must be [H, W], got {meta['depth_output']!r}")
    return dict(meta)


def encode_metadata(meta: Mapping[str, Any]) -> dict[str, str]:
    """The ``metadata_props`` entries (key -> string) for a validated document."""
    doc = validate_metadata(meta)
    props = {METADATA_KEY: json.dumps(doc, sort_keys=True, allow_nan=False)}
    for k in HEADLINE_KEYS:
        props[f"{METADATA_KEY}.{k}"] = str(doc[k])
    return props


def decode_metadata(props: Mapping[str, str]) -> dict[str, Any]:
    """Parse the document out of a ``metadata_props`` map (e.g. onnxruntime's
    ``custom_metadata_map``).

    Raises:
        ValueError: the key is absent or the JSON is malformed or incomplete.
    """
    if METADATA_KEY not in props:
        raise ValueError(
            f"ONNX file has no {METADATA_KEY!r} metadata (keys: {sorted(props)}); export it with "
            "`guide export`"
        )
    try:
        doc = json.loads(props[METADATA_KEY])
    except json.JSONDecodeError as err:
        raise ValueError(f"ONNX metadata {METADATA_KEY!r} is not valid JSON: {err}") from err
    return validate_metadata(doc)


def write_metadata(onnx_path: str | os.PathLike[str], meta: Mapping[str, Any]) -> None:
    """Embed ``meta`` into the ONNX file at ``onnx_path`` (rewrites the file in place).

    Existing ``guide*`` entries are replaced; other ``metadata_props`` are kept.
    """
    import onnx

    model = onnx.load(os.fspath(onnx_path))
    props = encode_metadata(meta)
    kept = [p for p in model.metadata_props if p.key not in props]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    for k, v in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    tmp = os.fspath(onnx_path) + ".tmp"
    onnx.save(model, tmp)
    os.replace(tmp, os.fspath(onnx_path))


def read_metadata(onnx_path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate the metadata document of an exported policy.

    Raises:
        FileNotFoundError: no file at ``onnx_path``.
        ValueError: the file carries no (or malformed) guide metadata.
    """
    import onnx

    path = os.fspath(onnx_path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no ONNX policy at {path!r}")
    model = onnx.load(path, load_external_data=False)
    return decode_metadata({p.key: p.value for p in model.metadata_props})
