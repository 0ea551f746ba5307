"""The box's line protocol: framing, checksum, and the state machine the rig and firmware share."""

from __future__ import annotations

import pytest

from harness.hardware.protocol import MAX_LINE, BoxLogic, BoxState, ProtocolError, crc8, decode, encode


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
