"""``trpo-robust``: delta_m measured and simulated as thesis §6.4 describes, small trainings."""

from __future__ import annotations

import math

import pytest
import torch

from harness import UserError, datasets, suite
from harness.runner import RunRequest, run
from harness_plugins.controllers.settings import TRPORobustSettings
from harness_plugins.controllers.trpo_env import Task, make_torchrl_env, trajectory_bank
from harness_plugins.controllers.trpo_robust import DeltaEstimator, RobustCore, TRPORobustController, draw_delta
from harness_plugins.models.nets import FMANN, FMLSTM
from harness_plugins.robots.lstm_sim import LSTMSimulator
from harness_testplugin import LagArm

REST = torch.tensor([0.0, 0.0, -0.2])
STD = torch.tensor([0.01, 0.01, 0.01])


def _estimator(**kw) -> DeltaEstimator:
    return DeltaEstimator(1, REST, STD, TRPORobustSettings(**kw))


def test_the_ratio_is_measured_over_predicted_about_rest_and_keeps_its_last_value_near_rest():
    est = _estimator(filter="none")
    pred = REST + torch.tensor([[0.02, -0.01, -0.03]])
    meas = REST + 0.6 * (pred - REST)
    torch.testing.assert_close(est.update(meas, pred), torch.full((1, 3), 0.6))
    near = REST + torch.tensor([[0.0002, 0.02, -0.03]])  # x within 0.1 std of rest
    out = est.update(REST + torch.tensor([[0.0009, 0.016, -0.024]]), near)
    torch.testing.assert_close(out, torch.tensor([[0.6, 0.8, 0.8]]))  # x kept, no 0/0


def test_the_window_filter_is_the_least_squares_scale_and_ignores_zero_crossings():
    est = _estimator(filter="window", filter_steps=20)
    noise = torch.Generator().manual_seed(0)
    for t in range(60):
        pred = REST + 0.02 * torch.tensor([[math.cos(t / 5), math.sin(t / 5), -1.0]])
        meas = REST + 0.7 * (pred - REST) + 1e-4 * torch.randn(1, 3, generator=noise)
        out = est.update(meas, pred)
    torch.testing.assert_close(out, torch.full((1, 3), 0.7), atol=0.01, rtol=0)
    plain = _estimator(filter="none")
    worst = 0.0
    for t in range(60):  # the same signal, unfiltered: near a zero crossing the ratio is noise
        pred = REST + 0.02 * torch.tensor([[math.cos(t / 5), math.sin(t / 5), -1.0]])
        meas = REST + 0.7 * (pred - REST) + 1e-4 * torch.randn(1, 3, generator=noise)
        worst = max(worst, float((plain.update(meas, pred) - 0.7).abs().max()))
    assert worst > 0.02


def test_the_variants_draw_their_episodes():
    gen = torch.Generator().manual_seed(0)
    thesis = TRPORobustSettings(variant=1, delta_low=0.6, delta_high=1.0, per_axis=False)
    d1 = draw_delta(thesis, 1000, None, gen)
    assert float(d1.min()) >= 0.6 and float(d1.max()) <= 1.0 and torch.equal(d1[:, 0], d1[:, 2])
    default = draw_delta(TRPORobustSettings(), 1000, None, gen)  # per axis, about 1
    assert float(default.min()) >= 0.8 and float(default.max()) <= 1.2 and not torch.equal(default[:, 0], default[:, 2])
    d1a = draw_delta(TRPORobustSettings(variant=1, per_axis=True, delta_high=1.4), 1000, None, gen)
    assert not torch.equal(d1a[:, 0], d1a[:, 1]) and float(d1a.max()) > 1.0
    cal = torch.tensor([0.6, 0.62, 1.3])
    d3 = draw_delta(TRPORobustSettings(variant=3), 1000, cal, gen)
    rows = {tuple(r) for r in d3.tolist()}
    assert rows == {(1.0, 1.0, 1.0), tuple(cal.tolist())}
    with pytest.raises(UserError, match="delta_high"):
        TRPORobustSettings(delta_low=1.2, delta_high=1.0)


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("robust")
    ds = datasets.load(datasets.collect(LagArm(), "dynamic", 3000, d / "dynamic.mcap", progress=False))
    FMLSTM(horizon=2, epochs=40, batch_size=128).fit(ds, progress=False).save(d / "fm-lstm")
    FMANN(horizon=2, epochs=40, batch_size=128).fit(ds, progress=False).save(d / "fm-ann")
    return d


def _core(sim_dir, variant=1, n_envs=8, **kw):
    sim = LSTMSimulator(model=str(sim_dir / "fm-lstm"), simple=str(sim_dir / "fm-ann"))
    ds = datasets.load(sim_dir / "dynamic.mcap")
    pos = torch.as_tensor(ds.positions, dtype=torch.float32)
    cfg = TRPORobustSettings(variant=variant, n_envs=n_envs, steps_per_batch=8 * n_envs, **kw)
    task = Task(sim.spec, pos.mean(0), pos.std(0), cfg, n_extra=3)
    bank = trajectory_bank(sim.spec, ds.tip, 30, 60, 16, 0, include_rest=False)
    sim.reset(0, batch_size=n_envs)
    return RobustCore(sim, task, bank, cfg, torch.tensor([0.6, 0.6, 0.6]) if variant == 3 else None)


@pytest.mark.slow
def test_in_the_simulator_the_read_out_is_scaled_the_state_is_not_and_the_policy_sees_delta_m(sim_dir):
    core = _core(sim_dir, filter="none")
    core.reset()
    for _ in range(5):
        obs, *_ = core.step(torch.zeros(core.B, 3))
    sim = core.backend
    # the model's own state is the undisturbed arm (it does not compound the disturbance)
    torch.testing.assert_close(sim.hx[:, 0], sim.prediction)
    seen_x = sim._observe().reshape(core.B, -1)
    torch.testing.assert_close(seen_x, sim.rest + sim.scale * (sim.prediction - sim.rest))
    # the ratio measured in the simulator is the episode's delta_m, up to the coordinates near rest
    seen = obs[:, -3:] + 1.0
    close = (seen - core.delta).abs() < 1e-3
    assert close.float().mean() > 0.6, (seen, core.delta)


def test_rescale_shows_the_policy_the_arm_the_model_knows(sim_dir):
    """With ``rescale`` the positions and targets are divided by delta_m about rest: once the
    ratio is measured, a scaled arm tracking scaled targets looks like the model's arm
    tracking the targets unscaled (what the policy was trained on)."""
    core = _core(sim_dir, filter="none", rescale=True)
    core.reset()
    for _ in range(5):
        obs, *_ = core.step(0.3 * torch.ones(core.B, 3))
    task, sim, rest = core.task, core.backend, core.rest
    measured = core.estimator.estimate
    ok = ((measured - core.delta).abs() < 1e-4).all(dim=1)  # rows whose every axis is measured
    assert ok.sum() >= 2
    unscaled = task.unscaled(measured, rest, core._target(1), core.hist, core._target(0), core._preview(), core.err_avg)
    # the history is the model's own positions (the simulator's state), the targets moved with it
    torch.testing.assert_close(unscaled[1][ok, 0], sim.prediction[ok], atol=1e-5, rtol=0)
    d, tip = core.delta[ok], rest[:3]
    torch.testing.assert_close(unscaled[0][ok], tip + (core._target(1)[ok] - tip) / d, atol=1e-6, rtol=0)
    plain = task.observe(*unscaled[:3], core.tau_prev, measured - 1.0, unscaled[3], unscaled[4])
    torch.testing.assert_close(obs, plain)
    # a ratio through 0 (a coordinate crossing rest) is bounded, never an inf in the observation
    wild = torch.zeros(core.B, 3)
    assert torch.isfinite(task.unscaled(wild, rest, core._target(1), core.hist, core._target(0), None, None)[1]).all()


def test_variant_2_jitters_each_step_and_the_env_keeps_torchrl_specs(sim_dir):
    from torchrl.envs.utils import check_env_specs

    core = _core(sim_dir, variant=2, jitter=0.1, jitter_prob=1.0)
    env = make_torchrl_env(core)
    check_env_specs(env)
    core.reset()
    core.step(torch.zeros(core.B, 3))
    applied = core.backend.scale[:, :3]
    assert float((applied - core.delta).abs().max()) > 0 and float((applied - core.delta).abs().max()) <= 0.1 + 1e-6


SMALL = {"samples": 2000, "fm_epochs": 20, "steps": 4096, "n_envs": 16, "bank": 32, "n_min": 30, "n_max": 60}


@pytest.mark.slow
@pytest.mark.parametrize("variant", [1, 3])
def test_trpo_robust_trains_through_the_harness_and_runs_disturbed(tmp_path, variant):
    req = RunRequest(
        suite=suite.load("standard"),
        controller="trpo-robust",
        robot="test-arm",
        controller_config={**SMALL, "variant": variant, "filter": "window"},
        scenarios=("nominal", "payload-25g"),
    )
    _, results = run(req, tmp_path / "run", progress=False)
    assert [r.status for r in results] == ["ok"] * 6
    if variant == 3:  # measured on the arm (its static inverse, a circle, Eq. 6.12)
        from harness.artifacts import Cache

        cal = Cache().entries()[0]["delta_m_cal"]
        assert len(cal) == 3 and all(0.1 < v < 3 for v in cal)


def test_variant_3_without_a_static_inverse_needs_delta_m(tmp_path):
    ctl = TRPORobustController(variant=3)

    class NoInverse(LagArm):
        pass

    NoInverse.static_inverse = None  # type: ignore[assignment]
    with pytest.raises(UserError, match="--set delta_m"):
        ctl._calibrate(lambda: NoInverse(), 0)


def test_variant_3_refuses_a_calibration_scenario_the_arm_does_not_support_before_babbling(tmp_path):
    # the test arm has no stiffness scenario: its reset raised a ValueError, a traceback
    ctl = TRPORobustController(variant=3, calibration_scenario="stiffness-80")
    with pytest.raises(UserError, match="calibration_scenario stiffness-80, which test-arm does not support"):
        ctl.fit(LagArm, seed=0, workdir=tmp_path, progress=False)
    assert not list(tmp_path.iterdir())  # nothing babbled


def test_calibrate_delta_m_from_the_command_line(capsys):
    from harness.cli import main

    assert main(["calibrate", "delta-m", "--robot", "test-arm", "--scenario", "payload-25g", "--json"]) == 0
    import json

    found = json.loads(capsys.readouterr().out)
    # the test arm's weight only sags it along z: x and y keep their scale, z (below rest) grows
    assert abs(found["lsq"][0] - 1) < 0.02 and abs(found["lsq"][1] - 1) < 0.02 and found["lsq"][2] > 1
    assert main(["calibrate", "delta-m", "--robot", "test-arm", "--scenario", "stiffness-80"]) == 2
    assert "does not support scenario stiffness-80" in capsys.readouterr().err


def test_a_policy_keeps_its_action_scale_on_an_arm_with_a_higher_bound():
    import dataclasses

    spec = LagArm().spec
    task = Task(spec, torch.zeros(3), torch.ones(3), TRPORobustSettings(), n_extra=3)
    low, high = torch.tensor(spec.actuation_low), torch.tensor(spec.actuation_high)
    beyond = torch.full((1, spec.n_actuators), 1.5)  # past the training bound: clipped there
    torch.testing.assert_close(task.actuation(beyond)[0], high.float())
    wider = dataclasses.replace(spec, actuation_high=tuple(1.5 * h for h in spec.actuation_high))
    task.limit_to(wider)
    # the same action means the same command; only what lay past the old bound is let through
    torch.testing.assert_close(task.actuation(torch.zeros(1, spec.n_actuators))[0], ((low + high) / 2).float())
    torch.testing.assert_close(task.actuation(beyond)[0], (low + 1.25 * (high - low)).float())
    torch.testing.assert_close(task.actuation(torch.full((1, spec.n_actuators), 9.0))[0], 1.5 * high.float())


def test_calibrate_delta_m_plays_a_named_controller_or_the_robots_own_static_inverse(capsys, monkeypatch):
    """Without --controller the robot's own static inverse plays the circle; a named
    controller's actuations, recorded on the undisturbed arm, play it otherwise."""
    import json
    from typing import Protocol, runtime_checkable

    from harness import calibration_cli
    from harness.cli import main

    argv = ["calibrate", "delta-m", "--robot", "test-arm", "--scenario", "payload-25g", "--json"]
    assert main(argv) == 0
    own = json.loads(capsys.readouterr().out)
    assert main([*argv, "--controller", "test-inverse"]) == 0
    named = json.loads(capsys.readouterr().out)
    assert abs(named["lsq"][2] - own["lsq"][2]) < 0.05 and named["lsq"][2] > 1  # the same sag, by another plan

    @runtime_checkable
    class Nothing(Protocol):
        def no_such_method(self) -> None: ...

    monkeypatch.setattr(calibration_cli, "StaticInverse", Nothing)
    assert main(argv) == 2
    assert "test-arm has no static inverse" in capsys.readouterr().err
