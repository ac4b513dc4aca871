"""DeepRobotics Lite3 constants (from the published URDF numbers; docs/calibration.md compares the model with them).

Body frame: x forward, y left, z up, origin at the torso centre (hip joints lie at z = 0).
Legs in the order FL, FR, HL, HR; joints per leg (HipX, HipY, Knee). Joint axes: HipX about
(-1, 0, 0), HipY and Knee about (0, -1, 0), so positive HipY lifts the thigh forward-up and a
positive knee folds the shank backward-under ("knee backward" configuration). Zero joint angles
put the leg straight down.

Everything here is a plain Python / numpy constant; :mod:`guide.robot.kinematics` turns them into
tensors on a device. Derived numbers (standing height, nominal foot positions) are computed
there by forward kinematics, never written twice.
"""

from __future__ import annotations

import numpy as np

LEG_NAMES: tuple[str, ...] = ("FL", "FR", "HL", "HR")
"""Leg order used everywhere (front-left, front-right, hind-left, hind-right)."""
JOINT_TYPES: tuple[str, ...] = ("HipX", "HipY", "Knee")
"""Joint order inside a leg."""
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{j}" for leg in LEG_NAMES for j in JOINT_TYPES)
"""The 12 joint names in proprio order: FL_HipX, FL_HipY, FL_Knee, FR_HipX, ..."""
NUM_LEGS = 4
NUM_JOINTS = 12

# --- masses [kg] -------------------------------------------------------------------------------
TORSO_MASS = 5.61
HIP_MASS = 0.55
THIGH_MASS = 0.86
SHANK_MASS = 0.153
FOOT_MASS = 0.02
LEG_MASS = HIP_MASS + THIGH_MASS + SHANK_MASS + FOOT_MASS
"""Mass of one leg [kg]."""
TOTAL_MASS = TORSO_MASS + NUM_LEGS * LEG_MASS
"""Whole robot [kg] (~11.9)."""
GRAVITY = 9.81
"""Gravitational acceleration [m/s^2]."""

# --- geometry [m] ------------------------------------------------------------------------------
HIP_X = 0.1745
"""|x| of the hip (HipX) joints in the body frame [m]."""
HIP_Y = 0.062
"""|y| of the hip (HipX) joints in the body frame [m]."""
THIGH_OFFSET_Y = 0.09735
"""|y| offset from the HipX joint to the HipY joint (outwards) [m]."""
THIGH_LENGTH = 0.20
"""HipY joint to knee [m]."""
SHANK_LENGTH = 0.21012
"""Knee to the foot sphere centre [m]."""
FOOT_RADIUS = 0.022
"""Foot sphere radius [m]; the foot centre is this high above the floor in stance."""

LEG_SIDE = np.array([1.0, -1.0, 1.0, -1.0])
"""+1 for left legs, -1 for right legs (sign of y), in leg order."""
LEG_FRONT = np.array([1.0, 1.0, -1.0, -1.0])
"""+1 for front legs, -1 for hind legs (sign of x), in leg order."""
HIP_OFFSETS_B = np.stack([LEG_FRONT * HIP_X, LEG_SIDE * HIP_Y, np.zeros(4)], axis=1)
"""(4, 3) body-frame positions of the HipX joints [m]."""

TORSO_BOX = ((-0.27, 0.28), (-0.11, 0.11), (-0.054, 0.073))
"""Torso bounding box ((xmin, xmax), (ymin, ymax), (zmin, zmax)) in the body frame [m]."""

# --- joints ------------------------------------------------------------------------------------
JOINT_AXES = ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, -1.0, 0.0))
"""Rotation axis of HipX, HipY, Knee in the parent frame (zero pose)."""
HIPX_LIMITS = (-0.523, 0.523)
"""HipX joint range [rad]."""
HIPY_LIMITS = (-2.67, 0.314)
"""HipY joint range [rad]."""
KNEE_LIMITS = (0.524, 2.792)
"""Knee joint range [rad]."""
JOINT_LOWER = np.tile([HIPX_LIMITS[0], HIPY_LIMITS[0], KNEE_LIMITS[0]], NUM_LEGS)
"""(12,) lower joint limits in proprio order [rad]."""
JOINT_UPPER = np.tile([HIPX_LIMITS[1], HIPY_LIMITS[1], KNEE_LIMITS[1]], NUM_LEGS)
"""(12,) upper joint limits in proprio order [rad]."""
MAX_TORQUE = 30.0
"""Motor torque limit [N m] (approximate)."""
MAX_JOINT_SPEED = 20.0
"""Motor speed limit [rad/s] (approximate)."""

DEFAULT_LEG_POSE = (0.0, -0.7, 1.4)
"""Standing (HipX, HipY, Knee) [rad]: feet under the hips, base ~0.336 m high."""
DEFAULT_JOINT_POS = np.tile(DEFAULT_LEG_POSE, NUM_LEGS)
"""(12,) standing joint angles in proprio order [rad]."""

# --- commands ----------------------------------------------------------------------------------
COMMAND_LIMITS = (1.5, 0.8, 0.8)
"""|vx| [m/s], |vy| [m/s], |wz| [rad/s] that DeepRobotics' own controller accepts."""
