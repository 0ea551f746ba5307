"""A point-mass 'arm' and a proportional controller, to show the plugin interfaces.

The tip is a point mass m hanging below its rest point, pulled toward
rest + G u / 100 by a spring k with damping c (semi-implicit Euler, 100 substeps/s).
"""

from __future__ import annotations

import torch

from harness import Controller, Robot, RobotSpec

GAIN = torch.tensor([[0.04, -0.02, -0.02], [0.0, 0.0346, -0.0346], [-0.015, -0.015, -0.015]], dtype=torch.float64)
REST = (0.0, 0.0, -0.25)


class PointArm(Robot):
    """Three actuators 0..100, tip only."""

    def __init__(self, stiffness: float = 8.0, damping: float = 0.8, mass: float = 0.1) -> None:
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
        )
        self.k, self.c, self.m = stiffness, damping, mass
        self._rest = torch.tensor(REST, dtype=torch.float64)

    def _reset(self, seed, scenario, batch_size):
        self._x = self._rest.repeat(batch_size, 1)
        self._v = torch.zeros_like(self._x)
        return self._x[:, None, :].clone()

    def _step(self, actuation):
        goal = self._rest + (actuation.to(torch.float64) / 100.0) @ GAIN.T
        h = self.spec.dt / 10
        for _ in range(10):
            acc = (self.k * (goal - self._x) - self.c * self._v) / self.m
            self._v = self._v + h * acc
            self._x = self._x + h * self._v
        return self._x[:, None, :].clone()


class Proportional(Controller):
    """u = u_ff(target) + gain * G^-1 (target - tip), feed-forward from the nominal map."""

    def __init__(self, gain: float = 0.5) -> None:
        self.gain = gain
        self._ginv = torch.linalg.inv(GAIN)
        self._rest = torch.tensor(REST, dtype=torch.float64)

    def act(self, obs, target_next):
        tip = obs[:, 0, :].to(torch.float64)
        ff = (target_next - self._rest) @ self._ginv.T * 100.0
        fb = (target_next - tip) @ self._ginv.T * 100.0
        return ff + self.gain * fb
