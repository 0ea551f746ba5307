"""Trackers against the rig's fake motion-capture system (NatNet 3.0 on localhost)."""

from __future__ import annotations

import importlib.util
import sys
import time

import numpy as np
import pytest

from harness import UserError
from harness_plugins.hardware import FrameTransform, LoopbackTracker, MotionCaptureTracker, natnet
from harness_plugins.hardware.rig import FakeTracker
from harness_plugins.hardware.tracker import MOTIONCAPTURE_HINT, import_motioncapture

HAS_MOTIONCAPTURE = importlib.util.find_spec("motioncapture") is not None


ORIGIN: list[float] = [0.0]


def moving(t: float) -> np.ndarray:
    """Two bodies whose x is the capture time since the fixture started (small: float32 on the wire)."""
    return np.array([[t - ORIGIN[0], 0.01, -0.2], [t - ORIGIN[0], 0.02, -0.1]])


@pytest.fixture
def fake():
    ORIGIN[0] = time.monotonic()
    tr = FakeTracker(("tip", "mid"), moving, rate_hz=100.0, latency_s=0.02).start()
    yield tr
    tr.close()


def test_natnet_packets_round_trip():
    sid, payload = natnet.split(natnet.pack_server_info(45678))
    info = natnet.unpack_server_info(payload)
    assert sid == natnet.NAT_SERVERINFO and info.data_port == 45678 and info.natnet_version == (3, 0, 0, 0)
    assert natnet.unpack_modeldef(natnet.split(natnet.pack_modeldef([(1, "tip"), (7, "mid")]))[1]) == {
        1: "tip",
        7: "mid",
    }
    bodies = [natnet.BodyPose(1, (0.1, 0.2, 0.3)), natnet.BodyPose(7, (1.0, 2.0, 3.0), tracked=False)]
    fid, payload = natnet.split(natnet.pack_frame(42, bodies, 123456789, 123999999))
    frame = natnet.unpack_frame(payload)
    assert fid == natnet.NAT_FRAMEOFDATA and frame.frame_number == 42 and frame.stamp_ns == 123456789
    assert frame.bodies[0].position == pytest.approx((0.1, 0.2, 0.3)) and not frame.bodies[1].tracked
    with pytest.raises(ValueError):
        natnet.split(natnet.pack_frame(1, bodies, 0, 0)[:-3])


def test_the_loopback_tracker_reads_the_newest_frame_and_its_latency(fake):
    host, port = fake.address
    tr = LoopbackTracker(host, port, ("tip", "mid"))
    try:
        first = tr.wait_for_frame(1.0)
        assert first is not None
        time.sleep(0.2)
        f = tr.latest()
        assert f.seq > first.seq  # newer frames keep coming (about 20 in 0.2 s on an idle machine)
        assert set(f.bodies) == {"tip", "mid"}
        assert f.bodies["mid"][1] == pytest.approx(0.02)
        # The body's x is its capture time: 20 ms of emulated latency, as the stamp says.
        assert f.captured == pytest.approx(ORIGIN[0] + f.bodies["tip"][0], abs=1e-5)
        assert 0.019 < f.received - f.captured < 0.5  # at least the emulated 20 ms
    finally:
        tr.close()


def test_dropped_frames_are_not_delivered_and_the_frame_offset_is_applied():
    offset = FrameTransform.from_pose([0.1, -0.2, 1.0], [90.0, 0.0, 30.0])
    fake = FakeTracker(("tip",), lambda t: np.array([[0.01, 0.02, -0.2]]), rate_hz=100.0, frame_offset=offset).start()
    try:
        tr = LoopbackTracker(*fake.address, ("tip",))
        f = tr.wait_for_frame(1.0)
        assert f.bodies["tip"] == pytest.approx(offset.apply(np.array([0.01, 0.02, -0.2])), abs=1e-6)
        assert offset.inverse().apply(f.bodies["tip"]) == pytest.approx([0.01, 0.02, -0.2], abs=1e-6)
        fake.drop_next(30)  # 0.3 s without a frame
        time.sleep(0.02)
        seq = tr.latest().seq
        time.sleep(0.2)
        assert tr.latest().seq <= seq + 1
        time.sleep(0.3)
        assert tr.latest().seq > seq + 5
        assert fake.dropped >= 30
        tr.close()
    finally:
        fake.close()


def test_a_missing_tracker_or_body_is_one_clear_line(fake):
    with pytest.raises(UserError, match="streams no body wrist"):
        LoopbackTracker(*fake.address, ("tip", "wrist"))
    fake.close()
    with pytest.raises(UserError, match="no tracker answers"):
        LoopbackTracker(*fake.address, ("tip",), connect_timeout_s=0.3)


def test_without_the_motioncapture_package_a_tracker_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "motioncapture", None)  # as if it were not installed
    with pytest.raises(UserError) as err:
        import_motioncapture()
    assert "\n" not in str(err.value) and MOTIONCAPTURE_HINT in str(err.value)
    with pytest.raises(UserError, match="pip install"):
        MotionCaptureTracker("optitrack", "127.0.0.1", ("tip",))


def test_the_motioncapture_package_reads_the_rig_through_its_own_natnet_client(fake):
    """The real path: the package's OptiTrack client (in the bridge process) parses the rig's packets."""
    host, port = fake.address
    if not HAS_MOTIONCAPTURE:  # the extra is not installed here: the robot must say so, in one line
        with pytest.raises(UserError, match="pip install"):
            MotionCaptureTracker("optitrack", host, ("tip", "mid"), {"port_command": str(port)})
        return
    tr = MotionCaptureTracker("optitrack", host, ("tip", "mid"), {"port_command": str(port)})
    try:
        f = tr.wait_for_frame(3.0)
        assert f is not None
        time.sleep(0.2)
        f = tr.latest()
        assert f.bodies["mid"] == pytest.approx([f.bodies["mid"][0], 0.02, -0.1], abs=1e-6)  # float32 on the wire
        assert 0.0 <= f.received - f.captured < 0.05
        assert time.monotonic() - f.received < 0.05
    finally:
        tr.close()
    assert tr._proc.poll() is not None  # closing ended the bridge process


def test_a_wrong_body_name_through_the_motioncapture_package_is_refused_at_once_with_the_names_streamed(fake):
    host, port = fake.address
    said = r"streams no body tpi; it has: mid, tip$" if HAS_MOTIONCAPTURE else "pip install"
    with pytest.raises(UserError, match=said):
        MotionCaptureTracker("optitrack", host, ("tpi",), {"port_command": str(port)})


def test_the_motioncapture_tracker_refuses_a_silent_system_after_its_timeout():
    if not HAS_MOTIONCAPTURE:
        with pytest.raises(UserError, match="pip install"):
            MotionCaptureTracker("mock", "", ("tip",))
        return
    t0 = time.monotonic()
    with pytest.raises(UserError, match="no answer within 1 s"):
        MotionCaptureTracker("optitrack", "127.0.0.1", ("tip",), {"port_command": "9"}, connect_timeout_s=1.0)
    assert time.monotonic() - t0 < 3.0
    tr = MotionCaptureTracker("mock", "", ("tip",), {"rigid_bodies": "tip(0.1,0.2,0.3,1,0,0,0)"})
    try:
        assert tr.wait_for_frame(2.0).bodies["tip"] == pytest.approx([0.1, 0.2, 0.3], abs=1e-6)
    finally:
        tr.close()
