import numpy as np
import pytest
import torch

from harness import datasets
from harness.testing import check_robot
from harness_plugins.models.nets import FMANN, FMLSTM
from harness_plugins.robots.lstm_sim import LSTMSimulator
from harness_testplugin import LagArm


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    ds = datasets.load(datasets.collect(LagArm(noise_mm=0.05), "dynamic", 3000, d / "d.mcap", progress=False))
    FMLSTM(horizon=2, epochs=60, batch_size=128).fit(ds, progress=False).save(d / "lstm")
    FMANN(horizon=1, epochs=60, batch_size=128).fit(ds, progress=False).save(d / "ann")
    return d


@pytest.mark.slow
def test_the_simulator_conforms_and_keeps_the_source_spec(artifacts):
    sim = LSTMSimulator(str(artifacts / "lstm"))
    check_robot(sim)
    assert sim.spec.name == "test-arm" and sim.spec.n_actuators == 3


@pytest.mark.slow
def test_each_step_is_the_models_own_prediction(artifacts):
    sim = LSTMSimulator(str(artifacts / "lstm"))
    sim.reset(0, batch_size=4)
    g = torch.Generator().manual_seed(0)
    for _ in range(8):
        hx, hu = sim.hx.clone(), sim.hu.clone()
        a = torch.rand(4, 3, generator=g, dtype=torch.float64) * 100
        out = sim.step(a)
        ref = sim.fm.predict((hx, torch.cat([a.float()[:, None], hu[:, :-1]], dim=1)))
        torch.testing.assert_close(out[:, 0], ref, atol=1e-6, rtol=0)


def test_it_tracks_the_real_arm_it_learned(artifacts):
    sim, arm = LSTMSimulator(str(artifacts / "lstm")), LagArm()
    sim.reset(0), arm.reset(0)
    g = torch.Generator().manual_seed(1)
    errs = []
    a = torch.zeros(1, 3, dtype=torch.float64)
    for _ in range(60):  # a random walk like the babbling it learned from (Alg. 2)
        a = (a + (torch.rand(1, 3, generator=g, dtype=torch.float64) * 20 - 10)).clamp(0, 100)
        errs.append(float((sim.step(a)[0, 0].double() - arm.step(a)[0, 0]).norm()) * 1000)
    assert np.mean(errs) < 2.0  # open-loop drift of a learned model over 6 s, in mm


def test_partial_resets_and_the_alg_3_bridge(artifacts):
    sim = LSTMSimulator(str(artifacts / "lstm"), simple=str(artifacts / "ann"))
    sim.reset(0, batch_size=3)
    a = torch.full((3, 3), 30.0, dtype=torch.float64)
    for _ in range(5):
        sim.step(a)
    before = sim.hx.clone()
    start = torch.tensor([0.01, 0.0, -0.21]).expand(3, 3)
    sim.reset_history(start, mask=torch.tensor([False, True, False]))
    assert torch.equal(sim.hx[0], before[0]) and torch.allclose(sim.hx[1], start[1].expand(3, 3))
    assert sim._bridge.tolist() == [0, 2, 0]
    # a batch element restarted alone evolves like a fresh single simulator from the same past
    out = sim.step(a)
    solo = LSTMSimulator(str(artifacts / "lstm"), simple=str(artifacts / "ann"))
    solo.reset(0, batch_size=1)
    solo.reset_history(start[1:2])
    torch.testing.assert_close(out[1], solo.step(a[1:2])[0], atol=1e-6, rtol=0)


def test_controllers_for_the_simulator_train_on_the_arm_it_imitates(artifacts):
    from harness.runner import training_factory

    sim = LSTMSimulator(str(artifacts / "lstm"))
    made = training_factory("lstm-sim", sim.spec, lambda: sim, echo=lambda s: None)()
    assert isinstance(made, LagArm)
    assert training_factory("test-arm", made.spec, lambda: made)() is made


def test_typed_settings_refuse_bad_input_in_one_line(artifacts):
    import harness
    from harness import plugins

    rec = plugins.get_robot("lstm-sim")
    with pytest.raises(harness.UserError, match="needs a fitted fm-lstm artifact"):
        plugins.instantiate(rec, {})
    with pytest.raises(harness.SettingError, match="has no setting 'modle'"):
        plugins.instantiate(rec, {"modle": str(artifacts / "lstm")})
    with pytest.raises(harness.SettingError, match="noise_mm must be a number >= 0"):
        plugins.instantiate(rec, {"model": str(artifacts / "lstm"), "noise_mm": -1})
    sim = plugins.instantiate(rec, {"model": str(artifacts / "lstm"), "simple": str(artifacts / "ann")})
    assert sim.settings.simple == str(artifacts / "ann") and sim.simple is not None
    # the positional form the controllers use: LSTMSimulator(model_dir, simple_dir)
    assert LSTMSimulator(str(artifacts / "lstm"), str(artifacts / "ann")).settings == sim.settings
