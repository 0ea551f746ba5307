"""The pyserial driver against the rig's fake box on a pseudo-terminal (no twin needed)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from harness import UserError
from harness.hardware import BoxDriver, BoxFault, BoxStalled, UnsafeCommand
from harness.hardware.protocol import BoxLogic, decode, encode
from harness.hardware.rig import FakeBox


@pytest.fixture
def box():
    fake = FakeBox(3, cap=200, watchdog_s=0.3, baud=None).start()
    yield fake
    fake.close()


def _sent_lines(fake: FakeBox) -> list[list[str]]:
    return [decode(line) for line in bytes(fake.received).splitlines(keepends=True)]


def test_hello_then_set_all_is_acknowledged_with_the_digits_applied(box):
    d = BoxDriver(box.port, limit=150, ack_timeout_s=0.2)
    info = d.hello(3)
    assert (info.protocol, info.channels, info.cap, info.watchdog_ms) == (1, 3, 200, 300)
    assert d.limit == 150  # the host's own limit is below the box's cap
    latency = d.set_all([10, 150, 0])
    assert 0 < latency < 0.2
    assert box.logic.outputs == [10, 150, 0]
    d.close()
    assert box.logic.outputs == [0, 0, 0]  # close vents
    assert _sent_lines(box)[-1][0] == "X"


def test_the_driver_writes_nothing_it_refuses(box):
    d = BoxDriver(box.port, limit=100, ack_timeout_s=0.2)
    d.hello(3)
    d.set_all([1, 2, 3])
    before = bytes(box.received)
    for bad in ([101, 0, 0], [-1, 0, 0], [1.5, 0, 0], [float("nan"), 0, 0], [True, 0, 0], [0, 0, 0, 0], ["7", 0, 0]):
        with pytest.raises(UnsafeCommand):
            d.set_all(bad)
    time.sleep(0.05)
    assert bytes(box.received) == before  # not one byte of a refused command reached the port
    assert d.set_all(np.array([4, 5, 6])[:3].tolist()) > 0  # numpy ints are real integers
    d.close()


def test_a_stalled_box_is_detected_within_the_ack_timeout(box):
    d = BoxDriver(box.port, ack_timeout_s=0.05)
    d.hello(3)
    box.stalled = True  # the cable is cut: nothing reaches the box, nothing comes back
    t0 = time.monotonic()
    with pytest.raises(BoxStalled, match="did not acknowledge within 50 ms"):
        d.set_all([1, 1, 1])
    assert time.monotonic() - t0 < 0.2
    time.sleep(0.45)
    assert [e.kind for e in box.events()][-1] == "trip"  # and the box vented on its own
    assert box.logic.outputs == [0, 0, 0]
    d.close()


def test_a_watchdog_trip_and_a_refusal_are_faults(box):
    d = BoxDriver(box.port, ack_timeout_s=0.2)
    d.hello(3)
    d.set_all([50, 50, 50])
    time.sleep(0.45)  # longer than the box's 300 ms watchdog
    with pytest.raises(BoxFault, match="watchdog vented"):
        d.set_all([50, 50, 50])
    with pytest.raises(BoxFault, match="TRIPPED"):
        d.set_all([50, 50, 50])
    d.hello(3)  # re-arms
    d.set_all([60, 60, 60])
    assert box.logic.outputs == [60, 60, 60]
    d.limit = 255  # a host that believes the box allows more than its cap of 200
    with pytest.raises(BoxFault, match="RANGE"):
        d.set_all([255, 0, 0])
    assert box.logic.outputs == [60, 60, 60]
    d.close()


def test_a_vent_after_the_watchdog_tripped_is_not_a_fault(box):
    d = BoxDriver(box.port, ack_timeout_s=0.2)
    d.hello(3)
    d.set_all([50, 50, 50])
    time.sleep(0.45)  # the box's 300 ms watchdog vents it and reports so before the vent's answer
    assert box.events("trip")
    assert d.vent() < 0.2  # the arm is at 0 either way: the report is read past, not raised
    assert box.logic.outputs == [0, 0, 0]
    d.close()


class _OtherProtocol(BoxLogic):
    def handle(self, line, now):
        out = super().handle(line, now)
        if not out.startswith(b"H "):
            return out
        tokens = decode(out)
        return encode("H", 2, *tokens[2:])  # a box of a future protocol version


def test_a_box_of_another_protocol_or_too_few_channels_is_refused():
    fake = FakeBox(3, baud=None).start()
    try:
        with pytest.raises(UserError, match="needs 6"):
            BoxDriver(fake.port).hello(6)
        fake.logic.__class__ = _OtherProtocol
        with pytest.raises(UserError, match="speaks protocol 2"):
            BoxDriver(fake.port, boot_s=1.0).hello(3)
    finally:
        fake.close()


def test_only_one_driver_opens_a_box(box):
    first = BoxDriver(box.port)
    try:
        with pytest.raises(UserError, match="in use by another program or robot"):
            BoxDriver(box.port)
    finally:
        first.close()
    BoxDriver(box.port).close()  # free again once the first is closed


def test_no_port_or_no_box_is_one_clear_line(tmp_path):
    with pytest.raises(UserError, match="no serial port"):
        BoxDriver("")
    with pytest.raises(UserError, match="cannot open"):
        BoxDriver(str(tmp_path / "ttyNOPE"))
    fake = FakeBox(3, baud=None)  # never started: a port with nothing behind it
    try:
        with pytest.raises(UserError, match="does not answer the hello"):
            BoxDriver(fake.port, boot_s=0.3).hello(3)
    finally:
        fake.close()


def test_an_idle_trip_at_the_default_watchdog_leaves_every_vent_working():
    """The issue's repro: hello, a command, 0.7 s idle at the firmware's 500 ms; the vent
    after it failed on the box's report (the second one worked)."""
    fake = FakeBox(3, watchdog_s=0.5).start()
    d = BoxDriver(fake.port)
    try:
        d.hello(3)
        d.set_all([30, 0, 0])
        time.sleep(0.7)
        assert fake.events("trip")
        assert d.vent() < 0.05 and d.vent() < 0.05
        assert fake.logic.outputs == [0, 0, 0]
    finally:
        d.close()
        fake.close()


class _LosesOneVentReply(BoxLogic):
    lost = False

    def handle(self, line, now):
        out = super().handle(line, now)
        if line.startswith(b"X") and not type(self).lost:
            type(self).lost = True
            return b""  # the acknowledgement lost on the line: the box vented, the host heard nothing
        return out


def test_a_vent_whose_acknowledgement_is_lost_is_sent_once_more():
    fake = FakeBox(3, baud=None).start()
    fake.logic.__class__ = _LosesOneVentReply
    d = BoxDriver(fake.port, ack_timeout_s=0.05)
    try:
        d.hello(3)
        d.set_all([10, 0, 0])
        assert d.vent() < 0.2 and d.resent == 1
        assert fake.logic.outputs == [0, 0, 0]
    finally:
        d.close()
        fake.close()
