"""Deployment: ONNX export with metadata, and the onboard runtime (onnxruntime, no torch).

- :func:`export_onnx` (``guide.deploy.export``, needs torch): one ONNX graph of the actor with
  explicit recurrent state inputs / outputs and the metadata a robot needs.
- :func:`read_metadata` (``guide.deploy.metadata``): the embedded JSON document.
- :class:`GuidePolicyRunner` (``guide.deploy.runner``): histories, depth buffer, shared
  preprocessing, command filter and halt rule around the graph, on onnxruntime.
- ``guide.deploy.closed_loop``: the runner driving the simulated env vs the torch policy.
- ``guide.deploy.realsense``: optional Intel RealSense adapter (extra ``realsense``).

Names are imported lazily so that ``import guide.deploy`` (and the runner) never imports torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "export_onnx": "guide.deploy.export",
    "read_metadata": "guide.deploy.metadata",
    "write_metadata": "guide.deploy.metadata",
    "GuidePolicyRunner": "guide.deploy.runner",
    "RunnerOutput": "guide.deploy.runner",
    "run_closed_loop": "guide.deploy.closed_loop",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'guide.deploy' has no attribute {name!r}")
