"""The I-Support and AM-I-Support twins: physics checks, scenarios, calibration to the thesis."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import harness
from harness import plugins
from harness.testing import check_robot
from harness_plugins.robots import measurements
from harness_plugins.robots.twins import AMISupport, ISupport

F64 = torch.float64
S = harness.Scenario.parse


def _hold(robot: harness.Robot, u: list[list[float]], seconds: float = 5.0, scenario: str = "nominal") -> np.ndarray:
    """Hold each actuation row (a batch) for ``seconds``; the final observation."""
    ua = torch.tensor(u, dtype=F64)
    robot.reset(0, S(scenario), len(u))
    for _ in range(int(round(seconds * 10))):
        obs = robot.step(ua)
    return obs.numpy()


# ---------------------------------------------------------------- registry, conformance


def test_registered_with_capabilities() -> None:
    for name in ("i-support", "am-i-support"):
        rec = plugins.get_robot(name)
        assert {"static_inverse", "sample_reachable"} <= set(rec.capabilities)
        robot = plugins.instantiate(rec, {"noise_mm": 0.1})
        assert robot.spec.name == name


@pytest.mark.parametrize("cls", [ISupport, AMISupport])
def test_conformance_kit(cls: type) -> None:
    check_robot(cls())


def test_specs() -> None:
    i, a = ISupport().spec, AMISupport().spec
    assert (i.n_actuators, i.tracked_points, i.actuation_high) == (3, ("tip",), (100.0,) * 3)
    assert (a.n_actuators, a.tracked_points, a.actuation_high) == (6, ("tip", "mid"), (100.0,) * 6)
    assert a.trajectory_size == pytest.approx(0.15)  # the thesis's AM circle radius (§6.5.4)
    for spec in (i, a):
        assert spec.rest_position[0] == 0.0 and spec.rest_position[1] == 0.0 and spec.rest_position[2] < 0


# ---------------------------------------------------------------- physics


@pytest.mark.parametrize("cls", [ISupport, AMISupport])
def test_zero_pressure_hangs_straight_at_rest(cls: type) -> None:
    robot = cls(noise_mm=0.0)
    obs = _hold(robot, [[0.0] * robot.spec.n_actuators], seconds=2.0)
    assert np.allclose(obs[0, 0], robot.spec.rest_position, atol=1e-9)
    assert np.allclose(obs[0, :, :2], 0.0, atol=1e-12)  # straight down: every point on the axis


def test_equal_pressures_only_elongate(isup: ISupport, am: AMISupport) -> None:
    obs = _hold(isup, [[60.0, 60.0, 60.0]])
    assert np.abs(obs[0, 0, :2]).max() < 1e-9
    assert obs[0, 0, 2] < isup.spec.rest_position[2] - 0.02
    obs = _hold(am, [[50.0] * 6])
    assert np.abs(obs[0, :, :2]).max() < 1e-9
    assert obs[0, 0, 2] < am.spec.rest_position[2] - 0.05


@pytest.mark.parametrize("chamber", [0, 1, 2])
def test_one_chamber_bends_away_from_itself(isup: ISupport, chamber: int) -> None:
    u = [0.0, 0.0, 0.0]
    u[chamber] = 80.0
    tip = _hold(isup, [u])[0, 0]
    psi = math.radians(120.0 * chamber)  # chambers at 0/120/240 deg
    direction = tip[:2] / np.linalg.norm(tip[:2])
    assert np.linalg.norm(tip[:2]) > 0.03
    assert direction @ np.array([math.cos(psi), math.sin(psi)]) == pytest.approx(-1.0, abs=1e-9)
    assert tip[2] > isup.spec.rest_position[2] - 0.03  # bending lifts, it does not only stretch


def test_am_mid_section_moves_less_than_the_tip(am: AMISupport) -> None:
    obs = _hold(am, [[80.0, 0.0, 0.0, 80.0, 0.0, 0.0]])
    tip, mid = obs[0, 0], obs[0, 1]
    assert np.linalg.norm(tip[:2]) > 2 * np.linalg.norm(mid[:2]) > 0.01
    assert tip[0] < 0 and mid[0] < 0  # both modules bend away from their chamber 1


def test_batch_equals_single_runs(isup: ISupport, am: AMISupport) -> None:
    for robot in (isup, am):
        g = torch.Generator().manual_seed(5)
        U = [torch.rand(3, robot.spec.n_actuators, generator=g, dtype=F64) * 100 for _ in range(12)]
        robot.reset(0, harness.NOMINAL, 3)
        batched = np.stack([robot.step(u).numpy() for u in U])
        for b in range(3):
            robot.reset(0, harness.NOMINAL, 1)
            single = np.stack([robot.step(u[b : b + 1]).numpy() for u in U])
            assert np.allclose(batched[:, b], single[:, 0], atol=1e-12)


def test_deterministic_for_a_seed_and_noisy_like_a_vicon() -> None:
    robot = ISupport()  # default noise: 0.15 mm
    u = torch.full((1, 3), 30.0, dtype=F64)

    def run(seed: int) -> np.ndarray:
        robot.reset(seed, harness.NOMINAL, 1)
        return np.stack([robot.step(u).numpy() for _ in range(5)])

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    robot.reset(0, harness.NOMINAL, 2000)
    noise = (robot.reset(1, harness.NOMINAL, 2000) - torch.tensor(robot.spec.rest_position, dtype=F64)).numpy()
    assert noise.std() == pytest.approx(0.15e-3, rel=0.1)


def _roll(robot: harness.Robot, U: list[torch.Tensor]) -> np.ndarray:
    robot.reset(0, harness.NOMINAL, U[0].shape[0])
    return np.stack([robot.step(u).numpy() for u in U])


def test_integrator_agrees_with_a_ten_times_finer_step() -> None:
    """Violent input (a new uniform random actuation every 0.1 s): still within 1 mm."""
    for cls in (ISupport, AMISupport):
        coarse, fine = cls(noise_mm=0.0), cls(noise_mm=0.0, substeps=50)
        g = torch.Generator().manual_seed(3)
        U = [torch.rand(4, coarse.spec.n_actuators, generator=g, dtype=F64) * 100 for _ in range(25)]

        assert np.abs(_roll(coarse, U) - _roll(fine, U)).max() < 1e-3


def test_divergence_raises_instead_of_returning_nan(monkeypatch: pytest.MonkeyPatch) -> None:
    """Whatever goes wrong inside the integrator, NaN never leaves the robot."""
    robot = ISupport(noise_mm=0.0)
    robot.reset(0, harness.NOMINAL, 1)
    monkeypatch.setattr(robot.arm, "substep", lambda q, v, p, h, dv=None, **kw: (q * float("nan"), v, v))
    with pytest.raises(FloatingPointError, match="diverged"):
        robot.step(torch.full((1, 3), 100.0, dtype=F64))


# ---------------------------------------------------------------- scenarios


def test_payload_makes_the_tip_sag(isup: ISupport) -> None:
    rest = isup.reset(0, S("payload-25g"), 1)[0, 0].numpy()
    assert rest[2] < isup.spec.rest_position[2] - 1e-3  # it starts hanging lower
    bent = _hold(isup, [[80.0, 0.0, 0.0]])[0, 0]
    loaded = _hold(isup, [[80.0, 0.0, 0.0]], scenario="payload-25g")[0, 0]
    assert loaded[2] < bent[2] - 1e-3
    assert abs(loaded[0]) < abs(bent[0])  # the weight also resists the bend


def test_chamber_loss_weakens_one_chamber(isup: ISupport) -> None:
    u = [[80.0, 0.0, 0.0]]
    nominal = _hold(isup, u)[0, 0]
    leaky = _hold(isup, u, scenario="chamber-loss-1-50")[0, 0]
    other = _hold(isup, u, scenario="chamber-loss-2-50")[0, 0]
    assert abs(leaky[0]) < 0.7 * abs(nominal[0])
    assert np.allclose(other, nominal, atol=1e-12)
    with pytest.raises(harness.UserError):
        isup.reset(0, S("chamber-loss-4-10"), 1)


def test_softer_body_bends_further(isup: ISupport) -> None:
    u = [[80.0, 0.0, 0.0]]
    assert abs(_hold(isup, u, scenario="stiffness-80")[0, 0, 0]) > abs(_hold(isup, u)[0, 0, 0]) + 2e-3


def test_sensor_noise_and_frame_shift(isup: ISupport) -> None:
    rest = np.asarray(isup.spec.rest_position)
    obs = isup.reset(0, S("frame-shift-5"), 1)[0, 0].numpy()
    assert np.allclose(obs - rest, [0.005, 0.0, 0.0], atol=1e-12)
    noisy = isup.reset(0, S("sensor-noise-2"), 4000).numpy()[:, 0] - rest
    assert noisy.std() == pytest.approx(2e-3, rel=0.05)
    assert np.allclose(isup.reset(0, harness.NOMINAL, 1)[0, 0].numpy(), rest)  # noise_mm=0 again


# ---------------------------------------------------------------- calibration (thesis numbers)


def _extents_cm(points: np.ndarray) -> np.ndarray:
    return (points.max(0) - points.min(0)) * 100.0


def test_i_support_task_space_is_about_15_by_15_by_10_cm(isup: ISupport) -> None:
    """Fig. 6.10, actuations 0-100 (steady states of uniform random actuations)."""
    tips = isup.sample_reachable(2000, np.random.default_rng(0))
    x, y, z = _extents_cm(tips)
    assert 14.0 < x < 17.0 and 13.0 < y < 17.0 and 8.5 < z < 11.5


def test_i_support_settles_within_two_seconds(isup: ISupport) -> None:
    """Alg. 1 pauses 2 s after each actuation for the oscillations to die out (§5.2)."""
    assert 0.5 <= measurements.settle_time(isup, n=16) <= 2.0


def test_i_support_static_inverse_at_10hz_misses_by_about_a_centimetre(isup: ISupport) -> None:
    """§5.5: the IK controller missed random trajectories by 10.6 mm; a twin with no
    dynamics would miss by ~1 mm, one that is not the I-Support by ~50 mm."""
    err = measurements.open_loop_error_mm(isup, n_trajectories=6)
    assert 8.0 < err < 15.0


def test_am_module_elongation_and_bending_match_fig_2_4(am: AMISupport) -> None:
    el, bend = measurements.module_extremes(am, 0)
    assert el == pytest.approx(47.0, abs=1.0)
    assert bend == pytest.approx(137.0, abs=2.0)
    el2, bend2 = measurements.module_extremes(am, 1)
    assert 0.9 < el2 / el < 0.99 and 0.9 < bend2 / bend < 0.99  # "slightly different" (Fig. 2.5)


def test_am_task_space_is_about_50_by_50_cm_and_the_mid_section_moves_much_less(am: AMISupport) -> None:
    """Fig. 6.11. The z extent comes out larger than the thesis's 17 cm (see docs/robots.md)."""
    u = np.random.default_rng(0).uniform(0.0, 100.0, size=(1000, 6))
    obs = am.steady_state(u).numpy()
    x, y, z = _extents_cm(obs[:, 0])
    mx, my, _ = _extents_cm(obs[:, 1])
    assert 44.0 < x < 56.0 and 40.0 < y < 56.0 and 15.0 < z < 30.0
    assert mx < 0.5 * x and my < 0.5 * y


def test_workspace_holds_the_benchmark_shapes_and_the_task_space(isup: ISupport, am: AMISupport) -> None:
    from harness import trajectories

    for robot in (isup, am):
        lo, hi = np.asarray(robot.spec.workspace_low), np.asarray(robot.spec.workspace_high)
        tips = robot.sample_reachable(500, np.random.default_rng(1))
        assert np.all((tips > lo) & (tips < hi))
        for shape in ("circle", "infinity", "star"):
            pts = getattr(trajectories, shape)(robot.spec)
            assert np.all((pts > lo) & (pts < hi))


def test_describe_measures_through_the_api() -> None:
    d = ISupport().describe()
    assert d["units"] == "digits"
    assert 14.0 < float(d["task_space_x_cm"]) < 17.0 and 8.5 < float(d["task_space_z_cm"]) < 11.5
    assert 0.5 <= float(d["settle_time_s"]) <= 2.0
    assert 8.0 < float(d["static_inverse_10hz_error_mm"]) < 15.0
