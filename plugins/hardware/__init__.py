"""First-party hardware robots: the real I-Support and AM-I-Support (pressure box + motion capture).

Nothing here imports torch or the motion-capture package: the settings live in
``settings.py`` and the robots in ``arms.py``, imported only when a robot is built.
"""

from __future__ import annotations

import harness

_A = "harness_plugins.hardware.arms"
_S = "harness_plugins.hardware.settings"


@harness.hookimpl
def harness_robots() -> list[harness.RobotRecord]:
    """The two real arms of the thesis."""
    return [
        harness.RobotRecord(
            name="i-support-hw",
            factory=f"{_A}:ISupportHW",
            description="the real I-Support (§2.1): serial pressure box (digits 0-255 -> 0-1.5 bar) + motion capture",
            version="1",
            capabilities=("hardware", "real_time"),
            settings=f"{_S}:ISupportHWSettings",
        ),
        harness.RobotRecord(
            name="am-i-support-hw",
            factory=f"{_A}:AMISupportHW",
            description="the real AM-I-Support (§2.2): serial pressure box (0-4 bar) + motion capture, tip + mid",
            version="1",
            capabilities=("hardware", "real_time"),
            settings=f"{_S}:AMISupportHWSettings",
        ),
    ]
