"""Frames: the fit, the frame file, and a calibration against a rig whose tracker frame is moved."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness import UserError, plugins
from harness_plugins.hardware import FrameTransform, fit_frame, load_frame, save_frame
from harness_plugins.hardware.calibrate import calibrate_frame, write
from harness_plugins.hardware.frames import rotation_rpy
from harness_plugins.hardware.rig import Rig, RigOptions


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle of the rotation that takes ``b`` to ``a``."""
    return math.degrees(math.acos(np.clip((np.trace(a @ b.T) - 1) / 2, -1.0, 1.0)))


def test_the_fit_recovers_a_known_frame_from_noisy_directions():
    rng = np.random.default_rng(0)
    rest_b = np.array([0.0, 0.0, -0.22])
    moved_b = rest_b + np.array([[0.05, 0.0, 0.02], [-0.025, 0.043, 0.02], [-0.025, -0.043, 0.02]])
    true = FrameTransform.from_pose([0.4, -0.3, 1.1], [-90.0, 5.0, 140.0]).inverse()  # base <- tracker
    to_tracker = true.inverse()
    rest_t = to_tracker.apply(rest_b)
    # The arm bends 30 % more than its model, and the tracker adds 0.2 mm of noise.
    moved_t = to_tracker.apply(rest_b + 1.3 * (moved_b - rest_b)) + rng.normal(0, 2e-4, (3, 3))
    frame, residual = fit_frame(rest_t, moved_t, rest_b, moved_b)
    assert angle_deg(frame.rotation, true.rotation) < 0.5
    assert frame.apply(rest_t) == pytest.approx(rest_b, abs=1e-12)  # rest onto rest, exactly
    assert residual.max() < 1.0


def test_degenerate_calibrations_are_refused():
    rest = np.zeros(3)
    with pytest.raises(UserError, match="did not move"):
        fit_frame(rest, np.array([[0.01, 0, 0], [0, 0, 0]]), rest, np.array([[0.01, 0, 0], [0, 0.01, 0]]))
    with pytest.raises(UserError, match="along one line"):
        fit_frame(rest, np.array([[0.01, 0, 0], [0.02, 0, 0]]), rest, np.array([[0.01, 0, 0], [0.03, 0, 0]]))


def test_frame_files_round_trip_and_bad_ones_are_one_line(tmp_path):
    frame = FrameTransform(rotation_rpy([10, 20, 30]), np.array([0.1, 0.2, 0.3]))
    path = save_frame(tmp_path / "f.toml", frame, robot="i-support-hw", residual_deg=[0.1, 0.2])
    back = load_frame(path)
    assert back.rotation == pytest.approx(frame.rotation, abs=1e-15)
    assert back.translation == pytest.approx(frame.translation, abs=1e-15)
    assert back.meta["robot"] == "i-support-hw"
    with pytest.raises(UserError, match="does not exist"):
        load_frame(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text(
        "[frame]\nrotation = [[2.0, 0, 0], [0, 1, 0], [0, 0, 1]]\ntranslation = [0, 0, 0]\n"
    )
    with pytest.raises(UserError, match="not a valid frame file.*orthonormal"):
        load_frame(tmp_path / "bad.toml")
    (tmp_path / "bad2.toml").write_text("frame = 3\n")
    with pytest.raises(UserError, match="not a valid frame file"):
        load_frame(tmp_path / "bad2.toml")


@pytest.mark.slow
def test_calibration_on_a_rig_with_a_moved_tracker_frame_gives_back_the_twins_frame(tmp_path):
    # The mocap's frame is y-up and turned and shifted, as a lab's often is.
    offset = FrameTransform.from_pose([0.35, 1.2, -0.4], [90.0, 0.0, 25.0])
    with Rig(RigOptions(frame_offset=offset, seed=3)) as rig:
        # Generous staleness and timing limits: this test is about geometry, on a busy machine too.
        relaxed = {"overrun_ms": 60.0, "command_jitter_ms": 60.0}
        config = {**rig.robot_settings(), "reset_settle_s": 0.5, "max_pose_age_ms": 300.0, **relaxed}
        robot = plugins.instantiate(plugins.get_robot("i-support-hw"), config)
        twin = plugins.instantiate(plugins.get_robot("i-support"), {})
        try:
            cal = calibrate_frame(robot, twin, level=0.6, settle_s=1.5, samples=5, echo=lambda _: None)
        finally:
            robot.close()
        assert angle_deg(cal.frame.rotation, offset.inverse().rotation) < 1.0
        assert cal.residual_deg.max() < 2.0
        path = write(tmp_path / "frame.toml", cal, "i-support-hw", "i-support", 0.6)

        # The last pose was one chamber at 60 %: the reset's vented wait brings the arm back to rest.
        calibrated = plugins.instantiate(
            plugins.get_robot("i-support-hw"), {**config, "frame": str(path), "reset_settle_s": 4.0}
        )
        try:
            rest = calibrated.reset()[0, 0].numpy()
        finally:
            calibrated.close()
    # Now the arm's rest is where the twin's spec says, within the tracker's noise.
    assert np.linalg.norm(rest - np.array(calibrated.spec.rest_position)) < 0.5e-3
