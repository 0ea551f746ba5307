import dataclasses
import json
import pickle

import numpy as np
import pytest
import torch

from harness import UserError, datasets, modeling
from harness_plugins.models.nets import FMANN, FMLSTM, IDANN, IDLSTM, IKANN, block_split
from harness_testplugin import LagArm

FAST = {"epochs": 150, "patience": 20, "batch_size": 128}


@pytest.fixture(scope="module")
def dyn(tmp_path_factory):
    d = tmp_path_factory.mktemp("dyn")
    return datasets.load(datasets.collect(LagArm(noise_mm=0.05), "dynamic", 3000, d / "d.mcap", seed=0, progress=False))


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    d = tmp_path_factory.mktemp("fresh")
    return datasets.load(datasets.collect(LagArm(noise_mm=0.05), "dynamic", 1000, d / "d.mcap", seed=9, progress=False))


def test_splits_are_contiguous_blocks_in_the_thesis_proportions():
    chain = np.repeat(np.arange(4), 500)
    labels = block_split(chain, (0.75, 0.10, 0.15), seed=0, block=50)
    counts = np.bincount(labels) / len(labels)
    np.testing.assert_allclose(counts, [0.75, 0.10, 0.15], atol=0.03)
    assert np.count_nonzero(np.diff(labels)) <= 40  # changes only at block edges


@pytest.mark.slow
@pytest.mark.parametrize("cls", [FMANN, FMLSTM])
def test_forward_models_learn_the_dynamics_and_generalise_to_fresh_data(cls, dyn, fresh, tmp_path):
    m = cls(horizon=2, **FAST).fit(dyn, progress=False)
    test = m.meta["test"]
    # noise is 0.05 mm per axis on both x_t and x_t+1, so ~0.1 mm is the floor
    assert test["tip_mean_mm"] < 0.5
    m.save(tmp_path / "m")
    again = cls.load(tmp_path / "m")
    fresh_err = again.evaluate(fresh)
    assert fresh_err["tip_mean_mm"] < 0.5
    assert abs(fresh_err["tip_mean_mm"] - test["tip_mean_mm"]) < 0.2
    meta = json.loads((tmp_path / "m" / "meta.json").read_text())
    assert meta["model"] == cls.kind and meta["horizon"] == 2 and meta["dataset_sha256"] == dyn.sha256()
    assert meta["scalers"]["x"]["kind"] == "standard" and meta["robot_spec"]["name"] == "test-arm"


def test_save_load_gives_identical_predictions(dyn, tmp_path):
    m = FMLSTM(horizon=1, epochs=3).fit(dyn, progress=False)
    m.save(tmp_path / "m")
    hx, hu = torch.randn(5, 2, 3) * 0.01 + torch.tensor([0, 0, -0.2]), torch.rand(5, 2, 3) * 100
    assert torch.equal(m.predict((hx, hu)), FMLSTM.load(tmp_path / "m").predict((hx, hu)))


def test_a_tampered_artifact_is_refused(dyn, tmp_path):
    m = FMANN(horizon=1, epochs=2).fit(dyn, progress=False)
    m.save(tmp_path / "m")
    w = tmp_path / "m" / "weights.pt"
    w.write_bytes(pickle.dumps({"x": 1}, protocol=2))
    with pytest.raises(UserError, match="weights.pt does not match its hash"):
        FMANN.load(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "meta.json").read_text())
    meta["weights_sha256"] = __import__("hashlib").sha256(w.read_bytes()).hexdigest()
    (tmp_path / "m" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match="meta.json does not match its hash"):
        FMANN.load(tmp_path / "m")  # the metadata is covered as well
    # someone who rewrites every hash on purpose still cannot make the weights run code
    from harness.artifacts import write_manifest

    write_manifest(tmp_path / "m", ["meta.json", "weights.pt"])
    with pytest.raises(UserError, match="not a safe tensor file|does not hold"):
        FMANN.load(tmp_path / "m")


def test_an_artifact_for_another_robot_is_refused(dyn, tmp_path):
    from dataclasses import replace

    m = FMANN(horizon=1, epochs=2).fit(dyn, progress=False)
    m.save(tmp_path / "m")
    other = replace(dyn.spec, name="other-arm", n_actuators=2, actuation_low=(0.0, 0.0), actuation_high=(1.0, 1.0))
    with pytest.raises(UserError, match="trained for robot test-arm"):
        FMANN.load(tmp_path / "m", other)
    # the same arm under another name (a real arm built to the twin's spec) is accepted
    FMANN.load(tmp_path / "m", replace(dyn.spec, name="test-arm-hw", hardware=True))
    with pytest.raises(UserError, match="holds a fm-ann model, not fm-lstm"):
        FMLSTM.load(tmp_path / "m")


@pytest.mark.slow
def test_ik_learns_the_static_map(tmp_path):
    ds = datasets.load(datasets.collect(LagArm(), "static", 1000, tmp_path / "s.mcap", chains=2, progress=False))
    ik = IKANN(epochs=200, patience=30).fit(ds, progress=False)
    assert ik.meta["test"]["act_mean_pct"] < 2.0
    assert ik.meta["n_train"] > 0.8 * len(ds)  # the training split got its mid-points
    assert sum(p.numel() for p in ik.net.parameters()) == 3 * 64 + 64 + 64 * 3 + 3


@pytest.mark.slow
@pytest.mark.parametrize("cls", [IDANN, IDLSTM])
def test_inverse_dynamics_hold_out_whole_trajectories(cls, dyn):
    m = cls(horizon=1, test_chains=2, **FAST).fit(dyn, progress=False)
    assert m.meta["n_test"] > 0
    # the test arm's inverse dynamics are exact from x_t+1 and x_t: the error is the noise's
    assert m.meta["test"]["act_mean_pct"] < 3.0


def test_fit_cli_and_sweep_tables(dyn, tmp_path):
    path = datasets.collect(LagArm(noise_mm=0.05), "dynamic", 1000, tmp_path / "d.mcap", progress=False)
    rows = modeling.sweep(["fm-ann", "fm-lstm"], path, [0, 1], {"epochs": 3}, progress=False, echo=lambda s: None)
    assert [(r["model"], r["horizon"]) for r in rows] == [("fm-ann", 0), ("fm-ann", 1), ("fm-lstm", 0), ("fm-lstm", 1)]
    table = modeling.sweep_table(rows)
    assert "Tip mean [mm]" in table and "fm-lstm" in table
    modeling.write_csv(rows, tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_text().startswith("model,horizon,tip_mean_mm")


def test_the_longest_chain_is_the_longest_run_of_one_label():
    from harness_plugins.models.nets import longest_chain

    assert longest_chain(np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])) == 4
    assert longest_chain(np.array([3])) == 1 and longest_chain(np.array([], dtype=int)) == 0


@pytest.mark.parametrize("cls", [FMANN, FMLSTM, IDANN, IDLSTM])
def test_a_horizon_the_chains_cannot_hold_is_refused_before_fitting(cls, fresh):
    short = dataclasses.replace(fresh, chain=np.arange(len(fresh)) // 20)  # 50 chains of 20 samples
    model = cls(horizon=19, epochs=1)  # a window is x_{t-T} .. x_{t+1}: 21 samples
    with pytest.raises(UserError, match="horizon 19 needs chains of at least 21 samples and the longest chain"):
        model.fit(short, progress=False)
    assert model.net is None  # nothing was fitted
    cls(horizon=18).check_dataset(short)  # the longest horizon they hold


@pytest.mark.parametrize("cls", [FMANN, FMLSTM])
def test_a_fitted_model_refuses_to_evaluate_chains_shorter_than_its_window(cls, fresh):
    fitted = cls(horizon=1, epochs=1).fit(fresh, progress=False)
    pairs = dataclasses.replace(fresh, chain=np.arange(len(fresh)) // 2)
    with pytest.raises(UserError, match="at least 3 samples and the longest chain of the dataset has 2"):
        fitted.evaluate(pairs)


@pytest.mark.parametrize("cls", [FMANN, FMLSTM, IDLSTM])
def test_batches_whose_activations_would_not_fit_in_memory_are_refused_when_built(cls):
    steps = 5 if cls.recurrent else 1  # horizon 3: an LSTM unrolls over T + 2 samples
    limit = 2**26 // (4096 * steps)
    assert cls(hidden=4096, horizon=3, batch_size=limit).settings.batch_size == limit
    with pytest.raises(UserError, match="lower hidden or batch_size"):
        cls(hidden=4096, horizon=3, batch_size=limit + 1)


@pytest.mark.slow
def test_a_fit_that_stops_early_says_so_and_every_fit_ends_with_its_held_out_error(dyn, fresh, capsys):
    stopped = FMANN(horizon=1, epochs=150, patience=2, batch_size=128).fit(dyn)
    err = capsys.readouterr().err
    curve = stopped.meta["learning_curve"]
    run = stopped.meta["epochs_run"]
    assert run < 150, "patience 2 should stop this fit early"
    best = 1 + min(range(len(curve)), key=lambda i: curve[i]["val_loss"])
    assert (
        f"stopped early at epoch {run} of 150: the validation loss did not improve for 2 epochs (patience); "
        f"keeping the weights of epoch {best}"
    ) in err
    test = stopped.meta["test"]
    assert (
        f"fm-ann held-out error ({stopped.meta['n_test']} test windows): "
        f"tip {test['tip_mean_mm']:.2f} ± {test['tip_std_mm']:.2f} mm one step ahead"
    ) in err.splitlines()[-1]

    full = IKANN(epochs=3).fit(fresh)  # runs every epoch: no early-stop line, the error in % of the range
    err = capsys.readouterr().err
    test = full.meta["test"]
    assert "stopped early" not in err
    assert err.splitlines()[-1] == (
        f"  ik-ann held-out error ({full.meta['n_test']} test windows): "
        f"{test['act_mean_pct']:.2f} ± {test['act_std_pct']:.2f} % of the actuation range"
    )
    FMANN(horizon=1, epochs=2).fit(fresh, progress=False)
    assert capsys.readouterr().err == ""  # quiet means quiet


def test_a_fit_saved_into_a_folder_appears_only_whole_and_replaces_a_half_one(dyn, tmp_path):
    """What a resumed pipeline takes for done (a model folder's meta.json) is written only
    once the model is whole: saved beside as NAME.part, then renamed."""
    from harness_plugins.models.nets import fit_into

    target = tmp_path / "fm-ann"
    target.mkdir()
    (target / "meta.json").write_text("{}")  # what an interrupted save left
    fit_into(FMANN(horizon=2, epochs=2, batch_size=128), dyn, target, progress=False)
    assert json.loads((target / "meta.json").read_text())["model"] == "fm-ann"
    FMANN.load(target)  # whole: its manifest covers meta and weights
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fm-ann"]

    class Boom(FMANN):
        def save(self, directory):
            super().save(directory)
            raise KeyboardInterrupt  # an interruption after the files, before the rename

    with pytest.raises(KeyboardInterrupt):
        fit_into(Boom(horizon=2, epochs=2, batch_size=128), dyn, tmp_path / "fm-lstm", progress=False)
    assert not (tmp_path / "fm-lstm").exists()
