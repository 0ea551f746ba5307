"""The Cosserat twins (``i-support-cr``, ``am-i-support-cr``): the static solver against
closed-form rods, PyElastica's settled rods against the static solver, the time step, the
pneumatics, the scenarios and the harness around them (docs/robots.md, "The Cosserat
I-Support", "The Cosserat AM-I-Support")."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import cli_env

import harness
from harness.testing import check_robot
from harness_plugins.robots.cosserat import (
    CosseratAMISupport,
    CosseratISupport,
    RodBatch,
    am_rods,
    isupport_rod,
    module_extremes,
)
from harness_plugins.robots.cosserat_statics import RodStatics

F64 = torch.float64
ROD = isupport_rod()
NO_ELASTICA = "PyElastica is not installed (pip install -c constraints.txt -e '.[cosserat]')"


def elastica() -> None:
    pytest.importorskip("elastica", reason=NO_ELASTICA)


PA_PER_DIGIT = 1.5e5 / 255.0


def forces(digits: list[list[float]]) -> torch.Tensor:
    return torch.tensor(digits, dtype=F64) * PA_PER_DIGIT * ROD.area


@pytest.fixture(scope="module")
def robot() -> CosseratISupport:
    elastica()
    return CosseratISupport(noise_mm=0.0)


def test_a_hanging_rod_stretches_under_its_own_weight_as_the_closed_form_says():
    # n3(s) = mu g (L - s) and e = 1 + n3 / EA: the tip hangs at -(L + mu g L^2 / (2 EA)).
    g = 9.81
    tip = RodStatics(ROD, gravity=g).solve(torch.zeros(1, 3, dtype=F64))[0]
    mu = ROD.mass / ROD.length
    expected = -(ROD.length + mu * g * ROD.length**2 / (2 * ROD.axial_stiffness))
    assert tip[:2].abs().max() < 1e-12
    assert abs(float(tip[2]) - expected) < 1e-9


@pytest.mark.parametrize("chamber", [0, 1, 2])
def test_without_gravity_one_chamber_bends_the_rod_into_the_arc_of_its_couple(chamber):
    # No load but the chamber: e = 1 + F / EA, curvature M_a / EI per unstretched length, so an
    # arc of length L e bending away from the chamber by theta = F d L / EI, of radius L e / theta.
    u = [[0.0, 0.0, 0.0]]
    u[0][chamber] = 80.0
    f = forces(u)
    tip = RodStatics(ROD, gravity=0.0).solve(f)[0].numpy()
    force = float(f[0, chamber])
    e = 1.0 + force / ROD.axial_stiffness
    theta = force * ROD.chamber_radius * ROD.length / ROD.bending_stiffness
    radius = ROD.length * e / theta
    psi = math.radians(ROD.chamber_angles_deg[chamber])
    away = -np.array([math.cos(psi), math.sin(psi)])
    expected = np.array([*(away * (1 - math.cos(theta)) * radius), -math.sin(theta) * radius])
    np.testing.assert_allclose(tip, expected, atol=1e-6)  # 1 um: RK4 in 20 steps on a bend of over 2 rad


def test_all_three_chambers_only_lengthen_the_rod(robot):
    tips = robot.steady_state([[0, 0, 0], [60, 60, 60], [100, 100, 100]])[:, 0].numpy()
    assert np.abs(tips[:, :2]).max() < 1e-9
    assert tips[0, 2] > tips[1, 2] > tips[2, 2]


def test_pyelastica_settles_where_the_static_solver_says():
    """The dynamic rod (PyElastica, 20 elements, shearable) against the continuum statics
    (unshearable): the laws agree to within the discretisation and the shear."""
    elastica()
    u = [[0, 0, 0], [100, 0, 0], [0, 60, 30], [100, 100, 100], [100, 100, 0]]
    f = forces(u)
    expected = RodStatics(ROD, gravity=9.81).solve(f).numpy()
    rods = RodBatch(ROD, elements=20, b=len(u), dt=2e-4, damping=6.0, gravity=9.81, shear_ratio=10.0)
    for _ in range(800):  # 4 s, the pneumatics' forces held
        rods.actuate(f.numpy(), 1.0)
        rods.advance(25)
    err_mm = np.abs(rods.tips() - expected).max(axis=1) * 1000
    assert err_mm[0] < 0.05 and err_mm[3] < 0.05  # straight: only the discretised stretch
    assert err_mm.max() < 1.5, err_mm


@pytest.mark.slow
def test_the_default_step_is_within_a_tenth_of_a_millimetre_of_a_ten_times_finer_one():
    elastica()
    g = np.random.default_rng(3)
    u = torch.tensor(g.uniform(0, 100, size=(10, 2, 3)), dtype=F64)
    out = {}
    for dt in (0.2, 0.02):
        r = CosseratISupport(noise_mm=0.0, dt_ms=dt)
        r.reset(0, harness.NOMINAL, 2)
        out[dt] = np.stack([r.step(u[i])[:, 0].numpy() for i in range(len(u))])
    assert np.abs(out[0.2] - out[0.02]).max() < 1e-4


def test_a_step_that_does_not_divide_the_period_is_one_line():
    elastica()
    with pytest.raises(harness.UserError, match="dt_ms must divide the 100 ms period"):
        CosseratISupport(dt_ms=0.3)


def test_a_step_too_large_for_the_rod_is_refused_when_it_is_built():
    elastica()
    # Diverges while the rest settles.
    with pytest.raises(harness.UserError, match=r"integrator diverges \(dt_ms=5\); lower dt_ms \(now 5\)"):
        CosseratISupport(dt_ms=5)


@pytest.mark.slow
def test_a_finer_rod_on_the_default_step_is_refused_by_the_stress_test():
    elastica()
    # Hangs still at rest, diverges once the chambers bend it: found by the stress test.
    with pytest.raises(harness.UserError, match=r"integrator diverges \(elements=30\)"):
        CosseratISupport(elements=30)
    CosseratISupport(elements=30, dt_ms=0.1)  # a finer step holds it


def test_the_pressure_rises_no_faster_than_the_flow_limit_and_exhausts_slower_than_it_fills(robot):
    robot.reset(0, harness.NOMINAL, 1)
    robot.step(torch.tensor([[100.0, 0.0, 0.0]], dtype=F64))
    # 50 ms of delay, then 50 ms at the limit of 2 bar/s: 0.1 bar (the lag alone: 0.13 bar).
    assert robot._p[0, 0] == pytest.approx(0.1e5, abs=1e-6)
    for _ in range(30):
        robot.step(torch.tensor([[100.0, 0.0, 0.0]], dtype=F64))
    full = robot._p[0, 0]
    assert abs(full - 100 * PA_PER_DIGIT) < 1.0
    robot.step(torch.tensor([[0.0, 0.0, 0.0]], dtype=F64))
    drop = full - robot._p[0, 0]
    # Exhausting from 100 digits starts at 0.59 bar / 0.3 s = 1.96 bar/s, under the limit: the lag alone.
    assert drop == pytest.approx(full * (1 - math.exp(-0.05 / 0.3)), rel=1e-5)  # full is 1e-5 below target
    # Without the limit, a 50-digit step: filling follows tau 0.2 s, exhausting 0.3 s.
    free = CosseratISupport(noise_mm=0.0, flow_limit_bar_s=0.0)
    free.reset(0, harness.NOMINAL, 1)
    free.step(torch.tensor([[50.0, 0.0, 0.0]], dtype=F64))
    fill_50 = free._p[0, 0]
    for _ in range(30):
        free.step(torch.tensor([[50.0, 0.0, 0.0]], dtype=F64))
    level = free._p[0, 0]
    free.step(torch.tensor([[0.0, 0.0, 0.0]], dtype=F64))
    exhaust_50 = level - free._p[0, 0]
    assert fill_50 == pytest.approx(50 * PA_PER_DIGIT * (1 - math.exp(-0.05 / 0.2)), rel=1e-9)
    assert exhaust_50 == pytest.approx(level * (1 - math.exp(-0.05 / 0.3)), rel=1e-5)
    assert exhaust_50 < fill_50


def test_the_static_inverse_holds_the_circle_it_was_asked_for(robot):
    from harness import trajectories

    traj = trajectories.build("circle-v1", robot.spec, {"laps": 1}, lead_in_s=0.0)
    u = robot.static_inverse(traj.points)
    assert u.shape == (len(traj.points), 3)
    assert float(u.min()) >= 0 and float(u.max()) <= robot.u_high
    tips = robot.steady_state(u)[:, 0].numpy()
    assert np.abs(tips - traj.points).max() < 1e-4


def test_payload_stiffness_and_chamber_loss_move_the_arm_the_way_physics_does(robot):
    u = torch.tensor([[100.0, 0.0, 0.0]], dtype=F64)

    def settle(scenario: str) -> np.ndarray:
        robot.reset(0, scenario, 1)
        for _ in range(25):
            obs = robot.step(u)
        return obs[0, 0].numpy()

    nominal = settle("nominal")
    loaded = settle("payload-25g")
    soft = settle("stiffness-80")
    weak = settle("chamber-loss-1-50")
    assert loaded[2] < nominal[2] and abs(loaded[0]) < abs(nominal[0])  # hangs lower, bends less
    assert abs(soft[0]) > abs(nominal[0])  # a softer rod bends further under the same couple
    assert abs(weak[0]) < abs(nominal[0])
    robot.reset(0, "frame-shift-5", 1)
    shifted = robot.step(torch.zeros(1, 3, dtype=F64))[0, 0].numpy()
    robot.reset(0, "nominal", 1)
    plain = robot.step(torch.zeros(1, 3, dtype=F64))[0, 0].numpy()
    np.testing.assert_allclose(shifted - plain, [0.005, 0.0, 0.0], atol=1e-12)


def test_a_weight_hung_mid_case_waits_for_its_time_then_lowers_the_tip(robot):
    robot.reset(0, "payload-25g-at-1s", 1)
    before = [robot.step(torch.zeros(1, 3, dtype=F64))[0, 0, 2].item() for _ in range(10)]
    after = [robot.step(torch.zeros(1, 3, dtype=F64))[0, 0, 2].item() for _ in range(20)]
    assert max(before) - min(before) < 1e-5  # hanging still until the catch
    assert after[-1] < before[-1] - 1e-3  # then lower, under the weight


def test_a_caught_weight_keeps_the_moving_tips_momentum():
    elastica()
    rods = RodBatch(ROD, elements=20, b=2, dt=2e-4, damping=6.0, gravity=9.81, shear_ratio=10.0)
    rods.set_tip_mass(0.0)
    v = np.array([[0.1, -0.2, 0.3], [0.0, 0.05, -0.4]]).T
    for r, vi in zip(rods.rods, v.T, strict=True):
        r.velocity_collection[:, -1] = vi
    m0 = rods.rods[0].mass[-1]
    rods.catch_tip_mass(0.025)
    for r, vi in zip(rods.rods, v.T, strict=True):
        assert r.mass[-1] == pytest.approx(m0 + 0.025)
        np.testing.assert_allclose(r.mass[-1] * r.velocity_collection[:, -1], m0 * vi, rtol=1e-12)


def test_the_rest_pose_is_where_the_rod_hangs_still(robot):
    obs = robot.reset(0, harness.NOMINAL, 3)
    np.testing.assert_allclose(obs[:, 0].numpy(), np.tile(robot.spec.rest_position, (3, 1)), atol=1e-12)
    still = robot.step(torch.zeros(3, 3, dtype=F64))
    assert float((still[:, 0] - obs[:, 0]).abs().max()) < 2e-5


@pytest.mark.slow
def test_it_conforms_to_the_robot_contract(robot):
    check_robot(robot)


def test_without_pyelastica_the_robot_is_refused_in_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "elastica", None)
    with pytest.raises(harness.UserError, match=r"needs PyElastica, an optional extra: pip install"):
        CosseratISupport()


@pytest.mark.slow
def test_the_standard_suite_runs_on_it_from_the_command_line(tmp_path):
    elastica()
    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "harness.cli",
            "run",
            "suite",
            "standard",
            "--controller",
            "static-inverse",
            "--robot",
            "i-support-cr",
            "--out",
            str(out),
            "--no-plots",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=cli_env(),
    )
    assert r.returncode == 0, r.stderr
    rows = (out / "results.csv").read_text().splitlines()
    assert len(rows) == 4 and all(",ok," in row for row in rows[1:])


# ---------------------------------------------------------------- the AM-I-Support (am-i-support-cr)

AM_RODS = am_rods(4.4e-5, 0.96)


@pytest.fixture(scope="module")
def am() -> CosseratAMISupport:
    elastica()
    return CosseratAMISupport(noise_mm=0.0)


def test_two_modules_in_a_row_hang_as_one_rod_of_their_length():
    # The chain carries each module's weight and the weight below it: with equal modules, the
    # closed form of one rod of twice the length, e = 1 + mu g (2 L - s) / EA.
    proximal = AM_RODS[0]
    g = 9.81
    ends = RodStatics([proximal, proximal], gravity=g).ends(torch.zeros(1, 6, dtype=F64))[0][0]
    mu, ea, length = proximal.mass / proximal.length, proximal.axial_stiffness, proximal.length
    mid = -(length + mu * g * (2 * length * length - length**2 / 2) / ea)
    tip = -(2 * length + mu * g * (2 * length) ** 2 / (2 * ea))
    assert ends[:, :2].abs().max() < 1e-12
    assert abs(float(ends[0, 2]) - mid) < 1e-9 and abs(float(ends[1, 2]) - tip) < 1e-9


def test_without_gravity_the_distal_module_carries_on_along_the_bent_proximal_tangent():
    # Only a proximal chamber pushes: the proximal module is the arc of its couple, the
    # distal module (no load, no pressure) a straight rod of its rest length along the
    # proximal end's tangent.
    f = torch.zeros(1, 6, dtype=F64)
    f[0, 0] = 5.0
    pts = RodStatics(AM_RODS, gravity=0.0).solve(f, points=40)[0].numpy()
    rod = AM_RODS[0]
    e = 1.0 + 5.0 / rod.axial_stiffness
    theta = 5.0 * rod.chamber_radius * rod.length / rod.bending_stiffness
    radius = rod.length * e / theta
    mid = np.array([-(1 - math.cos(theta)) * radius, 0.0, -math.sin(theta) * radius])
    tangent = np.array([-math.sin(theta), 0.0, -math.cos(theta)])
    np.testing.assert_allclose(pts[20], mid, atol=1e-6)
    np.testing.assert_allclose(pts[40], mid + AM_RODS[1].length * tangent, atol=1e-6)


def test_the_am_modules_against_fig_2_4_from_the_geometric_rule_unfitted():
    # EA from the 47 % elongation at 4 bar; EI = EA d^2 / 2 then gives the bending angle of
    # one chamber at 4 bar in closed form, theta = F d L / EI: 119.7 deg, 13 % under the
    # thesis's 137 (the PCC twin fits its own bending stiffness to it).
    for rod in AM_RODS:
        elongation, bend = module_extremes(rod, 4e5)
        force = rod.area * 4e5
        theta = math.degrees(force * rod.chamber_radius * rod.length / rod.bending_stiffness)
        assert elongation == pytest.approx(300 * force / rod.axial_stiffness, abs=1e-6)
        assert bend == pytest.approx(theta, abs=1e-3)  # RK4 in 20 steps: 1e-3 deg is 3 um at the tip
    assert module_extremes(AM_RODS[0], 4e5)[0] == pytest.approx(47.0, abs=1e-6)
    assert 119 < module_extremes(AM_RODS[0], 4e5)[1] < 120.5


def test_the_am_rod_tracks_its_tip_and_mid_section_from_rest(am):
    obs = am.reset(0, harness.NOMINAL, 2)
    assert am.spec.tracked_points == ("tip", "mid") and am.spec.n_actuators == 6
    assert tuple(obs.shape) == (2, 2, 3)
    np.testing.assert_allclose(obs[:, 0].numpy(), np.tile(am.spec.rest_position, (2, 1)), atol=1e-12)
    assert -0.21 < float(obs[0, 1, 2]) < -0.20 and -0.41 < float(obs[0, 0, 2]) < -0.40
    # A proximal chamber swings the mid-section and, further, the tip; a distal one swings the
    # tip, and the mid-section leans a little the other way under the moved weight.
    u = torch.zeros(2, 6, dtype=F64)
    u[0, 0], u[1, 3] = 60.0, 60.0
    for _ in range(30):
        obs = am.step(u)
    prox, dist = obs[0].numpy(), obs[1].numpy()
    assert prox[1, 0] < -0.02 and prox[0, 0] < prox[1, 0]
    assert dist[0, 0] < -0.05 and 0 < dist[1, 0] < 0.25 * abs(dist[0, 0])
    np.testing.assert_allclose(obs.numpy(), am.steady_state(u).numpy(), atol=2e-3)  # settled near its statics


def test_the_am_static_inverse_holds_reachable_tips(am):
    x = am.sample_reachable(6, np.random.default_rng(1))
    u = am.static_inverse(x)
    assert u.shape == (6, 6) and float(u.min()) >= 0 and float(u.max()) <= am.u_high
    np.testing.assert_allclose(am.steady_state(u)[:, 0].numpy(), x, atol=1e-4)


@pytest.mark.slow
def test_the_am_defaults_pass_their_stress_test_and_a_larger_step_is_refused(am):
    am._check_stable("nominal", 1.0, always=True)
    with pytest.raises(harness.UserError, match=r"integrator diverges \(dt_ms=0\.1\); lower dt_ms \(now 0\.1\)"):
        CosseratAMISupport(dt_ms=0.1)


@pytest.mark.slow
def test_the_am_rod_settles_where_the_static_solver_says():
    elastica()
    u = np.array([[0] * 6, [100, 0, 0, 0, 0, 0], [0, 0, 0, 100, 0, 0], [0, 60, 30, 30, 0, 60]], dtype=float)
    f = u * 4e3 * np.array([r.area for r in AM_RODS for _ in range(3)])
    expected = RodStatics(AM_RODS, gravity=9.81).solve(torch.tensor(f, dtype=F64), points=2)[:, 1:].numpy()
    rods = RodBatch(AM_RODS, elements=20, b=len(u), dt=6.25e-5, damping=6.0, gravity=9.81, shear_ratio=10.0)
    for _ in range(4000):  # 4 s, the forces held
        rods.actuate(f, 1.0)
        rods.advance(16)
    err_mm = np.abs(rods.ends() - expected).max(axis=(1, 2)) * 1000
    assert err_mm[0] < 0.05, err_mm  # straight: only the discretised stretch
    # Bent: the discretisation and the shear the solver leaves out, as on the I-Support's rod
    # (1.2 mm there), on an arm twice as long (3.1 mm with the proximal chamber at 4 bar).
    assert err_mm.max() < 4.0, err_mm


@pytest.mark.slow
def test_the_am_conforms_to_the_robot_contract(am):
    check_robot(am)
