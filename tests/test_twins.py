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
from harness_plugins.robots.twins import AMISupport, ISupport, PCCTwin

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


@pytest.mark.parametrize("cls", [ISupport, pytest.param(AMISupport, marks=pytest.mark.slow)])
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


def _bang_bang(k: int, batch: int = 8, steps: int = 30, seed: int = 3) -> list[torch.Tensor]:
    """Every chamber switched between 0 and 100 at random every 100 ms: the most violent input."""
    g = torch.Generator().manual_seed(seed)
    return [(torch.rand(batch, k, generator=g, dtype=F64) > 0.5).to(F64) * 100.0 for _ in range(steps)]


@pytest.mark.slow
@pytest.mark.parametrize("cls, bound_mm", [(ISupport, 0.5), (AMISupport, 2.5)])
def test_integrator_under_bang_bang_inputs_is_second_order_and_near_a_fine_step(cls: type, bound_mm: float) -> None:
    """Measured: 0.41 mm (I-Support) and 1.95 mm (AM-I-Support) from a 20x finer step at
    the default 5 substeps; halving the step divides the distance by about 4."""
    U = _bang_bang(cls().spec.n_actuators)
    ref = _roll(cls(noise_mm=0.0, substeps=100), U)
    d5 = np.linalg.norm(_roll(cls(noise_mm=0.0), U) - ref, axis=-1).max()
    d10 = np.linalg.norm(_roll(cls(noise_mm=0.0, substeps=10), U) - ref, axis=-1).max()
    assert d5 < bound_mm * 1e-3
    assert 3.0 < d5 / d10 < 5.0


@pytest.mark.slow
def test_uniform_random_inputs_stay_within_half_a_millimetre_of_a_ten_times_finer_step() -> None:
    for cls in (ISupport, AMISupport):
        coarse, fine = cls(noise_mm=0.0), cls(noise_mm=0.0, substeps=50)
        g = torch.Generator().manual_seed(3)
        U = [torch.rand(4, coarse.spec.n_actuators, generator=g, dtype=F64) * 100 for _ in range(25)]
        assert np.abs(_roll(coarse, U) - _roll(fine, U)).max() < 0.5e-3


def test_without_damping_at_the_default_step_the_twin_is_refused_in_one_line() -> None:
    """The explicit terms of the integrator need damping (docs/robots.md): an undamped
    AM-I-Support diverges within a second at the default step, so it is never built."""
    with pytest.raises(harness.UserError) as info:
        plugins.instantiate(plugins.get_robot("am-i-support"), {"c_bend": 0.0, "c_axial": 0.0})
    msg = str(info.value)
    assert "\n" not in msg and "c_bend=0, c_axial=0" in msg and "diverges" in msg and "substeps" in msg


@pytest.mark.slow
def test_stable_non_default_settings_are_accepted_and_the_defaults_need_no_stress_test(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[str] = []
    real = PCCTwin._stress_test

    def spy(self: PCCTwin) -> float | None:
        calls.append(self.spec.name)
        return real(self)

    monkeypatch.setattr(PCCTwin, "_stress_test", spy)
    monkeypatch.setattr(PCCTwin, "_stable_checked", {})
    ISupport(), ISupport(substeps=20), ISupport(noise_mm=1.0, leak_ramp_s=5.0), AMISupport(substeps=8)
    assert calls == []  # defaults, finer steps of the defaults, read-out settings: nothing to check
    robot = AMISupport(c_bend=25.0, substeps=4)
    robot2 = AMISupport(c_bend=25.0, substeps=4)
    assert calls == ["am-i-support"]  # checked once per process
    for r in (robot, robot2):
        r.reset(0, harness.NOMINAL, 2)
        for u in _bang_bang(6, batch=2, steps=20):
            assert bool(torch.isfinite(r.step(u)).all())


@pytest.mark.slow
@pytest.mark.parametrize("cls", [ISupport, AMISupport])
def test_every_scenario_family_is_stable_under_bang_bang_at_the_default_step(cls: type) -> None:
    robot = cls(noise_mm=0.0)
    heavy = f"payload-{robot.max_payload_g:g}g"
    for name in (heavy, "stiffness-10", "stiffness-1000", "chamber-loss-1-100", f"{heavy}-at-1s", "chamber-leak-2-100"):
        robot.reset(0, S(name), 8)
        for u in _bang_bang(robot.spec.n_actuators, steps=60):
            obs = robot.step(u)
        assert bool(torch.isfinite(obs).all())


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


def _lateral(robot: harness.Robot, scenario: str, seconds: float, u: list[float]) -> np.ndarray:
    """The tip's distance from the axis (m) after each step of holding ``u``."""
    ua = torch.tensor([u], dtype=F64)
    robot.reset(0, S(scenario), 1)
    return np.array([float(robot.step(ua)[0, 0, :2].norm()) for _ in range(int(round(seconds * 10)))])


def test_chamber_leak_ramps_from_nothing_to_its_percent_over_leak_ramp_s() -> None:
    """chamber-leak-1-50 with a 4 s ramp: the first steps are the nominal arm's, the end is
    chamber-loss-1-50's equilibrium, and the bend fades steadily in between."""
    robot = ISupport(noise_mm=0.0, leak_ramp_s=4.0)
    u = [80.0, 0.0, 0.0]
    nominal = _lateral(robot, "nominal", 8.0, u)
    leak = _lateral(robot, "chamber-leak-1-50", 8.0, u)
    loss = _lateral(robot, "chamber-loss-1-50", 8.0, u)
    assert abs(leak[0] - nominal[0]) < 0.01 * nominal[0]  # 1.25 % of the loss in the first period
    assert leak[-1] == pytest.approx(loss[-1], abs=1e-5)  # 4 s after the ramp ended: the full loss
    settled = slice(20, 40)  # between 2 s and 4 s the arm follows the slow ramp
    assert np.all(np.diff(leak[settled]) < 0) and np.all(leak[settled] < nominal[settled])
    # half-way through the ramp, the bend is half-way between nominal and the full loss (linear in force)
    mid = 0.5 * (nominal[-1] + loss[-1])
    assert leak[20] == pytest.approx(mid, rel=0.1)


def test_leak_ramp_s_is_the_documented_case_length_by_default() -> None:
    assert ISupport().settings.leak_ramp_s == pytest.approx(23.0)  # 3 s lead-in + 200 points at 10 Hz


def test_payload_at_attaches_the_weight_at_its_time() -> None:
    robot = ISupport(noise_mm=0.0)
    u = [60.0, 0.0, 20.0]
    before, after = 2.0, 8.0
    free = _hold(robot, [u], seconds=before)
    early = _hold(robot, [u], seconds=before, scenario="payload-25g-at-2s")
    assert np.array_equal(free, early)  # nothing hangs yet during the first 2 s
    late = _hold(robot, [u], seconds=before + after, scenario="payload-25g-at-2s")
    loaded = _hold(robot, [u], seconds=before + after, scenario="payload-25g")
    assert np.allclose(late, loaded, atol=1e-6)  # 8 s later it hangs where the loaded arm does
    assert not np.allclose(late, _hold(robot, [u], seconds=before + after), atol=1e-3)


def test_attaching_a_weight_keeps_the_generalised_momentum() -> None:
    """The weight hangs still until caught: M_new v_new = M_old v_old at the attach."""
    robot = ISupport(noise_mm=0.0)
    robot.reset(0, S("payload-50g-at-0.3s"), 1)
    ua = torch.tensor([[100.0, 0.0, 0.0]], dtype=F64)
    for _ in range(3):
        robot.step(ua)
    q, v = robot._q.clone(), robot._v.clone()
    M_old, _, _ = robot.arm.dynamics(q, torch.zeros_like(v))
    robot._apply_events()
    M_new, _, _ = robot.arm.dynamics(q, torch.zeros_like(v))
    assert robot.arm.masses[-1] > 0.05  # the loaded arm
    assert torch.allclose(M_new @ robot._v[0], M_old @ v[0], atol=1e-12)
    assert float(robot._v.norm()) < float(v.norm())


@pytest.mark.parametrize(
    "name, needle",
    [
        ("chamber-leak-4-10", "chamber must be 1..3"),
        ("chamber-leak-1-150", "percent at most 100"),
        ("payload-500g-at-1s", "carries at most 200 g"),
        ("payload-900g", "carries at most 200 g"),
        ("stiffness-5", "must be in 10..1000"),
    ],
)
def test_scenario_parameters_the_twin_cannot_play_are_refused(isup: ISupport, name: str, needle: str) -> None:
    with pytest.raises(harness.UserError, match=needle):
        isup.reset(0, S(name), 1)


@pytest.mark.parametrize("text", ["payload-25g-at-s", "payload-25-at-2s", "chamber-leak-1", "chamber-leak-x-10"])
def test_malformed_scenario_names_are_refused(text: str) -> None:
    with pytest.raises(harness.UserError, match="unknown scenario"):
        S(text)


def test_the_new_families_are_listed_in_the_specs(isup: ISupport, am: AMISupport) -> None:
    for spec in (isup.spec, am.spec):
        assert {"chamber-leak", "payload-at"} <= set(spec.scenarios)
    assert S("payload-25g-at-4.5s").params == (("grams", 25.0), ("seconds", 4.5))
    assert S("chamber-leak-2-30").family == "chamber-leak"


@pytest.mark.slow
def test_malformed_scenarios_exit_2_with_one_line_from_the_command_line(tmp_path) -> None:
    import subprocess
    import sys

    from conftest import cli_env

    for scenario, needle in (("payload-25g-at-soon", "unknown scenario"), ("chamber-leak-9-10", "chamber must be")):
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "harness.cli",
                "run",
                "trajectory",
                "circle-v1",
                "--controller",
                "static-inverse",
                "--robot",
                "i-support",
                "--scenario",
                scenario,
                "--out",
                str(tmp_path / scenario),
                "--no-plots",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            env=cli_env(),
            timeout=300,
        )
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0]


# ---------------------------------------------------------------- settings and spec


def test_settings_are_typed_bounded_and_refused_in_one_line() -> None:
    rec = plugins.get_robot("i-support")
    for config, needle in (
        ({"substeps": 10**6}, "substeps must be an integer >= 2 and <= 100"),
        ({"noise_mm": "loud"}, "noise_mm must be a number"),
        ({"sustebs": 3}, "has no setting 'sustebs'"),
        ({"actuation_high": 300}, "actuation_high must be a number > 0 and <= 255"),
        ({"delay_s": 0.2}, "delay_s must be a number >= 0 and < 0.1"),
    ):
        with pytest.raises(harness.SettingError) as info:
            plugins.instantiate(rec, config)
        assert needle in str(info.value) and str(info.value).startswith("robot i-support ")
    rows = {r["name"]: r for r in plugins.describe(plugins.get_robot("am-i-support"))["settings"]}
    assert {"noise_mm", "substeps", "area", "c_bend", "leak_ramp_s"} <= set(rows)
    assert rows["substeps"]["range"] == ">= 2 and <= 100"


def test_settings_that_change_the_arm_change_its_spec_and_so_its_cached_artifacts(isup: ISupport) -> None:
    """The spec keys the artifact cache: another arm must never reuse a controller."""
    assert "settings" not in ISupport().spec.extra  # the defaults keep the spec they always had
    other = ISupport(pressure_tau=0.3, noise_mm=0.0)
    assert other.spec.extra["settings"] == {"pressure_tau": 0.3, "noise_mm": 0.0}
    assert other.spec.to_dict() != ISupport().spec.to_dict()


def test_a_higher_actuation_bound_for_a_payload() -> None:
    """§6.5.5 raised the box limit from 100 to 150 digits for the weighted test."""
    robot = plugins.instantiate(plugins.get_robot("i-support"), {"actuation_high": 150})
    assert robot.spec.actuation_high == (150.0,) * 3
    with pytest.raises(harness.SettingError, match="<= 100"):
        plugins.instantiate(plugins.get_robot("am-i-support"), {"actuation_high": 150})


def test_the_twins_declare_their_training_defaults_and_their_control_period(isup: ISupport, am: AMISupport) -> None:
    assert isup.spec.training_defaults["trpo"] == {"observation": "model3", "steps": 750_000}
    assert am.spec.training_defaults["trpo"] == {"observation": "model4", "steps": 1_000_000, "offset_jitter": 0.01}
    # trpo-robust: the same task, about 1.47 times the steps, without trpo's shifted episodes;
    # on the I-Support the policy sees the arm rescaled by delta_m (filtered over 20 steps)
    # and its own, smaller shifts
    isup_robust = {
        "observation": "model3",
        "steps": 1_100_000,
        "rescale": True,
        "filter_steps": 20,
        "offset_jitter": 0.002,
    }
    assert isup.spec.training_defaults["trpo-robust"] == isup_robust
    assert am.spec.training_defaults["trpo-robust"] == {"observation": "model4", "steps": 1_470_000}
    assert isup.spec.dt == pytest.approx(0.1) and isup.h == pytest.approx(isup.spec.dt / isup.substeps)
    assert ISupport(substeps=4).h == pytest.approx(0.025)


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


@pytest.mark.slow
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


@pytest.mark.slow
def test_describe_measures_through_the_api() -> None:
    d = ISupport().describe()
    assert d["units"] == "digits"
    assert 14.0 < float(d["task_space_x_cm"]) < 17.0 and 8.5 < float(d["task_space_z_cm"]) < 11.5
    assert 0.5 <= float(d["settle_time_s"]) <= 2.0
    assert 8.0 < float(d["static_inverse_10hz_error_mm"]) < 15.0
    # §6.4: a 25 g weight shrinks the open-loop circle to ~0.6 on the real arm; this twin: 0.8
    assert 0.75 < float(d["delta_m_25g_x"]) < 0.85 and 0.75 < float(d["delta_m_25g_y"]) < 0.85
