"""First-party robots: the physical twins of the thesis's two arms.

Nothing here imports torch: the implementation lives in ``pcc.py`` (kinematics and
dynamics) and ``twins.py`` (the robots), imported only when a twin is built.
"""

from __future__ import annotations

import harness

_T = "harness_plugins.robots.twins"


@harness.hookimpl
def harness_robots() -> list[harness.RobotRecord]:
    """The I-Support and AM-I-Support twins."""
    return [
        harness.RobotRecord(
            name="i-support",
            factory=f"{_T}:ISupport",
            description="I-Support twin (§2.1): 1 PCC module, 3 chambers, box digits 0-100, Lagrangian dynamics",
            version="1",
            capabilities=("static_inverse", "sample_reachable"),
        ),
        harness.RobotRecord(
            name="am-i-support",
            factory=f"{_T}:AMISupport",
            description="AM-I-Support twin (§2.2): 2 PCC modules, 6 chambers, % of 4 bar, tip + mid tracked",
            version="1",
            capabilities=("static_inverse", "sample_reachable"),
        ),
        harness.RobotRecord(
            name="lstm-sim",
            factory="harness_plugins.robots.lstm_sim:LSTMSimulator",
            description="learned simulator from a fitted fm-lstm (--robot-set model=DIR [simple=FM_ANN_DIR])",
            version="1",
            capabilities=("learned",),
        ),
    ]
