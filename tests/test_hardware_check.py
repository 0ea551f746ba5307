"""``harness hw check``, the dry run of a real arm, against the simulated rig in this process: the
tracker read, the box's port opened and closed without a byte sent (the box stays unarmed), a
moved frame, false poses, dropped frames, wrong body names and frame files of another arm."""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from harness import cli, plugins
from harness_plugins.hardware import FrameTransform, GateLimits, Tracker, save_frame
from harness_plugins.hardware.dryrun import Finding, check_port, dry_run
from harness_plugins.hardware.protocol import BoxState
from harness_plugins.hardware.rig import Rig, RigOptions

TOPICS = ["port", "frame", "bodies", "rate", "gaps", "latency", "rest", "gates"]


@pytest.fixture
def rig():
    r = Rig(RigOptions()).start()
    yield r
    r.close()


def frame_file(path: Path, robot: str = "i-support-hw", twin: str = "i-support") -> Path:
    """A frame file of the unmoved rig (the tracker's frame is the base frame), as calibrate writes it."""
    spec = plugins.instantiate(plugins.get_robot(robot.removesuffix("-hw")), {}).spec
    rest = list(spec.rest_position)
    return save_frame(
        path, FrameTransform(), robot=robot, twin=twin, rest_tracker=rest, rest_base=rest, rest_base_points=[rest]
    )


def check(capsys, rig: Rig, *extra: str, robot: str = "i-support-hw", duration: str = "0.5", **settings: object):
    """Run ``harness hw check`` against ``rig``: (exit code, stdout lines, stderr)."""
    config = {**rig.robot_settings(), **settings}
    argv = ["hw", "check", "--robot", robot, "--duration", duration, *extra]
    argv += [a for k, v in config.items() for a in ("--robot-set", f"{k}={v}")]
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out.splitlines(), err


def topic(lines: list[str], name: str) -> str:
    found = [line for line in lines if re.match(rf"(ok|warn|FAIL) +{name}: ", line)]
    assert len(found) == 1, lines
    return found[0]


def during_read(monkeypatch, delay_s: float, fault) -> None:
    """Inject ``fault`` (a rig tracker fault) ``delay_s`` into the dry run's reading of frames."""
    from harness_plugins.hardware import dryrun

    read = dryrun.read_frames

    def reading(tracker, duration_s):
        threading.Timer(delay_s, fault).start()
        return read(tracker, duration_s)

    monkeypatch.setattr(dryrun, "read_frames", reading)


def assert_box_untouched(rig: Rig) -> None:
    """Not one byte reached the box: no hello (which arms it), no command, no vent."""
    assert bytes(rig.box.received) == b""
    assert rig.box.lines == [] and rig.box.events() == []
    assert rig.box.logic.state is BoxState.UNARMED and rig.box.logic.outputs == [0, 0, 0]


def test_a_clean_rig_passes_every_check_and_the_box_gets_no_byte(capsys, rig, tmp_path):
    frame = frame_file(tmp_path / "frame.toml")
    code, lines, err = check(capsys, rig, frame=frame)
    assert (code, err) == (0, ""), lines
    assert [re.match(r"(ok|warn|FAIL) +(\w+):", line).group(2) for line in lines] == TOPICS
    assert not [line for line in lines if line.startswith("FAIL")], lines
    assert topic(lines, "port").startswith(f"ok   port: {rig.port} opens and is not in use")
    assert f"{frame} is i-support-hw's (twin i-support)" in topic(lines, "frame")
    assert "the tracker streams tip; point tip: body 'tip'" in topic(lines, "bodies")
    rate = float(re.search(r"rate: ([\d.]+) frames/s", topic(lines, "rate")).group(1))
    assert 60.0 < rate < 110.0  # the rig's 100 Hz
    assert "since capture" in topic(lines, "latency")  # the rig stamps its frames
    rest = topic(lines, "rest")
    assert re.match(r"ok   rest: the tip at \(-?0\.\d, -?0\.\d, -21[89]\.\d\) mm \(base frame", rest), rest
    assert "from the frame file's rest pose (rest_tolerance_mm 5)" in rest
    assert float(re.search(r"; ([\d.]+) mm from", rest).group(1)) < 1.0
    assert re.search(r"ok   gates: \d+ frames pass the workspace and speed gates", topic(lines, "gates"))
    assert_box_untouched(rig)


def test_without_a_frame_file_the_frame_is_a_warning_and_the_spec_rest_is_checked(capsys, rig):
    code, lines, _ = check(capsys, rig)
    assert code == 0
    assert topic(lines, "frame").startswith("warn frame: no frame file: the tracker's frame is taken as the base")
    assert "from the spec's rest position" in topic(lines, "rest")
    assert_box_untouched(rig)


def test_a_moved_frame_fails_on_the_rest_distance(capsys, tmp_path):
    frame = frame_file(tmp_path / "frame.toml")
    moved = FrameTransform.from_pose([0.03, 0.0, 0.0], [0.0, 0.0, 0.0])  # 30 mm off the calibrated frame
    with Rig(RigOptions(frame_offset=moved)) as rig:
        code, lines, err = check(capsys, rig, frame=frame)
        assert_box_untouched(rig)
    assert (code, err) == (1, "")  # a fault found, not bad input
    rest = topic(lines, "rest")
    assert re.match(r"FAIL rest: the tip at \((29|30)\.\d, -?0\.\d, -21[89]\.\d\) mm \(base frame", rest), rest
    assert re.search(r"; (29|30)\.\d mm from the frame file's rest pose \(rest_tolerance_mm 5\)", rest), rest
    assert "the tracker's frame moved" in rest and "calibrate again" in rest
    assert [line.split(":")[0] for line in lines if line.startswith("FAIL")] == ["FAIL rest"]


def test_a_wrong_body_name_is_one_line_naming_the_bodies_the_rig_streams(capsys, rig):
    code, lines, err = check(capsys, rig, tip_body="wrong")
    assert code == 2 and lines == []
    err_lines = err.strip().splitlines()
    assert len(err_lines) == 1 and "streams no body wrong; it has: tip" in err_lines[0], err
    assert_box_untouched(rig)


@pytest.mark.parametrize(
    "robot, twin, needle",
    [
        ("am-i-support-hw", "am-i-support", "is for robot 'am-i-support-hw', not 'i-support-hw'"),
        ("i-support-hw", "i-support-r1", "is for twin 'i-support-r1', not 'i-support'"),
    ],
)
def test_a_frame_file_of_another_arm_is_refused(capsys, rig, tmp_path, robot, twin, needle):
    path = save_frame(tmp_path / "frame.toml", FrameTransform(), robot=robot, twin=twin)
    code, lines, err = check(capsys, rig, frame=path)
    assert code == 2 and lines == []
    assert err.count("\n") == 1 and needle in err and "harness calibrate frame --robot i-support-hw" in err
    assert_box_untouched(rig)


def test_bad_input_is_one_line_and_exit_2(capsys, rig, tmp_path):
    cases = [
        ((), {"robot": "i-support"}, "i-support has no dry run (not a hardware robot)"),
        ((), {"robot": "no-such-arm"}, "unknown robot 'no-such-arm'"),
        ((), {"frame": tmp_path / "none.toml"}, "does not exist"),
        ((), {"port": ""}, "no serial port given for the pressure box"),
        ((), {"max_speed_mm_s": -1}, "max_speed_mm_s"),
        ((), {"duration": "0"}, "--duration must be in (0, 600] s"),
        (("--rate-hz", "-5"), {}, "--rate-hz must be in (0, 10000]"),
    ]
    for extra, settings, needle in cases:
        code, lines, err = check(capsys, rig, *extra, **settings)
        assert code == 2 and lines == [], (settings, lines)
        assert err.count("\n") == 1 and needle in err and "Traceback" not in err, (settings, err)
    assert cli.main(["hw"]) == 2
    assert "say what to do: check" in capsys.readouterr().err
    assert_box_untouched(rig)


def test_an_unreachable_tracker_is_one_line_and_exit_2(capsys, rig):
    from harness_plugins.hardware.rig import _free_udp_port

    code, lines, err = check(capsys, rig, tracker_port=_free_udp_port("127.0.0.1"))
    assert code == 2 and lines == []
    assert err.count("\n") == 1 and "no tracker answers at 127.0.0.1:" in err
    assert_box_untouched(rig)


def test_the_box_port_missing_or_held_by_another_program_fails(capsys, rig, tmp_path):
    import serial

    code, lines, _ = check(capsys, rig, port=tmp_path / "ttyNOPE")
    assert code == 1 and topic(lines, "port") == f"FAIL port: {tmp_path / 'ttyNOPE'} does not exist " + (
        "(is the box plugged in? 'ls /dev/tty*' lists ports)"
    )
    assert topic(lines, "rate").startswith("ok ")  # the tracker is still read and judged
    # A robot holds its port with an exclusive lock: the check sees it, and does not take it.
    with serial.Serial(rig.port, exclusive=True) as held:
        assert check_port(rig.port) == Finding("fail", "port", f"{rig.port} is in use by another program or robot")
        assert held.is_open
    assert check_port(rig.port).level == "ok"
    not_a_tty = tmp_path / "plain"
    not_a_tty.write_text("")
    assert check_port(str(not_a_tty)).level == "warn"
    assert_box_untouched(rig)


def test_json_output_lists_the_findings(capsys, rig):
    code, lines, _ = check(capsys, rig, "--json")
    assert code == 0
    findings = json.loads("\n".join(lines))
    assert [f["topic"] for f in findings] == TOPICS
    assert all(set(f) == {"level", "topic", "text"} and f["level"] in ("ok", "warn") for f in findings)


def test_the_robot_class_runs_it_from_settings_and_never_builds_a_box_driver(monkeypatch, rig):
    from harness_plugins.hardware import arms

    def no_box(*args, **kwargs):
        raise AssertionError("the dry run built a BoxDriver")

    monkeypatch.setattr(arms, "BoxDriver", no_box)
    settings = arms.ISupportHWSettings.from_config(rig.robot_settings())
    findings = arms.ISupportHW.dry_run(settings, 0.3)
    assert [f.topic for f in findings] == TOPICS and all(isinstance(f, Finding) for f in findings)
    assert [f.level for f in findings if f.level != "ok"] == ["warn"]  # no frame file
    with pytest.raises(plugins.UserError, match="has no setting 'nope'"):
        arms.ISupportHW.dry_run({**rig.robot_settings(), "nope": 1}, 0.3)
    with pytest.raises(plugins.UserError, match="actuation_high 200 needs 300 box digits"):
        arms.ISupportHW.dry_run({**rig.robot_settings(), "actuation_high": 200, "full_scale_bar": 1.0}, 0.3)
    assert_box_untouched(rig)


def test_the_rate_against_an_expected_rate(capsys, rig):
    code, lines, _ = check(capsys, rig, "--rate-hz", "100")
    assert code == 0 and "frames/s over" in topic(lines, "rate") and "(expected 100 Hz;" in topic(lines, "rate")
    code, lines, _ = check(capsys, rig, "--rate-hz", "250")  # the lab expects more than the rig's 100 Hz
    assert code == 1
    assert topic(lines, "rate").startswith("FAIL rate: ") and topic(lines, "rate").endswith(": below the expected rate")
    # Frames further apart than max_pose_age: most steps would find no fresh pose.
    code, lines, _ = check(capsys, rig, max_pose_age_ms=5)
    assert code == 1 and "a frame every 10.0 ms, more than max_pose_age_ms 5, so steps" in topic(lines, "rate")
    assert_box_untouched(rig)


def test_dropped_frames_during_the_check_fail_it(capsys, monkeypatch, rig):
    # 0.25 s into the reading: 40 frames (400 ms) missing, longer than 3 steps of 100 ms.
    during_read(monkeypatch, 0.25, lambda: rig.tracker.drop_next(40))
    code, lines, _ = check(capsys, rig, duration="1.2")
    assert code == 1
    gaps = topic(lines, "gaps")
    assert re.match(
        r"FAIL gaps: \d+ gaps?, about \d+ frames dropped of \d+ \([\d.]+ %\), the longest 4\d\d\.\d ms", gaps
    )
    assert gaps.endswith("longer than max_stale_steps 3 steps of 100.0 ms, a case would fail"), gaps
    assert topic(lines, "gates").startswith("ok ")
    assert_box_untouched(rig)


def test_a_false_pose_during_the_check_fails_the_gates(capsys, monkeypatch, rig):
    during_read(monkeypatch, 0.25, lambda: rig.tracker.jump_next((0.03, 0.0, 0.0), 2))
    code, lines, _ = check(capsys, rig, duration="1.0")
    assert code == 1
    gates = topic(lines, "gates")
    assert re.match(r"FAIL gates: [12] of \d+ frames trip a gate \(workspace and speed\); the first: ", gates), gates
    assert re.search(r"the first: the tip moved (29|30)\.\d mm in \d+ ms between two tracker frames", gates), gates
    assert topic(lines, "gaps").startswith(("ok ", "warn "))  # a false pose is no dropped frame
    assert_box_untouched(rig)


def test_swapped_markers_on_the_two_point_arm_fail_the_gates(capsys, monkeypatch):
    with Rig(RigOptions(robot="am-i-support")) as rig:
        code, lines, _ = check(capsys, rig, robot="am-i-support-hw")
        assert code == 0, lines
        assert "point tip: body 'tip', point mid: body 'mid'" in topic(lines, "bodies")
        assert "workspace, marker order and speed gates" in topic(lines, "gates")
        during_read(monkeypatch, 0.2, lambda: rig.tracker.swap_next(3))
        code, lines, _ = check(capsys, rig, robot="am-i-support-hw", duration="0.8")
        assert code == 1
        assert "the tip and mid markers are swapped" in topic(lines, "gates")
        assert bytes(rig.box.received) == b"" and rig.box.logic.state is BoxState.UNARMED


def test_the_help_lists_the_command(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["--help"])
    assert done.value.code == 0
    assert re.search(r"\n +hw +real arms: 'hw check' is a dry run", capsys.readouterr().out)


# --------------------------------------------------------------------------- the function itself


class Unstamped(Tracker):
    """A tracker whose frames carry no capture time and only the bodies it is given (as the
    motioncapture bridge's frames hold only the bodies asked for, when seen)."""

    def __init__(self, bodies: tuple[str, ...], seen: dict[str, np.ndarray], period_s: float = 0.01) -> None:
        super().__init__(bodies)
        self.seen, self.period_s = seen, period_s
        self.start()

    def _read_frame(self):
        time.sleep(self.period_s)
        return dict(self.seen), None


def test_an_unstamped_tracker_reports_arrival_jitter_and_a_body_it_never_sees():
    twin = plugins.instantiate(plugins.get_robot("am-i-support"), {})
    spec = twin.spec
    twin.close()
    rest = np.asarray(spec.rest_position)
    tracker = Unstamped(("tip", "mid"), {"tip": rest})
    try:
        findings = {f.topic: f for f in dry_run(tracker, spec, None, GateLimits(), duration_s=0.4)}
    finally:
        tracker.close()
    assert "port" not in findings  # no port given: not checked
    assert findings["bodies"].level == "fail"
    assert findings["bodies"].text == "its frames hold tip; no frame holds mid (mid) (check tip_body / mid_body)"
    assert findings["latency"].text.startswith("frames carry no capture time; arrival jitter")
    assert findings["rest"].text == "no frame holds every tracked body: no pose to judge"
    assert findings["rate"].level == "ok" and 50 < float(findings["rate"].text.split()[0]) < 110


class Breaking(Unstamped):
    """Frames for a while, then its reader dies (a motion-capture bridge that ended)."""

    def __init__(self, bodies, seen, frames: int) -> None:
        self.left = frames
        super().__init__(bodies, seen)

    def _read_frame(self):
        self.left -= 1
        if self.left < 0:
            raise RuntimeError("the motion-capture bridge process ended")
        return super()._read_frame()


def test_a_tracker_whose_reader_dies_fails_the_check():
    twin = plugins.instantiate(plugins.get_robot("i-support"), {})
    spec = twin.spec
    twin.close()
    tracker = Breaking(("tip",), {"tip": np.asarray(spec.rest_position)}, frames=20)
    try:
        findings = dry_run(tracker, spec, None, GateLimits(), duration_s=1.0)
    finally:
        tracker.close()
    broken = [f for f in findings if f.topic == "tracker"]
    assert broken == [
        Finding(
            "fail", "tracker", "the tracker's reader stopped: RuntimeError: the motion-capture bridge process ended"
        )
    ]
    assert {f.topic: f.level for f in findings}["rest"] == "ok"  # what arrived before is still judged


def test_the_dry_run_names_another_program_holding_the_box_port(rig):
    import subprocess
    import sys

    code = f"import os, time\nfd = os.open({rig.port!r}, os.O_RDWR | os.O_NOCTTY)\nprint('open', flush=True)\n"
    proc = subprocess.Popen([sys.executable, "-c", code + "time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "open"
        finding = check_port(rig.port)
        assert finding.level == "fail" and f"python (pid {proc.pid})" in finding.text
    finally:
        proc.kill()
        proc.wait()
    assert check_port(rig.port).level == "ok"


def test_an_arm_subclass_of_an_earlier_release_keeps_its_plain_bodies_method(rig):
    from harness_plugins.hardware.arms import ISupportHW

    class OldStyle(ISupportHW):
        def bodies(self, s):  # as a lab's subclass of 0.5 wrote it
            return (s.tip_body,)

    findings = OldStyle.dry_run({**rig.robot_settings()}, 0.3)
    assert [f.topic for f in findings if f.topic == "bodies"] and not [f for f in findings if f.level == "fail"]
    robot = OldStyle(**rig.robot_settings(), reset_settle_s=0.2)
    try:
        assert robot.tracker.bodies == ("tip",)
    finally:
        robot.close()
