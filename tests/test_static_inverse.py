"""The twins' exact static inverse and the ``static-inverse`` reference controller."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import harness
from harness import plugins, trajectories
from harness.testing import check_controller
from harness_plugins.controllers.static_inverse import StaticInverse
from harness_plugins.robots.twins import AMISupport, ISupport

F64 = torch.float64


def test_i_support_inverse_is_exact_and_unique(isup: ISupport) -> None:
    rng = np.random.default_rng(0)
    u = rng.uniform(0.0, 100.0, size=(200, 3))
    tips = isup.steady_state(u)[:, 0]
    back = isup.static_inverse(tips)
    # Three chambers, three DOF: the actuation holding a point is unique.
    assert torch.allclose(back, torch.as_tensor(u), atol=1e-6)


def test_i_support_inverse_holds_the_point_when_played_on_the_robot(isup: ISupport) -> None:
    targets = isup.sample_reachable(8, np.random.default_rng(3))
    u = isup.static_inverse(targets)
    isup.reset(0, harness.NOMINAL, 8)
    for _ in range(60):
        obs = isup.step(u)
    assert np.abs(obs[:, 0].numpy() - targets).max() < 1e-5


def test_am_inverse_meets_the_tip_within_bounds_with_small_pressures(am: AMISupport) -> None:
    rng = np.random.default_rng(0)
    u0 = rng.uniform(0.0, 100.0, size=(60, 6))
    targets = am.steady_state(u0)[:, 0].numpy()
    u = am.static_inverse(targets)
    assert u.shape == (60, 6) and float(u.min()) >= 0.0 and float(u.max()) <= 100.0
    miss = np.linalg.norm(am.steady_state(u)[:, 0].numpy() - targets, axis=1)
    assert miss.max() < 0.5e-3 and np.median(miss) < 1e-6
    # The regularised choice: never more pressure than the random actuation that made the point.
    assert float((u**2).sum(1).mean()) < 0.7 * float((u0**2).sum(1).mean())


def test_am_inverse_reaches_the_benchmark_shapes(am: AMISupport) -> None:
    for shape in ("circle", "star"):
        pts = getattr(trajectories, shape)(am.spec)[::4]
        u = am.static_inverse(pts)
        assert np.abs(am.steady_state(u)[:, 0].numpy() - pts).max() < 1e-6


def test_i_support_benchmark_shapes_are_reachable(isup: ISupport) -> None:
    for shape in ("circle", "infinity", "star"):
        pts = getattr(trajectories, shape)(isup.spec)
        u = isup.static_inverse(pts)
        assert float(u.max()) < 100.0 and float(u.min()) > 0.0  # strictly inside: not clipped
        assert np.abs(isup.steady_state(u)[:, 0].numpy() - pts).max() < 1e-9


@pytest.mark.parametrize("robot", ["i-support", pytest.param("am-i-support", marks=pytest.mark.slow)])
def test_controller_conformance(robot: str) -> None:
    spec = plugins.instantiate(plugins.get_robot(robot)).spec
    check_controller(StaticInverse(), spec)


def test_controller_plays_the_plan_open_loop(isup: ISupport) -> None:
    traj = trajectories.random_spline(isup.spec, seed=2, n_points=30, sampler=isup.sample_reachable)
    ctrl = StaticInverse()
    ctrl.reset(isup.spec, traj, seed=0)
    plan = isup.static_inverse(traj)
    obs = isup.reset(0, harness.NOMINAL, 2)
    for t in range(len(traj)):
        a = ctrl.act(obs, torch.as_tensor(traj[t][None].repeat(2, 0)))
        assert a.shape == (2, 3) and torch.allclose(a, plan[t].expand(2, 3))
        obs = isup.step(a)


def test_controller_refuses_a_robot_without_an_exact_inverse(monkeypatch: pytest.MonkeyPatch) -> None:
    rec = harness.RobotRecord(name="hardware-arm", factory="x:y", capabilities=())
    monkeypatch.setattr(plugins, "get_robot", lambda name: rec)
    spec = harness.RobotSpec(name="hardware-arm", n_actuators=3, actuation_low=(0,) * 3, actuation_high=(1,) * 3)
    with pytest.raises(harness.UserError, match="needs a robot with an exact static inverse; hardware-arm has none"):
        StaticInverse().reset(spec, np.zeros((5, 3)), seed=0)


def test_controller_is_registered() -> None:
    rec = plugins.get_controller("static-inverse")
    assert isinstance(plugins.instantiate(rec), StaticInverse)
    assert StaticInverse.requires == ("static_inverse",)


def test_controller_plans_with_the_robots_actuation_range() -> None:
    wide = ISupport(noise_mm=0.0, actuation_high=255.0)
    ctrl = StaticInverse()
    far = wide.sample_reachable(400, np.random.default_rng(0))
    far = far[np.argmax(np.linalg.norm(far[:, :2], axis=1))][None]  # needs more than 100 digits
    ctrl.reset(wide.spec, far, seed=0)
    a = ctrl.act(torch.zeros(1, 1, 3, dtype=F64), torch.as_tensor(far))
    assert float(a.max()) > 100.0
    assert torch.allclose(a, wide.static_inverse(far))


def test_unreachable_targets_get_finite_actuations_inside_the_bounds(isup: ISupport, am: AMISupport) -> None:
    far = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.1], [0.3, 0.0, -0.2], [0.0, 0.0, -0.9]])
    for robot in (isup, am):
        u = robot.static_inverse(far)
        assert bool(torch.isfinite(u).all())
        assert float(u.min()) >= 0.0 and float(u.max()) <= 100.0
