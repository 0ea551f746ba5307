"""Deprecated: the real-arm package is the hardware plugin's now, ``harness_plugins.hardware``.

``harness.hardware`` and each of its modules (``harness.hardware.driver``, ``.rig``, ...:
``harness_plugins.hardware.MODULES``) stay importable until 0.9.0, each with one
``harness.PluginDeprecationWarning`` naming its new path. They are the new modules
themselves, not copies: every name is the same object under both paths, so ``isinstance``
holds across them and a patch through one path patches the other.

This and ``harness.hardware_cli`` are the only core modules that import a plugin (the
``ignore_imports`` entries of the import contracts in pyproject.toml name them).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types
import warnings
from typing import Any

import harness_plugins.hardware as _new
from harness.interfaces import PluginDeprecationWarning

REMOVED_IN = "0.9.0"


def _moved(old: str, new: str) -> str:
    return f"{old} is deprecated and goes in {REMOVED_IN}: import {new} (the hardware plugin's) instead"


warnings.warn(_moved(__name__, _new.__name__), PluginDeprecationWarning, stacklevel=2)


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports ``harness.hardware.NAME`` as the module ``harness_plugins.hardware.NAME`` itself."""

    def __init__(self) -> None:
        self._specs: dict[str, importlib.machinery.ModuleSpec | None] = {}

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> importlib.machinery.ModuleSpec | None:
        parent, _, name = fullname.rpartition(".")
        if parent != __name__ or name not in _new.MODULES:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        new = f"{_new.__name__}.{spec.name.rpartition('.')[2]}"
        warnings.warn(_moved(spec.name, new), PluginDeprecationWarning, stacklevel=2)
        module = importlib.import_module(new)
        # The import system gives the module this alias's spec; exec_module puts its own back.
        self._specs[spec.name] = module.__spec__
        return module

    def is_package(self, fullname: str) -> bool:
        return False  # every aliased name is a module

    def get_code(self, fullname: str) -> types.CodeType | None:
        """What ``python -m harness.hardware.NAME`` runs: the new module's code."""
        new = f"{_new.__name__}.{fullname.rpartition('.')[2]}"
        warnings.warn(_moved(fullname, new), PluginDeprecationWarning, stacklevel=2)
        spec = importlib.util.find_spec(new)
        loader = spec.loader if spec is not None else None
        get_code = getattr(loader, "get_code", None)
        return get_code(new) if callable(get_code) else None

    def exec_module(self, module: types.ModuleType) -> None:
        alias = module.__spec__
        if alias is not None and alias.name in self._specs:
            module.__spec__ = self._specs.pop(alias.name)


if not any(isinstance(f, _Alias) for f in sys.meta_path):
    sys.meta_path.insert(0, _Alias())

# The old name is the new package itself (the import system hands out what sys.modules holds).
sys.modules[__name__] = _new
