"""The pyserial driver against the rig's fake box on a pseudo-terminal (no twin needed)."""

from __future__ import annotations

import fcntl
import os
import struct
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
import pytest

from harness import UserError
from harness_plugins.hardware import BoxDriver, BoxFault, BoxStalled, UnsafeCommand
from harness_plugins.hardware.driver import EmergencyStop
from harness_plugins.hardware.protocol import BoxLogic, decode, encode
from harness_plugins.hardware.rig import FakeBox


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


@contextmanager
def _driver_on(logic: type[BoxLogic], ack_timeout_s: float):
    """A driver, after its hello, on a fake box whose logic is ``logic`` (a box that misbehaves so)."""
    fake = FakeBox(3, baud=None).start()
    fake.logic.__class__ = logic
    d = BoxDriver(fake.port, ack_timeout_s=ack_timeout_s)
    try:
        d.hello(3)
        yield fake, d
    finally:
        d.close()
        fake.close()


def test_a_vent_whose_acknowledgement_is_lost_is_sent_once_more():
    with _driver_on(_LosesOneVentReply, 0.05) as (fake, d):
        d.set_all([10, 0, 0])
        assert d.vent() < 0.2 and d.resent == 1
        assert fake.logic.outputs == [0, 0, 0]


# ---------------------------------------------------------------------------- the port is ours alone

TIOCGEXCL = 0x80045440  # Linux: _IOR('T', 0x40, int), whether TIOCEXCL is set on a tty


def _holder(port: str) -> subprocess.Popen:
    """Another program holding the box's port open (a serial monitor, ModemManager)."""
    code = f"import os, sys, time\nfd = os.open({port!r}, os.O_RDWR | os.O_NOCTTY)\nprint('open', flush=True)\n"
    code += "time.sleep(30)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "open", proc.stderr.read()
    return proc


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="TIOCEXCL and /proc are Linux's")
def test_the_port_is_opened_exclusively_and_refused_while_another_program_holds_it(box):
    holder = _holder(box.port)
    try:
        with pytest.raises(UserError, match=rf"open in python \(pid {holder.pid}\) too: it would take the box's"):
            BoxDriver(box.port)
    finally:
        holder.kill()
        holder.wait()
    d = BoxDriver(box.port)
    try:
        (excl,) = struct.unpack("i", fcntl.ioctl(d._ser.fileno(), TIOCGEXCL, struct.pack("i", 0)))
        assert excl == 1  # the kernel refuses further opens (but root's) while the driver holds it
    finally:
        d.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="TIOCEXCL and /proc are Linux's")
def test_a_reader_that_opens_the_port_later_is_named_when_the_box_seems_to_stall(box):
    d = BoxDriver(box.port, ack_timeout_s=0.05)
    d.hello(3)
    code = f"import os, time\nfd = os.open({box.port!r}, os.O_RDWR | os.O_NOCTTY)\nprint('open', flush=True)\n"
    proc = subprocess.Popen(
        [sys.executable, "-c", code + "time.sleep(30)"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        if proc.stdout.readline().strip() != "open":  # not root: TIOCEXCL keeps it out
            assert "Device or resource busy" in proc.stderr.read()
            return
        box.stalled = True  # what the other reader does to the box's replies
        with pytest.raises(BoxStalled, match=rf"python \(pid {proc.pid}\) has the port open too"):
            d.set_all([1, 1, 1])
    finally:
        box.stalled = False
        proc.kill()
        proc.wait()
        d.close()


# ---------------------------------------------------------------------------- what the line brings


def test_a_reply_already_in_the_kernel_at_the_deadline_is_read_not_called_a_stall(box):
    d = BoxDriver(box.port)
    try:
        os.write(box._master, encode("A", 7, 0, 0, 0))
        time.sleep(0.05)  # the line is in the kernel's buffer; the process looks only after its deadline
        assert d._read_line(time.monotonic() - 1.0) == encode("A", 7, 0, 0, 0)
        assert d._read_line(time.monotonic() - 1.0) is None  # nothing more: no wait either
    finally:
        d.close()


class _Noisy(BoxLogic):
    """Noise before every acknowledgement: a refusal without a sequence number, and a late one."""

    def handle(self, line, now):
        out = super().handle(line, now)
        if out.startswith(b"A "):
            return encode("E", "-", "FORMAT") + encode("E", 60000, "RANGE") + out
        return out


def test_noise_on_the_line_is_not_blamed_on_the_command_in_flight():
    with _driver_on(_Noisy, 0.2) as (fake, d):
        assert d.set_all([5, 6, 7]) < 0.2 and fake.logic.outputs == [5, 6, 7]
        assert d.noise == 2 and d.resent == 0


class _Stopped(BoxLogic):
    """A box whose emergency-stop input is active: every command refused with ESTOP."""

    def handle(self, line, now):
        out = super().handle(line, now)
        tokens = decode(line)
        if tokens[0] == "S":
            self.vent(now)
            return encode("E", tokens[1], "ESTOP")
        if tokens[0] == "H" and getattr(self, "held", False):
            return encode("E", "-", "ESTOP")
        return out


def test_an_emergency_stop_is_its_own_fault_at_a_command_and_at_the_hello():
    with _driver_on(_Stopped, 0.2) as (fake, d):
        with pytest.raises(EmergencyStop, match="emergency-stop input is active"):
            d.set_all([5, 0, 0])
        assert fake.logic.outputs == [0, 0, 0] and d.estopped
        fake.logic.held = True
        with pytest.raises(EmergencyStop, match="refuses to arm"):
            d.hello(3)


def test_the_wire_log_holds_every_line_sent_and_received_with_its_time(box, tmp_path):
    d = BoxDriver(box.port, ack_timeout_s=0.2)
    log = open(tmp_path / "serial.log", "w", buffering=1)
    d.wire_log = log
    t0 = time.time()
    try:
        d.hello(3)
        d.set_all([3, 2, 1])
        d.vent()
    finally:
        d.close()
        log.close()
    rows = [line.split(" ", 2) for line in (tmp_path / "serial.log").read_text().splitlines()]
    assert [r[1] for r in rows] == [">", "<", ">", "<", ">", "<", ">", "<"]  # hello, set-all, vent, close's vent
    assert all(t0 <= float(r[0]) <= time.time() for r in rows)
    assert [decode(r[2].encode())[0] for r in rows[:4]] == ["H", "H", "S", "A"]
    assert decode(rows[3][2].encode())[2:] == ["3", "2", "1"]


class _OldFirmware(BoxLogic):
    """A box from before the pressure read: it refuses an unknown command ``E <seq> FORMAT``."""

    def handle(self, line, now):
        if line.startswith(b"P "):
            return self._refuse(now, decode(line)[1], "FORMAT")
        return super().handle(line, now)


def test_read_pressures_on_a_fitted_an_unfitted_and_an_old_box():
    fake = FakeBox(3, baud=None, readback=lambda now: [7, 80, 255]).start()
    d = BoxDriver(fake.port, ack_timeout_s=0.2)
    try:
        with pytest.raises(UnsafeCommand):
            d.read_pressures()  # before the hello: nothing is written
        d.hello(3)
        d.set_all([1, 2, 3])
        assert d.read_pressures() == [7, 80, 255]
        assert fake.logic.outputs == [1, 2, 3]  # the read changed nothing
        assert _sent_lines(fake)[-1][0] == "P"
        d.set_all([4, 5, 6])  # the exchanges stay in step: the read left no reply behind
    finally:
        d.close()
        fake.close()
    for logic, code in ((BoxLogic, "NOREAD"), (_OldFirmware, "FORMAT")):
        with _driver_on(logic, 0.1) as (fake, d):
            assert d.read_pressures() is None
            assert [e.detail for e in fake.events("error")] == [code]  # answered, not timed out
            assert d.set_all([9, 9, 9]) > 0 and d.resent == 0 and fake.logic.outputs == [9, 9, 9]


def test_an_unanswered_read_is_sent_once_more_then_a_stalled_box(box):
    box.logic.readback = lambda now: [1, 1, 1]
    d = BoxDriver(box.port, ack_timeout_s=0.2)
    d.hello(3)
    box.stalled = True
    t0 = time.monotonic()
    with pytest.raises(BoxStalled, match="pressure read"):
        d.read_pressures(timeout_s=0.03)
    assert time.monotonic() - t0 < 0.15 and d.resent == 1  # its own timeout, not the ack's
    box.stalled = False
    d.close()
