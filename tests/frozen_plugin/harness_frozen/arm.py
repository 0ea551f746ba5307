"""frozen-arm: tip_{t+1} = tip_t + alpha (rest + G u / 100 + sag - tip_t), plus tracker noise.

Frozen at harness plugin contract 1.0: never edit this file to follow a change of the
harness (README.md).
"""

import numpy as np
import torch

from harness import Robot, RobotSpec, UserError

REST = (0.0, 0.0, -0.2)
# Steady-state tip displacement (m) per unit of normalised actuation u / 100: three
# chambers 120 degrees apart, each bending the tip away from itself and shortening it.
GAIN = np.array(
    [
        [0.05, -0.025, -0.025],
        [0.0, 0.0433, -0.0433],
        [-0.02, -0.02, -0.02],
    ]
)


def arm_spec():
    return RobotSpec(
        name="frozen-arm",
        n_actuators=3,
        actuation_low=(0.0, 0.0, 0.0),
        actuation_high=(100.0, 100.0, 100.0),
        workspace_low=(-0.06, -0.06, -0.27),
        workspace_high=(0.06, 0.06, -0.19),
        rest_position=REST,
        trajectory_size=0.015,
        trajectory_depth=0.02,
        scenarios=("nominal", "payload"),
    )


class FrozenArm(Robot):
    """Settings: ``noise_mm`` (tracker noise, std per axis) and ``alpha`` (lag per step)."""

    def __init__(self, noise_mm=0.0, alpha=0.5):
        if not 0.0 <= noise_mm <= 5.0:
            raise UserError(f"frozen-arm: noise_mm must be within 0..5, got {noise_mm}")
        if not 0.0 < alpha <= 1.0:
            raise UserError(f"frozen-arm: alpha must be within (0, 1], got {alpha}")
        self.spec = arm_spec()
        self.noise_mm = float(noise_mm)
        self.alpha = float(alpha)
        self._g = torch.tensor(GAIN, dtype=torch.float64)
        self._rest = torch.tensor(REST, dtype=torch.float64)

    def _reset(self, seed, scenario, batch_size):
        self._gen = torch.Generator().manual_seed(seed)
        self._sag = -scenario.get("grams") * 2e-5 if scenario.family == "payload" else 0.0
        self._tip = self._rest.repeat(batch_size, 1)
        return self._obs()

    def _obs(self):
        noise = torch.randn(self._tip.shape, generator=self._gen, dtype=torch.float64) * self.noise_mm * 1e-3
        return (self._tip + noise)[:, None, :]

    def _step(self, actuation):
        goal = self._rest + (actuation.to(torch.float64) / 100.0) @ self._g.T
        goal[:, 2] += self._sag
        self._tip = self._tip + self.alpha * (goal - self._tip)
        return self._obs()

    def static_inverse(self, points):
        """The actuation that holds each tip point (M, 3) at rest, clipped to the bounds."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        u = np.linalg.solve(GAIN, (pts - np.asarray(REST)).T).T * 100.0
        return np.clip(u, 0.0, 100.0)
