"""The ``rollout`` capability of the twins, the controllers' view of the robot, and the two
MPPI controllers that plan with it (``oracle``) or with a fitted forward model (``mppi``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import harness
from harness import datasets, plugins, suite
from harness.interfaces import RobotView
from harness.runner import RunRequest, check_compatible, run
from harness_plugins.controllers.mppi import MPPIController, Oracle, Planner, WindowPredictor
from harness_plugins.controllers.settings import OracleSettings, PlannerSettings
from harness_plugins.models.nets import FMLSTM
from harness_plugins.robots.lstm_sim import LSTMSimulator

F64 = torch.float64
TWINS = ("i-support", "am-i-support", "i-support-r1", "am-i-support-r1")
# Every effect of the realistic twins whose noise a rollout leaves out, off.
QUIET_R1 = {
    "noise_mm": 0.0,
    "regulator_noise_mbar": 0.0,
    "drift_mbar": 0.0,
    "delay_jitter_s": 0.0,
    "tracker_noise_mm_per_m_s": 0.0,
    "sampling_jitter_s": 0.0,
}


def _robot(name: str, **settings):
    return plugins.instantiate(plugins.get_robot(name), settings)


def _random_actuation(spec, g, *shape):
    hi = torch.tensor(spec.actuation_high, dtype=F64)
    return torch.rand(*shape, spec.n_actuators, generator=g, dtype=F64) * hi


def _warm(robot, scenario, steps=7):
    """A robot some steps into a case of ``scenario``, off its rest state."""
    robot.reset(4, scenario, 1)
    g = torch.Generator().manual_seed(11)
    for _ in range(steps):
        robot.step(_random_actuation(robot.spec, g, 1))
    return g


@pytest.mark.parametrize("name", TWINS)
def test_every_twin_declares_rollout(name):
    robot = _robot(name)
    assert "rollout" in plugins.get_robot(name).capabilities
    assert isinstance(robot, harness.Rollout)


@pytest.mark.parametrize(
    "name, quiet",
    [("i-support", {"noise_mm": 0.0}), ("am-i-support", {"noise_mm": 0.0}), ("i-support-r1", QUIET_R1)],
)
@pytest.mark.parametrize("scenario", ["nominal", "chamber-leak-1-30", "payload-25g-at-1s", "frame-shift-5"])
def test_a_rollout_reads_what_the_noiseless_robot_reads(name, quiet, scenario):
    # The rollout is the robot's own equations from its current state: on a twin whose noise
    # is off it predicts every candidate exactly as stepping that candidate would read,
    # the scenario's events (a leak growing, a weight hung at 1 s) included.
    robot = _robot(name, **quiet)
    g = _warm(robot, scenario)
    cand = _random_actuation(robot.spec, g, 3, 12)
    pred = robot.rollout(cand)
    assert pred.shape == (3, 12, robot.spec.n_points, 3)
    for i in range(3):
        copy = _robot(name, **quiet)
        _warm(copy, scenario)
        real = torch.stack([copy.step(cand[i : i + 1, h])[0] for h in range(12)])
        assert torch.allclose(pred[i], real, atol=1e-10, rtol=0), (name, scenario, i)
    # three different candidates take the arm to different places
    assert float((pred[0] - pred[1]).abs().max()) > 1e-4


@pytest.mark.parametrize("name", TWINS)
def test_a_rollout_leaves_the_robot_and_its_random_streams_as_they_were(name):
    # A case with rollouts in between reads the same numbers, bit for bit, as one without.
    scenario = "payload-25g-at-1s"
    a, b = _robot(name), _robot(name)
    ga, gb = _warm(a, scenario, 3), _warm(b, scenario, 3)
    for t in range(14):
        if t % 3 == 0:
            a.rollout(_random_actuation(a.spec, torch.Generator().manual_seed(t), 5, 4))
        u = _random_actuation(a.spec, ga, 1)
        assert torch.equal(u, _random_actuation(b.spec, gb, 1))
        assert torch.equal(a.step(u), b.step(u)), (name, t)


def test_a_rollout_refuses_what_it_cannot_play(isup):
    isup.reset(0, harness.NOMINAL, 1)
    with pytest.raises(ValueError, match=r"shape \(B, H, 3\)"):
        isup.rollout(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="NaN"):
        isup.rollout(torch.full((2, 3, 3), float("nan"), dtype=F64))
    isup.reset(0, harness.NOMINAL, 2)
    with pytest.raises(ValueError, match="batch of 2"):
        isup.rollout(torch.zeros(2, 3, 3, dtype=F64))


def test_the_view_of_a_robot_offers_only_what_the_controller_requires(isup):
    view = RobotView(isup, ("rollout",))
    assert view.spec is isup.spec
    isup.reset(0, harness.NOMINAL, 1)
    assert view.rollout(torch.zeros(1, 2, 3, dtype=F64)).shape == (1, 2, 1, 3)
    for name in ("step", "reset", "close", "static_inverse", "_q"):
        with pytest.raises(AttributeError, match="view of the robot has no"):
            getattr(view, name)
    assert not hasattr(RobotView(isup, ()), "rollout")


def test_the_oracle_is_refused_on_a_robot_without_rollout():
    with pytest.raises(harness.UserError, match="needs a robot with rollout; lstm-sim has none"):
        check_compatible("oracle", Oracle(), "lstm-sim")
    with pytest.raises(harness.UserError, match="plans on the robot it drives"):
        Oracle().reset(_robot("i-support").spec, np.zeros((5, 3)))


def test_the_planner_moves_a_lagged_point_onto_its_target():
    # MPPI on a known linear system: x' = x + 0.5 (B u - x), target a fixed point it can hold.
    spec = harness.RobotSpec(
        name="lag",
        n_actuators=2,
        actuation_low=(0.0, 0.0),
        actuation_high=(1.0, 1.0),
        tracked_points=("tip",),
    )
    B = torch.tensor([[0.02, 0.0], [0.0, 0.01], [0.0, 0.0]], dtype=F64)
    goal = np.array([0.012, 0.004, 0.0])
    state = torch.zeros(3, dtype=F64)

    def predict(cand):
        x = state.expand(cand.shape[0], -1)
        out = []
        for h in range(cand.shape[1]):
            x = x + 0.5 * (cand[:, h] @ B.T - x)
            out.append(x)
        return torch.stack(out, 1)[:, :, None, :]

    planner = Planner(PlannerSettings(candidates=128, plan_steps=6))
    planner.reset(spec, np.repeat(goal[None], 60, 0), seed=0)
    for _ in range(60):
        u = planner.step(predict)
        assert bool(((u >= 0) & (u <= 1)).all())
        state = state + 0.5 * (B @ u - state)
    assert float(np.linalg.norm(state.numpy() - goal)) < 2e-4  # within 0.2 mm of 12.6 mm away
    # the same seed plans the same commands
    p2 = Planner(PlannerSettings(candidates=128, plan_steps=6))
    p2.reset(spec, np.repeat(goal[None], 60, 0), seed=0)
    planner.reset(spec, np.repeat(goal[None], 60, 0), seed=0)
    state = torch.zeros(3, dtype=F64)
    assert torch.equal(planner.step(predict), p2.step(predict))


TINY_SUITE = {
    "suite": {"name": "tiny", "seeds": [0], "scenarios": ["nominal", "payload-25g"], "lead_in_s": 1.0},
    "cases": [{"trajectory": "circle-v1", "params": {"laps": 1, "points_per_lap": 30}}],
}


def _mean_errors(results):
    return {(r.scenario, r.trajectory): r.metrics["e_mean_mm"] for r in results}


def test_the_oracle_runs_through_the_harness_and_beats_the_exact_static_inverse(tmp_path):
    # On the twin, under a weight it was never told about, planning on the robot itself
    # (its delays and its payload included) tracks better than the exact static map.
    s = suite.from_dict(TINY_SUITE)
    _, oracle = run(
        RunRequest(suite=s, controller="oracle", robot="i-support", controller_config={"candidates": 64}),
        tmp_path / "oracle",
        progress=False,
    )
    _, static = run(
        RunRequest(suite=s, controller="static-inverse", robot="i-support"), tmp_path / "si", progress=False
    )
    assert [r.status for r in oracle] == ["ok", "ok"]
    mine, theirs = _mean_errors(oracle), _mean_errors(static)
    for key in mine:
        assert mine[key] < 0.7 * theirs[key], (key, mine[key], theirs[key])


# --------------------------------------------------------------------------- mppi


@pytest.fixture(scope="module")
def fm_dir(tmp_path_factory):
    from harness_testplugin import LagArm

    d = tmp_path_factory.mktemp("mppi")
    ds = datasets.load(datasets.collect(LagArm(), "dynamic", 2000, d / "dynamic.mcap", progress=False))
    FMLSTM(horizon=2, epochs=20, batch_size=128).fit(ds, progress=False).save(d / "fm-lstm")
    return d


def test_the_window_predictor_steps_as_the_lstm_simulator_does(fm_dir):
    # mppi's predictions from an observed past are the LSTM simulator's steps from that past.
    sim = LSTMSimulator(model=str(fm_dir / "fm-lstm"))
    pred = WindowPredictor(sim.fm)
    g = torch.Generator().manual_seed(0)
    hi = torch.tensor(sim.spec.actuation_high)
    obs = sim.reset(0, batch_size=1)
    pred.observe(obs.reshape(-1))
    for _ in range(6):  # a past of commands sent and positions observed
        u = torch.rand(1, sim.spec.n_actuators, generator=g) * hi
        pred.sent(u[0])
        obs = sim.step(u)
        pred.observe(obs.reshape(-1))
    cand = torch.rand(4, 5, sim.spec.n_actuators, generator=g) * hi
    out = pred(cand)
    state = (sim.hx.clone(), sim.hu.clone(), sim.proj.clone(), sim._oldest)
    for i in range(4):
        sim.hx, sim.hu, sim.proj, sim._oldest = state[0].clone(), state[1].clone(), state[2].clone(), state[3]
        real = torch.stack([sim.step(cand[i : i + 1, h])[0] for h in range(5)])
        assert torch.allclose(out[i], real, atol=1e-5), i


def test_mppi_trains_its_forward_model_and_tracks_through_the_harness(tmp_path):
    small = {"samples": 2000, "fm_epochs": 20, "horizon": 2}
    planner = {"candidates": 256, "noise": 0.05, "correlation": 0.9, "iterations": 2}
    s = suite.from_dict({**TINY_SUITE, "suite": {**TINY_SUITE["suite"], "scenarios": ["nominal"]}})
    run_dir, results = run(
        RunRequest(suite=s, controller="mppi", robot="test-arm", controller_config={**small, **planner}),
        tmp_path / "m",
        progress=False,
    )
    _, exact = run(RunRequest(suite=s, controller="test-inverse", robot="test-arm"), tmp_path / "x", progress=False)
    assert [r.status for r in results] == ["ok"]
    artifact = [line for line in (run_dir / "config.toml").read_text().splitlines() if line.startswith("artifact = ")]
    assert artifact
    # test-arm is a first-order lag: planning through the fitted model beats its exact
    # static inverse, which ignores the lag
    assert results[0].metrics["e_mean_mm"] < 0.75 * exact[0].metrics["e_mean_mm"]
    # the planner's settings are run-time ones: changing them reuses the trained model
    again, _ = run(
        RunRequest(suite=s, controller="mppi", robot="test-arm", controller_config={**small, "candidates": 32}),
        tmp_path / "m2",
        progress=False,
    )
    assert [
        line for line in (again / "config.toml").read_text().splitlines() if line.startswith("artifact = ")
    ] == artifact


def test_mppi_babbles_as_trpo_does_on_each_robot():
    r1 = _robot("i-support-r1").spec
    assert MPPIController().babbling_delta(r1) == r1.babbling_delta == r1.training_defaults["trpo"]["delta"] == 0.2
    assert MPPIController().babbling_delta(_robot("i-support").spec) == 0.1
    assert MPPIController(delta=0.3).babbling_delta(r1) == 0.3


def test_planner_settings_refuse_what_would_not_fit():
    with pytest.raises(harness.SettingError, match="candidates x plan_steps"):
        OracleSettings(candidates=100_000, plan_steps=200)
    with pytest.raises(harness.SettingError, match="correlation"):
        OracleSettings(correlation=1.0)


def test_the_planners_settings_are_run_time_and_the_models_are_trained():
    from harness.settings import markdown_table
    from harness_plugins.controllers.settings import MPPISettings

    run_time = MPPISettings.run_time_settings()
    assert {"candidates", "plan_steps", "temperature", "noise"} <= run_time
    assert not run_time & {"samples", "delta", "horizon", "fm_epochs", "fm_batch", "fm_lr"}
    table = markdown_table(MPPISettings)
    assert (
        "| `candidates` |" in table
        and "keeps the trained artifact" in table.split("| `candidates` |")[1].split("\n")[0]
    )
    assert "keeps the trained artifact" not in table.split("| `samples` |")[1].split("\n")[0]
