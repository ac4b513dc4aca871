"""Lite3 quadruped: constants, leg kinematics, trot gait and locomotion backends.

``SurrogateLocomotion`` (batched torch model of a tracking low-level controller) and the MuJoCo
backend implement :class:`~guide.contracts.LocomotionBackend`; both produce the 46-dim
200 Hz proprio frames laid out by :data:`~guide.contracts.PROPRIO_SLICES` (both re-exported by
``guide.robot.backend``). Submodules are
imported lazily (``guide.robot.mujoco_backend`` pulls in MuJoCo only when asked for).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "JOINT_NAMES": "guide.robot.backend",
    "PROPRIO_DIM": "guide.robot.backend",
    "PROPRIO_SLICES": "guide.robot.backend",
    "LocomotionBackend": "guide.robot.backend",
    "LocomotionStep": "guide.robot.backend",
    "CollisionMap": "guide.robot.collision",
    "TrotGait": "guide.robot.gait",
    "GaitState": "guide.robot.gait",
    "GaitPlan": "guide.robot.gait",
    "SurrogateLocomotion": "guide.robot.surrogate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'guide.robot' has no attribute {name!r}")
