"""The realistic twins i-support-r1 and am-i-support-r1: each effect on its own, the
generators, stability, and the calibration to the thesis (docs/robots.md)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import harness
from harness import calibration, plugins
from harness.testing import check_robot
from harness_plugins.robots import measurements
from harness_plugins.robots.realistic import I_SUPPORT_R1_MODULE, AMISupportR1, ISupportR1
from harness_plugins.robots.settings import ISupportR1Settings, RealisticEffects
from harness_plugins.robots.twins import ISupport

F64 = torch.float64
S = harness.Scenario.parse
# Every effect off: what remains is the clean physics of the r1 module.
OFF = {
    f: 0.0
    for f in RealisticEffects.names()
    if f not in ("drift_tau_s", "friction_mm", "creep_tau_s", "delay_s", "pressure_tau")
}


def _r1(**settings: float) -> ISupportR1:
    return ISupportR1(**{"noise_mm": 0.0, **OFF, **settings})


def _play(robot: harness.Robot, plan: np.ndarray, seed: int = 0, scenario: str = "nominal") -> np.ndarray:
    return calibration.play(robot, plan, seed=seed, scenario=S(scenario))[:, 0]


def _random_plan(k: int = 3, n: int = 30, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 100.0, size=(n, k))


@pytest.mark.slow
def test_registered_conformant_and_shaped_like_the_clean_twins() -> None:
    for name, clean in (("i-support-r1", "i-support"), ("am-i-support-r1", "am-i-support")):
        rec = plugins.get_robot(name)
        assert {"static_inverse", "sample_reachable"} <= set(rec.capabilities)
        robot = plugins.instantiate(rec, {})
        base = plugins.instantiate(plugins.get_robot(clean), {}).spec
        check_robot(robot)
        spec = robot.spec
        assert (spec.n_actuators, spec.tracked_points, spec.actuation_high) == (
            base.n_actuators,
            base.tracked_points,
            base.actuation_high,
        )
        # The clean twin's controller defaults, with §6.1's 20 % babbling on top.
        assert spec.training_defaults == {n: {**d, "delta": 0.2} for n, d in base.training_defaults.items()}
        assert spec.scenarios == base.scenarios
        # The calibration keys the cache: an arm at its defaults writes no settings, so a
        # model trained on the first calibration's defaults must not match this one.
        assert spec.extra["calibration"] == 2 and "settings" not in spec.extra
        assert spec.extra["units"] == base.extra["units"]


def test_with_every_effect_off_it_is_the_clean_physics_of_its_module() -> None:
    """The r1 step (delay queue, per-element lag, friction and creep hooks) reduces to the
    clean twin's closed form when the effects are off."""
    r1 = _r1(delay_s=0.05)
    clean = ISupport.__new__(ISupport)
    clean._init_isupport(ISupportR1Settings(noise_mm=0.0, delay_s=0.05), [I_SUPPORT_R1_MODULE], "r1-physics")
    plan = _random_plan()
    assert np.allclose(_play(r1, plan), _play(clean, plan), atol=1e-12)


def test_a_delay_longer_than_a_period_is_the_same_plan_one_period_later() -> None:
    plan = _random_plan()
    late = _play(_r1(delay_s=0.15), plan)
    early = _play(_r1(delay_s=0.05), np.vstack([np.zeros((1, 3)), plan[:-1]]))
    assert np.allclose(late, early, atol=1e-12)


def test_commands_are_quantised_to_the_box_resolution() -> None:
    robot = _r1(quantum=1.0)
    hold = np.full((20, 3), 0.0)
    hold[:, 0] = 30.4
    a = _play(robot, hold)
    hold[:, 0] = 30.0
    assert np.array_equal(a, _play(robot, hold))
    hold[:, 0] = 30.6
    assert not np.allclose(a, _play(robot, hold))


@pytest.mark.slow
def test_regulator_hysteresis_draws_a_loop_as_wide_as_its_play() -> None:
    """Alone, a play of half-width r shifts the pressure by r against the direction of
    travel: the slow-triangle loop (tip positions at the same command) is the static map
    over 2 r of pressure, and without it the loop closes."""
    none = measurements.hysteresis_mm(_r1(), period_s=120.0)
    narrow = measurements.hysteresis_mm(_r1(regulator_band_mbar=5.0), period_s=120.0)
    wide = measurements.hysteresis_mm(_r1(regulator_band_mbar=10.0), period_s=120.0)
    assert none < 1.5  # a 120 s triangle still lags (1 mm): the delay, the pressure lag, the arm
    assert narrow - none > 1.0 and (wide - none) == pytest.approx(2 * (narrow - none), rel=0.25)


@pytest.mark.slow
def test_braid_friction_draws_a_loop_and_its_force_never_exceeds_the_sliding_force() -> None:
    robot = _r1(friction_n=0.02)
    assert measurements.hysteresis_mm(robot, period_s=120.0) > 2.0
    robot.reset(0, harness.NOMINAL, 4)
    for u in _random_plan(n=40):
        robot.step(torch.as_tensor(np.tile(u, (4, 1))))
        assert float(robot._z.abs().max()) <= 0.02 + 1e-12


@pytest.mark.slow
def test_creep_moves_the_tip_during_a_hold_but_not_where_it_ends() -> None:
    """A standard linear solid keeps the long-term stiffness: a long hold ends at the clean
    static equilibrium, after creeping towards it from the instantaneous response."""
    robot = _r1(creep_ratio=0.3, creep_tau_s=5.0)
    assert measurements.creep_mm(robot, hold_s=30.0) > 1.0
    assert measurements.creep_mm(_r1(), hold_s=30.0) < 0.1
    hold = np.zeros((300, 3))
    hold[:, 0] = 60.0
    end = _play(robot, hold)[-1]
    assert np.allclose(end, robot.steady_state(hold[:1])[0, 0].numpy(), atol=0.2e-3)


@pytest.mark.slow
def test_process_noise_spreads_repeated_runs_and_the_tracker_never_moves_the_arm() -> None:
    plan = _random_plan(n=20)
    noisy = _r1(regulator_noise_mbar=3.0, drift_mbar=4.0, delay_jitter_s=0.02)
    assert measurements.repeatability_mm(noisy, repeats=6) > 0.2
    assert measurements.repeatability_mm(_r1(), repeats=3) < 1e-9  # no process noise: the same path
    # the sensor generator is separate: tracker noise and sampling jitter leave the arm's path alone
    quiet = ISupportR1(noise_mm=0.0, tracker_noise_mm_per_m_s=0.0, sampling_jitter_s=0.0)
    loud = ISupportR1(noise_mm=1.0, tracker_noise_mm_per_m_s=20.0, sampling_jitter_s=0.02)
    paths = []
    for robot in (quiet, loud):
        robot.reset(5, harness.NOMINAL, 2)
        for u in plan:
            robot.step(torch.as_tensor(np.tile(u, (2, 1))))
        paths.append(robot._q.clone())
    assert torch.equal(paths[0], paths[1])


def test_same_seed_same_numbers() -> None:
    robot = ISupportR1()
    plan = _random_plan(n=15)
    a, b, c = _play(robot, plan, seed=2), _play(robot, plan, seed=2), _play(robot, plan, seed=3)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_tracker_noise_grows_with_the_tips_speed() -> None:
    robot = _r1(noise_mm=0.15, tracker_noise_mm_per_m_s=20.0)
    robot.reset(0, harness.NOMINAL, 4000)
    still = robot.step(torch.zeros(4000, 3, dtype=F64))[:, 0] - torch.tensor(robot.spec.rest_position, dtype=F64)
    assert float(still.std()) == pytest.approx(0.15e-3, rel=0.1)
    u = torch.zeros(4000, 3, dtype=F64)
    u[:, 0] = 100.0
    robot.reset(0, harness.NOMINAL, 4000)
    robot.step(u)
    moving = robot.step(u)[:, 0]  # the arm swings at ~0.1 m/s: 2 mm more noise per axis
    truth = robot.arm.points(robot._q)[:, robot._track_idx[0]]
    assert float((moving - truth).std()) > 0.15e-3 + 1e-3


def test_sampling_jitter_reads_the_arm_slightly_before_the_tick() -> None:
    robot = _r1(sampling_jitter_s=0.02)
    u = torch.zeros(1, 3, dtype=F64)
    u[0, 0] = 100.0
    robot.reset(0, harness.NOMINAL, 1)
    robot.step(u)
    obs = robot.step(u)[0, 0]
    X = robot.arm.points(torch.stack([robot._q_before, robot._q]))[:, 0, -1]
    # on the segment between the last substep and the tick, closer to the tick than 0.02 / h
    t = float(((obs - X[1]) @ (X[0] - X[1])) / ((X[0] - X[1]) @ (X[0] - X[1])))
    assert 0.0 <= t <= 0.02 / robot.h + 1e-9 and float((obs - X[1]).norm()) > 0


@pytest.mark.slow
@pytest.mark.parametrize("cls", [ISupportR1, AMISupportR1])
def test_stable_under_bang_bang_with_every_scenario_family(cls: type) -> None:
    robot = cls()
    heavy = f"payload-{robot.max_payload_g:g}g"
    g = torch.Generator().manual_seed(0)
    for name in ("nominal", heavy, "stiffness-10", "chamber-leak-1-100", f"{heavy}-at-1s"):
        robot.reset(0, S(name), 8)
        for _ in range(50):
            u = (torch.rand(8, robot.spec.n_actuators, generator=g, dtype=F64) > 0.5).to(F64) * 100.0
            obs = robot.step(u)
        assert bool(torch.isfinite(obs).all())


def test_static_inverse_and_task_space_are_the_clean_statics() -> None:
    """Friction and creep leave the equilibria alone, so the exact inverse still holds a
    point when the effects are off and the long-term map is the clean one."""
    robot = _r1()
    targets = robot.sample_reachable(6, np.random.default_rng(0))
    u = robot.static_inverse(targets)
    assert torch.allclose(robot.steady_state(u)[:, 0], torch.as_tensor(targets), atol=1e-9)


# ---------------------------------------------------------------- calibration (docs/robots.md)


def test_i_support_r1_keeps_fig_6_10s_task_space_and_settles_within_two_seconds() -> None:
    robot = ISupportR1()
    tips = robot.sample_reachable(2000, np.random.default_rng(0))
    ext = (tips.max(0) - tips.min(0)) * 100.0
    assert np.all(np.abs(ext / np.array([15.0, 15.0, 10.0]) - 1.0) < 0.2)
    assert measurements.settle_time(robot, n=16) <= 2.0


def test_i_support_r1_damping_settings_set_its_modules_damping() -> None:
    """``c_bend`` / ``c_axial`` replace the module's damping: less damping, a longer settle."""
    default = ISupportR1().arm.modules[0]
    assert (default.c_bend, default.c_axial) == (I_SUPPORT_R1_MODULE.c_bend, I_SUPPORT_R1_MODULE.c_axial)
    soft = _r1(c_bend=1.0, c_axial=0.8)
    assert (soft.arm.modules[0].c_bend, soft.arm.modules[0].c_axial) == (1.0, 0.8)
    assert measurements.settle_time(soft, n=4) > measurements.settle_time(_r1(), n=4)


@pytest.mark.slow
def test_i_support_r1_payload_delta_m_is_the_thesis_0_6() -> None:
    """§6.4: a 25 g weight on the open-loop circle gave δm of about 0.6 (the clean twin: 0.8)."""
    dm = measurements.payload_delta_m(ISupportR1())
    assert dm.mean[0] == pytest.approx(0.6, abs=0.08) and dm.mean[1] == pytest.approx(0.6, abs=0.08)


def test_the_am_bench_module_is_built_for_a_delay_beyond_one_period() -> None:
    """Fig. 2.4's bench test runs one module without the effects: a realistic delay longer
    than a period (allowed on the -r1 twins, not on the clean ones) must not refuse it."""
    arm = AMISupportR1(delay_s=0.15)
    bench = arm.single_module(0)
    assert bench.delay_s == 0.05 and bench.spec.n_actuators == 3
    rest = bench.reset(seed=0)
    for _ in range(30):
        moved = bench.step(torch.full((1, 3), 50.0, dtype=F64))
    assert float((moved - rest).norm()) > 0.01  # the chambers extend the module
