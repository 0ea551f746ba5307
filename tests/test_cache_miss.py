"""A run that trains again because its inputs changed says what changed, before it trains."""

from __future__ import annotations

import pytest

from harness import runner, suite
from harness.runner import RunRequest

TINY = {"static_samples": 200, "ik_epochs": 2}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _run(out, robot_config=None, config=None):
    lines: list[str] = []
    req = RunRequest(
        suite=suite.load("standard"),
        controller="ik",
        robot="i-support",
        controller_config={**TINY, **(config or {})},
        robot_config=dict(robot_config or {}),
        scenarios=("nominal",),
    )
    runner.run(req, out, echo=lines.append, progress=False)
    return lines


@pytest.mark.slow  # four small trainings
def test_a_robot_setting_that_changes_the_cache_key_is_named_before_training(cache, tmp_path):
    first = _run(tmp_path / "a")
    assert not any("differs in" in line for line in first)  # an empty cache: nothing to explain
    assert any(line.startswith("training ik") for line in first)

    again = _run(tmp_path / "b")
    assert not any("differs in" in line or line.startswith("training") for line in again)  # a cache hit

    moved = _run(tmp_path / "c", robot_config={"pressure_tau": 0.3})
    why = [line for line in moved if "differs in" in line]
    assert len(why) == 1 and "robot spec field" in why[0] and "trains a new artifact" in why[0]
    assert moved.index(why[0]) < next(i for i, line in enumerate(moved) if line.startswith("training ik"))

    other = _run(tmp_path / "d", config={"ik_epochs": 3})
    why = [line for line in other if "differs in" in line]
    assert len(why) == 1 and "setting ik_epochs" in why[0]


BAD_RESET = """
import torch
from harness import Controller, ControllerRecord, hookimpl


class OneArgument(Controller):
    def reset(self, trajectory):  # not the contract's reset(spec, trajectory, seed, *, n_lead_in)
        self.n = 0

    def act(self, obs, target_next):
        return torch.zeros((1, 3), dtype=torch.float64)


@hookimpl
def harness_controllers():
    return [ControllerRecord("one-argument-reset", OneArgument, "reset with a wrong signature", "1")]
"""


def test_a_reset_that_cannot_take_the_contracts_arguments_stops_the_run_once(tmp_path, monkeypatch):
    import os
    import subprocess
    import sys

    (tmp_path / "bad_reset_plugin.py").write_text(BAD_RESET)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    env["HARNESS_PLUGINS"] = "bad_reset_plugin"
    env["HARNESS_CACHE_DIR"] = str(tmp_path / "cache")
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "harness.cli",
            "run",
            "suite",
            "standard",
            "--controller",
            "one-argument-reset",
            "--robot",
            "i-support",
            "--out",
            str(out),
            "--no-plots",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "reset(self, trajectory)" not in lines[0] and "reset(trajectory)" in lines[0]
    assert "Traceback" not in proc.stderr and not out.exists()  # refused before any case
