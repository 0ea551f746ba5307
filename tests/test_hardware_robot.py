"""The hardware robots against the simulated rig, in this process: spec, bytes on the port,
real-time steps, dropped frames, a stalled box, overruns, settings from a lab file."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from harness import NOMINAL, Controller, UserError, plugins, runner, suite
from harness import trajectories as trajs
from harness.artifacts import check_spec
from harness_plugins.hardware import EmergencyStop, HardwareRobot, UnsafeCommand
from harness_plugins.hardware.rig import Rig, RigOptions


@pytest.fixture
def rig():
    r = Rig(RigOptions(watchdog_s=0.3)).start()
    yield r
    r.close()


# Tests that are not about timing must not fail when a shared machine is busy: their robots
# count a step as an overrun only past 60 ms late (the overrun test sets its own limits).
RELAXED = {"overrun_ms": 60.0, "command_jitter_ms": 60.0}


def hw(rig: Rig, name: str = "i-support-hw", **settings) -> HardwareRobot:
    config = {**rig.robot_settings(), "reset_settle_s": 0.2, **RELAXED, **settings}
    return plugins.instantiate(plugins.get_robot(name), config)


def set_lines(rig: Rig) -> list[list[int]]:
    """The digits of every set-all the box received, parsed from its raw bytes."""
    return [[int(t) for t in tokens[2:]] for tokens in rig.sent_set_commands()]


def test_the_spec_is_the_twins_with_hardware_on(rig):
    robot = hw(rig)
    try:
        twin = plugins.instantiate(plugins.get_robot("i-support"), {})
        ours, theirs = robot.spec.to_dict(), twin.spec.to_dict()
        for key in ("name", "hardware", "scenarios", "extra"):
            ours.pop(key), theirs.pop(key)
        assert ours == theirs
        assert robot.spec.hardware and robot.spec.scenarios == ("nominal",)
        assert robot.spec.extra["box_digits_per_unit"] == pytest.approx(1.0)  # §2.1: digits are digits
        check_spec({"robot_spec": twin.spec.to_dict()}, robot.spec.to_dict())  # a twin's artifact fits
        with pytest.raises(ValueError, match="batch_size 1"):
            robot.reset(batch_size=2)
    finally:
        robot.close()


def test_steps_hold_the_rate_and_return_the_arm_in_the_base_frame(rig):
    robot = hw(rig)
    try:
        obs = robot.reset()
        assert obs.shape == (1, 1, 3)
        assert obs[0, 0].numpy() == pytest.approx(robot.spec.rest_position, abs=1e-3)
        t0 = time.monotonic()
        for _ in range(10):
            obs = robot.step(torch.tensor([[80.0, 0.0, 0.0]], dtype=torch.float64))
        took = time.monotonic() - t0
        assert 0.95 < took < 1.1  # ten periods of 100 ms, against the wall clock
        assert np.linalg.norm(obs[0, 0].numpy() - np.array(robot.spec.rest_position)) > 0.005  # it moved
        rows = robot.timing.rows
        assert len(rows) == 10 and rows[0].command_period_s is None and rows[0].compute_s is None
        assert all(r.digits == [80, 0, 0] for r in rows) and not any(r.dropped for r in rows)
        s = robot.timing_summary()
        assert abs(s["period_p50_ms"] - 100.0) < 2.0 and s["overruns"] == 0
    finally:
        robot.close()
    assert rig.box.logic.outputs == [0, 0, 0]  # closing vented
    assert rig.box.events()[-1].kind == "vent"


def test_nan_and_out_of_range_actuations_never_reach_the_port(rig):
    robot = hw(rig)
    try:
        robot.reset()
        robot.step(torch.tensor([[10.0, 20.0, 30.0]], dtype=torch.float64))
        before = bytes(rig.box.received)
        with pytest.raises(ValueError, match="NaN"):
            robot.step(torch.tensor([[float("nan"), 0.0, 0.0]], dtype=torch.float64))
        with pytest.raises(ValueError, match="NaN"):
            robot.step(torch.tensor([[float("inf"), 0.0, 0.0]], dtype=torch.float64))
        for bad in ([[100.5, 0.0, 0.0]], [[-0.1, 0.0, 0.0]], [[1e9, 0.0, 0.0]]):
            with pytest.raises(UnsafeCommand, match="outside the bounds"):
                robot.step(torch.tensor(bad, dtype=torch.float64))
        time.sleep(0.05)
        assert bytes(rig.box.received) == before
    finally:
        robot.close()


def _suite(tmp_path: Path, points: int = 16, lead_in: float = 0.5) -> suite.Suite:
    path = tmp_path / "s.toml"
    path.write_text(
        f'[suite]\nname = "hw-test"\nseeds = [0]\nscenarios = ["nominal"]\nlead_in_s = {lead_in}\n'
        f'[[cases]]\ntrajectory = "circle-v1"\nparams = {{ laps = 1, points_per_lap = {points} }}\n'
    )
    return suite.load(str(path))


def test_the_harness_clips_and_fails_nan_before_the_port(rig, tmp_path):
    settings = {**rig.robot_settings(), "reset_settle_s": 0.2, **RELAXED}
    for controller, ok in (("test-huge", True), ("test-nan", False)):
        request = runner.RunRequest(
            suite=_suite(tmp_path), controller=controller, robot="i-support-hw", robot_config=settings
        )
        _, results = runner.run(request, tmp_path / controller, progress=False)
        assert results[0].ok is ok, results[0].error
        if not ok:
            assert "NaN" in results[0].error
    raw = bytes(rig.box.received)
    assert b"nan" not in raw.lower() and b"inf" not in raw.lower() and b"-" not in raw
    digits = np.array([d for line in set_lines(rig) for d in line])
    assert digits.max() == 100 and digits.min() == 0  # test-huge asked for 1e6 and -1e6: clipped to the spec
    assert [100, 0, 50] in set_lines(rig)
    assert rig.box.events("error") == []  # and nothing the box had to refuse


class Scripted(Controller):
    """Holds a constant actuation and runs a hook at chosen steps (faults, slow steps)."""

    def __init__(self, hooks: dict[int, object], level: float = 40.0) -> None:
        self.hooks, self.level = hooks, level

    def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):
        self.t = 0

    def act(self, obs, target_next):
        hook = self.hooks.get(self.t)
        if hook is not None:
            hook()
        self.t += 1
        return torch.tensor([[self.level, 0.0, self.level / 2]], dtype=torch.float64)


def _case(robot: HardwareRobot, controller: Controller, tmp_path: Path, points: int = 20):
    traj = trajs.build("circle-v1", robot.spec, {"laps": 1, "points_per_lap": points}, lead_in_s=0.5)
    return runner.run_case(robot, controller, traj, seed=0, scenario=NOMINAL, log_path=tmp_path / "case.mcap")


@pytest.mark.slow
def test_a_short_tracker_dropout_holds_the_last_pose_and_is_counted(rig, tmp_path):
    robot = hw(rig, max_stale_steps=4, max_dropped_pct=50)
    seen = []
    original = robot._step

    def recording(a):
        out = original(a)
        seen.append(out.clone())
        return out

    robot._step = recording
    try:
        steps, metrics = _case(robot, Scripted({8: lambda: rig.tracker.drop_next(25)}), tmp_path)
        rows = robot.timing.rows
        dropped = [r.step for r in rows if r.dropped]
        assert 2 <= len(dropped) <= 4 and dropped[0] in (8, 9)
        for i in dropped:  # held, not invented: the pose of the last fresh step
            assert torch.equal(seen[i], seen[dropped[0] - 1])
        assert all(r.tracker_age_s > 0.05 for r in rows if r.dropped)
        assert robot.timing_summary()["dropped"] == len(dropped)
    finally:
        robot.close()


def test_a_lost_tracker_fails_the_case_and_vents_at_once(rig, tmp_path):
    robot = hw(rig, max_stale_steps=3)
    try:
        with pytest.raises(runner.CaseFailure, match="no fresh pose for 4 steps"):
            _case(robot, Scripted({8: lambda: rig.tracker.drop_next(10_000)}), tmp_path)
        t_fail = time.monotonic()
        vent = rig.box.events()[-1]
        assert vent.kind == "vent" and vent.digits == (0, 0, 0) and t_fail - vent.t < 0.05
        assert (tmp_path / "case.mcap.part").exists()  # the partial log stays for inspection
    finally:
        rig.tracker.drop_next(-10_000)
        robot.close()


@pytest.mark.slow
def test_too_many_dropped_frames_fail_the_case_at_its_end(tmp_path):
    with Rig(RigOptions(drop_rate=0.6, drop_burst=8)) as rig:
        robot = hw(rig, max_stale_steps=50, max_dropped_pct=5)
        try:
            with pytest.raises(runner.CaseFailure, match="had no fresh tracker pose"):
                _case(robot, Scripted({}), tmp_path)
            assert robot.timing_summary()["dropped"] > 0.05 * len(robot.timing.rows)
        finally:
            robot.close()


def test_a_stalled_box_fails_the_case_and_its_watchdog_vents(rig, tmp_path):
    robot = hw(rig)

    def stall():
        rig.box.stalled = True

    try:
        t0 = time.monotonic()
        with pytest.raises(runner.CaseFailure, match="did not acknowledge within 50 ms"):
            _case(robot, Scripted({6: stall}), tmp_path)
        assert time.monotonic() - t0 < 3.0
        time.sleep(0.5)
        trip = rig.box.events("trip")
        assert trip and trip[-1].digits == (0, 0, 0)  # the box vented itself: the link was dead
    finally:
        rig.box.stalled = False
        robot.close()


def test_slow_waits_before_a_reset_or_a_first_command_do_not_trip_the_box(rig):
    robot = hw(rig)  # its hello checked the box, then it was vented (disarmed)
    try:
        time.sleep(0.45)  # longer than the rig's 300 ms watchdog: a slow twin or artifact load
        obs = robot.reset()
        assert obs.shape == (1, 1, 3)
        time.sleep(0.45)  # a controller planning its whole trajectory in its reset
        robot.step(torch.tensor([[20.0, 0.0, 0.0]], dtype=torch.float64))
        assert rig.box.logic.outputs == [20, 0, 0]  # armed for the first command, not at the reset
        assert not rig.box.events("trip")
        assert [e.kind for e in rig.box.events()][-2:] == ["hello", "set"]
    finally:
        robot.close()


@pytest.mark.slow
def test_overruns_fail_the_case_with_the_reason(rig, tmp_path):
    robot = hw(rig, max_overrun_pct=5, overrun_ms=5.0)
    slow = {i: (lambda: time.sleep(0.13)) for i in range(5, 9)}
    try:
        with pytest.raises(runner.CaseFailure, match="overran the 100 ms period"):
            _case(robot, Scripted(slow), tmp_path)
        s = robot.timing_summary()
        assert s["overruns"] >= 3 and s["period_max_ms"] > 120
    finally:
        robot.close()


def test_a_slew_limit_spreads_a_jump_over_steps(rig):
    robot = hw(rig, max_slew=15.0)
    try:
        robot.reset()
        for _ in range(4):
            robot.step(torch.tensor([[100.0, 0.0, 40.0]], dtype=torch.float64))
        assert [r.digits for r in robot.timing.rows] == [[15, 0, 15], [30, 0, 30], [45, 0, 40], [60, 0, 40]]
    finally:
        robot.close()


@pytest.mark.slow
def test_whole_digits_carry_their_rounding_error_and_stay_inside_the_bounds(rig):
    """The box takes whole digits: by default each chamber's rounding error goes into its next
    command, so the digits average to what was asked; 'round' holds the bias instead."""
    asked = [37.3, 0.0, 99.8]
    for mode, expect_mean in (("diffuse", asked), ("round", [37.0, 0.0, 100.0])):
        robot = hw(rig, quantise=mode)
        try:
            robot.reset()
            for _ in range(10):
                robot.step(torch.tensor([asked], dtype=torch.float64))
            digits = np.array([r.digits for r in robot.timing.rows])
            assert digits.mean(axis=0) == pytest.approx(expect_mean, abs=1e-9)
            assert set(digits[:, 0]) <= {37, 38} and digits.max() <= 100  # never past the bound
            assert np.array(set_lines(rig)[-10:]).tolist() == digits.tolist()  # what the box received
        finally:
            robot.close()


def test_the_robot_reads_the_rig_through_the_motioncapture_package(rig):
    """The real tracker path end to end: the package's OptiTrack client against the rig's NatNet."""
    host, port = rig.tracker_address
    settings = {"tracker": "motioncapture", "mocap_type": "optitrack", "tracker_host": host, "tracker_port": port}
    if importlib.util.find_spec("motioncapture") is None:
        with pytest.raises(UserError, match="pip install"):
            hw(rig, **settings)
        assert b"S " not in bytes(rig.box.received)
        return
    robot = hw(rig, **settings)
    try:
        obs = robot.reset()
        for _ in range(5):
            obs = robot.step(torch.tensor([[30.0, 60.0, 0.0]], dtype=torch.float64))
        truth = rig.pose_at(time.monotonic())
        assert np.linalg.norm(obs[0].numpy() - truth) < 2e-3  # the arm as the rig holds it, to the last frame
        assert not any(r.dropped for r in robot.timing.rows)
        assert all(r.tracker_latency_s is not None and r.tracker_latency_s < 0.05 for r in robot.timing.rows)
    finally:
        robot.close()


def test_the_am_i_support_maps_percent_of_4_bar_to_digits():
    with Rig(RigOptions(robot="am-i-support")) as rig:
        robot = hw(rig, "am-i-support-hw")
        try:
            assert robot.spec.n_actuators == 6 and robot.spec.tracked_points == ("tip", "mid")
            assert robot.spec.extra["box_digits_per_unit"] == pytest.approx(2.55)  # 255 digits for 100 %
            obs = robot.reset()
            assert obs.shape == (1, 2, 3)
            assert obs[0, 1, 2] > obs[0, 0, 2]  # the mid-section hangs above the tip
            robot.step(torch.tensor([[40.0, 0, 0, 0, 0, 100.0]], dtype=torch.float64))
            assert set_lines(rig)[-1] == [102, 0, 0, 0, 0, 255]
            assert rig.units_per_digit == pytest.approx(100.0 / 255.0)
        finally:
            robot.close()


def test_settings_come_from_a_lab_file_under_the_command_line(tmp_path):
    from harness_plugins.hardware.settings import ISupportHWSettings

    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "rig.toml").write_text(
        '[robot]\nport = "/dev/ttyACM7"\nbaud = 57600\nmocap_type = "optitrack"\ntracker_host = "10.0.0.5"\n'
        'frame = "frame.toml"\ntip_body = "isup_tip"\n'
    )
    s = ISupportHWSettings.from_config({"config": str(lab / "rig.toml"), "baud": 115200}, owner="robot i-support-hw")
    assert (s.port, s.baud, str(s.mocap_type), s.tip_body) == ("/dev/ttyACM7", 115200, "optitrack", "isup_tip")
    assert s.frame == str((lab / "frame.toml").resolve())  # relative to the file
    (lab / "bad.toml").write_text('[robot]\nport = "x"\nbaudrate = 9600\n')
    with pytest.raises(UserError, match="unknown setting.*baudrate"):
        ISupportHWSettings.from_config({"config": str(lab / "bad.toml")})
    (lab / "bad2.toml").write_text("[robot]\nbaud = 12\n")
    with pytest.raises(UserError, match="baud must be"):
        ISupportHWSettings.from_config({"config": str(lab / "bad2.toml")})
    with pytest.raises(UserError, match="does not exist"):
        ISupportHWSettings.from_config({"config": str(lab / "none.toml")})
    example = Path(__file__).resolve().parents[1] / "examples" / "lab-rig.toml"
    shipped = ISupportHWSettings.from_config({"config": str(example)})  # the documented example is valid
    assert shipped.port == "/dev/ttyACM0" and shipped.frame.endswith("frame-i-support.toml")


def test_a_hardware_robot_without_a_port_says_how_to_get_one():
    with pytest.raises(UserError, match="no serial port given"):
        plugins.instantiate(plugins.get_robot("i-support-hw"), {})
    with pytest.raises(UserError, match="actuation_high must be"):
        plugins.instantiate(plugins.get_robot("am-i-support-hw"), {"actuation_high": 150})


# --------------------------------------------------------------------------- arming lifecycle


def test_the_box_is_armed_only_from_the_first_command_to_the_end_of_the_case(rig, tmp_path):
    from harness_plugins.hardware import ArmState
    from harness_plugins.hardware.protocol import BoxState

    robot = hw(rig)
    try:
        assert robot.state is ArmState.OPEN and rig.box.logic.state is BoxState.UNARMED
        robot.reset()
        assert robot.state is ArmState.INACTIVE and rig.box.logic.state is BoxState.UNARMED  # only the tracker
        robot.step(torch.tensor([[30.0, 0.0, 0.0]], dtype=torch.float64))
        assert robot.state is ArmState.ARMED and rig.box.logic.state is BoxState.ARMED
        robot.vent()
        assert robot.state is ArmState.VENTED and rig.box.logic.state is BoxState.UNARMED
        robot.step(torch.tensor([[30.0, 0.0, 0.0]], dtype=torch.float64))  # a command after a vent arms again
        assert robot.state is ArmState.ARMED and rig.box.logic.outputs == [30, 0, 0]
    finally:
        robot.close()
    assert robot.state is ArmState.CLOSED and rig.box.logic.state is BoxState.UNARMED
    assert not rig.box.events("trip")


@pytest.mark.slow
def test_a_case_ends_vented_rather_than_holding_its_last_command(rig, tmp_path):
    """Between two cases the last command was held, armed, until the next reset vented it."""
    from harness_plugins.hardware.protocol import BoxState

    robot = hw(rig)
    try:
        _case(robot, Scripted({}), tmp_path)
        last_set, vent = rig.box.events("set")[-1], rig.box.events()[-1]
        assert vent.kind == "vent" and vent.t - last_set.t < 0.15  # right after the last step's period
        assert rig.box.logic.state is BoxState.UNARMED and rig.box.logic.outputs == [0, 0, 0]
        time.sleep(0.45)  # the work between two cases, longer than the rig's 300 ms watchdog
        assert not rig.box.events("trip")  # disarmed: nothing to trip, nothing left in the line
        _case(robot, Scripted({}), tmp_path, points=8)  # and the next case starts as the first did
    finally:
        robot.close()


def test_a_watchdog_trip_mid_case_fails_that_case_with_its_reason_and_the_next_case_runs(rig, tmp_path):
    robot = hw(rig)
    try:
        with pytest.raises(
            runner.CaseFailure,
            match=r"watchdog vented the arm .*: \d+ ms after the previous command, "
            r"the box's watchdog is 300 ms; vented",
        ):
            _case(robot, Scripted({5: lambda: time.sleep(0.45)}), tmp_path)
        assert rig.box.events("trip") and rig.box.logic.outputs == [0, 0, 0]
        time.sleep(0.1)
        steps, metrics = _case(robot, Scripted({}), tmp_path, points=8)  # the report read, the next case is ok
        assert steps > 0 and np.isfinite(metrics["e_mean_mm"])
    finally:
        robot.close()


def test_late_commands_fail_the_case_on_their_own_period_and_the_case_keeps_its_metrics(rig, tmp_path):
    """A step whose work takes 30 ms sends its command 30 ms late while the loop's ticks stay on
    time: judged on the ticks alone, such a case passed."""
    robot = hw(rig, max_overrun_pct=5, overrun_ms=5.0, command_jitter_ms=20.0)
    late = {i: (lambda: time.sleep(0.03)) for i in (6, 8, 10)}  # each: one command 30 ms late, the next early
    try:
        with pytest.raises(runner.CaseFailure, match=r"commands came more than 20 ms off the 100 ms period") as err:
            _case(robot, Scripted(late), tmp_path)
        s = robot.timing_summary()
        assert s["commands_off_period"] >= 5 and s["command_period_p99_ms"] > 120 and s["overruns"] == 0
        assert err.value.steps > 0 and err.value.metrics["e_mean_mm"] > 0  # what the case measured stays
    finally:
        robot.close()


def test_timing_rows_say_what_the_arm_got_after_the_slew_limit_and_the_digits(rig):
    robot = hw(rig, max_slew=15.0)
    try:
        robot.reset()
        for _ in range(3):
            robot.step(torch.tensor([[80.4, 0.0, 0.0]], dtype=torch.float64))
        assert [r.applied[0] for r in robot.timing.rows] == [15.0, 30.0, 45.0]  # not the 80.4 asked for
        log = robot.step_log()
        assert log["/timing"]["applied"] == [45.0, 0.0, 0.0]
        gates = log["/gates"]  # what the pose gates checked since the step before (100 Hz frames, 10 Hz steps)
        assert 5 <= gates["frames_checked"] <= 15 and gates["speed_limit_mm_s"] == 1500.0
        assert 0 < gates["max_speed_mm_s"] < 1500.0 and gates["step"] == 2
    finally:
        robot.close()


def test_a_firmware_cap_below_the_bounds_is_refused_at_start_up_not_mid_case():
    with Rig(RigOptions(cap=80)) as rig:
        with pytest.raises(UserError, match=r"caps every chamber at digit 80 .* lower actuation_high to 80 or flash"):
            hw(rig)
        assert rig.box.logic.outputs == [0, 0, 0]
        hw(rig, actuation_high=80).close()  # reconciled: the bounds inside what the box applies


def test_a_run_on_the_arm_writes_the_raw_serial_log_into_its_run_directory(rig, tmp_path):
    settings = {**rig.robot_settings(), "reset_settle_s": 0.2, **RELAXED}
    request = runner.RunRequest(
        suite=_suite(tmp_path, points=6), controller="test-inverse", robot="i-support-hw", robot_config=settings
    )
    run_dir, results = runner.run(request, tmp_path / "run", progress=False)
    assert results[0].ok, results[0].error
    lines = (run_dir / "serial.log").read_text().splitlines()
    assert lines[0].startswith("# i-support-hw: the box on ")
    sent = [line.split(" ", 2)[2] for line in lines[1:] if line.split(" ")[1] == ">"]
    got = [line.split(" ", 2)[2] for line in lines[1:] if line.split(" ")[1] == "<"]
    assert sum(s.startswith("S ") for s in sent) >= results[0].steps  # the lead-in's commands too
    assert [s.encode() + b"\n" for s in sent if s.startswith("S ")] == [
        line for _, line in rig.box.lines if line.startswith(b"S ")
    ]  # every set-all the box received, as it received it
    assert len(got) >= len(sent) - 1 and all(g[0] in "AHWE" for g in got)


def test_the_loop_runs_under_sched_fifo_only_while_armed(rig):
    import os

    if not hasattr(os, "sched_getscheduler"):
        pytest.skip("no SCHED_FIFO on this platform")
    normal = os.sched_getscheduler(0)
    robot = hw(rig, realtime="auto")
    try:
        # Where this process may not use SCHED_FIFO, auto runs the armed loop at normal priority.
        armed = os.SCHED_FIFO if robot.priority.permitted else normal
        robot.reset()
        assert os.sched_getscheduler(0) != os.SCHED_FIFO  # not while vented and waiting
        robot.step(torch.tensor([[20.0, 0.0, 0.0]], dtype=torch.float64))
        assert os.sched_getscheduler(0) == armed and rig.box.logic.outputs == [20, 0, 0]
        robot.vent()
        assert os.sched_getscheduler(0) != os.SCHED_FIFO
    finally:
        robot.close()
    assert os.sched_getscheduler(0) != os.SCHED_FIFO


def test_realtime_fifo_is_refused_at_start_up_where_it_is_not_permitted(rig, monkeypatch):
    import os

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    with pytest.raises(UserError, match=r"realtime=fifo: this process may not use SCHED_FIFO; see docs/hardware.md"):
        hw(rig, realtime="fifo")
    assert rig.box.logic.outputs == [0, 0, 0]
    robot = hw(rig, realtime="auto")  # auto: one line, and the loop runs at normal priority
    try:
        assert not robot.priority.permitted
    finally:
        robot.close()


def test_a_collection_on_the_arm_keeps_each_steps_timing_and_the_serial_log(rig, tmp_path):
    from harness import datasets
    from harness.recording import read_messages

    robot = hw(rig)
    out = datasets.collect(robot, "dynamic", 12, tmp_path / "babble.mcap", progress=False, log=lambda _: None)
    rows = [msg for topic, _, msg in read_messages(out) if topic == "/timing"]
    assert [r["step"] for r in rows] == list(range(12))  # one per sample, by the sample's number
    assert all(abs(r["command_period_s"] - 0.1) < 0.06 for r in rows[1:]) and "command_period_s" not in rows[0]
    assert [r["applied"] for r in rows] == [[float(d) for d in r["digits"]] for r in rows]
    data = datasets.load(out)
    assert len(data) == 12  # the dataset reads as before
    log = (tmp_path / "babble.mcap.logs" / "serial.log").read_text().splitlines()
    assert sum(" > S " in line for line in log) == 12


def test_the_boxs_emergency_stop_vents_and_ends_the_run_until_a_new_robot_after_the_release(rig):
    robot = hw(rig)
    try:
        robot.reset()
        robot.step(torch.tensor([[50.0, 0.0, 0.0]], dtype=torch.float64))
        rig.box.estop(True)
        assert rig.box.logic.outputs == [0, 0, 0]
        with pytest.raises(KeyboardInterrupt):  # the run stops (finished cases kept), not a failed case
            robot.step(torch.tensor([[50.0, 0.0, 0.0]], dtype=torch.float64))
        rig.box.estop(False)
        with pytest.raises(KeyboardInterrupt):  # released, but latched for this robot: no next case
            robot.reset()
    finally:
        robot.close()
    assert not [e for e in rig.box.events("set") if e.t > rig.box.events("estop")[0].t]
    rig.box.estop(True)
    with pytest.raises(EmergencyStop, match="refuses to arm: its emergency-stop input is active"):
        hw(rig)
    rig.box.estop(False)
    robot = hw(rig)  # released: a new robot arms again
    try:
        robot.reset()
        robot.step(torch.tensor([[20.0, 0.0, 0.0]], dtype=torch.float64))
        assert rig.box.logic.outputs == [20, 0, 0]
    finally:
        robot.close()


def test_pressure_readback_follows_the_command_with_the_twins_lag_beside_each_command():
    with Rig(RigOptions(watchdog_s=0.3, readback=True)) as rig:
        robot = hw(rig, pressure_readback=True)
        try:
            robot.reset()
            for _ in range(15):
                robot.step(torch.tensor([[80.0, 0.0, 0.0]], dtype=torch.float64))
            rows = robot.timing.rows
            first = [r.pressure_digits[0] for r in rows]
            assert first[0] < 10  # read right after the first command: the chamber has not filled yet
            assert first[2] < 70  # still rising a few periods later: the twin's delay and lag
            assert all(b >= a - 1 for a, b in zip(first, first[1:], strict=False))  # rising, not jumping
            assert abs(first[-1] - 80) <= 4  # and close to the command after 1.5 s (tau 0.2 s)
            assert all(r.pressure_digits[1:] == [0, 0] for r in rows)  # the other chambers stay empty
            log = robot.step_log()["/timing"]
            assert log["pressure_digits"] == rows[-1].pressure_digits
            assert log["pressure"] == [float(d) for d in rows[-1].pressure_digits]  # i-support: 1 digit a unit
            assert 0 < log["readback_s"] < 0.05
            assert sum(1 for _, line in rig.box.lines if line.startswith(b"P ")) == 15 + 1  # each step, and built
        finally:
            robot.close()


def test_pressure_readback_on_a_box_without_it_is_refused_at_start_up(rig):
    with pytest.raises(UserError, match=r"pressure_readback is on but the box .* has no pressure readback"):
        hw(rig, pressure_readback=True)
    assert rig.box.logic.outputs == [0, 0, 0]
    reads = sum(1 for _, line in rig.box.lines if line.startswith(b"P "))
    assert reads == 1  # asked once, when the robot was built
    robot = hw(rig)  # off (the default): no read at all, and no field in /timing
    try:
        robot.reset()
        robot.step(torch.tensor([[20.0, 0.0, 0.0]], dtype=torch.float64))
        assert "pressure_digits" not in robot.step_log()["/timing"]
        assert sum(1 for _, line in rig.box.lines if line.startswith(b"P ")) == reads
    finally:
        robot.close()
