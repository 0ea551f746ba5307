"""First-party controllers.

Nothing here imports torch; each controller's module is imported when it is used.
"""

from __future__ import annotations

import harness

_S = "harness_plugins.controllers.settings"


@harness.hookimpl
def harness_controllers() -> list[harness.ControllerRecord]:
    """The first-party controllers."""
    return [
        harness.ControllerRecord(
            name="static-inverse",
            factory="harness_plugins.controllers.static_inverse:StaticInverse",
            description="open loop: the twin's exact static inverse (perfect kinematic model baseline)",
            version="1",
            settings=f"{_S}:StaticInverseSettings",
        ),
        harness.ControllerRecord(
            name="ik",
            factory="harness_plugins.controllers.openloop:IKController",
            description="open loop: IK ANN from static babbling (thesis §5.3); trains on first use",
            version="1",
            settings=f"{_S}:IKControllerSettings",
        ),
        harness.ControllerRecord(
            name="id",
            factory="harness_plugins.controllers.openloop:IDController",
            description="open loop: ID LSTM on IK-played random splines (thesis §5.4); trains on first use",
            version="1",
            settings=f"{_S}:IDControllerSettings",
        ),
        harness.ControllerRecord(
            name="trpo",
            factory="harness_plugins.controllers.trpo:TRPOController",
            description="closed loop: TRPO policy trained in the LSTM simulator (thesis ch. 6); trains on first use",
            version="2",
            settings=f"{_S}:TRPOSettings",
        ),
        harness.ControllerRecord(
            name="trpo-robust",
            factory="harness_plugins.controllers.trpo_robust:TRPORobustController",
            description=(
                "closed loop: TRPO with delta_m (the measured tip over a parallel forward model's) as an input (§6.4)"
            ),
            version="4",
            settings=f"{_S}:TRPORobustSettings",
        ),
        harness.ControllerRecord(
            name="oracle",
            factory="harness_plugins.controllers.mppi:Oracle",
            description="reference bound: MPPI planning on a clone of the robot itself (needs its rollout capability)",
            version="1",
            # the tag that makes its results the denominators of "x reference" (docs/reports.md)
            capabilities=("reference",),
            settings=f"{_S}:OracleSettings",
        ),
        harness.ControllerRecord(
            name="mppi",
            factory="harness_plugins.controllers.mppi:MPPIController",
            description="closed loop: MPPI planning on an fm-lstm fitted on dynamic babbling; trains on first use",
            version="1",
            settings=f"{_S}:MPPISettings",
        ),
        harness.ControllerRecord(
            name="jacobian",
            factory="harness_plugins.controllers.jacobian:JacobianController",
            description="closed loop, model-less: an online-estimated Jacobian (Yip & Camarillo 2014); no training",
            version="1",
            settings=f"{_S}:JacobianSettings",
        ),
    ]
