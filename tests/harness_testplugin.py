"""A small robot and controllers that exist only for the core's tests.

``test-arm`` is a linear, first-order-lag "arm" with an exact inverse, so the core can be
tested before (and independently of) the physical twins. Registered through
``HARNESS_PLUGINS=harness_testplugin`` by ``conftest.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from harness import Controller, ControllerRecord, Robot, RobotRecord, RobotSpec, Settings, hookimpl, setting

REST = (0.0, 0.0, -0.2)
# Steady-state tip displacement per unit of normalised actuation (u / 100).
GAIN = np.array(
    [
        [0.05, -0.025, -0.025],
        [0.0, 0.0433, -0.0433],
        [-0.02, -0.02, -0.02],
    ]
)


def arm_spec() -> RobotSpec:
    return RobotSpec(
        name="test-arm",
        n_actuators=3,
        actuation_low=(0.0, 0.0, 0.0),
        actuation_high=(100.0, 100.0, 100.0),
        workspace_low=(-0.06, -0.06, -0.27),
        workspace_high=(0.06, 0.06, -0.19),
        rest_position=REST,
        trajectory_size=0.02,
        trajectory_depth=0.02,
        scenarios=("nominal", "payload", "sensor-noise"),
    )


@dataclass(frozen=True)
class LagArmSettings(Settings):
    alpha: float = setting(0.6, "fraction of the way to the goal covered per step", gt=0, le=1)
    noise_mm: float = setting(0.0, "tracker noise per axis (mm)", ge=0, le=100)


class LagArm(Robot):
    """tip_{t+1} = tip_t + alpha (rest + G u / 100 - tip_t) + noise."""

    def __init__(self, settings: LagArmSettings | None = None, **overrides) -> None:
        s = LagArmSettings.build(settings, overrides)
        self.spec = arm_spec()
        self.alpha = s.alpha
        self.noise_mm = s.noise_mm
        self._g = torch.tensor(GAIN, dtype=torch.float64)
        self._rest = torch.tensor(REST, dtype=torch.float64)

    def _reset(self, seed, scenario, batch_size):
        self._gen = torch.Generator().manual_seed(seed)
        self._sag = 0.0
        self._noise = self.noise_mm
        if scenario.family == "payload":
            self._sag = -scenario.get("grams") * 1e-4
        if scenario.family == "sensor-noise":
            self._noise = scenario.get("mm")
        self._tip = self._rest.repeat(batch_size, 1)
        return self._obs()

    def _obs(self):
        noise = torch.randn(self._tip.shape, generator=self._gen, dtype=torch.float64) * self._noise * 1e-3
        return (self._tip + noise)[:, None, :]

    def static_inverse(self, points):
        """The exact steady-state inverse (capability ``static_inverse``), clipped to the bounds."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        u = np.linalg.solve(GAIN, (pts - np.array(REST)).T).T * 100.0
        return torch.as_tensor(np.clip(u, 0.0, 100.0))

    def _step(self, actuation):
        goal = self._rest + (actuation.to(torch.float64) / 100.0) @ self._g.T
        goal[:, 2] += self._sag
        self._tip = self._tip + self.alpha * (goal - self._tip)
        return self._obs()


class InverseController(Controller):
    """Plays the exact static inverse of ``test-arm`` (least squares, clipped)."""

    def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):
        self._plan = np.clip(np.linalg.solve(GAIN, (trajectory - np.array(REST)).T).T * 100.0, 0, 100)
        self._t = 0

    def act(self, obs, target_next):
        a = torch.as_tensor(self._plan[self._t][None, :])
        self._t += 1
        return a


class NanController(Controller):
    """Returns NaN from step 5 on."""

    def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):
        self._t = 0

    def act(self, obs, target_next):
        self._t += 1
        return torch.full((1, 3), float("nan") if self._t > 5 else 10.0)


class BoomController(Controller):
    """Raises on the circle (all of its last 100 targets at one radius) and works elsewhere."""

    def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):
        r = np.linalg.norm(trajectory[-100:, :2] - np.array(REST[:2]), axis=1)
        self._fail = bool(np.allclose(r, r[0]))

    def act(self, obs, target_next):
        if self._fail:
            raise RuntimeError("boom")
        return torch.full((1, 3), 20.0)


class HugeController(Controller):
    """Asks for far more than the bounds allow: the harness must clip."""

    def act(self, obs, target_next):
        return torch.tensor([[1e6, -1e6, 50.0]])


@hookimpl
def harness_robots():
    return [
        RobotRecord("test-arm", LagArm, "linear lag arm for tests", "1", ("static_inverse",), settings=LagArmSettings)
    ]


@hookimpl
def harness_controllers():
    return [
        ControllerRecord("test-inverse", InverseController, "exact inverse of test-arm", "1"),
        ControllerRecord("test-nan", NanController, "returns NaN", "1"),
        ControllerRecord("test-boom", BoomController, "raises on the circle", "1"),
        ControllerRecord("test-huge", HugeController, "out of bounds", "1"),
    ]
