"""Load the functions simulation and deployment share, without importing torch.

The runner must apply *the same* depth preprocessing (``guide.sensors.preprocess_depth``) and
command filter (``guide.robot.command.filter_command``) as the env. Both are written to work on
numpy and to import torch only when handed a tensor, but their packages' ``__init__`` may pull
in torch / Warp (renderers, kinematics). So unless the package is already imported, the one
source file is executed on its own under a private module name: the same code, no torch.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

_GUIDE_ROOT = Path(__file__).resolve().parent.parent

_cache: dict[str, ModuleType] = {}


def load_module(modname: str) -> ModuleType:
    """``guide.<pkg>.<mod>`` as a module, executing only its own file if its package is not
    imported yet (so a package ``__init__`` that imports torch is not run).

    Raises:
        ImportError: the file does not exist (the module has not been written / installed).
    """
    if modname in sys.modules:
        return sys.modules[modname]
    parent = modname.rpartition(".")[0]
    if parent in sys.modules:
        return importlib.import_module(modname)
    if modname in _cache:
        return _cache[modname]
    rel = modname.split(".")[1:]
    file = _GUIDE_ROOT.joinpath(*rel).with_suffix(".py")
    if not file.is_file():
        raise ImportError(f"{modname} not found at {file}; the deploy runtime needs it")
    private = "guide.deploy._isolated_" + "_".join(rel)
    spec = importlib.util.spec_from_file_location(private, file)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {file}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[private] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[private]
        raise
    _cache[modname] = mod
    return mod


def load_function(modname: str, name: str) -> Callable[..., Any]:
    """Attribute ``name`` of :func:`load_module` ``(modname)``; ImportError if absent."""
    mod = load_module(modname)
    fn = getattr(mod, name, None)
    if fn is None:
        raise ImportError(f"{modname} has no {name!r}; the deploy runtime needs it")
    return fn
