"""``jacobian``: the damped, bounded resolved-rate step, the probed initial Jacobian, and the
online update that keeps it tracking when the arm changes under it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harness import plugins, suite
from harness.runner import RunRequest, run
from harness_plugins.controllers.jacobian import JacobianController, damped_solve
from harness_testplugin import GAIN, LagArm


def test_the_damped_step_solves_the_motion_when_the_bounds_allow():
    J = np.array([[0.02, -0.01, -0.01], [0.0, 0.017, -0.017], [0.004, 0.004, 0.004]])
    dx = np.array([1e-3, -5e-4, 2e-4])
    v = np.full(3, 0.5)
    dv = damped_solve(J, dx, v, damping=1e-6)
    assert np.allclose(J @ dv, dx, atol=1e-9)


def test_the_damped_step_holds_an_actuator_at_its_bound_and_solves_for_the_rest():
    J = np.array([[0.02, -0.01, -0.01], [0.0, 0.017, -0.017], [0.004, 0.004, 0.004]])
    v = np.array([0.99, 0.5, 0.5])
    dx = J @ np.array([0.3, 0.05, -0.05])  # asks actuator 0 for 0.3 more, past its bound
    dv = damped_solve(J, dx, v, damping=1e-6)
    new = v + dv
    assert new.min() >= 0.0 and new.max() <= 1.0
    assert new[0] == pytest.approx(1.0)
    # the others make up what they can of the rest: the residual is what a least-squares
    # step of actuators 1 and 2 alone leaves
    rest = dx - J[:, 0] * dv[0]
    best, *_ = np.linalg.lstsq(J[:, 1:], rest, rcond=None)
    assert np.linalg.norm(J[:, 1:] @ dv[1:] - rest) == pytest.approx(np.linalg.norm(J[:, 1:] @ best - rest), abs=1e-9)


def test_the_probes_measure_a_linear_arms_jacobian():
    # test-arm moves tip = rest + G u / 100 through a first-order lag of 0.6 per step: with
    # the lag told, the probes' least squares recovers G exactly (u / 100 is the normalised
    # actuation of its 0..100 range).
    robot = LagArm()
    lag_s = -robot.spec.dt / np.log(1.0 - robot.alpha)
    ctl = JacobianController(lag_s=float(lag_s))
    target = np.repeat(np.array([[0.01, 0.0, -0.2]]), 40, axis=0)
    obs = robot.reset(seed=0, batch_size=1)
    ctl.reset(robot.spec, target, 0)
    for t in range(ctl._n_probe + 1):
        obs = robot.step(ctl.act(obs, torch.as_tensor(target[t : t + 1])))
    assert ctl.J is not None
    assert np.allclose(ctl.J[0], np.asarray(GAIN), rtol=1e-6, atol=1e-9)


TINY = {
    "suite": {"name": "tiny", "seeds": [0], "scenarios": ["payload-25g"], "lead_in_s": 3.0},
    "cases": [{"trajectory": "circle-v1", "params": {"laps": 2}}],
}


def test_the_online_update_is_what_tracks_a_loaded_arm(tmp_path):
    # Under a weight, on the twin, the Jacobian probed at rest is wrong along the circle:
    # Broyden's update brings the error down to a few millimetres, the probed one alone does not.
    s = suite.from_dict(TINY)
    _, updated = run(RunRequest(suite=s, controller="jacobian", robot="i-support"), tmp_path / "u", progress=False)
    _, frozen = run(
        RunRequest(suite=s, controller="jacobian", robot="i-support", controller_config={"update_rate": 0.0}),
        tmp_path / "f",
        progress=False,
    )
    assert [r.status for r in updated + frozen] == ["ok", "ok"]
    mine, theirs = updated[0].metrics["e_mean_mm"], frozen[0].metrics["e_mean_mm"]
    assert mine < 3.0 and mine < theirs / 3, (mine, theirs)


def test_jacobian_needs_no_training_and_declares_its_settings():
    record = plugins.get_controller("jacobian")
    ctl = plugins.instantiate(record, {"gain": 0.2})
    assert not hasattr(ctl, "fit")
    assert ctl.settings.gain == 0.2
