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
``cfg.fall_height`` or the torso touching the floor. Frames carry white encoder / IMU noise of
the surrogate's size (``cfg.*_noise``). Depth is not rendered here: the env ray-casts the same
terrain mesh with Warp from the base pose this backend returns.
"""

from __future__ import annotations

import dataclasses
import logging
from importlib import resources
from typing import Any

import mujoco
import mujoco.batch
import numpy as np
import torch

from guide.config.mujoco import MujocoConfig
from guide.contracts import PROPRIO_DIM, PROPRIO_SLICES, LocomotionStep
from guide.robot.mujoco_controller import TrotController
from guide.streams import backend_keys, mix32, normals, uniforms

log = logging.getLogger(__name__)

_P = PROPRIO_SLICES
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
    if np.any(boxes[:, 2:4] - boxes[:, 0:2] <= 0) or np.any(boxes[:, 5] <= boxes[:, 4]):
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


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """``(M,)`` yaw [rad] -> ``(M, 4)`` quaternions ``(w, x, y, z)`` about world z."""
    return np.stack((np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)), axis=-1)


class MujocoLocomotion:
    """Lite3 rigid-body physics behind the ``LocomotionBackend`` interface.

    Args:
        cfg: :class:`MujocoConfig` (None: defaults).
        num_envs: N.
        device: torch device of every tensor returned (physics itself runs on the CPU).
        seed: seeds the reset joint noise and the sensor noise (own generator).
        collision: ``guide.robot.collision.CollisionMap`` or None; only its ``env_tile (N,)`` is
            read (which tile each env is on), at construction and on every ``reset``.
        world: ``guide.terrain.TerrainWorld`` or None (open floor); its ``boxes_w (K, 6)`` and
            ``box_tile (K,)`` become static MuJoCo boxes, one compiled model per tile.
    """

    episode_keyed: bool = True
    """``reset`` takes ``episode_keys``: an episode's reset joint noise and sensor noise are then
    functions of its key and step (``guide.streams``), whatever the env slot and ``num_envs``;
    envs reset without keys draw from the backend's generator."""

    def __init__(
        self,
        cfg: MujocoConfig | None,
        num_envs: int,
        device: torch.device | str = "cpu",
        seed: int = 0,
        collision: Any | None = None,
        world: Any | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if collision is not None and world is None:
            raise ValueError(
                "MujocoLocomotion needs the TerrainWorld (world=...) to build wall boxes when a "
                "CollisionMap is given"
            )
        self._step_cls = LocomotionStep
        self.cfg = cfg or MujocoConfig()
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.dt = self.cfg.control_dt
        self.substeps = self.cfg.substeps_per_policy_step
        self.seed = seed
        self.collision = collision
        self.world = world
        self._gen = torch.Generator().manual_seed(int(seed))
        self._seed_key = int(mix32(torch.tensor([int(seed) & 0xFFFFFFFF])).item())
        self._key = torch.zeros(num_envs, dtype=torch.int64)  # per-episode keys ...
        self._keyed = torch.zeros(num_envs, dtype=torch.bool)  # ... where given at reset
        self._key_step = torch.zeros(num_envs, dtype=torch.int64)  # policy steps since
        self._models: dict[int, Any] = {}
        self._n_boxes = 0
        if world is not None:
            counts = np.bincount(np.asarray(world.box_tile), minlength=world.num_tiles)
            self._n_boxes = int(counts.max()) if counts.size else 0
        self._tile = np.zeros(num_envs, np.int64)
        if collision is not None:
            self._tile = collision.env_tile.detach().cpu().numpy().astype(np.int64).copy()
        base = self._model_for(int(self._tile[0]))
        self.model = base
        self.batch = mujoco.batch.Batch(base, num_envs, nthread=self.cfg.nthread, persistent=True)
        self._apply_models()
        self.qpos = self.batch.bind("qpos")
        self.qvel = self.batch.bind("qvel")
        self.controller = TrotController(self.cfg, num_envs, "cpu")
        self._q_stand = self.controller.standing_pose().numpy().astype(np.float64)
        self.q_target = torch.as_tensor(self._q_stand, dtype=torch.float32).repeat(num_envs, 1)
        self.cmd_prev = torch.zeros(num_envs, 3)
        self._torques = np.zeros((num_envs, 12))
        self._qacc = np.zeros((num_envs, 12))
        self._touch = np.zeros((num_envs, 4))
        self.reset(
            torch.arange(num_envs),
            torch.zeros(num_envs, 3),
        )

    # ------------------------------------------------------------------------------------------
    def _model_for(self, tile: int) -> Any:
        if tile not in self._models:
            boxes = None
            if self.world is not None:
                mask = np.asarray(self.world.box_tile) == tile
                boxes = np.asarray(self.world.boxes_w, np.float64)[mask]
            self._models[tile] = build_model(self.cfg, boxes, self._n_boxes)
            log.debug("compiled the MuJoCo model of tile %d (%d boxes)", tile, self._n_boxes)
        return self._models[tile]

    def _apply_models(self) -> None:
        if self.world is None:
            return
        self.batch.set_models([self._model_for(int(t)) for t in self._tile])

    def _sync_tiles(self) -> None:
        if self.collision is None:
            return
        tiles = self.collision.env_tile.detach().cpu().numpy().astype(np.int64)
        if not np.array_equal(tiles, self._tile):
            self._tile = tiles.copy()
            self._apply_models()

    # ------------------------------------------------------------------------------------------
    def reset(
        self,
        env_ids: torch.Tensor,
        pose_w: torch.Tensor,
        episode_keys: torch.Tensor | None = None,
    ) -> None:
        """Place envs ``env_ids (M,)`` standing still at ``pose_w (M, 3) = [x, y, yaw]`` (world).

        The robot is dropped 5 mm above its standing height in the controller's standing pose
        (plus ``cfg.init_noise_q`` uniform joint noise). ``episode_keys (M,)`` (int64 in
        [0, 2^32)): that noise and the episode's sensor noise come from these keys
        (``guide.streams``); None: from the backend's generator.
        """
        ids = torch.as_tensor(env_ids).to(torch.long).reshape(-1).cpu()
        pose = torch.as_tensor(pose_w, dtype=torch.float64).reshape(-1, 3).cpu().numpy()
        if pose.shape[0] != ids.shape[0]:
            raise ValueError(f"pose_w must be ({ids.shape[0]}, 3), got {tuple(pose_w.shape)}")
        if ids.numel() == 0:
            return
        if int(ids.min()) < 0 or int(ids.max()) >= self.num_envs:
            raise ValueError(f"env_ids must be in [0, {self.num_envs - 1}]")
        self._sync_tiles()
        idn = ids.numpy()
        self.batch.reset(idn, stage=int(mujoco.mjtStage.mjSTAGE_NONE))
        m = len(idn)
        u = self._reset_uniforms(ids, episode_keys)
        q = np.broadcast_to(self._q_stand, (m, 12)).copy()
        if self.cfg.init_noise_q > 0:
            q += self.cfg.init_noise_q * (2 * u - 1)
        qpos = np.zeros((m, 19))
        qpos[:, 0:2] = pose[:, :2]
        qpos[:, 2] = self.cfg.base_height + 0.005
        qpos[:, 3:7] = _yaw_quat(pose[:, 2])
        qpos[:, 7:] = q
        self.qpos[idn] = qpos
        self.qvel[idn] = 0.0
        self.batch.forward(idn)
        self.controller.reset(ids, torch.as_tensor(pose, dtype=torch.float32))
        self.q_target[ids] = torch.as_tensor(q, dtype=torch.float32)
        self.cmd_prev[ids] = 0.0
        self._torques[idn] = 0.0
        self._qacc[idn] = 0.0
        self._touch[idn] = 1e3

    # ------------------------------------------------------------------------------------------
    def _state(self) -> dict[str, np.ndarray]:
        qpos, qvel = self.qpos, self.qvel
        rot = quat_to_rot(qpos[:, 3:7])
        return {
            "pos": qpos[:, :3].copy(),
            "rot": rot,
            "lin_vel_b": np.einsum("nji,nj->ni", rot, qvel[:, :3]),
            "ang_vel_b": qvel[:, 3:6].copy(),
            "gravity_b": -rot[:, 2, :],
            "q": qpos[:, 7:].copy(),
            "dq": qvel[:, 6:].copy(),
        }

    def _t(self, x: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype).to(self.device)

    def observe(self, t_ep: torch.Tensor) -> torch.Tensor:
        """``(N, 46)`` proprio frame of the current state with episode time ``t_ep (N,)`` [s]."""
        s = self._state()
        frame = np.concatenate(
            (
                np.zeros((self.num_envs, 1)),
                self.cmd_prev.numpy(),
                s["ang_vel_b"],
                s["gravity_b"],
                s["q"],
                s["dq"],
                self.q_target.numpy(),
            ),
            axis=1,
        )
        out = self._t(frame)
        out[:, 0] = torch.as_tensor(t_ep, dtype=torch.float32, device=self.device)
        return out

    def step(self, cmd: torch.Tensor, t_ep: torch.Tensor) -> Any:
        """Advance every env by one policy step (``cfg.substeps_per_policy_step`` 200 Hz ticks).

        Args:
            cmd: ``(N, 3)`` filtered command ``[vx, vy, wz]`` [m/s, m/s, rad/s], body frame.
            t_ep: ``(N,)`` episode time at the start of the step [s]; frame ``j`` carries
                ``t_ep + (j + 1) * dt``.

        Returns:
            ``guide.robot.backend.LocomotionStep`` (tensors on ``device``).
        """
        cfg = self.cfg
        n = self.num_envs
        cmd_c = torch.as_tensor(cmd, dtype=torch.float32).detach().cpu()
        if cmd_c.shape != (n, 3):
            raise ValueError(f"cmd must be ({n}, 3), got {tuple(cmd_c.shape)}")
        t0 = torch.as_tensor(t_ep, dtype=torch.float32).detach().cpu().reshape(-1)
        if t0.shape != (n,):
            raise ValueError(f"t_ep must be ({n},), got {tuple(t0.shape)}")
        k, nsub = cfg.controller_decimation, cfg.physics_substeps
        n_updates = self.substeps // k
        frames = np.empty((n, self.substeps, PROPRIO_DIM), np.float64)
        collided = np.zeros(n, bool)
        fell = np.zeros(n, bool)
        cos_tilt = np.cos(cfg.fall_tilt)
        for u in range(n_updates):
            s = self._state()
            yaw = np.arctan2(s["rot"][:, 1, 0], s["rot"][:, 0, 0])
            q_set, _ = self.controller.update(
                cmd_c,
                torch.as_tensor(s["pos"][:, :2], dtype=torch.float32),
                torch.as_tensor(yaw, dtype=torch.float32),
                torch.as_tensor(s["lin_vel_b"], dtype=torch.float32),
                torch.as_tensor(s["ang_vel_b"], dtype=torch.float32),
                torch.as_tensor(s["gravity_b"], dtype=torch.float32),
            )
            q_np = q_set.numpy().astype(np.float64)  # (N, K, 12)
            ctrl = np.repeat(q_np, nsub, axis=1)
            rec = self.batch.rollout(
                k * nsub, control=ctrl, control_spec=_CTRL_SPEC, record=_RECORD
            )
            qpos = rec["qpos"][:, nsub - 1 :: nsub]  # (N, K, 19) at the end of each tick
            qvel = rec["qvel"][:, nsub - 1 :: nsub]
            sens = rec["sensordata"]  # every physics step
            rot = quat_to_rot(qpos[..., 3:7])
            sl = slice(u * k, (u + 1) * k)
            frames[:, sl, _P["a_prev"]] = cmd_c.numpy()[:, None]
            frames[:, sl, _P["ang_vel_b"]] = qvel[..., 3:6]
            frames[:, sl, _P["gravity_b"]] = -rot[..., 2, :]
            frames[:, sl, _P["q"]] = qpos[..., 7:]
            frames[:, sl, _P["dq"]] = qvel[..., 6:]
            frames[:, sl, _P["q_target_prev"]] = q_np
            collided |= (sens[..., _SENS_WALL] > 0).any(axis=1)
            tilted = rot[..., 2, 2] < cos_tilt
            low = qpos[..., 2] < cfg.fall_height
            fell |= (tilted | low).any(axis=1) | (sens[..., _SENS_TORSO_FLOOR] > 0).any(axis=1)
            self._torques = rec["actuator_force"][:, -1]
            self._qacc = rec["qacc"][:, -1, 6:]
            self._touch = sens[:, -1, _SENS_TOUCH]
            self.q_target = q_set[:, -1].contiguous()
        t_sub = t0.numpy()[:, None] + self.dt * np.arange(1, self.substeps + 1)  # (N, S) [s]
        frames[:, :, _P["t_ep"].start] = t_sub
        self._add_sensor_noise(frames)
        self.cmd_prev = cmd_c.clone()
        s = self._state()
        yaw = np.arctan2(s["rot"][:, 1, 0], s["rot"][:, 0, 0])
        return self._step_cls(
            frames=self._t(frames),
            base_pos_w=self._t(s["pos"]),
            base_rot_w=self._t(s["rot"]),
            yaw=self._t(yaw),
            lin_vel_b=self._t(s["lin_vel_b"]),
            ang_vel_b=self._t(s["ang_vel_b"]),
            contacts=self._t(self._touch > cfg.contact_force_threshold, torch.bool),
            torques=self._t(self._torques),
            joint_acc=self._t(self._qacc),
            collided=self._t(collided, torch.bool),
            fell=self._t(fell, torch.bool),
        )

    def _reset_uniforms(self, ids: torch.Tensor, keys: torch.Tensor | None) -> np.ndarray:
        """``(M, 12)`` float64 uniforms of the reset joint noise of envs ``ids``: of their
        episode keys (remembered for the sensor noise) or of the backend's generator."""
        m = ids.numel()
        self._key_step[ids] = 0
        if keys is None:
            self._keyed[ids] = False
            return torch.rand(m, 12, generator=self._gen, dtype=torch.float64).numpy()
        key = backend_keys(torch.as_tensor(keys).cpu(), m, self._seed_key)
        self._key[ids], self._keyed[ids] = key, True
        return uniforms(key, 12).to(torch.float64).numpy()

    def _add_sensor_noise(self, frames: np.ndarray) -> None:
        """Add white encoder / IMU noise (``cfg.*_noise``) to ``frames (N, S, 46)`` in place:
        keyed envs read their episode's stream at its step, the others the generator."""
        cfg = self.cfg
        sigma = np.zeros(PROPRIO_DIM)
        sigma[_P["ang_vel_b"]], sigma[_P["gravity_b"]] = cfg.gyro_noise, cfg.gravity_noise
        sigma[_P["q"]], sigma[_P["dq"]] = cfg.joint_pos_noise, cfg.joint_vel_noise
        step = self._key_step.clone()
        self._key_step += 1
        if not sigma.any():
            return
        z = torch.randn(frames.shape, generator=self._gen, dtype=torch.float64)
        keyed = self._keyed.nonzero().flatten()
        if keyed.numel():
            kz = normals(self._key[keyed], frames[0].size, counter=step[keyed])
            z[keyed] = kz.to(torch.float64).reshape(-1, *frames.shape[1:])
        frames += sigma * z.numpy()

    # ------------------------------------------------------------------------------------------
    _PHYSICS_FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time")

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-exactly: the MuJoCo state of every env (positions,
        velocities, controls, solver warm start, time), the controller's gait state, stance
        targets and integrators, the last readings, the tile of each env and the generator.
        Only torch tensors (CPU), so ``torch.load(weights_only=True)`` reads it back."""
        c = self.controller
        return {
            "physics": {
                f: torch.from_numpy(self.batch.bind(f).copy()) for f in self._PHYSICS_FIELDS
            },
            "tile": torch.from_numpy(self._tile.copy()),
            "gait": {f.name: getattr(c.state, f.name).clone() for f in dataclasses.fields(c.state)},
            "controller": {k: getattr(c, k).clone() for k in ("foot", "swing", "v_int", "w_int")},
            "q_target": self.q_target.clone(),
            "cmd_prev": self.cmd_prev.clone(),
            "readings": {
                "torques": torch.from_numpy(self._torques.copy()),
                "qacc": torch.from_numpy(self._qacc.copy()),
                "touch": torch.from_numpy(self._touch.copy()),
            },
            "generator": self._gen.get_state(),
            "streams": {
                "key": self._key.clone(),
                "keyed": self._keyed.clone(),
                "step": self._key_step.clone(),
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a backend with the same config and ``num_envs``."""
        tile = state["tile"].cpu().numpy().astype(np.int64)
        if tile.shape != (self.num_envs,):
            raise ValueError(f"state is for {tile.shape[0]} envs, this backend has {self.num_envs}")
        if not np.array_equal(tile, self._tile):
            self._tile = tile.copy()
            self._apply_models()
        physics = {f: state["physics"][f].cpu().numpy() for f in self._PHYSICS_FIELDS}
        for f in self._PHYSICS_FIELDS:
            self.batch.bind(f)[:] = physics[f]
        self.batch.forward()  # derived quantities; it overwrites the warm start, so set it again
        self.batch.bind("qacc_warmstart")[:] = physics["qacc_warmstart"]
        c = self.controller
        for k, v in state["gait"].items():
            getattr(c.state, k).copy_(v)
        for k, v in state["controller"].items():
            getattr(c, k).copy_(v)
        self.q_target = state["q_target"].clone()
        self.cmd_prev = state["cmd_prev"].clone()
        self._torques = state["readings"]["torques"].cpu().numpy().copy()
        self._qacc = state["readings"]["qacc"].cpu().numpy().copy()
        self._touch = state["readings"]["touch"].cpu().numpy().copy()
        self._gen.set_state(state["generator"])
        if "streams" in state:
            self._key = state["streams"]["key"].clone()
            self._keyed = state["streams"]["keyed"].clone()
            self._key_step = state["streams"]["step"].clone()

    @property
    def base_pos_w(self) -> torch.Tensor:
        """``(N, 3)`` current base position in the world [m]."""
        return self._t(self.qpos[:, :3])
