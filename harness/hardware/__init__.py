"""Real arms: the pressure box and its protocol, motion capture, frames, real-time pacing,
and a simulated rig to rehearse and test all of it without a device (``docs/hardware.md``).

Public API (nothing here imports torch; the ``motioncapture`` package is imported only
when a tracker of that kind is built, and the twin only by the rig):

- ``protocol``: the box's line protocol and :class:`BoxLogic`, the box's state machine;
- :class:`BoxDriver` (pyserial), :class:`HardwareError`, :class:`BoxStalled`, :class:`BoxFault`,
  :class:`UnsafeCommand`;
- :class:`Tracker`, :class:`MotionCaptureTracker`, :class:`LoopbackTracker`, :func:`open_tracker`,
  :func:`import_motioncapture`;
- :class:`FrameTransform`, :func:`fit_frame`, :func:`load_frame`, :func:`save_frame`;
- :class:`Pacer`, :class:`TimingLog`, :class:`TimingLimits`;
- :class:`HardwareRobot`, :class:`Safety`, :class:`TrackerLost`, :class:`Terminated` (``harness.errors``'s);
- ``harness.hardware.rig``: :class:`~harness.hardware.rig.Rig` (imports the twin's plugin
  through the registry when built).
"""

from typing import Any

# Imported on first use, so that 'harness --help' (which loads this package's CLI module)
# does not import numpy or the serial stack.
_EXPORTS = {
    "BoxDriver": "driver",
    "BoxFault": "driver",
    "BoxInfo": "driver",
    "BoxStalled": "driver",
    "HardwareError": "driver",
    "UnsafeCommand": "driver",
    "require_port": "driver",
    "FrameTransform": "frames",
    "fit_frame": "frames",
    "load_frame": ("frames", "load"),
    "save_frame": ("frames", "save"),
    "HardwareRobot": "robot",
    "Safety": "robot",
    "Terminated": "robot",
    "TrackerLost": "robot",
    "Pacer": "timing",
    "TimingLimits": "timing",
    "TimingLog": "timing",
    "LoopbackTracker": "tracker",
    "MotionCaptureTracker": "tracker",
    "Tracker": "tracker",
    "open_tracker": "tracker",
    "import_motioncapture": "tracker",
}


def __getattr__(name: str) -> Any:  # PEP 562
    import importlib

    target = _EXPORTS.get(name)
    if target is None:
        if name in ("protocol", "driver", "natnet", "tracker", "frames", "timing", "robot", "rig", "calibrate", "cli"):
            return importlib.import_module(f"harness.hardware.{name}")
        raise AttributeError(f"module 'harness.hardware' has no attribute {name!r}")
    module, attr = target if isinstance(target, tuple) else (target, name)
    return getattr(importlib.import_module(f"harness.hardware.{module}"), attr)


__all__ = [
    "BoxDriver",
    "BoxFault",
    "BoxInfo",
    "BoxStalled",
    "FrameTransform",
    "HardwareError",
    "HardwareRobot",
    "LoopbackTracker",
    "MotionCaptureTracker",
    "Pacer",
    "Safety",
    "Terminated",
    "TimingLimits",
    "TimingLog",
    "Tracker",
    "TrackerLost",
    "UnsafeCommand",
    "fit_frame",
    "load_frame",
    "import_motioncapture",
    "open_tracker",
    "require_port",
    "save_frame",
]
