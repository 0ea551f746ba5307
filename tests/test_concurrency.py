"""Several harness processes at once: one cache, one run directory, kills in between."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import cli_env

from harness.results import load_results

IK = ["--controller", "ik", "--robot", "test-arm", "--set", "static_samples=1500", "--set", "ik_epochs=20"]


def _spawn(args: list[str], cache: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(HARNESS_CACHE_DIR=str(cache)),
    )


@pytest.mark.slow
def test_three_processes_needing_one_artifact_train_it_once(tmp_path):
    cache = tmp_path / "cache"
    procs = [_spawn(["run", "suite", *IK, "--out", str(tmp_path / f"r{i}"), "--no-plots"], cache) for i in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [o[1] for o in outs]
    logs = "".join(o[0] + o[1] for o in outs)
    assert logs.count("training ik for test-arm") == 1
    assert logs.count("is building") >= 1  # somebody waited for the one that trained
    assert len([p for p in cache.iterdir() if p.is_dir() and not p.name.startswith(".")]) == 1
    rows = [load_results(tmp_path / f"r{i}") for i in range(3)]
    assert rows[0] == rows[1] == rows[2]  # the same artifact, so the same numbers


@pytest.mark.slow
def test_runs_racing_for_one_out_directory_lose_nothing(tmp_path):
    out = tmp_path / "r"
    args = ["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--out", str(out), "--no-plots"]
    procs = [_spawn(args, tmp_path / "cache") for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2, 2], [o[1] for o in outs]
    assert sum("already holds a run" in o[1] for o in outs) == 2
    assert [r["status"] for r in load_results(out)] == ["ok"] * 3


@pytest.mark.slow
def test_a_killed_training_resumes_and_a_held_lock_dies_with_its_process(tmp_path):
    cache = tmp_path / "cache"
    first = _spawn(["train", *IK], cache)
    deadline = time.monotonic() + 120
    while not any((cache / ".work").rglob("static.mcap")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    first.send_signal(signal.SIGKILL)
    first.communicate(timeout=60)
    again = _spawn(["train", *IK], cache)
    out, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert "resuming ik for test-arm" in out + err and "waiting" not in out + err
