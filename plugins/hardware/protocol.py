"""The pressure box's line protocol (version 1): framing, checksum and the box's state machine.

Every message is one ASCII line ``<payload>*<CC>\\n``: the payload is space-separated
tokens, ``CC`` the CRC-8 of the payload bytes (polynomial 0x07, initial value 0, no
reflection) as two upper-case hex digits. A line is at most ``MAX_LINE`` bytes with its
newline. The unit on the wire is the box's *digit*: 0-255 per chamber, which the box's
DAC turns into 0-5 V for the pressure regulators (0-1.5 bar on the I-Support, thesis
§2.1). The full specification, with examples, is in ``docs/hardware.md``.

Host -> box::

    H                 hello: the box vents, arms itself and answers with what it is
    S <seq> d1 .. dn  set every chamber at once (n = the box's channel count; armed only)
    X <seq>           vent: every chamber to 0 and disarm (accepted in any state)
    P <seq>           read the chambers' pressures (any state; changes nothing, feeds no watchdog)

Box -> host::

    H <protocol> <channels> <cap> <watchdog_ms> <firmware>
    A <seq> d1 .. dn  acknowledgement, with the digits now applied
    R <seq> r1 .. rn  the pressures read back, in digits (0-255, the command's scale); a box
                      without readback answers ``E <seq> NOREAD``, one older than it ``E <seq> FORMAT``
    E <seq|-> <code>  refusal; nothing changed (codes in ``ERRORS``)
    W <trips>         unsolicited: the watchdog vented (no valid command for watchdog_ms)
    E - ESTOP         unsolicited: the emergency-stop input became active; the box vented
                      and stays stopped until a hello after the input was released

:class:`BoxLogic` is the box itself, written once in Python: the simulated rig runs it
and ``firmware/harness_box`` implements the same machine in C++ (the tests drive both).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

PROTOCOL_VERSION = 1
MAX_LINE = 96  # bytes, newline included: room for 16 channels of 3 digits
MAX_DIGIT = 255  # the 8-bit DAC's full scale
MAX_CHANNELS = 16
SEQ_MOD = 65536

ERRORS = {
    "CRC": "the checksum did not match",
    "FORMAT": "not a command of this protocol",
    "LONG": f"the line was longer than {MAX_LINE} bytes",
    "COUNT": "a set-all command must name every channel",
    "RANGE": "a digit was not an integer between 0 and the box's cap",
    "UNARMED": "the box is not armed (it started, or was vented by X); a hello (H) arms it",
    "TRIPPED": "the watchdog vented the box; a hello (H) re-arms it",
    "ESTOP": "the box's emergency-stop input is active (or was, since the last hello): outputs held at 0",
    "NOREAD": "the box has no pressure readback fitted",
}


class ProtocolError(ValueError):
    """A line that is not a valid message of this protocol."""

    def __init__(self, code: str, detail: str = "") -> None:
        super().__init__(f"{code}: {detail or ERRORS.get(code, '')}")
        self.code = code


def crc8(data: bytes) -> int:
    """CRC-8 with polynomial 0x07, initial value 0, no reflection, no final xor (CRC-8/SMBUS)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def encode(*tokens: object) -> bytes:
    """One line: the tokens joined by spaces, then ``*`` and the checksum, then a newline."""
    payload = " ".join(str(t) for t in tokens).encode("ascii")
    line = payload + b"*" + f"{crc8(payload):02X}".encode("ascii") + b"\n"
    if len(line) > MAX_LINE:
        raise ProtocolError("LONG")
    return line


def decode(line: bytes) -> list[str]:
    """The tokens of one line (newline optional); a ``ProtocolError`` for a bad checksum or frame."""
    if len(line) > MAX_LINE:
        raise ProtocolError("LONG")
    body = line.rstrip(b"\r\n")
    payload, star, cc = body.rpartition(b"*")
    if not star or len(cc) != 2 or any(c not in b"0123456789ABCDEFabcdef" for c in cc):
        raise ProtocolError("FORMAT", "no *CC checksum (two hex digits) at the end of the line")
    want = int(cc, 16)
    try:
        text = payload.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError("FORMAT", "the line is not ASCII") from None
    if crc8(payload) != want:
        raise ProtocolError("CRC")
    tokens = text.split(" ")
    if not tokens or not tokens[0] or any(t == "" for t in tokens):
        raise ProtocolError("FORMAT", "empty token")
    return tokens


def parse_uint(token: str, limit: int) -> int:
    """A decimal integer 0..limit written with digits only (no sign, no spaces)."""
    if not token.isdigit() or not token.isascii() or len(token) > 5:
        raise ValueError(token)
    value = int(token)
    if value > limit:
        raise ValueError(token)
    return value


class BoxState(StrEnum):
    """Where the box's state machine is."""

    UNARMED = "unarmed"  # after power-up or a vent (X): outputs 0, set-all refused until H
    ARMED = "armed"  # set-all commands are applied, the watchdog runs
    TRIPPED = "tripped"  # the watchdog vented: outputs 0 until the next H
    STOPPED = "stopped"  # the emergency-stop input vented: outputs 0 until an H after its release


@dataclass
class BoxEvent:
    """Something the box did, for logs and tests: applied digits, a vent, a refusal."""

    t: float
    kind: str  # "set", "vent", "trip", "hello", "estop", "release" (of the stop input), "error"
    digits: tuple[int, ...] = ()
    detail: str = ""


@dataclass
class BoxLogic:
    """The box's state machine, independent of any serial line or clock.

    ``feed(bytes, now)`` (or ``handle(line, now)`` for one line) returns the replies;
    ``poll(now)`` runs the watchdog and returns an unsolicited ``W`` line when it vents;
    ``estop(active, now)`` takes the emergency-stop input's level and returns an unsolicited
    ``E - ESTOP`` line when it becomes active.
    ``readback(now)`` is the pressure readback (one reading per channel, in digits), or None
    when none is fitted: a read (``P``) is then refused ``NOREAD``; readings are clamped to
    0..255 and a missing one reads 0, as the firmware's scaled ADC count can be nothing else.
    ``outputs`` are the digits driving the regulators; they are never above ``cap``
    (``apply`` clamps once more, as the firmware's DAC write does).
    """

    channels: int
    cap: int = MAX_DIGIT
    watchdog_s: float = 0.5
    firmware: str = "harness-box-py-1"
    state: BoxState = BoxState.UNARMED
    outputs: list[int] = field(default_factory=list)
    last_valid: float = 0.0
    trips: int = 0
    events: list[BoxEvent] = field(default_factory=list)
    estop_active: bool = False  # the emergency-stop input's last level (True: pressed, or a broken wire)
    readback: Callable[[float], Sequence[float]] | None = None  # None: no pressure readback fitted
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _overflow: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        if not 1 <= self.channels <= MAX_CHANNELS:
            raise ValueError(f"channels must be 1..{MAX_CHANNELS}")
        if not 0 <= self.cap <= MAX_DIGIT:
            raise ValueError(f"cap must be 0..{MAX_DIGIT}")
        self.outputs = [0] * self.channels

    def apply(self, digits: Sequence[int], now: float, kind: str) -> None:
        self.outputs = [min(max(int(d), 0), self.cap) for d in digits]  # the last line of defence
        self.events.append(BoxEvent(now, kind, tuple(self.outputs)))

    def vent(self, now: float, kind: str = "vent") -> None:
        """Every chamber to 0."""
        self.apply([0] * self.channels, now, kind)

    def poll(self, now: float) -> bytes:
        """The watchdog: vent (and say so) once no valid command came for ``watchdog_s``."""
        if self.state is BoxState.ARMED and now - self.last_valid > self.watchdog_s:
            self.state = BoxState.TRIPPED
            self.trips += 1
            self.vent(now, "trip")
            return encode("W", self.trips)
        return b""

    def estop(self, active: bool, now: float) -> bytes:
        """The emergency-stop input's level (the firmware reads it every loop).

        Becoming active vents at once and latches the box ``STOPPED``; the reply is one
        unsolicited ``E - ESTOP`` line per activation. Release only records it: the box
        stays stopped (set-all refused ``ESTOP``, vent acknowledged) until a hello arrives
        with the input released; a hello while it is active is refused ``E - ESTOP``.
        """
        active = bool(active)
        if active == self.estop_active:
            return b""
        self.estop_active = active
        if not active:
            self.events.append(BoxEvent(now, "release"))
            return b""
        self.state = BoxState.STOPPED
        self.vent(now, "estop")
        return encode("E", "-", "ESTOP")

    def feed(self, data: bytes, now: float) -> bytes:
        """Take received bytes (any chunking); return the replies to the lines they complete.

        A line longer than ``MAX_LINE`` is discarded up to its newline and refused once
        (``E - LONG``), as the firmware's fixed buffer does.
        """
        out = b""
        for byte in data:
            if byte == 0x0A:
                if self._overflow:
                    self.events.append(BoxEvent(now, "error", detail="LONG"))
                    out += encode("E", "-", "LONG")
                else:
                    out += self.handle(bytes(self._buf) + b"\n", now)
                self._buf.clear()
                self._overflow = False
            elif len(self._buf) >= MAX_LINE - 1:
                self._overflow = True
            else:
                self._buf.append(byte)
        return out

    def handle(self, line: bytes, now: float) -> bytes:
        """Act on one received line and return the reply."""
        try:
            tokens = decode(line)
        except ProtocolError as exc:
            self.events.append(BoxEvent(now, "error", detail=exc.code))
            return encode("E", "-", exc.code)
        cmd, args = tokens[0], tokens[1:]
        if cmd == "H" and not args:
            if self.estop_active:  # the stop is still pressed: stay stopped, outputs at 0
                return self._refuse(now, "-", "ESTOP")
            self.vent(now, "hello")
            self.state = BoxState.ARMED
            self.last_valid = now
            return encode(
                "H", PROTOCOL_VERSION, self.channels, self.cap, int(round(self.watchdog_s * 1000)), self.firmware
            )
        try:
            seq = parse_uint(args[0], SEQ_MOD - 1) if args else None
        except ValueError:
            seq = None
        if seq is None or cmd not in ("S", "X", "P") or (cmd in ("X", "P") and len(args) != 1):
            return self._refuse(now, "-" if seq is None else seq, "FORMAT")
        if cmd == "P":  # a read: any state, nothing changes (not even the watchdog's clock)
            if self.readback is None:
                return self._refuse(now, seq, "NOREAD")
            return encode("R", seq, *self.read_pressures(now))
        if cmd == "X":
            # Vented by the host: disarmed, so the watchdog has nothing left to guard.
            self.vent(now)
            if self.state is BoxState.ARMED:
                self.state = BoxState.UNARMED
            return encode("A", seq, *self.outputs)
        if len(args) - 1 != self.channels:
            return self._refuse(now, seq, "COUNT")
        try:
            digits = [parse_uint(t, self.cap) for t in args[1:]]
        except ValueError:
            return self._refuse(now, seq, "RANGE")
        if self.state is not BoxState.ARMED:
            return self._refuse(now, seq, _REFUSAL[self.state])
        self.apply(digits, now, "set")
        self.last_valid = now
        return encode("A", seq, *self.outputs)

    def read_pressures(self, now: float) -> list[int]:
        """One reading per channel in whole digits 0..255 (``readback`` must be set)."""
        assert self.readback is not None
        raw = list(self.readback(now))[: self.channels]
        raw += [0] * (self.channels - len(raw))
        # A reading that is not a finite number reads 0: the line carries digits only.
        return [min(max(round(float(r)), 0), MAX_DIGIT) if math.isfinite(r) else 0 for r in raw]

    def _refuse(self, now: float, seq: int | str, code: str) -> bytes:
        self.events.append(BoxEvent(now, "error", detail=code))
        return encode("E", seq, code)


# Why a set-all is refused in each state but armed.
_REFUSAL = {BoxState.UNARMED: "UNARMED", BoxState.TRIPPED: "TRIPPED", BoxState.STOPPED: "ESTOP"}
