"""Export a trained GUIDE actor to one ONNX graph with its metadata (needs torch).

:func:`export_onnx` traces ``model.export_actor()`` (``guide.networks.ActorExport``: encoders,
anchor heads, GRUs and the actor head, deterministic mean action) with
``torch.onnx.export(dynamo=False)`` at opset >= 17.

Graph signature (``B`` = batch, a dynamic axis; the runner uses ``B = 1``), names as the
networks' ``ActorExport`` gives them:

- inputs, in this order (``guide.contracts.ACTOR_KEYS``, then the state): ``prop_low (B, 10,
  46)``, ``prop_high (B, 20, 46)``, ``depth (B, 8, 30, 43)`` normalized to [-0.5, 0.5],
  ``goal0 (B, 3)`` = ``[x, y, yaw]`` of the target in the spawn body frame (m, m, rad), then
  the recurrent state tensors
  (``h_prop (B, Hp)``, ``h_spatial (B, Hs)``, ``depth_feat (B, 8, Dd)``, ``fresh (B,)``);
- outputs, in this order: ``action_mean (B, 3)`` raw twist ``[vx, vy, wz]`` (m/s, m/s, rad/s,
  body frame, before the command filter), the variant's anchor estimates — ``vel (B, 3)`` body
  velocity (m/s), ``goal (B, 3)`` target ``[x, y, yaw]`` in the current body frame (m, m, rad),
  ``spawn (B, 3)`` spawn in the current body frame — then the new state tensors
  (``<name>_out``, same order and shapes as the state inputs).

The metadata's ``state`` list pairs every state input with its output and its initial value
(``initial_state(1)``), ``anchors.names`` lists the anchor outputs present.

Bad input is refused before anything is written: a model with a NaN / inf parameter or buffer
(named in the error), and an output path that is a directory or an existing file that is not
an ONNX model (a checkpoint given as ``path`` is never overwritten; an existing ``.onnx``
export is). After writing, the file is re-loaded in onnxruntime and compared with torch over a
short random sequence with a state reset (``ExportConfig.parity_*``); a difference above the
tolerance, or a NaN / inf output on either side, is an error. The metadata (see :mod:`guide.deploy.metadata`) is built from the ``TrainConfig`` the
policy was trained with. The ``gt-train`` oracle (ground truth as actor input) is refused.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import logging
import os
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

import guide
from guide.config.base import ConfigError, to_dict
from guide.config.deploy import ExportConfig, PolicyRunnerConfig
from guide.contracts import (
    ACTION_NAMES,
    ACTION_UNITS,
    ACTOR_KEYS,
    ANCHOR_NAMES,
    ORACLE_KEYS,
    PROPRIO_SLICES,
)
from guide.deploy import metadata as md
from guide.provenance import git_revision

log = logging.getLogger(__name__)

ANCHOR_DOC = {
    "vel": "body linear velocity estimate [vx, vy, vz] (m/s)",
    "goal": "target estimate [x, y, yaw] in the current body frame (m, m, rad)",
    "spawn": "spawn estimate [x, y, yaw] in the current body frame (m, m, rad)",
}


def _find_config(cfg: Any, type_name: str, where: str) -> Any:
    """The first field of dataclass ``cfg`` whose value is a ``type_name`` instance."""
    if type(cfg).__name__ == type_name:
        return cfg
    if dataclasses.is_dataclass(cfg):
        for f in dataclasses.fields(cfg):
            v = getattr(cfg, f.name)
            if type(v).__name__ == type_name:
                return v
    raise ConfigError(f"{where} ({type(cfg).__name__}) holds no {type_name}; cannot export")


def _vec3(value: Any) -> list[float]:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,))
    return [float(x) for x in arr]


def _nominal(fcfg: Any, name: str) -> Any:
    """Nominal (un-randomized) value of a command-filter parameter: the field ``name`` itself,
    or the mid-point of a ``name_low`` / ``name_high`` randomization range (simulation draws
    per env around it; the robot runs the nominal filter)."""
    if hasattr(fcfg, name):
        return getattr(fcfg, name)
    if hasattr(fcfg, f"{name}_low") and hasattr(fcfg, f"{name}_high"):
        lo = np.asarray(getattr(fcfg, f"{name}_low"), dtype=np.float64)
        hi = np.asarray(getattr(fcfg, f"{name}_high"), dtype=np.float64)
        return (lo + hi) / 2.0
    names = [f.name for f in dataclasses.fields(fcfg)]
    raise ConfigError(
        f"{type(fcfg).__name__} has no {name!r} (nor {name}_low / {name}_high); fields: "
        f"{', '.join(names)}"
    )


def command_filter_params(env_cfg: Any) -> dict[str, Any]:
    """``{"alpha", "da_max" (3,), "a_max" (3,), "config"}`` of the env's command filter, at the
    nominal values (mid-points of the per-env randomization ranges)."""
    fcfg = _find_config(env_cfg, "CommandFilterConfig", "the env config")
    return {
        "alpha": float(np.mean(np.asarray(_nominal(fcfg, "alpha"), dtype=np.float64))),
        "da_max": _vec3(_nominal(fcfg, "da_max")),
        "a_max": _vec3(_nominal(fcfg, "a_max")),
        "config": to_dict(fcfg),
    }


def _camera_config(env_cfg: Any) -> Any:
    try:
        return _find_config(env_cfg, "CameraConfig", "the env config")
    except ConfigError:
        for f in dataclasses.fields(env_cfg):
            v = getattr(env_cfg, f.name)
            if dataclasses.is_dataclass(v):
                try:
                    return _find_config(v, "CameraConfig", f"env config field {f.name}")
                except ConfigError:
                    continue
        raise


def _proprio_layout() -> dict[str, Any]:
    """Frame slices {name: [start, stop]} and the joint order of the 46-dim proprio frame."""
    from guide.robot.lite3 import JOINT_NAMES

    slices = {name: [int(sl.start), int(sl.stop)] for name, sl in PROPRIO_SLICES.items()}
    return {"proprio_slices": slices, "joint_order": list(JOINT_NAMES)}


@dataclasses.dataclass(frozen=True)
class GraphSpec:
    """Names and shapes of an exported actor graph (batch 1)."""

    inputs: tuple[str, ...]
    """All input names in call order (observations, then state)."""
    outputs: tuple[str, ...]
    """All output names in order (action_mean, anchors, new state)."""
    anchors: tuple[str, ...]
    """Anchor outputs present (subset of ``vel, goal, spawn`` in this order)."""
    obs_shapes: dict[str, tuple[int, ...]]
    """Observation input shapes without the batch dim."""
    state: tuple[dict[str, Any], ...]
    """Per state tensor: name, input, output, shape (batch 1), batch_dim, init, dtype."""


def graph_spec(model: Any, actor: torch.nn.Module) -> GraphSpec:
    """Read the graph's names / shapes off ``actor = model.export_actor()``.

    Raises:
        ConfigError: the actor needs ground truth inputs (``gt-train``).
        ValueError: the actor's names do not follow the contract (observations first, one
            ``<name>_out`` per state input).
    """
    in_names = tuple(actor.input_names)
    out_names = tuple(actor.output_names)
    oracle = [n for n in in_names if n in ORACLE_KEYS]
    if oracle:
        raise ConfigError(
            f"variant {getattr(model, 'variant', '?')!r} takes ground truth {oracle} as actor "
            "input and cannot run on a robot; export a non-oracle variant"
        )
    n_obs = len(ACTOR_KEYS)
    if in_names[:n_obs] != ACTOR_KEYS:
        raise ValueError(f"actor inputs must start with {ACTOR_KEYS}, got {in_names}")
    anchors = tuple(getattr(actor, "anchor_names", ()))
    if any(a not in ANCHOR_NAMES for a in anchors) or out_names[: 1 + len(anchors)] != (
        "action_mean",
        *anchors,
    ):
        raise ValueError(f"actor outputs must be action_mean, anchors {anchors}, got {out_names}")
    state_in = in_names[n_obs:]
    state_out = out_names[1 + len(anchors) :]
    if len(state_in) != len(state_out):
        raise ValueError(f"state inputs {state_in} and outputs {state_out} do not pair up")
    example = actor.example_inputs(1)
    obs_shapes = {k: tuple(int(x) for x in example[i].shape[1:]) for i, k in enumerate(ACTOR_KEYS)}
    s1 = model.initial_state(1, torch.device("cpu"))
    s2 = model.initial_state(2, torch.device("cpu"))
    if set(s1) != set(state_in):
        raise ValueError(f"actor state inputs {state_in} differ from initial_state keys {list(s1)}")
    entries = []
    for name, out in zip(state_in, state_out):
        a, b = s1[name], s2[name]
        diff = [i for i, (x, y) in enumerate(zip(a.shape, b.shape)) if x != y]
        if len(diff) != 1 or a.shape[diff[0]] != 1:
            raise ValueError(f"cannot find the batch dim of recurrent state {name!r}: {a.shape}")
        entries.append(
            {
                "name": name,
                "input": name,
                "output": out,
                "shape": [int(x) for x in a.shape],
                "batch_dim": diff[0],
                "init": a.detach().to(torch.float32).cpu().numpy().tolist(),
                "dtype": "float32",
            }
        )
    return GraphSpec(in_names, out_names, anchors, obs_shapes, tuple(entries))


def build_metadata(
    spec: GraphSpec,
    cfg: Any,
    variant: str,
    parity: Mapping[str, float] | None = None,
    git: tuple[str, bool] | None = None,
) -> dict[str, Any]:
    """The metadata document (see :mod:`guide.deploy.metadata`) of a graph ``spec`` trained with
    ``cfg`` (a ``TrainConfig``: ``env`` with a ``CameraConfig`` and a ``CommandFilterConfig``,
    ``network``)."""
    env_cfg = cfg.env
    camera = _camera_config(env_cfg)
    layout = _proprio_layout()
    git_hash, dirty = git if git is not None else git_revision()
    step_dt = float(getattr(env_cfg, "step_dt", 0.1))
    n_high = int(spec.obs_shapes["prop_high"][0])
    proprio_dt = float(getattr(getattr(env_cfg, "locomotion", None), "dt", 0.005))
    depth_hw = [int(spec.obs_shapes["depth"][-2]), int(spec.obs_shapes["depth"][-1])]
    shape_of = {k: [1, *spec.obs_shapes[k]] for k in ACTOR_KEYS}
    meta: dict[str, Any] = {
        "format": md.FORMAT,
        "guide_version": guide.__version__,
        "git_hash": git_hash,
        "git_dirty": dirty,
        "variant": variant,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "inputs": [{"name": k, "shape": shape_of[k]} for k in ACTOR_KEYS]
        + [{"name": e["input"], "shape": e["shape"]} for e in spec.state],
        "outputs": [{"name": k, "shape": [1, 3]} for k in ("action_mean", *spec.anchors)]
        + [{"name": e["output"], "shape": e["shape"]} for e in spec.state],
        "state": [dict(e) for e in spec.state],
        "observation": {
            "order": list(ACTOR_KEYS),
            "proprio_dim": int(spec.obs_shapes["prop_low"][-1]),
            "proprio_slices": layout["proprio_slices"],
            "joint_order": layout["joint_order"],
            "goal0": "[x (m), y (m), yaw (rad)] of the target in the spawn body frame, given once",
            "prop_low": "last 10 frames at the 10 Hz policy rate, oldest first",
            "prop_high": "last 20 frames at 200 Hz, oldest first; prop_high[-1] == prop_low[-1]",
            "depth": "last 8 preprocessed depth frames at 10 Hz, oldest first, in [-0.5, 0.5]",
            "reset": "histories and the depth buffer are filled with the first frame",
        },
        "timing": {
            "control_dt": step_dt,
            "proprio_dt": proprio_dt,
            "substeps": int(round(step_dt / proprio_dt)),
        },
        "history": {
            "prop_low": int(spec.obs_shapes["prop_low"][0]),
            "prop_high": n_high,
            "depth": int(spec.obs_shapes["depth"][0]),
        },
        "camera": to_dict(camera),
        "camera_type": type(camera).__name__,
        "depth_output": depth_hw,
        "preprocessing": {
            "function": "guide.sensors.preprocess_depth(depth_m, camera, noise=None)",
            "steps": "clip [near, far] m, normalize to [-0.5, 0.5], centre crop, average pool",
            "near_m": float(camera.near),
            "far_m": float(camera.far),
            "crop_hw": [int(camera.crop_height), int(camera.crop_width)],
            "pool": int(camera.pool),
            "invalid_pixels": "<= 0 (no data) read as far, like the simulated dropout",
        },
        "command_filter": command_filter_params(env_cfg),
        "action": {"names": list(ACTION_NAMES), "units": list(ACTION_UNITS), "frame": "body"},
        "anchors": {"names": list(spec.anchors), **{k: ANCHOR_DOC[k] for k in spec.anchors}},
        "halt_radius": PolicyRunnerConfig().halt_radius,
        "network": to_dict(cfg.network) if hasattr(cfg, "network") else {},
        "parity": dict(parity or {}),
    }
    return md.validate_metadata(meta)


def check_finite_model(model: torch.nn.Module) -> None:
    """ValueError naming the first parameter or buffer of ``model`` that holds NaN / inf."""
    for kind, items in (("parameter", model.named_parameters()), ("buffer", model.named_buffers())):
        for name, t in items:
            if t.is_floating_point() and not bool(torch.isfinite(t).all()):
                n_bad = int((~torch.isfinite(t)).sum())
                raise ValueError(
                    f"model {kind} {name!r} has {n_bad} NaN / inf value(s) of {t.numel()} "
                    "(diverged training or a corrupt checkpoint); refusing to export it"
                )


ONNX_SUFFIX = ".onnx"
"""File suffix of an exported policy; only such files are ever overwritten."""


def is_onnx_file(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` is an empty file or looks like a serialized ONNX model: an
    ``.onnx`` name, not a zip archive (a torch checkpoint) and starting with the tag of
    ``ModelProto.ir_version`` (field 1, varint: byte 0x08), which protobuf writes first."""
    p = Path(path)
    if not p.is_file() or p.suffix.lower() != ONNX_SUFFIX or zipfile.is_zipfile(p):
        return False
    with p.open("rb") as fh:
        head = fh.read(1)
    return head in (b"", b"\x08")


def check_out_path(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path when an export may write it: not a directory, and either absent or an
    ONNX file (:func:`is_onnx_file`).

    Raises:
        IsADirectoryError: ``path`` is a directory.
        FileExistsError: ``path`` exists and is not an ONNX file (e.g. a checkpoint).
    """
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(f"ONNX output {p} is a directory; give a file name in it")
    if p.exists() and not is_onnx_file(p):
        raise FileExistsError(
            f"refusing to overwrite {p}: it exists and is not an ONNX file (a checkpoint?); "
            f"choose a new {ONNX_SUFFIX} path"
        )
    return p


def _random_obs(
    gen: torch.Generator, obs_shapes: Mapping[str, tuple[int, ...]], batch: int
) -> list[torch.Tensor]:
    """Random observation inputs of the actor (``prop_high[:, -1] == prop_low[:, -1]``)."""
    prop_low = torch.randn((batch, *obs_shapes["prop_low"]), generator=gen)
    prop_high = torch.randn((batch, *obs_shapes["prop_high"]), generator=gen)
    prop_high[:, -1] = prop_low[:, -1]
    depth = torch.rand((batch, *obs_shapes["depth"]), generator=gen) - 0.5
    goal0 = torch.randn((batch, *obs_shapes["goal0"]), generator=gen) * 3.0
    return [prop_low, prop_high, depth, goal0]


def _scaled_diff(ref: np.ndarray, got: np.ndarray) -> float:
    """max ``|got - ref| / max(1, |ref|)``, ``inf`` when either holds NaN / inf."""
    if not (np.all(np.isfinite(ref)) and np.all(np.isfinite(got))):
        return float("inf")
    if ref.size == 0:
        return 0.0
    return float(np.max(np.abs(ref - got) / np.maximum(1.0, np.abs(ref))))


def parity_check(
    actor: torch.nn.Module,
    onnx_path: str | os.PathLike[str],
    spec: GraphSpec,
    steps: int = 6,
    seed: int = 0,
    reset_steps: Sequence[int] | None = None,
) -> float:
    """Max ``|onnxruntime - torch| / max(1, |torch|)`` over ``steps`` recurrent steps of random
    batch-1 inputs.

    Both run the same random observations; their own state outputs are fed back, and both are
    reset to the initial state at ``reset_steps`` (default: once, at ``steps // 2``). Returns the
    largest difference over all outputs (action, anchors and states) and steps: absolute for
    values up to 1 (actions, anchors), relative above (a trained depth-feature state reaches
    ~200 on random frames, where one float32 ulp is already 1.5e-5). A NaN / inf output on
    either side makes it ``inf``: a graph that computes garbage never passes.
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(os.fspath(onnx_path), opts, providers=["CPUExecutionProvider"])
    gen = torch.Generator().manual_seed(seed)
    init = [torch.tensor(e["init"], dtype=torch.float32) for e in spec.state]
    resets = set(reset_steps if reset_steps is not None else [max(1, steps // 2)])
    n = 1 + len(spec.anchors)
    st_t = [s.clone() for s in init]
    st_o = [s.numpy().copy() for s in init]
    worst = 0.0
    with torch.no_grad():
        for t in range(steps):
            if t in resets:
                st_t = [s.clone() for s in init]
                st_o = [s.numpy().copy() for s in init]
            obs = _random_obs(gen, spec.obs_shapes, 1)
            ref = [x.numpy() for x in actor(*obs, *st_t)]
            feed = {k: v.numpy() for k, v in zip(ACTOR_KEYS, obs)}
            feed.update({e["input"]: s for e, s in zip(spec.state, st_o)})
            got = sess.run(list(spec.outputs), feed)
            for r, g in zip(ref, got):
                worst = max(worst, _scaled_diff(r, g))
            st_t = [torch.as_tensor(x) for x in ref[n:]]
            st_o = list(got[n:])
    return worst


def export_onnx(
    model: Any,
    cfg: Any,
    path: str | os.PathLike[str],
    export_cfg: ExportConfig | None = None,
    git: tuple[str, bool] | None = None,
) -> dict[str, Any]:
    """Export ``model``'s deterministic actor as one ONNX graph with embedded metadata.

    Args:
        model: a ``GuideActorCritic`` (``export_actor()``, ``initial_state(batch, device)``,
            ``variant``); its parameters may live on any device (a CPU copy is exported) and its
            train / eval mode is left as it was.
        cfg: the ``TrainConfig`` the policy was trained with (``env``, ``network``, ``variant``).
        path: output ``.onnx`` file (parent directories are created); an existing file is
            overwritten only when it is an ONNX file (:func:`check_out_path`).
        export_cfg: opset and parity-check settings.
        git: ``(hash, dirty)`` to record; default: the checkout holding this package.

    Returns:
        The metadata document written into the file (see :mod:`guide.deploy.metadata`).

    Raises:
        ConfigError: the ``gt-train`` oracle, opset < 17, or an env config without a camera /
            command filter.
        ValueError: a parameter / buffer of ``model`` is NaN / inf (named), or the exported
            graph disagrees with torch by more than the tolerance or outputs NaN / inf.
        IsADirectoryError, FileExistsError: ``path`` is a directory, or an existing file that
            is not an ONNX model (e.g. the checkpoint).
    """
    ecfg = export_cfg or ExportConfig()
    if ecfg.opset < 17:
        raise ConfigError(f"ExportConfig.opset must be >= 17, got {ecfg.opset}")
    variant = str(getattr(cfg, "variant", getattr(model, "variant", "guide")))
    if getattr(model, "variant", variant) != variant:
        raise ConfigError(
            f"model variant {model.variant!r} differs from the config's variant {variant!r}"
        )
    path = check_out_path(path)
    check_finite_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    on_cpu = all(p.device.type == "cpu" for p in model.parameters())
    src = model if on_cpu else copy.deepcopy(model).to("cpu")
    was_training = src.training
    try:
        src.eval()
        actor = src.export_actor().eval()
        spec = graph_spec(src, actor)
        gen = torch.Generator().manual_seed(ecfg.parity_seed)
        dummy = _random_obs(gen, spec.obs_shapes, 1) + [
            torch.tensor(e["init"], dtype=torch.float32) for e in spec.state
        ]
        dyn: dict[str, dict[int, str]] = {
            k: {0: "batch"} for k in (*ACTOR_KEYS, "action_mean", *spec.anchors)
        }
        for e in spec.state:
            dyn[e["input"]] = {int(e["batch_dim"]): "batch"}
            dyn[e["output"]] = {int(e["batch_dim"]): "batch"}
        with torch.no_grad(), warnings.catch_warnings():
            # tracing notes about Python-side shape checks and GRU batch sizes: the state is an
            # explicit input and the parity check below runs the graph, so they are noise here
            warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
            warnings.filterwarnings("ignore", message=".*batch_size other than 1.*")
            torch.onnx.export(
                actor,
                tuple(dummy),
                os.fspath(path),
                input_names=list(spec.inputs),
                output_names=list(spec.outputs),
                dynamic_axes=dyn,
                opset_version=ecfg.opset,
                dynamo=False,
                do_constant_folding=True,
            )
        worst = parity_check(actor, path, spec, steps=ecfg.parity_steps, seed=ecfg.parity_seed + 1)
    finally:
        src.train(was_training)
    if not worst <= ecfg.parity_tolerance:
        what = (
            "gives NaN / inf outputs (onnxruntime or torch)"
            if not np.isfinite(worst)
            else f"differs from torch by {worst:.3g} > tolerance {ecfg.parity_tolerance:.3g}"
        )
        raise ValueError(
            f"exported graph {what} in the parity self-check (file kept at {path} for "
            "inspection, without metadata)"
        )
    meta = build_metadata(
        spec,
        cfg,
        variant,
        parity={"max_scaled_diff": worst, "tolerance": ecfg.parity_tolerance},
        git=git,
    )
    md.write_metadata(path, meta)
    log.info("exported %s (variant %s, parity %.2g)", path, variant, worst)
    return meta
