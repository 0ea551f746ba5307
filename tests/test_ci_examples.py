"""The CI example runs as a script: green on the baseline's own controller, red on a worse one."""

import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

from conftest import cli_env

from harness import runner, suite
from harness.runner import RunRequest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "ci" / "ci-gate.sh"


def _gate(tmp_path, controller):
    env = cli_env(CONTROLLER=controller, ROBOT="test-arm", BASELINE=str(tmp_path / "baseline"))
    return subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)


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
