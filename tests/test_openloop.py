"""The chapter-5 pipeline (ik, id) end to end on the test arm, small settings."""

import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import cli_env

from harness import datasets, suite
from harness.artifacts import Cache
from harness.runner import RunRequest, run

IK_SMALL = {"static_samples": 400, "ik_epochs": 60}
SMALL = {**IK_SMALL, "trajectories": 40, "id_epochs": 40, "test_trajectories": 5}


@pytest.mark.slow
def test_id_trains_through_the_harness_and_beats_ik(tmp_path):
    results = {}
    for name in ("ik", "id"):
        small = SMALL if name == "id" else IK_SMALL
        req = RunRequest(suite=suite.load("standard"), controller=name, robot="test-arm", controller_config=small)
        _, res = run(req, tmp_path / name, progress=False)
        assert [r.status for r in res] == ["ok"] * 3
        results[name] = np.mean([r.metrics["e_mean_mm"] for r in res])
    # the test arm lags (alpha 0.6): a static map misses, the inverse dynamics do not
    assert results["id"] < 0.5 * results["ik"], results
    entries = {e["name"]: e for e in Cache().entries()}
    art = entries["id"]["path"]
    played = datasets.load(f"{art}/trajectories.mcap")
    assert int(played.chain.max()) + 1 == 40
    lengths = np.bincount(played.chain.astype(int))
    assert sorted(set(lengths)) == [60, 90]  # half 60, half 90 points (§5.4)
    assert (tmp_path / "id" / "config.toml").read_text().count("artifact = ") == 1


@pytest.mark.slow
def test_an_interrupted_training_resumes_from_its_finished_steps(tmp_path, monkeypatch, capsys):
    from harness_plugins.controllers import openloop

    calls = []
    real = openloop.play_trajectories

    def dies(*a, **k):
        calls.append(1)
        raise KeyboardInterrupt

    monkeypatch.setattr(openloop, "play_trajectories", dies)
    req = RunRequest(suite=suite.load("standard"), controller="id", robot="test-arm", controller_config=SMALL)
    try:
        run(req, tmp_path / "a", progress=False)
    except KeyboardInterrupt:
        pass
    work = next((Cache().root / ".work").iterdir())
    assert (work / "static.done").exists() and (work / "ik" / "meta.json").exists()
    ik_mtime = (work / "ik" / "meta.json").stat().st_mtime
    monkeypatch.setattr(openloop, "play_trajectories", real)
    capsys.readouterr()
    run(req, tmp_path / "b", progress=True)
    assert Cache().entries() and not (Cache().root / ".work" / work.name).exists()
    assert calls == [1]
    # the resumed pipeline numbers every step, says which were done already, and what each will do
    stages = [ln for ln in capsys.readouterr().err.splitlines() if re.match(r"\[\d/4\] ", ln)]
    assert [ln.split(":")[0] for ln in stages] == [
        "[1/4] collect static babbling",
        "[2/4] fit ik-ann",
        "[3/4] play the IK's splines on the robot",
        "[4/4] fit id-lstm",
    ]
    assert "done already" in stages[0] and "done already" in stages[1]
    assert "40 random splines" in stages[2] and "at most 40 epochs, 5 splines held out whole" in stages[3]
    entry = Cache().entries()[0]["path"]
    assert abs(__import__("os").stat(f"{entry}/ik/meta.json").st_mtime - ik_mtime) < 1e-6  # not refitted


@pytest.mark.slow
def test_collect_fit_sweep_and_train_from_the_command_line(tmp_path):
    env = cli_env(HARNESS_CACHE_DIR=str(tmp_path / "cache"))

    def sh(*args):
        return subprocess.run(
            [sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, env=env, timeout=600
        )

    out = sh("collect", "dynamic", "--robot", "test-arm", "--samples", "1000", "--out", str(tmp_path / "d.mcap"))
    assert out.returncode == 0, out.stderr
    assert "1000 dynamic samples" in out.stdout
    again = sh("collect", "dynamic", "--robot", "test-arm", "--samples", "1000", "--out", str(tmp_path / "d.mcap"))
    assert again.returncode == 2 and "--resume" in again.stderr
    out = sh("fit", "fm-lstm", "--data", str(tmp_path / "d.mcap"), "--out", str(tmp_path / "m"), "--set", "epochs=3")
    assert out.returncode == 0 and "tip_mean_mm" in out.stdout, out.stderr
    out = sh(
        "models",
        "sweep",
        "fm-ann",
        "--data",
        str(tmp_path / "d.mcap"),
        "--horizons",
        "1",
        "2",
        "--set",
        "epochs=3",
        "--out",
        str(tmp_path / "t.csv"),
    )
    assert out.returncode == 0 and "Tip mean [mm]" in out.stdout, out.stderr
    out = sh("models", "sweep", "id-lstm", "--robot", "test-arm")
    assert out.returncode == 2 and "trajectories.mcap" in out.stderr
    out = sh("fit", "fm-lstm", "--data", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "m2"))
    assert out.returncode == 2 and "does not exist" in out.stderr
    args = [f"--set={k}={v}" for k, v in IK_SMALL.items()]
    out = sh("train", "--controller", "ik", "--robot", "test-arm", *args)
    assert out.returncode == 0, out.stderr
    assert "learning curve" in out.stdout
    held_out = r"ik, held-out error: actuation \d+\.\d\d ± \d+\.\d\d % of the range \(over \d+ held-out"
    assert re.search(held_out, out.stdout), out.stdout
    listed = sh("cache", "list")  # the figure is part of the entry, covered by its hashes
    assert listed.returncode == 0 and "controller-ik-" in listed.stdout, listed.stderr
    assert "DAMAGED" not in listed.stdout, listed.stdout
    out = sh("train", "--controller", "static-inverse", "--robot", "test-arm")
    assert out.returncode == 2 and "nothing to train" in out.stderr


@pytest.mark.slow
def test_each_seed_of_a_run_trains_its_own_artifact(tmp_path):
    import tomllib
    from pathlib import Path

    from harness import suite
    from harness.artifacts import Cache
    from harness.runner import RunRequest, read_config, run

    one = suite.from_dict(
        {
            "suite": {"name": "one", "seeds": [0]},
            "cases": [{"trajectory": "circle-v1", "params": {"points_per_lap": 20}}],
        },
        "t",
        suite.known_trajectories(),
    )

    def request(seeds, artifact=None):
        return RunRequest(
            suite=one, controller="ik", robot="test-arm", controller_config=IK_SMALL, seeds=seeds, artifact=artifact
        )

    run_dir, results = run(request((3, 4)), tmp_path / "run", progress=False)
    assert sorted(e["seed"] for e in Cache().entries()) == [3, 4]
    written = tomllib.loads((run_dir / "config.toml").read_text())["run"]
    assert len(written["artifacts"]) == 2 and written["artifact"] == written["artifacts"][0]
    assert read_config(run_dir).seeds == (3, 4)
    # each seed's cases ran with that seed's network: the numbers of a run of that seed alone
    alone = {s: run(request((s,)), tmp_path / f"alone{s}", progress=False)[1][0].metrics["e_mean_mm"] for s in (3, 4)}
    assert {r.seed: r.metrics["e_mean_mm"] for r in results} == alone
    assert alone[3] != alone[4]
    # --artifact: one network for every seed, nothing trained
    _, given = run(request((3, 4), Path(written["artifacts"][0])), tmp_path / "given", progress=False)
    assert len(Cache().entries()) == 2 and [r.metrics["e_mean_mm"] for r in given] == [alone[3]] * 2


def test_the_largest_seed_keeps_every_derived_seed_in_range(tmp_path, monkeypatch):
    from harness import MAX_SEED
    from harness_plugins.controllers import openloop
    from harness_testplugin import LagArm

    seeds = {"spline": [], "reset": []}
    spline = openloop.trajs.random_spline

    def recording_spline(spec, *, seed, **kw):
        seeds["spline"].append(seed)
        return spline(spec, seed=seed, **kw)

    class RecordingArm(LagArm):
        def _reset(self, seed, scenario, batch_size):
            seeds["reset"].append(seed)
            return super()._reset(seed, scenario, batch_size)

    monkeypatch.setattr(openloop.trajs, "random_spline", recording_spline)
    tiny = {"static_samples": 100, "ik_epochs": 2, "trajectories": 20, "id_epochs": 2, "test_trajectories": 1}
    meta = openloop.IDController(**tiny).fit(RecordingArm, seed=MAX_SEED, workdir=tmp_path, progress=False)
    assert "id_test" in meta
    assert len(seeds["spline"]) == 20 and len(set(seeds["spline"])) == 20
    # every seed a generator got is one it accepts, and no suite's (the ID splines start at 10^6)
    assert all(openloop.TRAIN_SEED_BASE <= s <= MAX_SEED for s in seeds["spline"]), seeds["spline"]
    assert seeds["reset"] and all(0 <= s <= MAX_SEED for s in seeds["reset"]), seeds["reset"]
    # the seeds in everyday use keep today's formula, so their artifacts keep their numbers
    assert [openloop.train_spline_seed(2, i) for i in (0, 7)] == [1_020_000, 1_020_007]
