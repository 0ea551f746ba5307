"""The ``real_time`` robot capability: what the runner asks of a robot on the wall clock,
through the contract alone (the runner imports nothing of the hardware package)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import harness
from harness import RobotRecord, hookimpl, plugins, suite
from harness.errors import PluginError
from harness.recording import read_messages
from harness.runner import RunRequest, run
from harness_testplugin import LagArm

SCHEMA = {"type": "object", "properties": {"step": {"type": "integer"}}}


class ClockArm(LagArm):
    """The test arm with the real_time capability, recording what the runner asked."""

    calls: list[tuple[str, object]] = []
    fail_case: str | None = None  # end_case(failed=False) returns this reason once
    cases = 0
    steps = 0

    def _step(self, actuation):
        self.steps += 1
        return super()._step(actuation)

    def log_channels(self):
        return {"/clock": ("test.Clock", SCHEMA)}

    def step_log(self):
        return {"/clock": {"step": self.steps}}

    def end_case(self, failed):
        ClockArm.calls.append(("end_case", failed))
        ClockArm.cases += 1
        if not failed and ClockArm.fail_case is not None and ClockArm.cases == 2:
            return ClockArm.fail_case
        return None

    def case_summary(self):
        return {"steps": self.steps}

    def exclusive(self):
        return False

    def close(self):
        ClockArm.calls.append(("close", None))


class HalfClock(LagArm):
    """Declares the capability but lacks most of it."""

    def end_case(self, failed):
        return None


def _register(records: list[RobotRecord]) -> None:
    class Extra:
        @hookimpl
        def harness_robots(self):
            return records

    plugins.registry().pm.register(Extra(), name="clock")
    plugins.registry().__init__(plugins.registry().pm, {})  # re-index with the extra plugin


@pytest.fixture(autouse=True)
def _fresh_calls():
    ClockArm.calls, ClockArm.fail_case, ClockArm.cases = [], None, 0


def test_a_real_time_robot_gets_its_channels_its_case_ends_and_its_summary(tmp_path):
    _register([RobotRecord("clock-arm", ClockArm, "a test arm on the clock", "1", ("static_inverse", "real_time"))])
    req = RunRequest(suite=suite.load("standard"), controller="test-inverse", robot="clock-arm")
    run_dir, results = run(req, tmp_path / "r", progress=False)
    assert [r.status for r in results] == ["ok"] * 3
    # end_case once per case, after the case, never for a case that did not end
    assert [c for c in ClockArm.calls if c[0] == "end_case"] == [("end_case", False)] * 3
    saved = json.loads((run_dir / "results.json").read_text())
    rows = saved["cases"] if isinstance(saved, dict) else saved
    assert all(row["timing"]["steps"] > 0 for row in rows)
    # every step's message is on the robot's own channel, beside the harness's
    log = run_dir / results[0].log
    clock = [m for topic, _, m in read_messages(log, ["/clock"])]
    steps = [m for topic, _, m in read_messages(log, ["/step", "/lead_in"])]
    assert len(clock) == len(steps) == 230
    assert [m["step"] for m in clock] == list(range(clock[0]["step"], clock[0]["step"] + 230))


def test_a_reason_from_end_case_fails_that_case_and_a_failed_case_is_ended_once(tmp_path):
    ClockArm.fail_case = "47 overruns of 230 steps"
    _register([RobotRecord("clock-arm", ClockArm, "a test arm on the clock", "1", ("static_inverse", "real_time"))])
    req = RunRequest(suite=suite.load("standard"), controller="test-inverse", robot="clock-arm")
    _, results = run(req, tmp_path / "r", progress=False)
    assert [r.status for r in results] == ["ok", "failed", "ok"]
    assert results[1].error == "real-time: 47 overruns of 230 steps"
    assert results[1].log.endswith(".part")  # the log of a failed case stays partial
    ends = [c for c in ClockArm.calls if c[0] == "end_case"]
    assert ends == [("end_case", False)] * 3  # the failing end is not followed by a second one


def test_a_case_that_fails_mid_way_is_ended_with_failed_true(tmp_path):
    _register([RobotRecord("clock-arm", ClockArm, "a test arm on the clock", "1", ("static_inverse", "real_time"))])
    req = RunRequest(suite=suite.load("standard"), controller="test-boom", robot="clock-arm")
    _, results = run(req, tmp_path / "r", progress=False)
    failed = [r for r in results if r.status == "failed"]
    assert failed, "the boom controller fails on the circle"
    ends = [c[1] for c in ClockArm.calls if c[0] == "end_case"]
    assert len(ends) == 3 and ends.count(True) == len(failed)


class Broken(ClockArm):
    def end_case(self, failed):
        ClockArm.calls.append(("end_case", failed))
        raise OSError("port gone")

    def case_summary(self):
        raise KeyError("no timing")


def test_a_robot_whose_end_case_or_summary_raises_fails_the_case_not_the_run(tmp_path):
    _register([RobotRecord("broken-clock", Broken, "raises at the end", "1", ("static_inverse", "real_time"))])
    req = RunRequest(suite=suite.load("standard"), controller="test-inverse", robot="broken-clock")
    _, results = run(req, tmp_path / "r", progress=False)
    assert [r.status for r in results] == ["failed"] * 3
    assert results[0].error == "robot end_case failed: OSError: port gone"
    assert [c for c in ClockArm.calls if c[0] == "end_case"] == [("end_case", False)] * 3  # once a case, still


def test_a_robot_declaring_real_time_without_its_methods_is_refused_in_one_line():
    _register([RobotRecord("half-clock", HalfClock, "lacks the capability", "1", ("real_time",))])
    with pytest.raises(PluginError, match="declares capability 'real_time'.*RealTime"):
        plugins.instantiate(plugins.get_robot("half-clock"), {})


def test_the_protocol_is_public_and_the_runner_imports_no_hardware():
    assert harness.RealTime is harness.interfaces.RealTime
    assert "real_time" in harness.ROBOT_CAPABILITIES
    hardware = ("harness.hardware", "harness_plugins.hardware")  # the plugin, and its deprecated old path
    code = f"import harness.runner, sys; print(any(m.startswith({hardware!r}) for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_shipped_arms_declare_and_implement_it():
    from harness_plugins.hardware import HardwareRobot

    for name in ("i-support-hw", "am-i-support-hw"):
        assert "real_time" in plugins.get_robot(name).capabilities
    assert all(hasattr(HardwareRobot, m) for m in ("log_channels", "step_log", "end_case", "case_summary", "exclusive"))
    assert issubclass(HardwareRobot, harness.RealTime)
