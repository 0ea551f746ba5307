"""Plausibility gates of the hardware robot against the simulated rig: a moved tracker frame, a
false pose between two steps, swapped markers, the workspace, and frame files of another arm."""

from __future__ import annotations

import csv
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_bad_inputs import one_line_exit_2

from harness import NOMINAL, Controller, plugins, runner, suite
from harness import trajectories as trajs
from harness_plugins.hardware import FrameTransform, GateLimits, PoseGates, save_frame
from harness_plugins.hardware.protocol import BoxState
from harness_plugins.hardware.rig import Rig, RigOptions

# These tests are about poses, not about a busy machine's timing.
RELAXED = {"overrun_ms": 60.0, "command_jitter_ms": 60.0}


def hw(rig: Rig, name: str = "i-support-hw", **settings):
    config = {**rig.robot_settings(), "reset_settle_s": 0.2, **RELAXED, **settings}
    return plugins.instantiate(plugins.get_robot(name), config)


def frame_file(path: Path, robot: str = "i-support-hw", twin: str | None = "i-support") -> Path:
    """A frame file of the unmoved rig (the tracker's frame is the base frame), as calibrate writes it."""
    rest = list(plugins.instantiate(plugins.get_robot(robot.removesuffix("-hw")), {}).spec.rest_position)
    info = {"robot": robot, "rest_base": rest, "rest_tracker": rest, "rest_base_points": [rest]}
    if twin is not None:
        info["twin"] = twin
    return save_frame(path, FrameTransform(), **info)


class Holding(Controller):
    """Holds one actuation, records what it was shown and runs a hook at chosen steps."""

    def __init__(self, hooks: dict[int, object] | None = None, level: tuple[float, ...] = (40.0, 0.0, 20.0)) -> None:
        self.hooks, self.level, self.seen = hooks or {}, level, []

    def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):
        self.t = 0

    def act(self, obs, target_next):
        self.seen.append(obs[0].numpy().copy())
        if (hook := self.hooks.get(self.t)) is not None:
            hook()
        self.t += 1
        return torch.tensor([self.level], dtype=torch.float64)


def _case(robot, controller, tmp_path: Path, points: int = 30):
    traj = trajs.build("circle-v1", robot.spec, {"laps": 1, "points_per_lap": points}, lead_in_s=0.5)
    return runner.run_case(robot, controller, traj, seed=0, scenario=NOMINAL, log_path=tmp_path / "case.mcap")


def _suite(tmp_path: Path, cases: int = 1) -> suite.Suite:
    text = '[suite]\nname = "gates"\nseeds = [0]\nscenarios = ["nominal"]\nlead_in_s = 0.3\n'
    for i in range(cases):
        text += f'[[cases]]\nname = "c{i}"\ntrajectory = "circle-v1"\nparams = {{ laps = 1, points_per_lap = 40 }}\n'
    (tmp_path / "s.toml").write_text(text)
    return suite.load(str(tmp_path / "s.toml"))


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "results.csv") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- rest pose


def test_a_tracker_frame_moved_30_mm_fails_every_case_at_its_reset_and_never_arms(tmp_path):
    frame = frame_file(tmp_path / "frame.toml")
    moved = FrameTransform.from_pose([0.03, 0.0, 0.0], [0.0, 0.0, 0.0])
    with Rig(RigOptions(frame_offset=moved)) as rig:
        settings = {**rig.robot_settings(), "frame": str(frame), "reset_settle_s": 0.2, "rest_wait_s": 0.5, **RELAXED}
        request = runner.RunRequest(
            suite=_suite(tmp_path, cases=2), controller="test-inverse", robot="i-support-hw", robot_config=settings
        )
        run_dir, results = runner.run(request, tmp_path / "run", progress=False)
        assert b"S " not in bytes(rig.box.received) and b"H" in bytes(rig.box.received)  # checked, never commanded
        assert rig.box.logic.state is not BoxState.ARMED and rig.box.logic.outputs == [0, 0, 0]
    assert [r.ok for r in results] == [False, False]
    rows = _rows(run_dir)
    assert [r["status"] for r in rows] == ["failed", "failed"]
    for row in rows:
        assert re.search(r"the tip rests (29|30)\.\d mm from the frame file's rest pose", row["error"]), row["error"]
        assert "rest_tolerance_mm 5" in row["error"] and "calibrate again" in row["error"]


def test_the_same_frame_file_on_the_unmoved_rig_passes_the_rest_check(tmp_path):
    frame = frame_file(tmp_path / "frame.toml")
    with Rig(RigOptions()) as rig:
        robot = hw(rig, frame=str(frame))
        try:
            obs = robot.reset()
            assert np.linalg.norm(obs[0, 0].numpy() - robot.spec.rest_position) < 1e-3
        finally:
            robot.close()


def test_a_reset_waits_for_the_arm_to_come_to_rest_before_it_judges(tmp_path):
    """The arm let go of a large command needs a moment: the reset waits (at most rest_wait_s)."""
    with Rig(RigOptions()) as rig:
        robot = hw(rig, reset_settle_s=0.0, rest_wait_s=3.0)
        try:
            robot.reset()
            for _ in range(10):
                robot.step(torch.tensor([[100.0, 0.0, 0.0]], dtype=torch.float64))
            t0 = time.monotonic()
            obs = robot.reset()  # vented now, 60 mm from rest at first
            waited = time.monotonic() - t0
            assert np.linalg.norm(obs[0, 0].numpy() - robot.spec.rest_position) <= 0.005
            assert 0.1 < waited < 3.0
        finally:
            robot.close()


# --------------------------------------------------------------------------- false poses


def test_a_false_pose_30_mm_off_vents_at_once_and_the_controller_never_sees_it(tmp_path):
    with Rig(RigOptions()) as rig:
        robot = hw(rig)
        controller = Holding({8: lambda: rig.tracker.jump_next((0.03, 0.0, 0.0), frames=50)})
        try:
            with pytest.raises(runner.CaseFailure, match=r"the tip moved 3\d\.\d mm in \d+ ms between two tracker"):
                _case(robot, controller, tmp_path)
            assert robot.tripped is not None
            t_trip = robot.tripped[0]
            vent = next(e for e in rig.box.events() if e.t >= rig.tracker.fault_sent[0] and e.kind == "vent")
            after_trip, after_glitch = vent.t - t_trip, vent.t - rig.tracker.fault_sent[0]
            print(f"\nfalse pose: vented {after_trip * 1000:.1f} ms after the trip, {after_glitch * 1000:.0f} ms after")
            assert after_trip < 0.05 and after_glitch < 0.1 + 0.05  # at the next step's read, within one period
            assert vent.digits == (0, 0, 0) and rig.box.logic.state is not BoxState.ARMED
        finally:
            robot.close()
    x = np.array([o[0, 0] for o in controller.seen])
    assert x.max() - x[0] < 0.015  # the controller acted on the arm's poses only, never on the false one


def test_a_false_pose_fails_the_case_in_results_csv_with_its_reason(tmp_path):
    with Rig(RigOptions()) as rig:

        def glitch() -> None:
            deadline = time.monotonic() + 60
            while len(rig.box.events("set")) < 10 and time.monotonic() < deadline:
                time.sleep(0.005)
            rig.tracker.jump_next((0.0, 0.03, 0.0), frames=50)

        threading.Thread(target=glitch, daemon=True).start()
        request = runner.RunRequest(
            suite=_suite(tmp_path),
            controller="test-inverse",
            robot="i-support-hw",
            robot_config={**rig.robot_settings(), "reset_settle_s": 0.2, **RELAXED},
        )
        run_dir, _ = runner.run(request, tmp_path / "run", progress=False)
    (row,) = _rows(run_dir)
    assert row["status"] == "failed"
    assert "PoseImplausible: the tip moved" in row["error"] and "max_speed_mm_s 1500" in row["error"], row["error"]


@pytest.mark.slow
def test_full_range_commands_on_the_rig_do_not_trip_the_speed_gate():
    """The fastest the I-Support twin moves (whole-range steps) stays inside the default limit."""
    with Rig(RigOptions()) as rig:
        robot = hw(rig)
        try:
            robot.reset()
            for i in range(24):
                level = [[100.0, 0.0, 0.0]] if (i // 4) % 2 == 0 else [[0.0, 100.0, 100.0]]
                robot.step(torch.tensor(level, dtype=torch.float64))
            assert robot.tripped is None
        finally:
            robot.close()


@pytest.mark.slow
def test_swapped_markers_on_the_am_i_support_are_refused_at_the_reset_and_mid_case(tmp_path):
    swapped = RigOptions(robot="am-i-support", body_names={"tip": "mid", "mid": "tip"})
    with Rig(swapped) as rig:
        robot = hw(rig, "am-i-support-hw")
        try:
            with pytest.raises(Exception, match="nearer the base than the mid-section.*swapped"):
                robot.reset()
            assert b"S " not in bytes(rig.box.received)
        finally:
            robot.close()
    with Rig(RigOptions(robot="am-i-support")) as rig:
        robot = hw(rig, "am-i-support-hw", reset_settle_s=1.0)
        level = (30.0, 0.0, 0.0, 0.0, 20.0, 0.0)
        try:
            with pytest.raises(runner.CaseFailure, match="swapped"):
                _case(robot, Holding({6: lambda: rig.tracker.swap_next(20)}, level), tmp_path)
            assert rig.box.logic.outputs == [0] * 6
        finally:
            robot.close()


# --------------------------------------------------------------------------- the gates alone


def test_the_gates_alone():
    spec = plugins.instantiate(plugins.get_robot("am-i-support"), {}).spec
    gates = PoseGates(spec, GateLimits(max_speed_m_s=1.0, workspace_margin_m=0.02))
    rest = np.array([spec.rest_position, [0.0, 0.0, spec.rest_position[2] / 2]])
    assert gates.pose_reason(rest) is None
    assert "swapped" in gates.pose_reason(rest[::-1])
    below = rest.copy()
    below[0, 2] = spec.workspace_low[2] - 0.021
    assert "1.0 mm outside the spec's workspace widened by workspace_margin_mm 20" in gates.pose_reason(below)
    below[0, 2] = spec.workspace_low[2] - 0.019
    assert gates.pose_reason(below) is None  # inside the margin
    # 1 m/s: 10 mm in 10 ms, plus 2 mm of noise; frames closer than 10 ms count as 10 ms apart
    moved = rest + [[0.0119, 0.0, 0.0], [0.0, 0.0, 0.0]]
    assert gates.move_reason(rest, moved, 0.010) is None
    assert gates.move_reason(rest, moved, 0.001) is None
    assert "moved 12.5 mm in 10 ms" in gates.move_reason(rest, rest + [[0.0125, 0, 0], [0, 0, 0]], 0.010)
    assert gates.move_reason(rest, rest + [[0.05, 0, 0], [0, 0, 0]], 0.060) is None  # a dropout: more time
    assert "swapped between two tracker frames" in gates.move_reason(rest, rest[::-1], 0.010)
    off = PoseGates(spec, GateLimits(None, 5.0, None, None))
    assert off.move_reason(rest, rest + 1.0, 0.01) is None and off.pose_reason(below) is None
    assert not off.checks_rest and gates.tracker_frame_only().pose_reason(rest[::-1]) is None


# --------------------------------------------------------------------------- frame files


@pytest.mark.parametrize(
    "robot, twin, needle",
    [
        ("am-i-support-hw", "am-i-support", "is for robot 'am-i-support-hw', not 'i-support-hw'"),
        ("i-support-hw", "i-support-r1", "is for twin 'i-support-r1', not 'i-support'"),
        ("i-support-hw", None, "names no twin, not 'i-support'"),
    ],
)
def test_a_frame_file_of_another_arm_or_twin_is_refused_before_the_port_opens(capsys, tmp_path, robot, twin, needle):
    path = tmp_path / "frame.toml"
    save_frame(path, FrameTransform(), robot=robot, **({"twin": twin} if twin else {}))
    argv = ["run", "trajectory", "circle-v1", "--controller", "test-inverse", "--robot", "i-support-hw"]
    argv += ["--robot-set", f"frame={path}", "--robot-set", f"port={tmp_path / 'ttyNOPE'}", "--out", tmp_path / "r"]
    line = one_line_exit_2(capsys, argv, needle)
    assert "harness calibrate frame --robot i-support-hw" in line
    assert not (tmp_path / "r").exists()


def test_a_frame_file_whose_rest_pose_is_no_pose_is_one_line(tmp_path):
    from harness import UserError
    from harness_plugins.hardware import load_frame

    for key, bad in (("rest_base", [0.0, 0.0]), ("rest_base", [0.0, 0.0, float("nan")]), ("rest_base_points", [1, 2])):
        path = save_frame(tmp_path / "f.toml", FrameTransform(), robot="i-support-hw", twin="i-support", **{key: bad})
        with pytest.raises(UserError, match=f"not a valid frame file: {key} must be"):
            load_frame(path)
