"""The hardware path's part of the bad-input corpus: the simulated rig's options, a box whose
hello is out of range, outputs checked before the arm moves, and SIGTERM during a calibration.

Each case ends in one line and exit 2 before any work (no rig started, no byte sent to the
box), or, for a signal, in the documented exit code with the arm vented.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from conftest import cli_env
from test_bad_inputs import one_line_exit_2

from harness import UserError
from harness.cli import main
from harness_plugins.hardware import BoxDriver
from harness_plugins.hardware.protocol import BoxLogic, decode, encode
from harness_plugins.hardware.rig import FakeBox, Rig, RigOptions

HARNESS = [sys.executable, "-m", "harness.cli"]


@pytest.fixture
def rig():
    r = Rig(RigOptions(watchdog_s=0.5)).start()
    yield r
    r.close()


def robot_args(rig: Rig, **extra: object) -> list[str]:
    relaxed = {"overrun_ms": 60.0, "command_jitter_ms": 60.0}
    settings = {**rig.robot_settings(), "reset_settle_s": 0.2, **relaxed, **extra}
    return [a for k, v in settings.items() for a in ("--robot-set", f"{k}={v}")]


# --------------------------------------------------------------------------- harness rig


@pytest.mark.parametrize(
    "offset, needle",
    [
        ("nan,0,0,0,0,0", "expected finite numbers"),
        ("0,0,0,0,0,inf", "expected finite numbers"),
        ("1e308,0,0,0,0,0", "within +-10000 mm"),
        ("0,0,-10001,0,0,0", "within +-10000 mm"),
        ("0,0,0,1e308,0,0", "within +-360 degrees"),
        ("1,2,3", "expected 6 comma-separated numbers"),
    ],
)
def test_rig_frame_offset_refused_at_parse_time(capsys, offset, needle):
    line = one_line_exit_2(capsys, ["rig", "--frame-offset", offset, "--duration", "1"], needle)
    assert "--frame-offset" in line


@pytest.mark.parametrize(
    "option, value, needle",
    [
        ("--tip-body", "é", "printable ASCII"),
        ("--tip-body", "", "printable ASCII"),
        ("--duration", "nan", "--duration must be in"),
        ("--duration", "-1", "--duration must be in"),
    ],
)
def test_rig_options_that_would_break_it_later(capsys, option, value, needle):
    duration = [] if option == "--duration" else ["--duration", "1"]
    one_line_exit_2(capsys, ["rig", *duration, option, value], needle)


def test_two_tracked_points_need_two_body_names(capsys):
    argv = ["rig", "--robot", "am-i-support", "--tip-body", "arm", "--mid-body", "arm", "--duration", "1"]
    one_line_exit_2(capsys, argv, "distinct rigid-body names")


@pytest.mark.parametrize("part", ["tracker", "box"])
def test_a_rig_whose_thread_dies_stops_and_fails_loudly(capsys, monkeypatch, tmp_path, part):
    from harness_plugins.hardware import natnet
    from harness_plugins.hardware import rig as rig_module

    def broken(*args, **kwargs):
        raise OverflowError("float too large to pack with f format")

    if part == "tracker":
        monkeypatch.setattr(natnet, "pack_frame", broken)  # what an offset of 1e308 m did
    else:
        monkeypatch.setattr(rig_module.Rig, "_poll", broken)
    log = tmp_path / "rig.json"
    t0 = time.monotonic()
    code = main(["rig", "--duration", "60", "--log", str(log)])
    took = time.monotonic() - t0
    err = capsys.readouterr().err
    assert code == 1, err
    assert took < 30  # it stopped at the failure, not at the end of its duration
    assert err.strip().splitlines()[-1] == (
        f"harness: rig failed: the fake {part} stopped: OverflowError: float too large to pack with f format"
    )
    assert "Traceback" not in err
    failure = json.loads(log.read_text())["failure"]
    assert "OverflowError" in failure["reason"] and "Traceback" in failure["traceback"]


@pytest.mark.parametrize("kind", ["folder", "empty", "no parent", "parent is a file"])
def test_rig_log_is_checked_at_start(capsys, tmp_path, kind):
    (tmp_path / "file").write_text("mine\n")
    log, needle = {
        "folder": (tmp_path, "is a folder"),
        "empty": ("", "expected a path"),
        "no parent": (tmp_path / "nope" / "rig.json", "does not exist"),
        "parent is a file": (tmp_path / "file" / "rig.json", "cannot write"),
    }[kind]
    t0 = time.monotonic()
    one_line_exit_2(capsys, ["rig", "--duration", "3", "--log", log], needle)
    assert time.monotonic() - t0 < 3  # refused before the rig served its duration
    assert (tmp_path / "file").read_text() == "mine\n" and not (tmp_path / "nope").exists()


# --------------------------------------------------------------------------- the box's hello


def _saying(hello: str) -> type[BoxLogic]:
    """A box whose hello is ``hello`` (its tokens, checksummed as a real line)."""

    class Box(BoxLogic):
        def handle(self, line, now):
            out = super().handle(line, now)
            return encode(*hello.split(" ")) if out.startswith(b"H ") else out

    return Box


@pytest.mark.parametrize(
    "hello, needle",
    [
        ("H 1 100000000000000000000000 255 500 fw", "channel count is '100000000000000000000000'; expected an"),
        ("H 1 0 255 500 fw", "channel count is '0'; expected an integer in 1..16"),
        ("H 1 17 255 500 fw", "channel count is '17'; expected an integer in 1..16"),
        ("H 1 -3 255 500 fw", "channel count is '-3'; expected an integer in 1..16"),
        ("H 1 3 256 500 fw", "cap is '256'; expected an integer in 0..255"),
        ("H 1 3 2.5 500 fw", "cap is '2.5'; expected an integer in 0..255"),
        ("H 1 3 255 0 fw", "watchdog_ms is '0'; expected an integer in 1..60000"),
        ("H 1 3 255 99999 fw", "watchdog_ms is '99999'; expected an integer in 1..60000"),
        ("H 1 3 255 500 \x1b[2J", "firmware name is '\\x1b[2J'; expected printable ASCII"),
        ("H one 3 255 500 fw", "protocol version is 'one'; expected an integer in 0..65535"),
        ("H 7 3 255 500 fw", "speaks protocol 7"),
        ("H 1 3 255", "a hello of 3 fields; protocol 1 has 5"),
    ],
)
def test_every_field_of_the_hello_is_checked(hello, needle):
    fake = FakeBox(3, baud=None)
    fake.logic.__class__ = _saying(hello)
    fake.start()
    try:
        driver = BoxDriver(fake.port, boot_s=1.0)
        try:
            with pytest.raises(UserError) as err:
                driver.hello(3)
        finally:
            driver.close()
    finally:
        fake.close()
    assert "\n" not in str(err.value) and needle in str(err.value)
    assert driver.info is None  # nothing was accepted
    assert [decode(line)[0] for line in bytes(fake.received).splitlines(keepends=True)] == ["H"]  # nor sent after


def test_a_box_claiming_1e23_channels_is_one_line_before_the_run(capsys, tmp_path, rig):
    rig.box.logic.__class__ = _saying("H 1 100000000000000000000000 255 500 fw")
    argv = ["run", "trajectory", "circle-v1", "--controller", "test-inverse", "--robot", "i-support-hw"]
    one_line_exit_2(capsys, [*argv, *robot_args(rig), "--out", tmp_path / "r", "--quiet"], "channel count")
    assert b"S " not in bytes(rig.box.received) and rig.box.logic.outputs == [0, 0, 0]
    assert not (tmp_path / "r").exists()


def test_an_unknown_refusal_code_is_not_echoed_raw(rig):
    from harness_plugins.hardware import BoxFault

    class Forged(BoxLogic):  # refuses every set-all with a code no protocol has
        def handle(self, line, now):
            tokens = decode(line)
            return encode("E", tokens[1], "\x1b[31mX") if tokens[0] == "S" else super().handle(line, now)

    driver = BoxDriver(rig.port)
    try:
        driver.hello(3)
        rig.box.logic.__class__ = Forged
        with pytest.raises(BoxFault) as err:
            driver.set_all([1, 1, 1])
    finally:
        rig.box.logic.__class__ = BoxLogic
        driver.close()
    assert "unknown code '\\x1b[31mX'" in str(err.value) and "\x1b" not in str(err.value)


# --------------------------------------------------------------------------- calibrate frame


@pytest.mark.parametrize("kind", ["folder", "empty", "no parent", "parent is a file"])
def test_calibrate_frame_out_is_checked_before_the_arm(capsys, tmp_path, rig, kind):
    (tmp_path / "file").write_text("mine\n")
    out, needle = {
        "folder": (tmp_path, "is a folder"),
        "empty": ("", "expected a path"),
        "no parent": (tmp_path / "nope" / "frame.toml", "does not exist"),
        "parent is a file": (tmp_path / "file" / "frame.toml", "cannot write"),
    }[kind]
    argv = ["calibrate", "frame", "--robot", "i-support-hw", *robot_args(rig), "--settle", "0.2", "--samples", "1"]
    one_line_exit_2(capsys, [*argv, "--out", out], needle)
    assert bytes(rig.box.received) == b""  # the box was not even opened
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_calibrate_frame_level_is_checked_before_the_arm(capsys, tmp_path, rig):
    argv = ["calibrate", "frame", "--robot", "i-support-hw", *robot_args(rig), "--level", "nan"]
    one_line_exit_2(capsys, [*argv, "--out", tmp_path / "frame.toml"], "--level must be in (0, 1]")
    assert bytes(rig.box.received) == b""


@pytest.mark.slow
def test_sigterm_during_calibrate_frame_vents_and_exits_143(tmp_path, rig):
    out = tmp_path / "frame.toml"
    argv = [*HARNESS, "calibrate", "frame", "--robot", "i-support-hw", *robot_args(rig, max_pose_age_ms=300)]
    proc = subprocess.Popen(
        [*argv, "--out", str(out), "--settle", "5", "--samples", "3"],
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        # Until the first actuator is held: the arm is pressurised.
        while not any(rig.box.logic.outputs) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.01)
        assert any(rig.box.logic.outputs), proc.stderr.read() if proc.poll() is not None else "no pose held"
        n_events = len(rig.box.events())
        proc.send_signal(signal.SIGTERM)
        t_sig = time.monotonic()
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("harness: terminated;") and "Traceback" not in err
    assert [e.kind for e in rig.box.events()[n_events:]][-1] == "vent" and rig.box.logic.outputs == [0, 0, 0]
    assert not [e for e in rig.box.events("trip") if e.t >= t_sig]  # vented by the harness, not its watchdog
    assert list(tmp_path.iterdir()) == []  # no frame file, and no temporary one


def test_an_arm_fault_outside_a_case_is_one_line_exit_1(monkeypatch, capsys):
    """collect, train and calibrate drive the arm outside a case: a fault there (the arm is
    vented already) ends the command in one line, not a traceback."""
    from harness import cli
    from harness_plugins.hardware.robot import PoseImplausible

    def fault(argv):
        raise PoseImplausible("the tip moved 29.9 mm in 10 ms (17.0 mm allowed); vented")

    monkeypatch.setattr(cli, "_dispatch", fault)
    assert cli.main(["collect", "dynamic"]) == 1
    err = capsys.readouterr().err
    assert err == "harness: error: the arm: the tip moved 29.9 mm in 10 ms (17.0 mm allowed); vented\n"
