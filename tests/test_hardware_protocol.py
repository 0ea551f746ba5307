"""The box's line protocol: framing, checksum, and the state machine the rig and firmware share."""

from __future__ import annotations

import time

import pytest
import serial

from harness_plugins.hardware.protocol import ERRORS, MAX_LINE, BoxLogic, BoxState, ProtocolError, crc8, decode, encode
from harness_plugins.hardware.rig import FakeBox, Rig, RigOptions


def test_crc8_is_crc8_smbus():
    # The catalogue check value of CRC-8/SMBUS (poly 0x07, init 0, no reflection, no xorout).
    assert crc8(b"123456789") == 0xF4
    assert crc8(b"") == 0


def test_lines_round_trip_and_bad_ones_are_refused():
    line = encode("S", 7, 10, 20, 30)
    assert line == b"S 7 10 20 30*" + f"{crc8(b'S 7 10 20 30'):02X}".encode() + b"\n"
    assert decode(line) == ["S", "7", "10", "20", "30"]
    assert decode(line.replace(b"\n", b"\r\n")) == ["S", "7", "10", "20", "30"]
    flipped = line.replace(b"S 7 10", b"S 7 11")
    with pytest.raises(ProtocolError, match="CRC"):
        decode(flipped)
    double_space = b"S  7*" + f"{crc8(b'S  7'):02X}".encode()
    for bad in (b"S 7 10\n", b"S 7*1\n", b"S 7* 1\n", double_space, b"*00\n", b"S \xff*00\n"):
        with pytest.raises(ProtocolError, match="FORMAT"):
            decode(bad)
    with pytest.raises(ProtocolError, match="LONG"):
        encode("S", *range(60))


def _box(**kw):
    return BoxLogic(channels=3, cap=kw.pop("cap", 200), watchdog_s=kw.pop("watchdog_s", 0.5), **kw)


def test_the_box_applies_nothing_before_a_hello_and_everything_after():
    box = _box()
    assert decode(box.handle(encode("S", 1, 5, 5, 5), 0.0)) == ["E", "1", "UNARMED"]
    assert box.outputs == [0, 0, 0]
    hello = decode(box.handle(encode("H"), 0.1))
    assert hello[:5] == ["H", "1", "3", "200", "500"]
    assert decode(box.handle(encode("S", 2, 10, 0, 200), 0.2)) == ["A", "2", "10", "0", "200"]
    assert box.outputs == [10, 0, 200]
    assert decode(box.handle(encode("X", 3), 0.3)) == ["A", "3", "0", "0", "0"]
    assert box.outputs == [0, 0, 0] and box.state is BoxState.UNARMED  # vented and disarmed
    assert decode(box.handle(encode("S", 4, 10, 0, 0), 0.4)) == ["E", "4", "UNARMED"]
    assert box.poll(5.0) == b""  # nothing for the watchdog to guard


def test_a_set_all_is_applied_whole_or_not_at_all():
    box = _box()
    box.handle(encode("H"), 0.0)
    box.handle(encode("S", 1, 50, 50, 50), 0.1)
    cases = [
        (encode("S", 2, 10, 10), "COUNT"),  # a channel missing
        (encode("S", 3, 10, 10, 10, 10), "COUNT"),
        (encode("S", 4, 10, 201, 10), "RANGE"),  # above the cap
        (encode("S", 5, 10, "-1", 10), "RANGE"),
        (encode("S", 6, 10, "1.5", 10), "RANGE"),
        (encode("S", 7, 10, "nan", 10), "RANGE"),
        (encode("S", "x", 10, 10, 10), "FORMAT"),
        (encode("Q", 8), "FORMAT"),
    ]
    for line, code in cases:
        assert decode(box.handle(line, 0.2))[-1] == code
        assert box.outputs == [50, 50, 50]
    garbled = encode("S", 9, 0, 0, 0).replace(b"S 9 0", b"S 9 9")
    assert decode(box.handle(garbled, 0.2)) == ["E", "-", "CRC"]
    assert box.outputs == [50, 50, 50]


def test_the_watchdog_vents_and_stays_vented_until_a_hello():
    box = _box(watchdog_s=0.5)
    box.handle(encode("H"), 0.0)
    box.handle(encode("S", 1, 80, 80, 80), 0.1)
    assert box.poll(0.55) == b""  # 0.45 s since the last valid command
    box.handle(encode("S", 2, 90, 90, 90), 0.55)
    box.handle(encode("S", 3, 10, 10, "999"), 0.9)  # refused: does not feed the watchdog
    assert box.poll(1.04) == b""
    assert decode(box.poll(1.06)) == ["W", "1"]
    assert box.outputs == [0, 0, 0] and box.state is BoxState.TRIPPED
    assert [e.kind for e in box.events if e.kind != "error"][-1] == "trip"
    assert decode(box.handle(encode("S", 4, 10, 10, 10), 1.1)) == ["E", "4", "TRIPPED"]
    assert box.outputs == [0, 0, 0]
    box.handle(encode("H"), 1.2)
    assert decode(box.handle(encode("S", 5, 10, 10, 10), 1.3))[0] == "A"


def test_feeding_bytes_frames_lines_and_refuses_long_ones_once():
    box = _box()
    line = encode("H")
    out = box.feed(line[:2], 0.0) + box.feed(line[2:], 0.0)
    assert decode(out)[0] == "H"
    out = box.feed(b"S" * (MAX_LINE + 20) + b"\n" + encode("S", 1, 1, 2, 3), 0.1)
    first, second = out.split(b"\n")[:2]
    assert decode(first + b"\n") == ["E", "-", "LONG"]
    assert decode(second + b"\n") == ["A", "1", "1", "2", "3"]


def test_the_box_clamps_to_its_cap_where_it_stores_outputs():
    box = _box(cap=100)
    box.apply([255, 100, 5], 0.0, "set")
    assert box.outputs == [100, 100, 5]


def test_the_emergency_stop_vents_at_once_and_latches_until_a_hello_after_its_release():
    box = _box()
    box.handle(encode("H"), 0.0)
    box.handle(encode("S", 1, 50, 60, 70), 0.1)
    assert decode(box.estop(True, 0.2)) == ["E", "-", "ESTOP"]
    assert box.outputs == [0, 0, 0] and box.state is BoxState.STOPPED
    assert box.events[-1].kind == "estop" and box.events[-1].digits == (0, 0, 0)
    assert box.estop(True, 0.25) == b""  # still pressed: one line per activation
    assert decode(box.handle(encode("S", 2, 10, 10, 10), 0.3)) == ["E", "2", "ESTOP"]
    assert decode(box.handle(encode("X", 3), 0.35)) == ["A", "3", "0", "0", "0"]  # a vent is acknowledged
    assert box.state is BoxState.STOPPED  # ... and leaves the box stopped
    hellos = len([e for e in box.events if e.kind == "hello"])
    assert decode(box.handle(encode("H"), 0.4)) == ["E", "-", "ESTOP"]  # pressed: no hello
    assert box.state is BoxState.STOPPED and len([e for e in box.events if e.kind == "hello"]) == hellos
    assert box.estop(False, 0.5) == b"" and box.events[-1].kind == "release"
    assert box.state is BoxState.STOPPED  # released, but latched until a hello
    assert decode(box.handle(encode("S", 4, 10, 10, 10), 0.55)) == ["E", "4", "ESTOP"]
    assert box.outputs == [0, 0, 0]
    assert decode(box.handle(encode("H"), 0.6))[:2] == ["H", "1"]
    assert box.state is BoxState.ARMED
    assert decode(box.handle(encode("S", 5, 10, 20, 30), 0.65)) == ["A", "5", "10", "20", "30"]


def test_every_press_of_the_stop_is_one_line_hello_or_not():
    box = _box()
    lines = [box.estop(active, 0.1 * i) for i, active in enumerate([True, True, False, False, True, False, True])]
    assert [i for i, line in enumerate(lines) if line] == [0, 4, 6]  # the presses, not the holds or releases
    assert all(decode(lines[i]) == ["E", "-", "ESTOP"] for i in (0, 4, 6))
    assert box.state is BoxState.STOPPED  # pressed from unarmed: stopped all the same
    assert [e.kind for e in box.events] == ["estop", "release", "estop", "release", "estop"]


def test_the_watchdog_does_not_trip_a_stopped_box():
    box = _box(watchdog_s=0.5)
    box.handle(encode("H"), 0.0)
    box.handle(encode("S", 1, 80, 80, 80), 0.1)
    box.estop(True, 0.2)
    assert box.poll(5.0) == b"" and box.trips == 0 and box.state is BoxState.STOPPED
    box.estop(False, 5.1)
    assert box.poll(10.0) == b"" and box.state is BoxState.STOPPED  # released, still latched
    box.handle(encode("H"), 10.0)
    assert decode(box.poll(10.6)) == ["W", "1"]  # re-armed: the watchdog guards it again


def test_a_stop_is_its_own_refusal_code():
    assert "ESTOP" in ERRORS and "0" in ERRORS["ESTOP"]
    box = _box()
    box.handle(encode("H"), 0.0)
    box.estop(True, 0.1)
    # A malformed set-all is still refused for what is wrong with it, as in the other states.
    assert decode(box.handle(encode("S", 1, 10, 10), 0.2)) == ["E", "1", "COUNT"]
    assert decode(box.handle(encode("S", 2, 10, 10, 201), 0.2)) == ["E", "2", "RANGE"]


def _read_line(port: serial.Serial) -> list[str]:
    line = port.readline()
    assert line.endswith(b"\n"), f"no line from the box: {line!r}"
    return decode(line)


def test_pressing_the_rigs_stop_vents_the_box_and_says_so_on_the_line():
    seen: list[tuple[list[int], str]] = []
    box = FakeBox(3, baud=None, on_command=lambda digits, now, kind: seen.append((digits, kind))).start()
    port = serial.Serial(box.port, timeout=1.0)
    try:
        port.write(encode("H") + encode("S", 1, 40, 50, 60))
        assert _read_line(port)[0] == "H" and _read_line(port) == ["A", "1", "40", "50", "60"]
        assert box.logic.outputs == [40, 50, 60]
        box.estop(True)
        assert box.logic.outputs == [0, 0, 0] and box.logic.state is BoxState.STOPPED  # done on return
        assert _read_line(port) == ["E", "-", "ESTOP"]
        assert ([0, 0, 0], "estop") in seen
        box.estop(True)  # still pressed: nothing more on the line
        port.write(encode("S", 2, 1, 1, 1) + encode("H"))
        assert _read_line(port) == ["E", "2", "ESTOP"] and _read_line(port) == ["E", "-", "ESTOP"]
        box.estop(False)
        port.write(encode("H") + encode("S", 3, 7, 8, 9))
        assert _read_line(port)[0] == "H" and _read_line(port) == ["A", "3", "7", "8", "9"]
        assert [e.kind for e in box.events() if e.kind in ("estop", "release")] == ["estop", "release"]
    finally:
        port.close()
        box.close()


def test_a_box_whose_thread_is_not_running_takes_the_stop_at_once():
    box = FakeBox(3, baud=None)  # never started
    port = serial.Serial(box.port, timeout=1.0)
    try:
        box.logic.handle(encode("H"), 0.0)
        box.logic.handle(encode("S", 1, 5, 5, 5), 0.0)
        box.estop(True, timeout_s=5.0)
        assert box.logic.outputs == [0, 0, 0] and box.logic.state is BoxState.STOPPED
        assert _read_line(port) == ["E", "-", "ESTOP"]
    finally:
        port.close()
        box.close()


def test_pressing_the_stop_on_the_rig_relaxes_the_arm_at_once():
    with Rig(RigOptions(watchdog_s=0.5)) as rig:
        kinds: list[tuple[str, list[int]]] = []
        to_arm = rig.box.on_command
        assert to_arm is not None

        def command(digits: list[int], now: float, kind: str) -> None:
            kinds.append((kind, digits))
            to_arm(digits, now, kind)

        rig.box.on_command = command
        port = serial.Serial(rig.port, timeout=1.0)
        try:
            port.write(encode("H") + encode("S", 1, 200, 0, 0))
            assert _read_line(port)[0] == "H" and _read_line(port)[0] == "A"
            rig.box.estop(True)
            assert rig.box.logic.outputs == [0, 0, 0]
            assert _read_line(port) == ["E", "-", "ESTOP"]
            # The arm got the empty chambers at once, as on a vent (not when its clock came round).
            assert kinds[-1] == ("estop", [0, 0, 0])
            time.sleep(0.7)  # past the watchdog: a stopped box does not trip
            assert not rig.box.events("trip") and rig.failure is None
            assert port.in_waiting == 0  # and writes nothing more
        finally:
            port.close()


def test_a_pressure_read_is_answered_in_any_state_and_changes_nothing():
    readings = [12.4, 300.0, float("nan")]  # rounded, clamped to 0..255, a non-number reads 0
    box = _box(readback=lambda now: readings)
    for now, setup in [(0.0, None), (0.1, encode("H")), (0.2, encode("S", 1, 50, 60, 70)), (0.3, encode("X", 2))]:
        if setup is not None:
            box.handle(setup, now)
        before = (box.state, list(box.outputs), box.last_valid, box.trips)
        assert decode(box.handle(encode("P", 9), now + 0.01)) == ["R", "9", "12", "255", "0"]
        assert (box.state, box.outputs, box.last_valid, box.trips) == before
    box.handle(encode("H"), 1.0)
    box.handle(encode("S", 3, 5, 5, 5), 1.0)
    for i in range(10):  # reads feed no watchdog: only commands do
        box.handle(encode("P", 10 + i), 1.1 + 0.1 * i)
    assert box.poll(2.1) != b"" and box.state is BoxState.TRIPPED
    assert decode(box.handle(encode("P", 30), 2.2))[0] == "R"  # tripped: still read
    box.estop(True, 2.3)
    assert decode(box.handle(encode("P", 31), 2.4))[:2] == ["R", "31"]  # stopped: still read


def test_a_box_without_readback_refuses_a_read_noread_and_a_malformed_one_format():
    box = _box()
    box.handle(encode("H"), 0.0)
    box.handle(encode("S", 1, 5, 6, 7), 0.1)
    assert decode(box.handle(encode("P", 2), 0.2)) == ["E", "2", "NOREAD"]
    assert box.outputs == [5, 6, 7] and box.state is BoxState.ARMED
    fitted = _box(readback=lambda now: [1, 2, 3])
    assert decode(fitted.handle(encode("P"), 0.0)) == ["E", "-", "FORMAT"]
    assert decode(fitted.handle(encode("P", 3, 4), 0.0)) == ["E", "3", "FORMAT"]
    assert decode(fitted.handle(encode("P", 4), 0.0)) == ["R", "4", "1", "2", "3"]
    # The hello is the same with or without readback: five fields, as an old host expects.
    assert len(decode(fitted.handle(encode("H"), 0.1))) == 6
