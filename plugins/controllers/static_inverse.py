"""``static-inverse``: the twin's exact static inverse, played open loop.

The "perfect kinematic model" baseline: for every target it sends the actuation that
would hold the tip there at steady state, computed from the nominal twin's own
equilibrium (no learning error at all). What it misses is exactly the robot's dynamics
(and any scenario disturbance), the gap the thesis's ID and TRPO controllers close
(§5.5: the IK controller misses random trajectories by ~10.6 mm on the I-Support).
"""

from __future__ import annotations

from typing import Any

import numpy as np

import harness
from harness_plugins.controllers.settings import StaticInverseSettings


class StaticInverse(harness.Controller):
    """Plan ``robot.static_inverse(trajectory)`` in ``reset``; ``act`` returns row t."""

    requires = ("static_inverse",)

    def __init__(self, settings: StaticInverseSettings | None = None) -> None:
        self.settings = StaticInverseSettings.build(settings)
        self._plan: Any = None
        self._t = 0
        self._twins: dict[Any, Any] = {}  # building a twin solves equilibria: keep it

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        """Build the nominal twin named by ``spec`` and solve its equilibrium along the trajectory."""
        import torch

        from harness import plugins

        rec = plugins.get_robot(spec.name)
        if "static_inverse" not in rec.capabilities:
            raise harness.UserError(
                f"controller static-inverse needs a robot with an exact static inverse; {spec.name} has none"
            )
        key = (spec.name, spec.actuation_high)
        if key not in self._twins:
            # The nominal twin (default physics: the model the baseline "knows"), with the
            # actuation bounds of the robot it drives so that the plan uses the same range.
            schema = rec.load_settings()
            bounded = schema is not None and "actuation_high" in schema.names()
            twin = plugins.instantiate(rec, {"actuation_high": max(spec.actuation_high)} if bounded else {})
            self._twins[key] = twin
        twin = self._twins[key]
        plan = torch.as_tensor(twin.static_inverse(np.asarray(trajectory, dtype=np.float64)), dtype=torch.float64)
        if plan.shape != (len(trajectory), spec.n_actuators):
            raise ValueError(f"static_inverse of {spec.name} returned {tuple(plan.shape)}")
        self._plan = plan
        self._t = 0

    def act(self, obs: Any, target_next: Any) -> Any:
        """The planned actuation for this step, repeated over the batch; ``obs`` is ignored."""
        if self._plan is None:
            raise RuntimeError("static-inverse: act() before reset()")
        t = min(self._t, len(self._plan) - 1)
        self._t += 1
        return self._plan[t].unsqueeze(0).expand(obs.shape[0], -1).clone()
