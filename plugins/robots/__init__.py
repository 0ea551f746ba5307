"""First-party robots: the physical twins of the thesis's two arms, their realistic
variants, both arms as Cosserat rods and the learned simulator.

Nothing here imports torch: the records name their factories and settings by import
path. The implementation: ``pcc.py`` (kinematics and dynamics), ``twins.py`` (the clean
twins), ``realistic.py`` (the ``-r1`` twins), ``am_inverse.py`` (the AM-I-Support's
static inverse), ``measurements.py`` (what ``describe()`` measures), ``settings.py``
(the typed settings, also light), ``lstm_sim.py`` (the learned simulator),
``cosserat.py`` and ``cosserat_statics.py`` (the Cosserat twins on PyElastica, an
optional extra, and its static solver).
"""

from __future__ import annotations

import harness

_P = "harness_plugins.robots"
_S = f"{_P}.settings"
_TWIN_CAPS = ("static_inverse", "sample_reachable", "rollout")


@harness.hookimpl
def harness_robots() -> list[harness.RobotRecord]:
    """The I-Support and AM-I-Support twins (clean and realistic) and the LSTM simulator."""
    return [
        harness.RobotRecord(
            name="i-support",
            factory=f"{_P}.twins:ISupport",
            description="I-Support twin (§2.1): 1 PCC module, 3 chambers, box digits 0-100, Lagrangian dynamics",
            version="1",
            capabilities=(*_TWIN_CAPS, "default"),  # the robot a check plays on when none is named
            settings=f"{_S}:ISupportSettings",
        ),
        harness.RobotRecord(
            name="am-i-support",
            factory=f"{_P}.twins:AMISupport",
            description="AM-I-Support twin (§2.2): 2 PCC modules, 6 chambers, % of 4 bar, tip + mid tracked",
            version="1",
            capabilities=_TWIN_CAPS,
            settings=f"{_S}:AMISupportSettings",
        ),
        harness.RobotRecord(
            name="i-support-r1",
            factory=f"{_P}.realistic:ISupportR1",
            description="realistic I-Support: regulators, transport delay, braid friction, creep, tracker noise",
            version="2",
            capabilities=_TWIN_CAPS,
            settings=f"{_S}:ISupportR1Settings",
        ),
        harness.RobotRecord(
            name="am-i-support-r1",
            factory=f"{_P}.realistic:AMISupportR1",
            description="realistic AM-I-Support: regulators, transport delay, braid friction, creep, tracker noise",
            version="2",
            capabilities=_TWIN_CAPS,
            settings=f"{_S}:AMISupportR1Settings",
        ),
        harness.RobotRecord(
            name="i-support-cr",
            factory=f"{_P}.cosserat:CosseratISupport",
            description="I-Support as a Cosserat rod on PyElastica (a second physics; needs harness[cosserat])",
            version="2",  # 2: the chambers' couple linear in the unstretched curvature
            capabilities=("static_inverse", "sample_reachable"),
            settings=f"{_S}:CosseratISupportSettings",
        ),
        harness.RobotRecord(
            name="am-i-support-cr",
            factory=f"{_P}.cosserat:CosseratAMISupport",
            description="AM-I-Support as two Cosserat rods on PyElastica (tip + mid tracked; needs harness[cosserat])",
            version="1",
            capabilities=("static_inverse", "sample_reachable"),
            settings=f"{_S}:CosseratAMISupportSettings",
        ),
        harness.RobotRecord(
            name="lstm-sim",
            factory=f"{_P}.lstm_sim:LSTMSimulator",
            description="learned simulator from a fitted fm-lstm (--robot-set model=DIR [simple=FM_ANN_DIR])",
            version="1",
            capabilities=("learned",),
            settings=f"{_S}:LSTMSimSettings",
        ),
    ]
