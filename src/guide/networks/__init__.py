"""GUIDE networks: multi-frequency proprio encoder, spatial anchors, depth fusion, multi-critic.

Public API: :class:`GuideActorCritic` (``act`` / ``evaluate`` / ``value`` / state helpers /
``estimation_loss`` / ``export_actor``), :class:`ActOutput`, :class:`EvalOutput`,
:func:`parameter_table`, :func:`parameter_counts`, :class:`ActorExport`, :func:`export_onnx`.
Sizes come from ``guide.config.networks`` (``NETWORK_PRESETS``, ``VARIANTS``).
"""

from guide.contracts import ANCHOR_KEYS
from guide.networks.export import ActorExport, export_onnx
from guide.networks.guide_net import (
    STATE_KEYS,
    ActOutput,
    EvalOutput,
    GuideActorCritic,
    parameter_counts,
    parameter_table,
)

__all__ = [
    "ANCHOR_KEYS",
    "STATE_KEYS",
    "ActOutput",
    "ActorExport",
    "EvalOutput",
    "GuideActorCritic",
    "export_onnx",
    "parameter_counts",
    "parameter_table",
]
