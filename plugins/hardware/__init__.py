"""First-party hardware robots: the real I-Support and AM-I-Support (pressure box + motion capture).

The plugin's hook is below; the rest of the package is the real-arm stack it builds on
(``docs/hardware.md``): the pressure box and its protocol, motion capture, frames, real-time
pacing, and a simulated rig to rehearse and test all of it without a device. Nothing here
imports torch, numpy or the motion-capture package: the settings live in ``settings.py``,
the arms' fixed facts in ``facts.py``, the robots in ``arms.py`` (imported only when a
robot is built) and the commands in ``cli.py``; the names below are imported on first use.

Public API (the ``motioncapture`` package is imported only when a tracker of that kind is
built, and the twin only by the rig):

- ``protocol``: the box's line protocol and :class:`BoxLogic`, the box's state machine;
- :class:`BoxDriver` (pyserial), :class:`HardwareError`, :class:`BoxStalled`, :class:`BoxFault`,
  :class:`WatchdogTripped`, :class:`EmergencyStop`, :class:`UnsafeCommand`;
- :class:`Tracker`, :class:`MotionCaptureTracker`, :class:`LoopbackTracker`, :func:`open_tracker`,
  :func:`import_motioncapture`;
- :class:`FrameTransform`, :func:`fit_frame`, :func:`load_frame`, :func:`save_frame`;
- :class:`Pacer`, :class:`TimingLog`, :class:`TimingLimits`;
- :class:`HardwareRobot`, :class:`ArmState`, :class:`Safety`, :class:`TrackerLost`, :class:`PoseImplausible`,
  :class:`Terminated` (``harness.errors``'s);
- :class:`GateLimits`, :class:`PoseGates` (``gates``: is a measured pose one the arm can be in?);
- :class:`RealTimePriority`, :class:`StopKey` (``operator``: SCHED_FIFO while armed, the stop key);
- :class:`ArmFacts` and the two arms' (``facts``: robot name, twin, the box's full scale);
- ``harness_plugins.hardware.rig``: :class:`~harness_plugins.hardware.rig.Rig` (imports the twin's
  plugin through the registry when built).

Until 0.9.0 the same modules are importable, deprecated, as ``harness.hardware``.
"""

from __future__ import annotations

from typing import Any

import harness
from harness_plugins.hardware.facts import AM_I_SUPPORT, I_SUPPORT, ArmFacts

_A = "harness_plugins.hardware.arms"
_S = "harness_plugins.hardware.settings"


@harness.hookimpl
def harness_robots() -> list[harness.RobotRecord]:
    """The two real arms of the thesis."""
    return [
        harness.RobotRecord(
            name=I_SUPPORT.robot,
            factory=f"{_A}:ISupportHW",
            description="the real I-Support (§2.1): serial pressure box "
            f"(digits 0-255 -> 0-{I_SUPPORT.full_scale_bar:g} bar) + motion capture",
            version="1",
            capabilities=("hardware", "real_time"),
            settings=f"{_S}:ISupportHWSettings",
        ),
        harness.RobotRecord(
            name=AM_I_SUPPORT.robot,
            factory=f"{_A}:AMISupportHW",
            description=f"the real AM-I-Support (§2.2): serial pressure box (0-{AM_I_SUPPORT.full_scale_bar:g} bar) "
            "+ motion capture, tip + mid",
            version="1",
            capabilities=("hardware", "real_time"),
            settings=f"{_S}:AMISupportHWSettings",
        ),
    ]


# Imported on first use, so that 'harness --help' (which loads this package's command
# module) and listing plugins do not import numpy or the serial stack.
_EXPORTS = {
    "BoxDriver": "driver",
    "BoxFault": "driver",
    "BoxInfo": "driver",
    "BoxStalled": "driver",
    "EmergencyStop": "driver",
    "HardwareError": "driver",
    "UnsafeCommand": "driver",
    "WatchdogTripped": "driver",
    "GateLimits": "gates",
    "PoseGates": "gates",
    "require_port": "driver",
    "FrameTransform": "frames",
    "fit_frame": "frames",
    "load_frame": ("frames", "load"),
    "save_frame": ("frames", "save"),
    "ArmState": "robot",
    "HardwareRobot": "robot",
    "PoseImplausible": "robot",
    "Safety": "robot",
    "Terminated": "robot",
    "TrackerLost": "robot",
    "RealTimePriority": "operator",
    "StopKey": "operator",
    "Pacer": "timing",
    "TimingLimits": "timing",
    "TimingLog": "timing",
    "LoopbackTracker": "tracker",
    "MotionCaptureTracker": "tracker",
    "Tracker": "tracker",
    "open_tracker": "tracker",
    "import_motioncapture": "tracker",
}

MODULES = (
    "arms",
    "calibrate",
    "cli",
    "driver",
    "dryrun",
    "facts",
    "frames",
    "gates",
    "mocap_bridge",
    "natnet",
    "operator",
    "protocol",
    "rig",
    "robot",
    "settings",
    "timing",
    "tracker",
)
"""The package's modules (each also importable, until 0.9.0, as ``harness.hardware.NAME``)."""


def __getattr__(name: str) -> Any:  # PEP 562
    import importlib

    target = _EXPORTS.get(name)
    if target is None:
        if name in MODULES:
            return importlib.import_module(f"{__name__}.{name}")
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module, attr = target if isinstance(target, tuple) else (target, name)
    return getattr(importlib.import_module(f"{__name__}.{module}"), attr)


def __dir__() -> list[str]:  # the lazy names too, as tab completion and dir() expect
    return sorted({*globals(), *_EXPORTS, *MODULES})


__all__ = [
    "AM_I_SUPPORT",
    "I_SUPPORT",
    "ArmFacts",
    "ArmState",
    "BoxDriver",
    "BoxFault",
    "BoxInfo",
    "BoxStalled",
    "EmergencyStop",
    "FrameTransform",
    "GateLimits",
    "HardwareError",
    "HardwareRobot",
    "LoopbackTracker",
    "MotionCaptureTracker",
    "Pacer",
    "PoseGates",
    "PoseImplausible",
    "RealTimePriority",
    "Safety",
    "StopKey",
    "Terminated",
    "TimingLimits",
    "TimingLog",
    "Tracker",
    "TrackerLost",
    "UnsafeCommand",
    "WatchdogTripped",
    "fit_frame",
    "import_motioncapture",
    "load_frame",
    "open_tracker",
    "require_port",
    "save_frame",
]
