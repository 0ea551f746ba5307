"""Real arms: the pressure box and its protocol, motion capture, frames, real-time pacing,
and a simulated rig to rehearse and test all of it without a device (``docs/hardware.md``).

Public API (nothing here imports torch; the ``motioncapture`` package is imported only
when a tracker of that kind is built, and the twin only by the rig):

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


def __getattr__(name: str) -> Any:  # PEP 562
    import importlib

    target = _EXPORTS.get(name)
    if target is None:
        if name in (
            "protocol",
            "driver",
            "natnet",
            "tracker",
            "frames",
            "gates",
            "timing",
            "robot",
            "rig",
            "calibrate",
            "cli",
        ):
            return importlib.import_module(f"harness.hardware.{name}")
        raise AttributeError(f"module 'harness.hardware' has no attribute {name!r}")
    module, attr = target if isinstance(target, tuple) else (target, name)
    return getattr(importlib.import_module(f"harness.hardware.{module}"), attr)


__all__ = [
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
    "load_frame",
    "import_motioncapture",
    "open_tracker",
    "require_port",
    "save_frame",
]
