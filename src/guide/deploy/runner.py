"""Onboard runtime of an exported GUIDE policy: onnxruntime + numpy, no torch at run time.

``GuidePolicyRunner(onnx_path)`` reads the graph and its metadata (observation layout, timing,
camera model, command filter; see :mod:`guide.deploy.metadata`) and keeps everything the policy
needs between calls, for one robot (batch 1).

Call pattern (one episode)::

    runner.reset(goal0)                 # goal0 = [x, y, yaw] of the target in the spawn body frame
    runner.push_proprio(frame)          # >= 1 frame (46,) before the first step
    while True:
        out = runner.step(depth_m)      # 10 Hz, depth_m (H, W) z-depth in metres
        send(out.cmd)                   # filtered twist [vx, vy, wz] (m/s, m/s, rad/s)
        for _ in range(20):             # 200 Hz until the next step
            runner.push_proprio(frame)  # (46,) or a batch (K, 46), oldest first

Exact semantics
---------------
Proprio frames (46 floats, layout ``metadata["observation"]["proprio_slices"]``, joint order
``metadata["observation"]["joint_order"]``) are given as the robot measures them, with ``t_ep``
(s since reset; the reset frame is 0) and ``a_prev`` (the filtered command being executed,
i.e. the last ``cmd``) filled in as the simulator writes them — :meth:`GuidePolicyRunner.
compose_frame` does that from the raw measurements.

- 200 Hz history ``prop_high`` (20 frames): the last 20 pushed frames, oldest first (more than
  20 between two steps: the older ones are dropped). After ``reset`` the ring starts filled
  with the first pushed frame and later frames shift in, so pushing exactly one frame before
  the first step reproduces the env's reset observation (the first frame repeated).
- 10 Hz history ``prop_low`` (10 frames): at each ``step`` the newest pushed frame is appended;
  at the first step after ``reset`` it fills all 10 slots. Hence ``prop_high[-1] ==
  prop_low[-1]``.
- Depth buffer (8 frames): each ``step`` preprocesses its frame and appends it; the first frame
  after ``reset`` fills all 8 slots (as in simulation).
- Depth preprocessing: ``guide.sensors.preprocess_depth(frame, camera, noise=None)``, the
  function the env uses: pixels <= 0 (the RealSense "no data" value) read ``far`` like the
  simulated dropout, then clip to ``[near, far]``, normalize to [-0.5, 0.5], centre crop,
  average pool to 30x43. The frame may be the camera model's full frame ``(k*height,
  k*width)`` or its crop ``(k*crop_height, k*crop_width)`` for an integer ``k >= 1`` (e.g. a
  240x424 D435i stream for the 60x106 model, k = 4); anything else is a ValueError.
- The graph runs on the histories, the depth buffer, ``goal0`` and the recurrent state, and
  returns the raw twist and the anchor estimates (``vel``, ``goal``, ``spawn``); the state is
  carried to the next step. (The GUIDE graph encodes only the newest depth frame and keeps the
  8 frame features in its state, ``depth_feat``, refilled from the first frame after reset —
  the same window as the depth buffer.) ``cmd = filter_command(raw, prev_cmd, alpha, da_max, a_max)``
  (``guide.robot.command``, parameters from the metadata unless overridden); ``prev_cmd`` is zero
  after ``reset``.
- Halt rule: when the graph's own target estimate has ``|goal_xy| < PolicyRunnerConfig.halt_radius``
  (0.2 m) the output has ``halt=True`` and ``cmd = 0``. With ``latch_halt`` (default) the
  runner stays halted until the next ``reset`` (the graph keeps running, so the estimates stay
  live); ``prev_cmd`` becomes zero. Variants without a target head (``no-target``) never halt.

Bad input
---------
- Programming errors raise at once: wrong shapes or dtypes (``ValueError`` naming the expected
  shape), ``step`` / ``push_proprio`` before ``reset`` (``RuntimeError``), a bad ``goal0``
  (``ValueError``, also when not finite).
- Data faults never produce a command: the step returns ``cmd = raw = 0`` with
  ``fault`` set to one of :data:`FAULTS`, and neither the histories, the depth buffer nor the
  recurrent state advance (the next good step continues from the last good one; ``prev_cmd``
  becomes zero, so the filter ramps up again from standstill):

  - ``"missing_proprio"``: no frame since ``reset``, or fewer than
    ``PolicyRunnerConfig.min_new_proprio_frames`` (15 of 20) new frames since the last good step;
  - ``"nonfinite_proprio"``: a pushed frame had NaN / inf; it was dropped (not stored), and the
    next step reports the fault once;
  - ``"nonfinite_depth"``: the depth frame has NaN / inf pixels;
  - ``"invalid_depth"``: more than ``max_invalid_depth_fraction`` of its pixels are <= 0;
  - ``"nonfinite_output"``: the graph returned NaN / inf.

  Estimates (``vel``, ``goal``, ``spawn``) in a fault output repeat the last good ones (NaN
  before the first good step). ``halt`` keeps its latched value.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import onnxruntime as ort

from guide.config.base import from_dict
from guide.config.deploy import PolicyRunnerConfig
from guide.contracts import ACTOR_KEYS, PROPRIO_SLICES
from guide.deploy import metadata as md

# the env's own functions: their packages import lazily, so neither pulls in torch
from guide.robot.command import filter_command
from guide.sensors.preprocess import preprocess_depth, raw_scale

log = logging.getLogger(__name__)

FAULTS = (
    "missing_proprio",
    "nonfinite_proprio",
    "nonfinite_depth",
    "invalid_depth",
    "nonfinite_output",
)
"""Fault names a :class:`RunnerOutput` can carry (each means: zero twist was commanded)."""


@dataclasses.dataclass(frozen=True)
class RunnerOutput:
    """Result of one 10 Hz :meth:`GuidePolicyRunner.step`."""

    cmd: np.ndarray
    """(3,) float32 filtered twist ``[vx, vy, wz]`` to send (m/s, m/s, rad/s, body frame); zero
    when halted or on a fault."""
    raw: np.ndarray
    """(3,) float32 raw twist mean of the policy, before the filter (zero on a fault)."""
    vel: np.ndarray
    """(3,) float32 body velocity estimate (m/s); NaN where the variant has no such anchor (the
    same holds for ``goal`` and ``spawn``)."""
    goal: np.ndarray
    """(3,) float32 target estimate ``[x, y, yaw]`` in the current body frame (m, m, rad)."""
    spawn: np.ndarray
    """(3,) float32 spawn estimate ``[x, y, yaw]`` in the current body frame (m, m, rad)."""
    halt: bool
    """True when the halt rule ``|goal_xy| < halt_radius`` has fired (cmd is zero)."""
    fault: str | None = None
    """None, or the name of the data fault (one of :data:`FAULTS`) that forced a zero twist."""
    step: int = 0
    """Index of this step since reset (counts good and faulty steps), 0-based."""

    @property
    def ok(self) -> bool:
        """True when the command comes from the policy (no fault)."""
        return self.fault is None


def _camera_from_meta(meta: Mapping[str, Any]) -> Any:
    from guide.config.sensors import CameraConfig

    return from_dict(CameraConfig, meta["camera"])


class GuidePolicyRunner:
    """Runs an exported GUIDE policy on a robot at 10 Hz (batch 1, CPU, onnxruntime).

    Args:
        onnx_path: file written by ``guide export`` / :func:`guide.deploy.export_onnx`.
        num_threads: onnxruntime intra-op threads (1 reproduces the paper's onboard budget).
        config: halt rule and fault handling (:class:`guide.config.deploy.PolicyRunnerConfig`).
        command_filter: optional override ``{"alpha", "da_max" (3,), "a_max" (3,)}`` of the
            filter parameters stored in the metadata (e.g. a robot's own limits).
        providers: onnxruntime execution providers (default CPU).

    See the module docstring for the exact buffer, preprocessing, halt and fault semantics.
    """

    def __init__(
        self,
        onnx_path: str | os.PathLike[str],
        num_threads: int = 1,
        config: PolicyRunnerConfig | None = None,
        command_filter: Mapping[str, Any] | None = None,
        providers: Sequence[str] | None = None,
    ) -> None:
        path = os.fspath(onnx_path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"no ONNX policy at {path!r}")
        if int(num_threads) < 1:
            raise ValueError(f"num_threads must be >= 1, got {num_threads}")
        self.config = config or PolicyRunnerConfig()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(num_threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self._sess = ort.InferenceSession(
            path, opts, providers=list(providers or ["CPUExecutionProvider"])
        )
        self.metadata: dict[str, Any] = md.decode_metadata(
            self._sess.get_modelmeta().custom_metadata_map
        )
        meta = self.metadata
        self.camera = _camera_from_meta(meta)

        hist = meta["history"]
        self.n_low, self.n_high, self.n_depth = hist["prop_low"], hist["prop_high"], hist["depth"]
        self.proprio_dim = int(meta["observation"]["proprio_dim"])
        self.proprio_dt = float(meta["timing"]["proprio_dt"])
        self.control_dt = float(meta["timing"]["control_dt"])
        slices = meta["observation"]["proprio_slices"]
        need = set(PROPRIO_SLICES)
        if set(slices) != need:
            raise ValueError(f"metadata proprio_slices {sorted(slices)} differ from {sorted(need)}")
        self.depth_hw = (int(meta["depth_output"][0]), int(meta["depth_output"][1]))
        self.frame_hw = (int(self.camera.height), int(self.camera.width))

        cf = dict(meta["command_filter"])
        if command_filter is not None:
            unknown = set(command_filter) - {"alpha", "da_max", "a_max"}
            if unknown:
                raise ValueError(
                    f"command_filter override has unknown keys {sorted(unknown)}; "
                    "valid: alpha, da_max, a_max"
                )
            cf.update(command_filter)
        self.alpha = np.float32(cf["alpha"])
        self.da_max = np.broadcast_to(np.asarray(cf["da_max"], np.float32), (3,)).copy()
        self.a_max = np.broadcast_to(np.asarray(cf["a_max"], np.float32), (3,)).copy()
        if not (0.0 <= float(self.alpha) < 1.0):
            raise ValueError(f"command filter alpha must be in [0, 1), got {float(self.alpha)}")
        if not (np.all(self.da_max > 0) and np.all(self.a_max > 0)):
            raise ValueError(
                f"command filter da_max and a_max must be > 0, got {self.da_max}, {self.a_max}"
            )

        self._state_meta = list(meta["state"])
        self._init_state = {
            e["input"]: np.asarray(e["init"], dtype=np.float32) for e in self._state_meta
        }
        self.anchor_names = tuple(meta["anchors"]["names"])
        self._out_names = [o.name for o in self._sess.get_outputs()]
        expected = ["action_mean", *self.anchor_names, *(e["output"] for e in self._state_meta)]
        if self._out_names != expected:
            raise ValueError(
                f"graph outputs {self._out_names} do not match the metadata ({expected})"
            )
        in_names = [i.name for i in self._sess.get_inputs()]
        expected_in = [*ACTOR_KEYS, *self._init_state]
        if in_names != expected_in:
            raise ValueError(f"graph inputs {in_names} do not match the metadata ({expected_in})")
        self._n_head = 1 + len(self.anchor_names)
        self._state_out_to_in = {e["output"]: e["input"] for e in self._state_meta}
        if "goal" not in self.anchor_names:
            log.warning(
                "variant %r has no target estimate: the halt rule can never fire",
                meta["variant"],
            )
        self._goal0: np.ndarray | None = None
        self._nan = np.full(3, np.nan, np.float32)

    # ----------------------------------------------------------------------------- episode
    @property
    def is_reset(self) -> bool:
        """True once :meth:`reset` has been called."""
        return self._goal0 is not None

    @property
    def halted(self) -> bool:
        """True while the (latched) halt rule holds."""
        return self._halted

    @property
    def steps(self) -> int:
        """Steps taken since the last reset (good and faulty)."""
        return self._step

    def reset(self, goal0: Sequence[float] | np.ndarray) -> None:
        """Start an episode.

        Args:
            goal0: ``(3,)`` target ``[x, y, yaw]`` in the spawn body frame (m, m, rad), given
                once; the robot's current pose is the spawn.

        Clears the histories, the depth buffer, the command filter (``prev_cmd = 0``), the halt
        latch and the recurrent state.
        """
        g = np.asarray(goal0, dtype=np.float32)
        if g.shape != (3,):
            raise ValueError(f"goal0 must have shape (3,) = [x, y, yaw], got {g.shape}")
        if not np.all(np.isfinite(g)):
            raise ValueError(f"goal0 must be finite, got {g}")
        self._goal0 = g.reshape(1, 3).copy()
        self._high: np.ndarray | None = None
        self._low: np.ndarray | None = None
        self._depth: np.ndarray | None = None
        self._new_frames = 0
        self._pushed = 0
        self._dropped = 0
        self._step = 0
        self._good_steps = 0
        self._halted = False
        self._prev_cmd = np.zeros(3, np.float32)
        self._state = {k: v.copy() for k, v in self._init_state.items()}
        self._last = (self._nan, self._nan, self._nan)

    def push_proprio(self, frames: np.ndarray | Sequence[float]) -> None:
        """Append 200 Hz proprio frames.

        Args:
            frames: ``(46,)`` one frame, or ``(K, 46)`` K frames oldest first (layout in
                ``metadata["observation"]["proprio_slices"]``).

        Frames with NaN / inf are dropped and reported by the next :meth:`step` as a
        ``nonfinite_proprio`` fault. Raises ValueError on a wrong shape, RuntimeError before
        :meth:`reset`.
        """
        if self._goal0 is None:
            raise RuntimeError("push_proprio before reset(goal0)")
        f = np.asarray(frames)
        if f.ndim == 1:
            f = f[None]
        if f.ndim != 2 or f.shape[1] != self.proprio_dim or f.shape[0] < 1:
            raise ValueError(
                f"proprio frames must have shape ({self.proprio_dim},) or (K, {self.proprio_dim}),"
                f" got {np.asarray(frames).shape}"
            )
        if not np.issubdtype(f.dtype, np.number) or np.issubdtype(f.dtype, np.complexfloating):
            raise ValueError(f"proprio frames must be real numbers, got dtype {f.dtype}")
        f = f.astype(np.float32, copy=False)
        good = np.all(np.isfinite(f), axis=1)
        if not np.all(good):
            n_bad = int((~good).sum())
            self._dropped += n_bad
            log.warning("dropped %d non-finite proprio frame(s)", n_bad)
            f = f[good]
            if f.shape[0] == 0:
                return
        n = self.n_high
        if self._high is None:
            self._high = np.repeat(f[:1], n, axis=0)
        if f.shape[0] >= n:
            self._high = f[-n:].copy()
        else:
            self._high = np.concatenate([self._high[f.shape[0] :], f], axis=0)
        self._new_frames += int(f.shape[0])
        self._pushed += int(f.shape[0])

    def compose_frame(
        self,
        ang_vel_b: Sequence[float] | np.ndarray,
        gravity_b: Sequence[float] | np.ndarray,
        q: Sequence[float] | np.ndarray,
        dq: Sequence[float] | np.ndarray,
        q_target_prev: Sequence[float] | np.ndarray,
        t_ep: float | None = None,
    ) -> np.ndarray:
        """Build one ``(46,)`` float32 frame from the robot's measurements, filling in what the
        simulator writes itself: ``a_prev`` = the command being executed (the last ``cmd``
        returned by :meth:`step`, zero after ``reset``, a halt or a fault) and ``t_ep``.

        Args:
            ang_vel_b: (3,) IMU angular velocity, body frame (rad/s).
            gravity_b: (3,) projected gravity, body frame (unit vector).
            q: (12,) joint positions in ``metadata["observation"]["joint_order"]`` (rad).
            dq: (12,) joint velocities (rad/s).
            q_target_prev: (12,) joint position targets of the previous low-level step (rad).
            t_ep: seconds since ``reset``; default: frames pushed since reset x ``proprio_dt``
                (the reset frame is t = 0, as in simulation).

        Raises ValueError naming the field with a wrong length, RuntimeError before reset.
        """
        if self._goal0 is None:
            raise RuntimeError("compose_frame before reset(goal0)")
        frame = np.zeros(self.proprio_dim, np.float32)
        t = self._pushed * self.proprio_dt if t_ep is None else float(t_ep)
        parts = {
            "t_ep": [t],
            "a_prev": self._prev_cmd,
            "ang_vel_b": ang_vel_b,
            "gravity_b": gravity_b,
            "q": q,
            "dq": dq,
            "q_target_prev": q_target_prev,
        }
        for name, (a, b) in self.metadata["observation"]["proprio_slices"].items():
            v = np.asarray(parts[name], dtype=np.float32).reshape(-1)
            if v.shape != (b - a,):
                raise ValueError(
                    f"{name} must have {b - a} values, got shape {np.shape(parts[name])}"
                )
            frame[a:b] = v
        return frame

    # ----------------------------------------------------------------------------- depth
    def preprocess(self, depth_m: np.ndarray) -> np.ndarray:
        """The policy frame ``(30, 43)`` float32 in [-0.5, 0.5] of a raw depth frame.

        Args:
            depth_m: ``(k*height, k*width)`` (full frame) or ``(k*crop_height, k*crop_width)``
                z-depth in metres, k a positive integer; must be finite (pixels <= 0 mean
                'no data' and read ``far``).

        Raises ValueError on a wrong shape or non-finite pixels.
        """
        d = self._check_depth(depth_m)
        if not np.all(np.isfinite(d)):
            raise ValueError("depth frame has NaN / inf pixels")
        return self._preprocess_checked(d)

    def _check_depth(self, depth_m: np.ndarray) -> np.ndarray:
        d = np.asarray(depth_m)
        if d.ndim != 2:
            raise ValueError(f"depth frame must be 2-D (H, W) in metres, got shape {d.shape}")
        if not np.issubdtype(d.dtype, np.number) or np.issubdtype(d.dtype, np.complexfloating):
            raise ValueError(f"depth frame must be real numbers in metres, got dtype {d.dtype}")
        raw_scale(d.shape, self.camera)  # ValueError listing the accepted shapes
        return d.astype(np.float32, copy=False)

    def _preprocess_checked(self, d: np.ndarray) -> np.ndarray:
        out = np.asarray(preprocess_depth(d[None], self.camera, noise=None), dtype=np.float32)
        if out.shape != (1, *self.depth_hw):
            raise ValueError(
                f"preprocess_depth returned {out.shape}, expected (1, {self.depth_hw[0]}, "
                f"{self.depth_hw[1]}) (camera model vs exported graph mismatch)"
            )
        return out[0]

    # ----------------------------------------------------------------------------- step
    def _fault(self, name: str) -> RunnerOutput:
        self._prev_cmd = np.zeros(3, np.float32)
        out = RunnerOutput(
            cmd=np.zeros(3, np.float32),
            raw=np.zeros(3, np.float32),
            vel=self._last[0].copy(),
            goal=self._last[1].copy(),
            spawn=self._last[2].copy(),
            halt=self._halted,
            fault=name,
            step=self._step,
        )
        self._step += 1
        log.warning("runner fault %s at step %d: zero twist", name, out.step)
        return out

    def step(self, depth_m: np.ndarray) -> RunnerOutput:
        """One 10 Hz policy step on the newest depth frame and the frames pushed since.

        Args:
            depth_m: ``(H, W)`` raw z-depth in metres (accepted shapes: :meth:`preprocess`).

        Returns:
            :class:`RunnerOutput`; see the module docstring for halt and fault semantics.
        """
        if self._goal0 is None:
            raise RuntimeError("step before reset(goal0)")
        d = self._check_depth(depth_m)
        if self._dropped:
            self._dropped = 0
            return self._fault("nonfinite_proprio")
        need = 1 if self._good_steps == 0 else self.config.min_new_proprio_frames
        if self._high is None or self._new_frames < need:
            return self._fault("missing_proprio")
        if not np.all(np.isfinite(d)):
            return self._fault("nonfinite_depth")
        if float(np.mean(d <= 0.0)) > self.config.max_invalid_depth_fraction:
            return self._fault("invalid_depth")
        frame = self._preprocess_checked(d)

        latest = self._high[-1:]
        if self._good_steps == 0:
            low = np.repeat(latest, self.n_low, axis=0)
            depth = np.repeat(frame[None], self.n_depth, axis=0)
        else:
            low = np.concatenate([self._low[1:], latest], axis=0)
            depth = np.concatenate([self._depth[1:], frame[None]], axis=0)

        feed = {
            "prop_low": low[None],
            "prop_high": self._high[None],
            "depth": depth[None],
            "goal0": self._goal0,
        }
        feed.update(self._state)
        outs = self._sess.run(self._out_names, feed)
        if not all(np.all(np.isfinite(o)) for o in outs):
            return self._fault("nonfinite_output")
        raw = np.asarray(outs[0], np.float32).reshape(3)
        est = {k: np.asarray(o, np.float32).reshape(3) for k, o in zip(self.anchor_names, outs[1:])}
        vel, goal, spawn = (est.get(k, self._nan) for k in ("vel", "goal", "spawn"))
        # commit: the step was good
        self._low, self._depth, self._fed_high = low, depth, self._high
        self._state = {
            self._state_out_to_in[name]: o
            for name, o in zip(self._out_names[self._n_head :], outs[self._n_head :])
        }
        self._new_frames = 0
        self._good_steps += 1
        self._last = (vel, goal, spawn)

        near = "goal" in est and float(np.hypot(goal[0], goal[1])) < self.config.halt_radius
        self._halted = near or (self._halted and self.config.latch_halt)
        if self._halted:
            cmd = np.zeros(3, np.float32)
        else:
            cmd = np.asarray(
                filter_command(raw, self._prev_cmd, self.alpha, self.da_max, self.a_max),
                dtype=np.float32,
            )
        self._prev_cmd = cmd
        out = RunnerOutput(
            cmd=cmd.copy(),
            raw=raw.copy(),
            vel=vel.copy(),
            goal=goal.copy(),
            spawn=spawn.copy(),
            halt=self._halted,
            fault=None,
            step=self._step,
        )
        self._step += 1
        return out

    # ----------------------------------------------------------------------------- inspection
    def observation(self) -> dict[str, np.ndarray]:
        """Copies of the buffers the last good step fed to the graph (batch 1):
        ``prop_low (1, 10, 46)``, ``prop_high (1, 20, 46)``, ``depth
        (1, 8, 30, 43)``, ``goal0 (1, 3)``. Raises RuntimeError before the first good step."""
        if self._goal0 is None or self._low is None:
            raise RuntimeError("no observation yet: reset and step first")
        return {
            "prop_low": self._low[None].copy(),
            "prop_high": self._fed_high[None].copy(),
            "depth": self._depth[None].copy(),
            "goal0": self._goal0.copy(),
        }
