"""δm of a disturbance (thesis Eq. 6.12), harness/calibration.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import harness
from harness import calibration
from harness_testplugin import REST, InverseController, LagArm


class ScaledArm(LagArm):
    """The test arm whose ``payload-<g>g`` scenario scales every displacement from rest by
    ``1 - g / 100`` in x and y and ``1 + g / 100`` in z: a disturbance with a known δm."""

    def __init__(self, noise_mm: float = 0.0) -> None:
        super().__init__(alpha=1.0, noise_mm=noise_mm)

    def _reset(self, seed, scenario, batch_size):
        obs = super()._reset(seed, harness.NOMINAL, batch_size)
        g = scenario.get("grams") / 100.0 if scenario.family == "payload" else 0.0
        self._scale = torch.tensor([1.0 - g, 1.0 - g, 1.0 + g], dtype=torch.float64)
        return obs

    def _obs(self):
        tip = self._rest + (self._tip - self._rest) * getattr(self, "_scale", 1.0)
        noise = torch.randn(tip.shape, generator=self._gen, dtype=torch.float64) * self._noise * 1e-3
        return (tip + noise)[:, None, :]


def _circle_plan(n: int = 60) -> np.ndarray:
    """Actuations that draw a circle centred under the rest (x and y cross zero)."""
    a = np.linspace(0, 4 * np.pi, n, endpoint=False)
    target = np.stack([0.01 * np.cos(a), 0.01 * np.sin(a), np.full(n, -0.01)], 1) + np.array(REST)
    ctrl = InverseController()
    ctrl.reset(None, target)
    return ctrl._plan


def test_a_pure_scaling_gives_its_factor_on_every_axis() -> None:
    dm = calibration.delta_m(ScaledArm(), _circle_plan(), "payload-30g")
    assert dm.mean == pytest.approx((0.7, 0.7, 1.3), abs=1e-9)
    assert dm.lsq == pytest.approx((0.7, 0.7, 1.3), abs=1e-9)
    assert max(dm.std) < 1e-9
    assert dm.n_steps == 60 and dm.n_used[2] == 60 and 20 < dm.n_used[0] < 60  # near-zero x left out


def test_zero_crossings_do_not_blow_up_the_ratio_under_noise() -> None:
    """With tracker noise, a per-step ratio near a zero crossing is noise over nothing; the
    threshold keeps the mean and the spread meaningful, and no step divides by ~0."""
    robot = ScaledArm(noise_mm=0.2)
    dm = calibration.delta_m(robot, _circle_plan(200), "payload-40g", seed=3)
    assert dm.mean[0] == pytest.approx(0.6, abs=0.03) and dm.mean[1] == pytest.approx(0.6, abs=0.03)
    assert dm.lsq[0] == pytest.approx(0.6, abs=0.03)
    assert max(dm.std[:2]) < 0.2
    # every ratio, without the threshold, is dominated by the few steps next to zero
    u = calibration.play(robot, _circle_plan(200), seed=3)[:, 0] - np.array(REST)
    d = calibration.play(robot, _circle_plan(200), seed=3, scenario=harness.Scenario.parse("payload-40g"))[:, 0]
    naive = (d - np.array(REST))[:, 0] / u[:, 0]
    assert naive.std() > 5 * dm.std[0]


def test_the_undisturbed_run_gives_one() -> None:
    dm = calibration.delta_m(ScaledArm(noise_mm=0.1), _circle_plan(), "nominal", seed=1)
    assert dm.mean == pytest.approx((1.0, 1.0, 1.0), abs=1e-12) and dm.lsq == pytest.approx((1.0, 1.0, 1.0))


def test_skip_leaves_out_the_lead_in_and_ratio_checks_its_inputs() -> None:
    plan = _circle_plan()
    dm = calibration.delta_m(ScaledArm(), plan, "payload-10g", skip=20)
    assert dm.n_steps == 40
    with pytest.raises(harness.UserError, match="skip"):
        calibration.delta_m(ScaledArm(), plan, "payload-10g", skip=60)
    with pytest.raises(harness.UserError, match="min_fraction"):
        calibration.ratio(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), min_fraction=1.0)
    flat = calibration.ratio(np.zeros((4, 3)), np.ones((4, 3)), np.zeros(3))
    assert all(np.isnan(flat.mean)) and flat.n_used == (0, 0, 0)  # an axis that never moves has no ratio


def test_bad_plans_and_unsupported_scenarios_are_user_errors() -> None:
    robot = ScaledArm()
    with pytest.raises(harness.UserError, match=r"shape \(N, 3\)"):
        calibration.play(robot, np.zeros((5, 2)))
    with pytest.raises(harness.UserError, match="NaN"):
        calibration.play(robot, np.full((5, 3), np.nan))
    with pytest.raises(harness.UserError, match="does not support"):
        calibration.delta_m(robot, _circle_plan(), "stiffness-80")


def test_a_controller_becomes_an_open_loop_plan() -> None:
    targets = np.array(REST) + np.array([[0.005, 0.0, -0.005]] * 6)
    ctrl = InverseController()
    plan = calibration.record_actuations(ScaledArm(), ctrl, targets)
    ctrl.reset(None, targets)
    assert plan.shape == (6, 3) and np.allclose(plan, ctrl._plan)
    dm = calibration.delta_m(ScaledArm(), plan, "payload-20g")
    assert dm.mean == pytest.approx((0.8, 0.8, 1.2), abs=1e-9)
