"""Helpers shared by every config: named presets, overrides, (de)serialisation, the error
types of bad input (:class:`ConfigError`, :class:`DeviceError`) and the one check of a device
name (:func:`check_device_name`, :func:`require_device`).

Configs are frozen dataclasses. A preset is a named instance; variants are made with
``dataclasses.replace``. Nothing here imports any other part of guide (torch only inside
:func:`require_device`).
"""

from __future__ import annotations

import dataclasses
import logging
import re
import typing
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

T = TypeVar("T")
_log = logging.getLogger(__name__)


class ConfigError(ValueError):
    """A config name, field or value a user gave is not valid; the message lists valid ones."""


class DeviceError(ConfigError):
    """A device name that is not one, or a device this machine does not have."""


VALID_DEVICES = "cpu, cuda, cuda:N, mps"
"""The device names :func:`check_device_name` accepts (as the error message lists them)."""

_DEVICE_NAME = re.compile(r"(cpu|mps|cuda(:\d+)?)")


def check_device_name(device: Any, option: str = "--device") -> str:
    """``str(device)`` when it names a device (``cpu``, ``cuda``, ``cuda:N``, ``mps``), else
    DeviceError ``--device: invalid device 'banana' (valid: cpu, cuda, cuda:N, mps)``. Torch-free: it
    checks the name, not the machine (see :func:`require_device`)."""
    name = str(device)
    if not _DEVICE_NAME.fullmatch(name):
        raise DeviceError(f"{option}: invalid device {name!r} (valid: {VALID_DEVICES})")
    return name


def require_device(device: Any, option: str = "--device") -> str:
    """:func:`check_device_name`, then that this machine has the device: CUDA requested
    without CUDA raises DeviceError ``CUDA requested (--device cuda) but
    torch.cuda.is_available() is False`` (likewise ``cuda:N`` beyond the device count and
    ``mps``). ``option`` names the flag the device came from. Returns the name."""
    name = check_device_name(device, option)
    if name == "cpu":
        return name
    import torch

    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise DeviceError(
                f"CUDA requested ({option} {name}) but torch.cuda.is_available() is False"
            )
        count = torch.cuda.device_count()
        index = int(name.partition(":")[2] or 0)
        if index >= count:
            raise DeviceError(
                f"{option} {name}: this machine has {count} CUDA device(s), cuda:0..cuda:{count - 1}"
            )
    elif not torch.backends.mps.is_available():
        raise DeviceError(
            f"MPS requested ({option} {name}) but torch.backends.mps.is_available() is False"
        )
    return name


def select(registry: Mapping[str, T], name: str, what: str = "preset") -> T:
    """Return ``registry[name]``, or raise ConfigError listing the valid names."""
    if name not in registry:
        valid = ", ".join(sorted(registry))
        raise ConfigError(f"unknown {what} {name!r}; valid {what}s: {valid}")
    return registry[name]


def field_names(cfg: Any) -> list[str]:
    return [f.name for f in dataclasses.fields(cfg)]


def override(cfg: T, overrides: Mapping[str, Any] | None = None, **kwargs: Any) -> T:
    """Return a copy of ``cfg`` with fields replaced.

    Keys may be dotted paths into nested dataclasses (``"ppo.clip"``). An unknown field raises
    ConfigError naming the valid fields at that level.
    """
    items = dict(overrides or {})
    items.update(kwargs)
    if not items:
        return cfg
    nested: dict[str, dict[str, Any]] = {}
    flat: dict[str, Any] = {}
    names = field_names(cfg)
    for key, value in items.items():
        head, _, rest = key.partition(".")
        if head not in names:
            raise ConfigError(
                f"{type(cfg).__name__} has no field {head!r}; valid fields: {', '.join(names)}"
            )
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            flat[head] = value
    for head, sub in nested.items():
        base = flat.get(head, getattr(cfg, head))
        if not dataclasses.is_dataclass(base):
            raise ConfigError(f"field {head!r} of {type(cfg).__name__} is not a nested config")
        flat[head] = override(base, sub)
    return dataclasses.replace(cfg, **flat)


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain nested dict of a config (tuples become lists), safe for JSON and torch.save."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        return v

    return conv(cfg)


def from_dict(cls: type[T], data: Mapping[str, Any], path: str = "", strict: bool = False) -> T:
    """Rebuild a config of type ``cls`` from :func:`to_dict` output.

    An unknown key raises ConfigError naming it (e.g. a checkpoint written by another program
    or a newer config). A missing key takes the field's default when it has one (a field added
    to the config after the data was written), with a warning, and raises otherwise; with
    ``strict=True`` every missing key raises.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"{cls.__name__}{path}: unknown fields {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in data:
            has_default = f.default is not dataclasses.MISSING or (
                f.default_factory is not dataclasses.MISSING
            )
            if strict or not has_default:
                raise ConfigError(f"{cls.__name__}{path}: missing field {name!r}")
            _log.warning(
                "%s%s: field %r not in the data; using its default", cls.__name__, path, name
            )
            continue
        kwargs[name] = _coerce(hints.get(name, Any), data[name], f"{path}.{name}", strict)
    return cls(**kwargs)


def _coerce(tp: Any, value: Any, path: str, strict: bool = False) -> Any:
    if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):
        return from_dict(tp, value, path, strict)
    origin = typing.get_origin(tp)
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, path, strict) for v in value)
        if args and len(args) == len(value):
            return tuple(_coerce(a, v, path, strict) for a, v in zip(args, value))
        return tuple(value)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        for a in typing.get_args(tp):
            if dataclasses.is_dataclass(a) and isinstance(value, Mapping):
                return from_dict(a, value, path, strict)
        if isinstance(value, list):
            return tuple(value)
    return value


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["a.b=3", "c=foo"]`` (command-line ``--set`` items) -> ``{"a.b": 3, "c": "foo"}``:
    values are Python literals where they parse as one, else bare strings. Raises
    ``ConfigError`` for an item without ``=``."""
    import ast

    over: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"an override is KEY=VALUE, got {item!r}")
        try:
            over[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            over[key] = value
    return over
