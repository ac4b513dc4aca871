"""Atomic, self-describing training checkpoints.

A checkpoint is one ``torch.save`` file readable with ``torch.load(weights_only=True)`` (only
tensors, numbers, strings, lists and dicts): model and optimizer state, iteration, every RNG
state (torch CPU / CUDA, the runner's generators, the env's if it has ``state_dict``), the
runner's carried state (current observation, recurrent state), the resolved config dict, the
git hash (:func:`guide.provenance.git_hash`) and :data:`FORMAT_VERSION`. It is written to a
temporary file beside the target and renamed over it (``os.replace``), so a crash never leaves
a half-written checkpoint.

This module is the file format only: it builds no model. The model of a checkpoint is rebuilt
by :func:`guide.workflows.factory.load_policy`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from guide.config.base import require_device, to_dict
from guide.config.rl import TrainConfig

__all__ = [
    "FORMAT_VERSION",
    "CheckpointError",
    "atomic_save",
    "capture_rng",
    "check_config",
    "check_finite",
    "check_model",
    "config_diff",
    "load_checkpoint",
    "restore_rng",
    "slim_checkpoint",
]

FORMAT_VERSION = 1
"""Bumped whenever the checkpoint layout changes incompatibly."""

REQUIRED_KEYS = ("format_version", "iteration", "model", "optimizer", "config", "rng")


class CheckpointError(ValueError):
    """A checkpoint is unreadable, of another format, or does not match this run."""


def atomic_save(obj: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` atomically (temporary file in the same folder, fsync,
    ``os.replace``). Returns the final path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(dict(obj), f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def capture_rng(generators: Mapping[str, torch.Generator] | None = None) -> dict[str, Any]:
    """All RNG states that influence training: torch's global CPU and CUDA generators (action
    sampling) and the named ``generators`` (e.g. mini-batch shuffling)."""
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    state["generators"] = {k: g.get_state() for k, g in (generators or {}).items()}
    return state


def restore_rng(
    state: Mapping[str, Any], generators: Mapping[str, torch.Generator] | None = None
) -> None:
    """Inverse of :func:`capture_rng`; a named generator missing from ``state`` raises."""
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        cuda = [s.cpu() for s in state["cuda"]]
        if len(cuda) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda)
    saved = state.get("generators", {})
    for name, gen in (generators or {}).items():
        if name not in saved:
            raise CheckpointError(f"checkpoint has no state for generator {name!r}")
        gen.set_state(saved[name].cpu())


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``torch.load(weights_only=True)`` and check its format.

    Raises:
        CheckpointError: missing file, unreadable / truncated / not a torch file, another
            ``format_version``, missing keys, or NaN / inf in a model tensor -- the message
            says which.
        guide.config.base.DeviceError: ``device`` is not a device name or not on this machine
            (checked first, so a good checkpoint is never called corrupt for it).
    """
    path = Path(path)
    require_device(device)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:  # torch raises many types for corrupt files
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupt or not a guide checkpoint "
            f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})"
        ) from err
    if not isinstance(ckpt, dict) or "format_version" not in ckpt:
        raise CheckpointError(f"{str(path)!r} is not a guide checkpoint (no format_version)")
    if ckpt["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{str(path)!r} has checkpoint format {ckpt['format_version']}; this guide reads "
            f"format {FORMAT_VERSION}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks {missing}")
    check_finite(ckpt["model"], f"checkpoint {str(path)!r}")
    return ckpt


def check_finite(state_dict: Mapping[str, Any], what: str = "checkpoint") -> None:
    """Raise CheckpointError naming the floating-point tensors of ``state_dict`` that hold NaN
    or inf (weights saved after training diverged would otherwise fail much later, as
    non-finite actions). One host read for the whole dict."""
    names = [
        k for k, v in state_dict.items() if isinstance(v, torch.Tensor) and v.is_floating_point()
    ]
    if not names:
        return
    finite = torch.stack([torch.isfinite(state_dict[k]).all() for k in names]).tolist()
    bad = [k for k, ok in zip(names, finite) if not ok]
    if bad:
        more = f" and {len(bad) - 8} more" if len(bad) > 8 else ""
        raise CheckpointError(
            f"{what} holds NaN / inf in model tensor(s) {', '.join(bad[:8])}{more}: the weights "
            "were saved after training diverged; use an earlier checkpoint"
        )


def config_diff(a: Any, b: Any, prefix: str = "", defaults: Any = None) -> list[str]:
    """Dotted paths where two nested config dicts differ, as ``"path: a != b"`` lines.

    A field missing in ``a`` (the checkpoint predates it) is no difference where ``b`` holds
    the field's value in ``defaults``: fields are added with defaults that keep the old
    behaviour."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        out: list[str] = []
        dflt = defaults if isinstance(defaults, Mapping) else {}
        for key in sorted(set(a) | set(b), key=str):
            p = f"{prefix}.{key}" if prefix else str(key)
            if key not in a:
                if key not in dflt or config_diff(dflt[key], b[key]):
                    out.append(f"{p}: missing in checkpoint")
            elif key not in b:
                out.append(f"{p}: only in checkpoint")
            else:
                out.extend(config_diff(a[key], b[key], p, dflt.get(key)))
        return out
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) == len(b) and all(not config_diff(x, y) for x, y in zip(a, b)):
            return []
        return [f"{prefix}: checkpoint {list(a)} != run {list(b)}"]
    return [] if a == b else [f"{prefix}: checkpoint {a!r} != run {b!r}"]


def check_config(
    saved: Mapping[str, Any],
    current: Mapping[str, Any],
    ignore: tuple[str, ...] = ("runner",),
    defaults: Mapping[str, Any] | None = None,
) -> None:
    """Raise CheckpointError listing every field (outside ``ignore``) where the checkpoint's
    config differs from this run's (``defaults``: see :func:`config_diff`; by default the
    ``TrainConfig`` defaults)."""
    if defaults is None:
        defaults = to_dict(TrainConfig())
    a = {k: v for k, v in saved.items() if k not in ignore}
    b = {k: v for k, v in current.items() if k not in ignore}
    diff = config_diff(a, b, defaults=defaults)
    if diff:
        raise CheckpointError(
            "checkpoint was trained with another config; differing fields:\n  " + "\n  ".join(diff)
        )


def check_model(state_dict: Mapping[str, torch.Tensor], model: nn.Module) -> None:
    """Raise CheckpointError naming the parameters that are missing, unexpected or of another
    shape (a checkpoint of another architecture)."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state_dict))
    extra = sorted(set(state_dict) - set(own))
    shapes = [
        f"{k}: checkpoint {tuple(state_dict[k].shape)} != model {tuple(own[k].shape)}"
        for k in sorted(set(own) & set(state_dict))
        if tuple(own[k].shape) != tuple(state_dict[k].shape)
    ]
    if missing or extra or shapes:
        lines = []
        if missing:
            lines.append(
                f"missing in checkpoint: {', '.join(missing[:8])}"
                + (" ..." if len(missing) > 8 else "")
            )
        if extra:
            lines.append(
                f"not in model: {', '.join(extra[:8])}" + (" ..." if len(extra) > 8 else "")
            )
        lines.extend(shapes[:8])
        raise CheckpointError("checkpoint holds another architecture:\n  " + "\n  ".join(lines))


def slim_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Write a small copy of checkpoint ``src`` to ``dst`` (atomically): the same weights,
    optimizer state, config, git hash and RNG of rank 0, without the per-rank carried state
    (current observations, recurrent state, env state), which dominates at 2,048 envs.

    The copy is what to ship or commit: :func:`guide.workflows.factory.load_policy` reads it,
    and ``--resume`` from it restores weights, optimizer and iteration (the envs restart from
    ``reset()``)."""
    ckpt = load_checkpoint(src)
    ckpt["ranks"] = []
    ckpt.setdefault("meta", {})["slim"] = True
    return atomic_save(ckpt, dst)


def ship_checkpoint(
    src: str | os.PathLike | Mapping[str, Any], dst: str | os.PathLike, half: bool = True
) -> Path:
    """Write the shipping form of checkpoint ``src`` (a path or a loaded dict) to ``dst``:
    weights (float16 with ``half``, a quarter of a full checkpoint), value normaliser, config,
    meta, git hash and iteration; no optimizer state, RNG or carried env state. It is what
    ``models/`` holds: :func:`guide.workflows.factory.load_policy` and ``guide eval`` read it,
    and a run resumed from it keeps the weights and the iteration count but starts a fresh Adam
    state and fresh envs."""
    ckpt = dict(load_checkpoint(src) if not isinstance(src, Mapping) else src)
    model = {
        k: (v.half() if half and v.is_floating_point() else v).contiguous()
        for k, v in ckpt["model"].items()
    }
    meta = dict(ckpt.get("meta", {}))
    meta.update(shipped=True, weights_dtype="float16" if half else "float32")
    out = {
        "format_version": FORMAT_VERSION,
        "iteration": int(ckpt["iteration"]),
        "model": model,
        "optimizer": {},
        "learning_rate": ckpt.get("learning_rate"),
        "value_norm": ckpt.get("value_norm"),
        "config": ckpt["config"],
        "git_hash": ckpt.get("git_hash", ""),
        "meta": meta,
        "rng": {},
        "ranks": [],
    }
    if out["learning_rate"] is None:
        del out["learning_rate"]
    return atomic_save(out, dst)
