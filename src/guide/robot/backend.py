"""The locomotion backend interface and the 46-dim proprioceptive frame layout.

Every backend (``SurrogateLocomotion``, ``MujocoLocomotion``) steps one policy step of 20
sub-steps at 200 Hz (low-level controller at 50 Hz) and returns a :class:`LocomotionStep`.
The env only ever sees this interface. The definitions live in :mod:`guide.contracts` (the
project's contract, docs/architecture.md); this module re-exports them for the robot package.
"""

from __future__ import annotations

from guide.contracts import (
    PROPRIO_DIM,
    PROPRIO_FIELDS,
    PROPRIO_SLICES,
    LocomotionBackend,
    LocomotionStep,
)
from guide.robot.lite3 import JOINT_NAMES

__all__ = [
    "JOINT_NAMES",
    "PROPRIO_DIM",
    "PROPRIO_FIELDS",
    "PROPRIO_SLICES",
    "LocomotionBackend",
    "LocomotionStep",
]
