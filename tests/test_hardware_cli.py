"""The hardware path from the command line, against the simulated rig: a killed process, Ctrl-C
(exit 130), SIGTERM (exit 143), collection, calibration, the rig command itself, and an
install without the extra."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import cli_env, sigint_default

from harness_plugins.hardware import FrameTransform, load_frame
from harness_plugins.hardware.rig import Rig, RigOptions

HARNESS = [sys.executable, "-m", "harness.cli"]


def popen(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        cmd, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default
    )


@pytest.fixture
def rig():
    r = Rig(RigOptions(watchdog_s=0.5)).start()
    yield r
    r.close()


def robot_args(rig: Rig, **extra: object) -> list[str]:
    # overrun_ms, command_jitter_ms: these tests are about signals and files, not about a busy machine's timing.
    relaxed = {"overrun_ms": 60.0, "command_jitter_ms": 60.0}
    settings = {**rig.robot_settings(), "reset_settle_s": 0.3, **relaxed, **extra}
    return [a for k, v in settings.items() for a in ("--robot-set", f"{k}={v}")]


def suite_file(tmp_path: Path, points: tuple[int, ...] = (12, 300)) -> Path:
    """A first short case, then a long one (to be interrupted)."""
    text = '[suite]\nname = "hw-cli"\nseeds = [0]\nscenarios = ["nominal"]\nlead_in_s = 0.3\n'
    for p in points:
        text += (
            f'[[cases]]\nname = "circle-{p}"\ntrajectory = "circle-v1"\nparams = {{ laps = 1, points_per_lap = {p} }}\n'
        )
    path = tmp_path / "suite.toml"
    path.write_text(text)
    return path


def start_run(rig: Rig, tmp_path: Path, controller: str = "test-inverse") -> subprocess.Popen:
    cmd = [*HARNESS, "run", "suite", str(suite_file(tmp_path)), "--controller", controller, "--robot", "i-support-hw"]
    cmd += [*robot_args(rig), "--out", str(tmp_path / "run"), "--no-plots", "--quiet"]
    return popen(cmd)


def wait_for(condition, timeout: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def wait_for_second_case(rig: Rig, tmp_path: Path) -> None:
    """Until the first case is on disk and the second has sent ten commands."""
    results = tmp_path / "run" / "results.csv"
    wait_for(lambda: results.exists() and len(results.read_text().splitlines()) >= 2, what="the first case")
    mark = len(rig.box.events("set"))
    wait_for(lambda: len(rig.box.events("set")) > mark + 10, what="the second case")


@pytest.mark.slow
def test_a_killed_harness_is_vented_by_the_box_watchdog(rig, tmp_path):
    proc = start_run(rig, tmp_path)
    try:
        wait_for(lambda: len(rig.box.events("set")) > 40, what="the run to command the arm")
        assert any(d > 0 for d in rig.box.logic.outputs)  # the arm is pressurised
        proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        proc.wait(10)
        wait_for(lambda: rig.box.events("trip"), timeout=3.0, what="the watchdog")
    finally:
        if proc.poll() is None:
            proc.kill()
    trip = rig.box.events("trip")[0]
    last_command = [e for e in rig.box.events("set") if e.t < trip.t][-1]
    silent, after_kill = trip.t - last_command.t, trip.t - t_kill
    print(f"\nSIGKILL: vented {after_kill * 1000:.0f} ms after the kill, {silent * 1000:.0f} ms after the last command")
    assert 0.5 < silent < 0.5 + 0.05  # the watchdog's 500 ms, polled every few ms
    assert after_kill < 0.55
    assert trip.digits == (0, 0, 0) and rig.box.logic.outputs == [0, 0, 0]


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_an_interrupt_vents_at_once_keeps_finished_cases_and_exits_130_or_143(rig, tmp_path, sig, code, word):
    proc = start_run(rig, tmp_path)
    try:
        wait_for_second_case(rig, tmp_path)
        n_events = len(rig.box.events())
        proc.send_signal(sig)
        t_sig = time.monotonic()
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"harness: {word}; every finished case"), err
    vent = next(e for e in rig.box.events()[n_events:] if e.kind == "vent")
    print(f"\n{signal.Signals(sig).name}: vented {(vent.t - t_sig) * 1000:.1f} ms after the signal")
    assert vent.t - t_sig < 0.2 and vent.digits == (0, 0, 0)
    assert not [e for e in rig.box.events("trip") if e.t >= t_sig]  # vented by the harness, not its watchdog
    with open(tmp_path / "run" / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["trajectory"] for r in rows] == ["circle-12"] and rows[0]["status"] == "ok"
    cases = sorted(p.name for p in (tmp_path / "run" / "cases").iterdir())
    assert cases[0] == "001-circle-12-nominal-s0.mcap" and cases[1].endswith(".mcap.part")
    timing = json.loads((tmp_path / "run" / "results.json").read_text())[0]["timing"]
    assert timing["steps"] == 15 and abs(timing["period_p50_ms"] - 100.0) < 5.0


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_collection_on_the_arm_flushes_resumes_and_vents_when_interrupted(rig, tmp_path, sig, code, word):
    from harness import datasets

    out = tmp_path / "dyn.mcap"
    cmd = [*HARNESS, "collect", "dynamic", "--robot", "i-support-hw", "--samples", "400", "--out", str(out), "--quiet"]
    proc = popen([*cmd, *robot_args(rig)])
    try:
        wait_for(lambda: len(rig.box.events("set")) > 60, what="sixty babbling steps")
        n_events = len(rig.box.events())
        proc.send_signal(sig)
        t_sig = time.monotonic()
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    last = err.strip().splitlines()[-1]
    assert proc.returncode == code and last.startswith(f"harness: {word};") and "--resume continues it" in last, err
    vent = next(e for e in rig.box.events()[n_events:] if e.kind == "vent")
    assert vent.t - t_sig < 0.2 and rig.box.logic.outputs == [0, 0, 0]
    kept = datasets.load(out, recover=True)
    assert len(kept) >= 50  # flushed every 50 steps
    resumed = subprocess.run(
        [*cmd[:7], "--samples", str(len(kept) + 20), "--out", str(out), "--quiet", "--resume", *robot_args(rig)],
        env=cli_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert resumed.returncode == 0, resumed.stderr
    ds = datasets.load(out)
    assert len(ds) == len(kept) + 20 and ds.spec.name == "i-support-hw" and ds.spec.hardware
    assert int(ds.chain.max()) == 1  # the resumed part is a new chain (the arm restarted at rest)


@pytest.mark.slow
def test_the_rig_command_and_a_run_through_it_from_the_command_line(tmp_path):
    rig = subprocess.Popen(
        [*HARNESS, "rig", "--duration", "30", "--latency-ms", "3", "--log", str(tmp_path / "rig.json")],
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [rig.stdout.readline() for _ in range(5)]
        use = next(line for line in lines if line.strip().startswith("use:")).split("use:", 1)[1].split()
        assert use[:2] == ["--robot", "i-support-hw"]
        run = subprocess.run(
            [
                *HARNESS,
                "run",
                "trajectory",
                "circle-v1",
                "--param",
                "laps=1",
                "--param",
                "points_per_lap=15",
                "--lead-in",
                "0.3",
                "--controller",
                "test-inverse",
                *use,
                "--robot-set",
                "reset_settle_s=0.2",
                "--robot-set",
                "overrun_ms=60",
                "--robot-set",
                "command_jitter_ms=60",
                "--out",
                str(tmp_path / "run"),
                "--no-plots",
                "--quiet",
            ],
            env=cli_env(),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert run.returncode == 0, run.stderr
        rig.send_signal(signal.SIGTERM)
        _, err = rig.communicate(timeout=10)
    finally:
        if rig.poll() is None:
            rig.kill()
    assert rig.returncode == 0 and "set-all commands applied" in err
    log = json.loads((tmp_path / "rig.json").read_text())
    assert sum(e["kind"] == "set" for e in log["events"]) >= 18  # zero at reset, then 18 steps
    result = json.loads((tmp_path / "run" / "results.json").read_text())[0]
    assert result["status"] == "ok" and result["timing"]["tracker_latency_p99_ms"] > 3.0


@pytest.mark.slow
def test_calibrate_frame_from_the_command_line(tmp_path):
    offset = FrameTransform.from_pose([0.1, 0.2, 0.9], [0.0, 0.0, 60.0])
    with Rig(RigOptions(frame_offset=offset)) as rig:
        out = subprocess.run(
            [
                *HARNESS,
                "calibrate",
                "frame",
                "--robot",
                "i-support-hw",
                *robot_args(rig, max_pose_age_ms=300),
                "--out",
                str(tmp_path / "frame.toml"),
                "--settle",
                "1.0",
                "--samples",
                "3",
            ],
            env=cli_env(),
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert out.returncode == 0, out.stderr
    assert "use it with --robot-set frame=" in out.stdout
    frame = load_frame(tmp_path / "frame.toml")
    back = frame.rotation @ offset.rotation  # identity when the frame undoes the offset
    assert abs(back[0, 0] - 1) < 1e-3 and frame.meta["twin"] == "i-support" and len(frame.meta["residual_deg"]) == 3


@pytest.mark.slow
def test_without_the_hardware_extra_a_hardware_robot_says_what_to_install(rig, tmp_path):
    blocker = tmp_path / "blocked"
    blocker.mkdir()
    (blocker / "motioncapture.py").write_text("raise ImportError('not installed')\n")
    env = cli_env()
    env["PYTHONPATH"] = os.pathsep.join([str(blocker), env["PYTHONPATH"]])
    out = subprocess.run(
        [
            *HARNESS,
            "run",
            "trajectory",
            "circle-v1",
            "--controller",
            "test-inverse",
            "--robot",
            "i-support-hw",
            *robot_args(rig, tracker="motioncapture"),
            "--out",
            str(tmp_path / "run"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install -c constraints.txt -e '.[hardware]'" in lines[0], out.stderr
    assert b"S " not in bytes(rig.box.received)  # refused before the box was touched
    # Everything else works as before without the package.
    twin = subprocess.run(
        [
            *HARNESS,
            "run",
            "trajectory",
            "circle-v1",
            "--controller",
            "test-inverse",
            "--robot",
            "test-arm",
            "--out",
            str(tmp_path / "twin"),
            "--no-plots",
            "--quiet",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert twin.returncode == 0, twin.stderr


@pytest.mark.slow
def test_sigterm_to_a_sweep_on_the_arm_vents_and_exits_143(rig, tmp_path):
    """SIGTERM exited 130 with a hardware robot, in a run and in a sweep (143 with a twin)."""
    cmd = [*HARNESS, "sweep", "--controller", "test-inverse", "--robot", "i-support-hw"]
    cmd += ["--suite", str(suite_file(tmp_path, (300,))), "--workers", "1", "--out", str(tmp_path / "sweep")]
    proc = popen([*cmd, *robot_args(rig)])
    try:
        wait_for(lambda: len(rig.box.events("set")) > 20, what="the cell to command the arm")
        n_events = len(rig.box.events())
        proc.send_signal(signal.SIGTERM)
        t_sig = time.monotonic()
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1].startswith("harness: terminated;") and "Traceback" not in err, err
    vent = next(e for e in rig.box.events()[n_events:] if e.kind == "vent")
    assert vent.t - t_sig < 0.5 and rig.box.logic.outputs == [0, 0, 0]
    time.sleep(0.6)
    assert not [e for e in rig.box.events("trip") if e.t >= t_sig]  # vented by the harness, not its watchdog
