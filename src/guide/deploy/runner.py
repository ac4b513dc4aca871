"""Onboard runtime of an exported GUIDE policy: onnxruntime + numpy, no torch at run time.

``GuidePolicyRunner(onnx_path)`` reads the graph and its metadata (observation layout, timing,
camera model, command filter; see :mod:`guide.deploy.metadata`) and keeps everything the policy
needs between calls, for one robot (batch 1).

Call pattern (one episode)::

    runner.reset(goal0, rest_frames)    # goal0 = [x, y, yaw] of the target in the spawn body
                                        # frame; rest_frames (K, 46): ~1 s measured standing
                                        # still, their mean is the first frame (reset doc)
    # without rest_frames: runner.push_proprio(frame), >= 1 frame (46,) before the first step
    while True:
        out = runner.step(depth_m)      # 10 Hz, depth_m (H, W) z-depth in metres (or uint16
                                        # Z16 units with PolicyRunnerConfig.depth_scale)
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
  function the env uses: pixels == 0 (the RealSense "no data" value) read ``far`` like the
  simulated dropout (negative pixels are a fault, below), then clip to ``[near, far]``,
  normalize to [-0.5, 0.5], centre crop, average pool to 30x43. The frame may be the camera model's full frame ``(k*height,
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
The runner never commands a twist computed from input it cannot trust. The file is checked
once at load; the per-call checks are numpy over the one frame given (no per-pixel Python).

- Loading: a missing file is FileNotFoundError; a file onnxruntime cannot parse (truncated,
  corrupt, not ONNX) is a ValueError naming the file; a graph with a NaN / inf initializer or
  constant is a ValueError naming the tensor; a ``command_filter`` (override or metadata) whose
  ``alpha`` is outside [0, 1) or whose ``a_max`` / ``da_max`` is not finite and > 0, exceeds
  the Lite3 command limits (``a_max <= guide.robot.lite3.COMMAND_LIMITS``, ``da_max <= 2 x``
  them) is a ValueError.
- Programming errors raise at once: wrong shapes or dtypes (``ValueError`` naming the expected
  shape), an integer depth frame without a ``depth_scale`` (raw RealSense Z16 millimetres
  would read as metres; give ``PolicyRunnerConfig.depth_scale`` or ``step(...,
  depth_scale=)``, and the frame is converted with ``guide.deploy.realsense.z16_to_metres``),
  ``step`` / ``push_proprio`` before ``reset`` (``RuntimeError``), a bad ``goal0``
  (``ValueError``: not finite, ``|xy| > PolicyRunnerConfig.max_goal_distance`` (100 m) or
  ``|yaw| > 2 pi``).
- Data faults never produce a command: the step returns ``cmd = raw = 0`` with
  ``fault`` set to one of :data:`FAULTS`, and neither the histories, the depth buffer nor the
  recurrent state advance (the next good step continues from the last good one; ``prev_cmd``
  becomes zero, so the filter ramps up again from standstill). :attr:`GuidePolicyRunner.
  fault_counts` counts the fault steps per name since construction:

  - ``"nonfinite_proprio"``: a pushed frame had NaN / inf; it was dropped (not stored), and the
    next step reports the fault once;
  - ``"implausible_proprio"``: a pushed frame was physically impossible (dropped, reported once
    the same way): a joint angle ``q`` or target ``q_target_prev`` more than
    ``joint_limit_margin`` outside the Lite3 joint range, ``|dq| > max_joint_speed``,
    ``|ang_vel_b| > max_ang_vel``, ``| |gravity_b| - 1 | > gravity_norm_tolerance``,
    ``|a_prev|`` above ``max_command_factor`` x the command limits, or ``t_ep < 0``
    (limits in :class:`~guide.config.deploy.PolicyRunnerConfig`);
  - ``"missing_proprio"``: no frame since ``reset``, or fewer than
    ``PolicyRunnerConfig.min_new_proprio_frames`` (15 of 20) new frames since the previous
    step, good or faulty (the first step after ``reset`` needs one);
  - ``"stale_proprio"``: no new frame at all since the previous step (the feed stopped, or a
    step is retried after a fault without new data): a step never runs on proprioception that
    an earlier step already had;
  - ``"nonfinite_depth"``: the depth frame has NaN / inf pixels;
  - ``"implausible_depth"``: a pixel is negative or above ``max_depth_m`` (100 m: wrong units,
    e.g. millimetres as float, or a corrupt frame);
  - ``"invalid_depth"``: more than ``max_invalid_depth_fraction`` of its pixels are 0 (no data);
  - ``"nonfinite_output"``: the graph returned NaN / inf.

  Estimates (``vel``, ``goal``, ``spawn``) in a fault output repeat the last good ones (NaN
  before the first good step). ``halt`` keeps its latched value.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import onnxruntime as ort

from guide.config.base import from_dict
from guide.config.deploy import PolicyRunnerConfig
from guide.contracts import ACTOR_KEYS, PROPRIO_SLICES
from guide.deploy import metadata as md
from guide.deploy.realsense import z16_to_metres
from guide.robot import lite3

# the env's own functions: their packages import lazily, so neither pulls in torch
from guide.robot.command import filter_command
from guide.sensors.preprocess import preprocess_depth, raw_scale

log = logging.getLogger(__name__)

FAULTS = (
    "nonfinite_proprio",
    "implausible_proprio",
    "missing_proprio",
    "stale_proprio",
    "nonfinite_depth",
    "implausible_depth",
    "invalid_depth",
    "nonfinite_output",
)
"""Fault names a :class:`RunnerOutput` can carry (each means: zero twist was commanded), in
the order :meth:`GuidePolicyRunner.step` checks them."""

DROPPED_FRAME_FAULTS = ("nonfinite_proprio", "implausible_proprio")
"""Faults of pushed frames: the frames are dropped and the next step reports the fault once."""

_ORT_LOAD_ERRORS = tuple(
    getattr(ort.capi.onnxruntime_pybind11_state, name)
    for name in ("Fail", "InvalidArgument", "InvalidGraph", "InvalidProtobuf", "NotImplemented")
) + (RuntimeError,)
"""What ``ort.InferenceSession`` raises on a file it cannot load."""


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


def _graph_tensors(graph: Any) -> Iterator[tuple[str, Any]]:
    """(description, TensorProto) of every initializer and constant of an ONNX graph and its
    subgraphs."""
    for t in graph.initializer:
        yield f"initializer {t.name!r}", t
    for node in graph.node:
        where = f"{node.op_type} node {node.name or node.output[0]!r}"
        for a in node.attribute:
            if a.HasField("t"):
                yield where, a.t
            for t in a.tensors:
                yield where, t
            if a.HasField("g"):
                yield from _graph_tensors(a.g)
            for g in a.graphs:
                yield from _graph_tensors(g)


def load_checked_model(path: str) -> bytes:
    """The bytes of the ONNX file at ``path`` after checking that it parses and that every
    weight (initializer or constant) is finite.

    Raises:
        ValueError: the file is not a valid ONNX model (truncated, corrupt, another format) or
            a weight holds NaN / inf (names the first such tensor).
    """
    import onnx
    from google.protobuf.message import DecodeError
    from onnx import numpy_helper

    with open(path, "rb") as fh:
        blob = fh.read()
    try:
        model = onnx.load_model_from_string(blob)
    except DecodeError as err:
        raise ValueError(
            f"{path!r} is not a valid ONNX policy (truncated or corrupt: {err}); re-export it "
            "with `guide export`"
        ) from err
    for where, tensor in _graph_tensors(model.graph):
        arr = numpy_helper.to_array(tensor)
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            n_bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
            raise ValueError(
                f"{path!r}: {where} has {n_bad} NaN / inf value(s) of {arr.size}; the policy "
                "weights are corrupt (a diverged or damaged checkpoint), refusing to run it"
            )
    return blob


def open_session(
    path: str, num_threads: int = 1, providers: Sequence[str] | None = None
) -> ort.InferenceSession:
    """A sequential onnxruntime session of the checked model at ``path``
    (:func:`load_checked_model`); ValueError naming the file when onnxruntime cannot load it."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = num_threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    blob = load_checked_model(path)
    try:
        return ort.InferenceSession(
            blob, opts, providers=list(providers or ["CPUExecutionProvider"])
        )
    except _ORT_LOAD_ERRORS as err:
        text = str(err).strip()
        first = text.splitlines()[0] if text else type(err).__name__
        raise ValueError(
            f"{path!r} is not a valid ONNX policy (onnxruntime cannot load it: {first}); "
            "re-export it with `guide export`"
        ) from err


def _limit_vector(cf: Mapping[str, Any], key: str) -> np.ndarray:
    try:
        return np.broadcast_to(np.asarray(cf[key], np.float64), (3,)).astype(np.float32)
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"command filter {key} must be one number or 3 [vx, vy, wz], got {cf[key]!r}"
        ) from err


def command_filter_limits(
    meta_cf: Mapping[str, Any], override: Mapping[str, Any] | None
) -> tuple[np.float32, np.ndarray, np.ndarray]:
    """``(alpha, da_max (3,), a_max (3,))`` of the metadata's filter with ``override`` applied,
    checked against the robot.

    Raises:
        ValueError: an unknown override key; ``alpha`` not in [0, 1); ``a_max`` / ``da_max``
            not finite and > 0; ``a_max`` above ``guide.robot.lite3.COMMAND_LIMITS`` or
            ``da_max`` above twice them (m/s, m/s, rad/s).
    """
    cf = dict(meta_cf)
    if override is not None:
        unknown = set(override) - {"alpha", "da_max", "a_max"}
        if unknown:
            raise ValueError(
                f"command_filter override has unknown keys {sorted(unknown)}; "
                "valid: alpha, da_max, a_max"
            )
        cf.update(override)
    alpha = np.float32(cf["alpha"])
    if not (0.0 <= float(alpha) < 1.0):
        raise ValueError(f"command filter alpha must be in [0, 1), got {float(alpha)}")
    lim = np.asarray(lite3.COMMAND_LIMITS, np.float32)
    out = {}
    for key, top in (("da_max", 2.0 * lim), ("a_max", lim)):
        v = _limit_vector(cf, key)
        if not (np.all(np.isfinite(v)) and np.all(v > 0) and np.all(v <= top * (1 + 1e-6))):
            raise ValueError(
                f"command filter {key} must be finite, > 0 and <= {top.tolist()} (m/s, m/s, "
                f"rad/s; the Lite3 command limits guide.robot.lite3.COMMAND_LIMITS"
                f"{' x 2' if key == 'da_max' else ''}), got {v.tolist()}"
            )
        out[key] = v
    return alpha, out["da_max"], out["a_max"]


class GuidePolicyRunner:
    """Runs an exported GUIDE policy on a robot at 10 Hz (batch 1, CPU, onnxruntime).

    Args:
        onnx_path: file written by ``guide export`` / :func:`guide.deploy.export_onnx`.
        num_threads: onnxruntime intra-op threads (1 reproduces the paper's onboard budget).
        config: halt rule, fault handling and plausibility limits
            (:class:`guide.config.deploy.PolicyRunnerConfig`).
        command_filter: optional override ``{"alpha", "da_max" (3,), "a_max" (3,)}`` of the
            filter parameters stored in the metadata (e.g. a robot's own limits); finite,
            positive and within the Lite3 command limits.
        providers: onnxruntime execution providers (default CPU).

    Raises:
        FileNotFoundError: no file at ``onnx_path``.
        ValueError: the file is not a loadable ONNX policy (corrupt, non-finite weights, no
            guide metadata, graph and metadata disagree) or a bad ``command_filter``.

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
        self._sess = open_session(path, int(num_threads), providers)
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

        self.alpha, self.da_max, self.a_max = command_filter_limits(
            meta["command_filter"], command_filter
        )
        self._slices = {k: slice(a, b) for k, (a, b) in slices.items()}
        if tuple(meta["observation"]["joint_order"]) != lite3.JOINT_NAMES:
            raise ValueError(
                f"metadata joint_order {meta['observation']['joint_order']} differs from the "
                f"Lite3 order {list(lite3.JOINT_NAMES)} the plausibility limits are given in"
            )
        self._frame_lo, self._frame_hi = self._frame_bounds()
        self._fault_counts = dict.fromkeys(FAULTS, 0)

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

    def _frame_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(46,) lower / upper bounds of a physically possible proprio frame (gravity's norm is
        checked apart)."""
        c, sl = self.config, self._slices
        lo = np.full(self.proprio_dim, -np.inf, np.float32)
        hi = np.full(self.proprio_dim, np.inf, np.float32)
        lo[sl["t_ep"]] = 0.0
        cmd = c.max_command_factor * np.asarray(lite3.COMMAND_LIMITS)
        lo[sl["a_prev"]], hi[sl["a_prev"]] = -cmd, cmd
        lo[sl["ang_vel_b"]], hi[sl["ang_vel_b"]] = -c.max_ang_vel, c.max_ang_vel
        lo[sl["dq"]], hi[sl["dq"]] = -c.max_joint_speed, c.max_joint_speed
        for k in ("q", "q_target_prev"):
            lo[sl[k]] = lite3.JOINT_LOWER - c.joint_limit_margin
            hi[sl[k]] = lite3.JOINT_UPPER + c.joint_limit_margin
        return lo, hi

    # ----------------------------------------------------------------------------- episode
    @property
    def fault_counts(self) -> dict[str, int]:
        """Fault steps per fault name (all of :data:`FAULTS`) since the runner was built (not
        cleared by :meth:`reset`); a copy."""
        return dict(self._fault_counts)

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

    def reset(
        self, goal0: Sequence[float] | np.ndarray, rest_frames: np.ndarray | None = None
    ) -> None:
        """Start an episode.

        Args:
            goal0: ``(3,)`` target ``[x, y, yaw]`` in the spawn body frame (m, m, rad), given
                once; the robot's current pose is the spawn. Finite, ``|xy| <=
                config.max_goal_distance``, ``|yaw| <= 2 pi``.
            rest_frames: ``(K, 46)`` frames measured standing still just before the episode
                (e.g. 1 s, K = 200); their mean, with ``t_ep = 0`` and ``a_prev = 0``, is pushed
                as the episode's first frame (the simulator's reset frame is such a mean). A
                graph with the gyro-bias calibration (``network.odometry_gyro_bias`` in the
                metadata) reads the bias from that frame's yaw rate: without rest frames the
                first pushed frame's single noisy reading is taken for it (a warning).
                Non-finite or implausible rows are left out; none left is a ValueError.

        Clears the histories, the depth buffer, the command filter (``prev_cmd = 0``), the halt
        latch and the recurrent state (not :attr:`fault_counts`). Raises ValueError on a bad
        ``goal0`` or ``rest_frames`` (the runner is left as it was).
        """
        rest = None if rest_frames is None else self._rest_frame(rest_frames)
        g = np.asarray(goal0, dtype=np.float64)
        if g.shape != (3,):
            raise ValueError(f"goal0 must have shape (3,) = [x, y, yaw], got {g.shape}")
        dist = float(np.hypot(g[0], g[1]))
        if not (np.all(np.isfinite(g)) and dist <= self.config.max_goal_distance):
            raise ValueError(
                f"goal0 must be finite with |xy| <= max_goal_distance = "
                f"{self.config.max_goal_distance:g} m, got {g.tolist()} (|xy| = {dist:.3g} m)"
            )
        if abs(float(g[2])) > 2.0 * np.pi:
            raise ValueError(
                f"goal0 yaw must be in [-2 pi, 2 pi] rad (radians, not degrees), got {g[2]:g}"
            )
        self._goal0 = g.astype(np.float32).reshape(1, 3)
        self._high: np.ndarray | None = None
        self._low: np.ndarray | None = None
        self._depth: np.ndarray | None = None
        self._fresh = 0
        self._pushed = 0
        self._dropped = dict.fromkeys(DROPPED_FRAME_FAULTS, 0)
        self._step = 0
        self._good_steps = 0
        self._halted = False
        self._prev_cmd = np.zeros(3, np.float32)
        self._state = {k: v.copy() for k, v in self._init_state.items()}
        self._last = (self._nan, self._nan, self._nan)
        if rest is not None:
            self.push_proprio(rest)
        elif self.metadata.get("network", {}).get("odometry_gyro_bias", False):
            log.warning("this graph calibrates the gyro bias from the first frame: give "
                        "reset(goal0, rest_frames=...) measured standing still")  # fmt: skip

    def _rest_frame(self, rest_frames: np.ndarray) -> np.ndarray:
        """``(46,)`` the mean of the good rows of standstill frames ``(K, 46)``, ``t_ep`` and
        ``a_prev`` zero (the reset frame of :meth:`reset`)."""
        f = np.asarray(rest_frames, dtype=np.float32)
        if f.ndim != 2 or f.shape[1] != self.proprio_dim or f.shape[0] < 1:
            raise ValueError(f"rest_frames must be (K >= 1, {self.proprio_dim}), got {f.shape}")
        finite, plausible = self._check_rows(f)
        good = f[finite & plausible]
        if good.shape[0] == 0:
            raise ValueError("rest_frames: no finite, plausible frame among them")
        frame = good.mean(axis=0)
        for name in ("t_ep", "a_prev"):
            a, b = self.metadata["observation"]["proprio_slices"][name]
            frame[a:b] = 0.0
        return frame

    def push_proprio(self, frames: np.ndarray | Sequence[float]) -> None:
        """Append 200 Hz proprio frames.

        Args:
            frames: ``(46,)`` one frame, or ``(K, 46)`` K frames oldest first (layout in
                ``metadata["observation"]["proprio_slices"]``).

        Frames with NaN / inf, or outside the physical limits of the config, are dropped and
        reported by the next :meth:`step` as a ``nonfinite_proprio`` / ``implausible_proprio``
        fault. Raises ValueError on a wrong shape, RuntimeError before :meth:`reset`.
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
        f = self._drop_bad_frames(f.astype(np.float32, copy=False))
        if f.shape[0] == 0:
            return
        n = self.n_high
        if self._high is None:
            self._high = np.repeat(f[:1], n, axis=0)
        if f.shape[0] >= n:
            self._high = f[-n:].copy()
        else:
            self._high = np.concatenate([self._high[f.shape[0] :], f], axis=0)
        self._fresh += int(f.shape[0])
        self._pushed += int(f.shape[0])

    def _check_rows(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(finite, plausible)`` (K,) bool of the frames ``f`` (K, 46): every value finite;
        every value within the physical limits and the gravity a unit vector."""
        finite = np.all(np.isfinite(f), axis=1)
        with np.errstate(invalid="ignore", over="ignore"):
            inside = (f >= self._frame_lo) & (f <= self._frame_hi)
            g_norm = np.linalg.norm(f[:, self._slices["gravity_b"]], axis=1)
        plausible = np.all(inside, axis=1)
        plausible &= np.abs(g_norm - 1.0) <= self.config.gravity_norm_tolerance
        return finite, plausible

    def _drop_bad_frames(self, f: np.ndarray) -> np.ndarray:
        """The frames of ``f`` (K, 46) that are finite and physically possible; counts (and
        logs) the others for the next step's fault."""
        finite, plausible = self._check_rows(f)
        good = finite & plausible
        if np.all(good):
            return f
        n_nonfinite, n_implausible = int((~finite).sum()), int((finite & ~plausible).sum())
        self._dropped["nonfinite_proprio"] += n_nonfinite
        self._dropped["implausible_proprio"] += n_implausible
        if n_implausible:
            row = int(np.flatnonzero(finite & ~plausible)[0])
            log.warning(
                "dropped %d implausible proprio frame(s) (first: %s)",
                n_implausible,
                self._describe_implausible(f[row]),
            )
        if n_nonfinite:
            log.warning("dropped %d non-finite proprio frame(s)", n_nonfinite)
        return f[good]

    def _describe_implausible(self, frame: np.ndarray) -> str:
        """Which field of one implausible frame is out of its range, for the log."""
        for name, sl in self._slices.items():
            v, lo, hi = frame[sl], self._frame_lo[sl], self._frame_hi[sl]
            bad = np.flatnonzero((v < lo) | (v > hi))
            if bad.size:
                i = int(bad[0])
                return f"{name}[{i}] = {v[i]:.4g} outside [{lo[i]:.4g}, {hi[i]:.4g}]"
        g = float(np.linalg.norm(frame[self._slices["gravity_b"]]))
        return f"|gravity_b| = {g:.4g}, not within {self.config.gravity_norm_tolerance:g} of 1"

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
    def preprocess(self, depth_m: np.ndarray, depth_scale: float | None = None) -> np.ndarray:
        """The policy frame ``(30, 43)`` float32 in [-0.5, 0.5] of a raw depth frame.

        Args:
            depth_m: ``(k*height, k*width)`` (full frame) or ``(k*crop_height, k*crop_width)``
                z-depth in metres, k a positive integer, or uint16 sensor units with a
                ``depth_scale``; finite, in ``[0, config.max_depth_m]`` (0 means 'no data'
                and reads ``far``).
            depth_scale: metres per unit of an integer frame (default ``config.depth_scale``).

        Raises ValueError on a wrong shape or dtype, or a NaN / inf / impossible pixel (a
        frame with many 'no data' pixels is preprocessed; :meth:`step` calls it a fault).
        """
        d = self._check_depth(depth_m, depth_scale)
        fault = self._depth_fault(d)
        if fault in ("nonfinite_depth", "implausible_depth"):
            raise ValueError(
                f"depth frame is unusable ({fault}): pixels must be finite metres in "
                f"[0, max_depth_m = {self.config.max_depth_m:g}]"
            )
        return self._preprocess_checked(d)

    def _check_depth(self, depth_m: np.ndarray, depth_scale: float | None) -> np.ndarray:
        d = np.asarray(depth_m)
        if d.ndim != 2:
            raise ValueError(f"depth frame must be 2-D (H, W) in metres, got shape {d.shape}")
        if not np.issubdtype(d.dtype, np.number) or np.issubdtype(d.dtype, np.complexfloating):
            raise ValueError(f"depth frame must be real numbers in metres, got dtype {d.dtype}")
        raw_scale(d.shape, self.camera)  # ValueError listing the accepted shapes
        if np.issubdtype(d.dtype, np.integer):
            scale = self.config.depth_scale if depth_scale is None else depth_scale
            if scale is None:
                raise ValueError(
                    f"depth frame has integer dtype {d.dtype} (raw sensor units, e.g. RealSense "
                    "Z16 millimetres), not metres: pass depth_scale (metres per unit, 0.001 on "
                    "a D435i) to step() or PolicyRunnerConfig, or convert it with "
                    "guide.deploy.realsense.z16_to_metres"
                )
            return z16_to_metres(d, float(scale))
        return d.astype(np.float32, copy=False)

    def _depth_fault(self, d: np.ndarray) -> str | None:
        """The fault name of a metre frame, or None when it can be fed to the policy."""
        if not np.all(np.isfinite(d)):
            return "nonfinite_depth"
        if float(d.min()) < 0.0 or float(d.max()) > self.config.max_depth_m:
            log.warning(
                "depth frame spans [%.4g, %.4g] m, outside [0, max_depth_m = %g] m",
                float(d.min()),
                float(d.max()),
                self.config.max_depth_m,
            )
            return "implausible_depth"
        if float(np.mean(d <= 0.0)) > self.config.max_invalid_depth_fraction:
            return "invalid_depth"
        return None

    def _preprocess_checked(self, d: np.ndarray) -> np.ndarray:
        out = np.asarray(preprocess_depth(d[None], self.camera, noise=None), dtype=np.float32)
        if out.shape != (1, *self.depth_hw):
            raise ValueError(
                f"preprocess_depth returned {out.shape}, expected (1, {self.depth_hw[0]}, "
                f"{self.depth_hw[1]}) (camera model vs exported graph mismatch)"
            )
        return out[0]

    # ----------------------------------------------------------------------------- step
    def _proprio_fault(self) -> str | None:
        """The fault name of the proprio frames pushed since the last step, or None."""
        for name in DROPPED_FRAME_FAULTS:
            if self._dropped[name]:
                self._dropped = dict.fromkeys(DROPPED_FRAME_FAULTS, 0)
                return name
        if self._high is None:
            return "missing_proprio"
        if self._fresh == 0:
            return "stale_proprio"
        need = 1 if self._good_steps == 0 else self.config.min_new_proprio_frames
        return "missing_proprio" if self._fresh < need else None

    def _fault(self, name: str) -> RunnerOutput:
        self._prev_cmd = np.zeros(3, np.float32)
        self._fresh = 0
        self._fault_counts[name] += 1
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

    def step(self, depth_m: np.ndarray, depth_scale: float | None = None) -> RunnerOutput:
        """One 10 Hz policy step on the newest depth frame and the frames pushed since.

        Args:
            depth_m: ``(H, W)`` raw z-depth in metres, or uint16 sensor units with a
                ``depth_scale`` (accepted shapes: :meth:`preprocess`).
            depth_scale: metres per unit of an integer frame (default ``config.depth_scale``;
                ignored for float frames).

        Returns:
            :class:`RunnerOutput`; see the module docstring for halt and fault semantics.
        """
        if self._goal0 is None:
            raise RuntimeError("step before reset(goal0)")
        d = self._check_depth(depth_m, depth_scale)
        fault = self._proprio_fault() or self._depth_fault(d)
        if fault is not None:
            return self._fault(fault)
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
        self._fresh = 0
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
