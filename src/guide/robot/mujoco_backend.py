"""MuJoCo physics ``LocomotionBackend``: the Lite3 MJCF under the 50 Hz trot controller.

``MujocoLocomotion`` implements the same ``reset`` / ``step`` contract as the surrogate
(``guide.robot.backend``): one ``step`` = 20 ticks at 200 Hz, a 46-dim proprio frame per tick,
base pose / twist, foot contacts, joint torques and accelerations, wall collisions and falls.

Physics runs in ``mujoco.batch.Batch`` (one persistent MjData per env, stepped on
``cfg.nthread`` worker threads). Walls and pillars of the terrain are static boxes of body
``walls``; each tile type gets its own compiled MjModel (padded to a common box count so all
models share one MjData layout), and every env runs on the model of its tile
(``Batch.set_models``), in world coordinates. Collisions are MuJoCo contacts between the robot
and the walls (a contact sensor); a fall is a tilt beyond ``cfg.fall_tilt``, a base lower than
``cfg.fall_height`` or the torso touching the floor.
"""

from __future__ import annotations

import logging
from importlib import resources
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

from guide.config.mujoco import MujocoConfig

log = logging.getLogger(__name__)

PROPRIO_DIM_MJ = 46
"""Width of a proprio frame (must equal ``guide.robot.backend.PROPRIO_DIM``)."""
_SENS_TOUCH = slice(0, 4)
_SENS_WALL = 4
_SENS_TORSO_FLOOR = 5
_CTRL_SPEC = int(mujoco.mjtState.mjSTATE_CTRL)
_RECORD = ("qpos", "qvel", "sensordata", "actuator_force", "qacc")


def model_xml_path() -> str:
    """Filesystem path of the Lite3 MJCF shipped with guide (``robot/assets/lite3.xml``)."""
    return str(resources.files("guide.robot").joinpath("assets/lite3.xml"))


def build_model(cfg: MujocoConfig, boxes: np.ndarray | None = None, n_boxes: int = 0) -> Any:
    """Compile the Lite3 model with the backend's physics / PD settings and static boxes.

    Args:
        cfg: physics timestep, solver iterations, PD gains, torque limit, armature, friction.
        boxes: ``(K, 6)`` world boxes ``[xmin, ymin, xmax, ymax, zmin, zmax]`` [m] or None.
        n_boxes: pad the wall body to this many box geoms (>= K) so that models of different
            tiles share one MjData layout; padding boxes sit 10 m under the floor.

    Returns:
        ``mujoco.MjModel``.
    """
    boxes = np.zeros((0, 6), np.float64) if boxes is None else np.asarray(boxes, np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 6:
        raise ValueError(
            f"boxes must be (K, 6) [xmin, ymin, xmax, ymax, zmin, zmax], got {boxes.shape}"
        )
    if np.any(boxes[:, 3:5] - boxes[:, 0:2] <= 0) or np.any(boxes[:, 5] <= boxes[:, 4]):
        raise ValueError("every box needs xmax > xmin, ymax > ymin, zmax > zmin")
    n_boxes = max(n_boxes, len(boxes))
    spec = mujoco.MjSpec.from_file(model_xml_path())
    spec.option.timestep = cfg.physics_dt
    spec.option.iterations = cfg.solver_iterations
    for act in spec.actuators:
        act.gainprm[0] = cfg.kp
        act.biasprm[1] = -cfg.kp
        act.biasprm[2] = -cfg.kd
        act.forcerange = [-cfg.torque_limit, cfg.torque_limit]
    for joint in spec.joints:
        if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
            joint.armature = cfg.armature
    floor = spec.geom("floor")
    floor.friction[0] = cfg.floor_friction
    walls = spec.body("walls")
    for k in range(n_boxes):
        if k < len(boxes):
            b = boxes[k]
            centre = [(b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[4] + b[5]) / 2]
            half = [(b[2] - b[0]) / 2, (b[3] - b[1]) / 2, (b[5] - b[4]) / 2]
        else:
            centre, half = [0.0, 0.0, -10.0 - 0.05 * k], [0.01, 0.01, 0.01]
        walls.add_geom(
            name=f"box{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=centre,
            size=half,
            contype=0,
            conaffinity=1,
            group=1,
            friction=[0.6, 0.005, 0.0001],
        )
    return spec.compile()


def quat_to_rot(quat: np.ndarray) -> np.ndarray:
    """``(..., 4)`` unit quaternions ``(w, x, y, z)`` -> ``(..., 3, 3)`` body->world rotations."""
    w, x, y, z = np.moveaxis(quat, -1, 0)
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1),
        ),
        -2,
    )
