"""Bad inputs of the learned models and the closed-loop pipelines (second fault-injection
pass): a horizon longer than the chains, an error scale that overflows the observation,
the largest seed. Each is refused in one line with exit 2 before any fitting or training,
or, where the input is valid, trains.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_bad_inputs import one_line_exit_2

from harness import MAX_SEED
from harness.artifacts import Cache
from harness.cli import main

# the tiny pipeline of tests/test_trpo.py, smaller still: it only has to get through
TINY_TRPO = {
    "samples": 200,
    "fm_epochs": 2,
    "horizon": 2,
    "steps": 32,
    "steps_per_batch": 32,
    "n_envs": 16,
    "bank": 4,
    "n_min": 10,
    "n_max": 20,
}


def _sets(settings: dict) -> list[str]:
    return [a for k, v in settings.items() for a in ("--set", f"{k}={v}")]


@pytest.fixture
def short_chains(tmp_path) -> Path:
    """200 dynamic samples of the test arm in 20 chains: 10 samples each."""
    data = tmp_path / "d.mcap"
    argv = ["collect", "dynamic", "--robot", "test-arm", "--samples", "200", "--chains", "20", "--out", data]
    assert main([str(a) for a in argv + ["--quiet"]]) == 0
    return data


@pytest.mark.parametrize("model", ["fm-ann", "fm-lstm", "id-ann", "id-lstm"])
def test_fit_refuses_a_horizon_longer_than_the_chains(capsys, tmp_path, short_chains, model):
    # a window is x_{t-T} .. x_{t+1}: T + 2 samples; chains of 10 hold T <= 8
    argv = ["fit", model, "--data", short_chains, "--out", tmp_path / "m", "--set", "horizon=9", "--quiet"]
    line = one_line_exit_2(capsys, argv, f"{model}: horizon 9 needs chains of at least 11 samples")
    assert "longest chain of the dataset has 10" in line and "horizon <= 8" in line
    assert not (tmp_path / "m").exists() and not list(tmp_path.glob(".m*"))


def test_fit_accepts_the_longest_horizon_the_chains_hold(capsys, tmp_path, short_chains):
    argv = ["fit", "fm-ann", "--data", short_chains, "--out", tmp_path / "m", "--set", "horizon=8", "--quiet"]
    assert main([str(a) for a in argv + ["--set", "epochs=2"]]) == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "m" / "meta.json").read_text())["test"]["n"] >= 1


def test_a_model_sweep_refuses_a_horizon_before_fitting_the_others(capsys, tmp_path, short_chains):
    argv = ["models", "sweep", "fm-ann", "--data", short_chains, "--horizons", "1", "30", "--out", tmp_path / "s.csv"]
    one_line_exit_2(capsys, [*argv, "--set", "epochs=2", "--quiet"], "fm-ann: horizon 30 needs chains of at least 32")
    assert "T=1" not in capsys.readouterr().out  # horizon 1 was not fitted first
    assert not (tmp_path / "s.csv").exists()


def test_id_models_refuse_more_test_chains_than_the_dataset_has(capsys, tmp_path, short_chains):
    argv = ["fit", "id-lstm", "--data", short_chains, "--out", tmp_path / "m", "--set", "test_chains=19", "--quiet"]
    one_line_exit_2(capsys, argv, "test_chains 19 holds out more trajectories than the dataset's 20 allow")


def test_a_forward_model_window_must_fit_in_a_split_block(capsys, tmp_path, short_chains):
    argv = ["fit", "fm-lstm", "--data", short_chains, "--out", tmp_path / "m", "--set", "horizon=9"]
    one_line_exit_2(capsys, [*argv, "--set", "block=10"], "block (10) must be at least horizon + 2 (11)")


@pytest.mark.parametrize("controller", ["trpo", "trpo-robust"])
@pytest.mark.parametrize(
    "sets, needle",
    [
        # episodes start T points into their spline (Alg. 3): the spline must be longer
        ({"horizon": 20, "n_min": 10, "n_max": 20}, "n_min (10) must be at least horizon + 2 (22)"),
        # dynamic babbling runs 10 chains: each must hold a window of the forward models
        ({"horizon": 20, "samples": 200}, "samples (200) must be at least 10 x (horizon + 2) (220)"),
        ({"horizon": 49}, "horizon must be an integer >= 0 and <= 48"),
        # e(t) / 1e-300 overflows float32: the observation would be inf
        ({"error_scale": 1e-300}, "error_scale must be a number (or empty) >= 0.0001 and <= 10"),
        ({"error_scale": 1e308}, "error_scale must be a number (or empty) >= 0.0001 and <= 10"),
        ({"bank": 1_000_000, "n_max": 10_000}, "bank x n_max (1000000 x 10000) must be at most 10000000"),
        ({"n_envs": 65_536, "n_max": 1000, "steps_per_batch": 65_536}, "n_envs x n_max"),
        ({"steps": 100}, "steps (100) must be at least steps_per_batch (1024)"),
        ({"reward_scale": 1e308}, "reward_scale must be a number > 0 and <= 1000"),
        ({"fvp_subsample": 10**30}, "fvp_subsample"),
    ],
)
def test_trpo_settings_that_would_fail_after_babbling_are_refused_first(capsys, sets, needle, controller):
    argv = ["train", "--controller", controller, "--robot", "test-arm", *_sets(sets), "--quiet"]
    one_line_exit_2(capsys, argv, needle)
    root = Cache().root
    assert not root.exists() or not any(root.rglob("*.mcap"))  # nothing babbled


def test_trpo_robust_refuses_a_calibration_scenario_it_cannot_parse(capsys):
    argv = ["train", "--controller", "trpo-robust", "--robot", "test-arm", "--set", "calibration_scenario=heavy"]
    one_line_exit_2(capsys, argv, "calibration_scenario: unknown scenario 'heavy'")


def test_the_largest_seed_trains_trpo(capsys):
    # the run's seed plus the setting's seed was 2 * MAX_SEED, refused after babbling and fitting
    argv = ["train", "--controller", "trpo", "--robot", "test-arm", "--seed", MAX_SEED]
    argv += _sets({**TINY_TRPO, "seed": MAX_SEED}) + ["--quiet"]
    assert main([str(a) for a in argv]) == 0, capsys.readouterr().err
    (entry,) = Cache().entries()
    policy = json.loads((Path(entry["path"]) / "policy.json").read_text())
    assert entry["seed"] == MAX_SEED
    assert 0 <= policy["trpo"]["seed"] <= MAX_SEED
