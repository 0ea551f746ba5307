"""Deprecated: ``harness rig``, ``harness hw check`` and ``harness calibrate frame`` are the
hardware plugin's commands now, ``harness_plugins.hardware.cli`` (registered through the
``harness.commands`` entry point ``rig``).

``harness.hardware_cli`` stays importable until 0.9.0, with one
``harness.PluginDeprecationWarning``: it is that module itself (the same ``register`` and
the same objects), so importing it registers nothing twice. The core imports a plugin here
and in ``harness.hardware`` only (pyproject.toml's import contracts name both).
"""

from __future__ import annotations

import sys
import warnings

import harness_plugins.hardware.cli as _new
from harness.interfaces import PluginDeprecationWarning

warnings.warn(
    f"{__name__} is deprecated and goes in 0.9.0: import {_new.__name__} (the hardware plugin's) instead",
    PluginDeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
