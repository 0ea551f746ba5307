"""The CI example runs as a script: green on the baseline's own controller, red on a worse one."""

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import cli_env

from harness import runner, suite
from harness.runner import RunRequest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "ci" / "ci-gate.sh"
# The script calls the `harness` command: the one installed beside this interpreter, activated or not.
PATH = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])


def _gate(tmp_path, controller):
    env = cli_env(CONTROLLER=controller, ROBOT="test-arm", BASELINE=str(tmp_path / "baseline"), PATH=PATH)
    return subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)


@pytest.mark.slow
def test_the_ci_gate_script(tmp_path):
    req = RunRequest(suite=suite.load("standard"), controller="test-inverse", robot="test-arm", seeds=(0, 1))
    runner.run(req, tmp_path / "baseline", progress=False)
    ok = _gate(tmp_path, "test-inverse")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "No case got worse." in (tmp_path / "gate.md").read_text()
    assert ET.parse(tmp_path / "gate.xml").getroot().get("failures") == "0"
    bad = _gate(tmp_path, "test-huge")
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert ET.parse(tmp_path / "gate.xml").getroot().get("failures") == "4"  # the three cases and the suite row


def test_the_ci_gate_script_refuses_missing_input_with_exit_2(tmp_path):
    # Exit 1 means "a case got worse": a misconfigured job must not read as a regression.
    def script(**extra):
        env = cli_env(**{"CONTROLLER": "test-inverse", "ROBOT": "test-arm", "PATH": PATH, **extra})
        return subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)

    out = script(BASELINE="")
    assert out.returncode == 2, out.stdout + out.stderr
    assert out.stderr.splitlines() == ["ci-gate.sh: error: set BASELINE (a committed run directory)"]
    assert not (tmp_path / "gate.md").exists()  # stopped before running anything
    out = script(BASELINE=str(tmp_path / "baseline"), PATH="/usr/bin:/bin")
    assert out.returncode == 2, out.stdout + out.stderr
    assert out.stderr.splitlines() == ["ci-gate.sh: error: no 'harness' command on PATH: install the harness first"]
