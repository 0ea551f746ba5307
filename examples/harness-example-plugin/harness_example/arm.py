"""A point-mass 'arm' and a proportional controller, to show the plugin interfaces.

The tip is a point mass m hanging below its rest point, pulled toward
rest + G u / 100 by a spring k with damping c (semi-implicit Euler, 10 substeps per
control period). Under the plugin's scenario ``gust-<mn>mn`` a steady force of that many
millinewtons pushes the mass along +x: at rest it settles F / k off its goal.
"""

from __future__ import annotations

import numpy as np
import torch

from harness import Controller, Robot, RobotSpec

from .settings import PointArmSettings, ProportionalSettings

GAIN = torch.tensor([[0.04, -0.02, -0.02], [0.0, 0.0346, -0.0346], [-0.015, -0.015, -0.015]], dtype=torch.float64)
REST = (0.0, 0.0, -0.25)


class PointArm(Robot):
    """Three actuators 0..100, tip only."""

    def __init__(self, settings: PointArmSettings | None = None, **overrides) -> None:
        self.settings = PointArmSettings.build(settings, overrides)
        self.spec = RobotSpec(
            name="example-point-arm",
            n_actuators=3,
            actuation_low=(0.0,) * 3,
            actuation_high=(100.0,) * 3,
            workspace_low=(-0.06, -0.06, -0.32),
            workspace_high=(0.06, 0.06, -0.22),
            rest_position=REST,
            trajectory_size=0.015,
            trajectory_depth=0.015,
            scenarios=("nominal", "gust"),  # gust: this plugin's own family (harness_scenario_families)
        )
        s = self.settings
        self.k, self.c, self.m = s.stiffness, s.damping, s.mass
        self._rest = torch.tensor(REST, dtype=torch.float64)

    def _reset(self, seed, scenario, batch_size):
        self._x = self._rest.repeat(batch_size, 1)
        self._v = torch.zeros_like(self._x)
        self._force = torch.zeros(3, dtype=torch.float64)
        if scenario.family == "gust":
            self._force[0] = scenario.get("mn") * 1e-3  # N, along +x
        return self._x[:, None, :].clone()

    def _step(self, actuation):
        goal = self._rest + (actuation.to(torch.float64) / 100.0) @ GAIN.T
        h = self.spec.dt / 10
        for _ in range(10):
            acc = (self.k * (goal - self._x) - self.c * self._v + self._force) / self.m
            self._v = self._v + h * acc
            self._x = self._x + h * self._v
        return self._x[:, None, :].clone()

    def sample_reachable(self, n, generator):
        """Capability ``sample_reachable``: steady states of random actuations."""
        u = generator.uniform(0.0, 100.0, size=(n, 3))
        return np.asarray(REST) + (u / 100.0) @ GAIN.numpy().T


class Proportional(Controller):
    """u = u_ff(target) + gain * G^-1 (target - tip), feed-forward from the nominal map."""

    def __init__(self, settings: ProportionalSettings | None = None, **overrides) -> None:
        self.settings = ProportionalSettings.build(settings, overrides)
        self._ginv = torch.linalg.inv(GAIN)
        self._rest = torch.tensor(REST, dtype=torch.float64)

    def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):
        pass  # nothing to plan: it reacts to each observation

    def act(self, obs, target_next):
        tip = obs[:, 0, :].to(torch.float64)
        ff = (target_next - self._rest) @ self._ginv.T * 100.0
        fb = (target_next - tip) @ self._ginv.T * 100.0
        return ff + self.settings.gain * fb
