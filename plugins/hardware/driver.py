"""The pressure box driver: the host side of ``harness_plugins.hardware.protocol`` over pyserial.

The driver is the second of three guards (the harness clips every actuation to the
spec's bounds, the driver refuses anything outside ``[0, limit]`` before a byte is
written, the firmware caps again): :meth:`BoxDriver.set_all` takes integer digits only
and raises :class:`UnsafeCommand` without writing when one is out of range. Every
command waits for the box's acknowledgement, which echoes the digits it applied; no
answer within ``ack_timeout_s`` (sent twice) is a stalled box (:class:`BoxStalled`).

The port is the driver's alone: opened with an advisory lock and ``TIOCEXCL`` (the kernel
refuses every later open but root's), and refused when another process has it open already
(a serial monitor, ModemManager probing a new modem), since such a reader takes the box's
replies and every command then looks unacknowledged. With ``wire_log`` set, every line
sent and received is written there with its time (``harness run`` puts ``serial.log`` in
the run directory).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import IO, Any, TypeVar

from harness.errors import HardwareError, UserError
from harness_plugins.hardware.protocol import (
    ERRORS,
    MAX_CHANNELS,
    MAX_DIGIT,
    MAX_LINE,
    PROTOCOL_VERSION,
    SEQ_MOD,
    ProtocolError,
    decode,
    encode,
    parse_uint,
)

T = TypeVar("T")

_POLL_S = 0.002  # the serial read timeout: how often a wait for a reply looks at the clock
MAX_WATCHDOG_MS = 60_000  # a box whose watchdog waits longer than a minute is no safety net
MAX_FIRMWARE_NAME = 32


def _shown(code: str) -> str:
    """A refusal's code as it may be shown: only the protocol's codes as they are (anything
    else could hold terminal control characters)."""
    return f"{code} ({ERRORS[code]})" if code in ERRORS else f"unknown code {code[:24]!r}"


class BoxStalled(HardwareError):
    """The box did not answer in time."""


class BoxFault(HardwareError):
    """The box refused a command, vented on its watchdog, or applied other digits."""


class WatchdogTripped(BoxFault):
    """The box reported that its watchdog vented the arm while a command was awaited (armed:
    no valid command reached it within its ``watchdog_ms``)."""


class EmergencyStop(BoxFault):
    """The box's emergency-stop input is (or was, since the last hello) active: the box vented
    and holds every chamber at 0 until the input is released and a hello arms it again."""


class UnsafeCommand(ValueError):
    """A command the driver refuses to write: not integers, or outside the allowed digits."""


@dataclass(frozen=True)
class BoxInfo:
    """What the box said in its hello."""

    protocol: int
    channels: int
    cap: int
    watchdog_ms: int
    firmware: str


PORT_READERS_HINT = (
    "a serial monitor, ModemManager or another program reading the port takes the box's replies "
    "(docs/hardware.md, 'The serial port')"
)


def other_openers(port: str) -> list[tuple[int, str]]:
    """Other processes that have the serial device ``port`` open: ``(pid, name)``, read from
    ``/proc`` (Linux; elsewhere, and for processes this user may not inspect, nothing)."""
    try:
        rdev = os.stat(port).st_rdev
    except OSError:
        return []
    if not rdev or not os.path.isdir("/proc"):
        return []
    # A pseudo-terminal's other end (a simulated box) holds the master and may hold the slave
    # too: that process is the device, not a reader.
    pty_index = os.path.basename(port) if os.path.dirname(os.path.realpath(port)) == "/dev/pts" else None
    found = []
    me = os.getpid()
    for pid in (int(p) for p in os.listdir("/proc") if p.isdigit()):
        if pid == me:
            continue
        fd_dir = f"/proc/{pid}/fd"
        try:
            fds = os.listdir(fd_dir)
        except OSError:
            continue
        holds, device_end = False, False
        for fd in fds:
            try:
                st = os.stat(f"{fd_dir}/{fd}")
            except OSError:
                continue
            if st.st_rdev == rdev and (st.st_mode & 0o170000) == 0o020000:  # the same character device
                holds = True
            elif pty_index is not None and _is_master_of(pid, fd, pty_index):
                device_end = True
        if holds and not device_end:
            found.append((pid, _process_name(pid)))
    return found


def _is_master_of(pid: int, fd: str, index: str) -> bool:
    """Whether ``/proc/PID/fd/FD`` is the master of the pseudo-terminal ``/dev/pts/INDEX``."""
    try:
        if os.path.basename(os.readlink(f"/proc/{pid}/fd/{fd}")) != "ptmx":
            return False
        with open(f"/proc/{pid}/fdinfo/{fd}") as f:
            return any(line.split() == ["tty-index:", index] for line in f)
    except OSError:
        return False


def _process_name(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/comm") as f:
            return f.read().strip() or "?"
    except OSError:
        return "?"


def openers_text(openers: list[tuple[int, str]]) -> str:
    shown = ", ".join(f"{name} (pid {pid})" for pid, name in openers[:3])
    return shown + (f" and {len(openers) - 3} more" if len(openers) > 3 else "")


def _set_exclusive(fd: int) -> None:
    """``TIOCEXCL``: the kernel refuses any further open of this tty (root's excepted) while
    we hold it, flock or not; a no-op where the platform has no such call."""
    if sys.platform == "win32":
        return
    import fcntl
    import termios

    try:
        fcntl.ioctl(fd, termios.TIOCEXCL)
    except (OSError, AttributeError):
        pass  # not a tty (a test double) or no TIOCEXCL: the advisory lock still holds


def require_port(port: str) -> None:
    """Refuse an empty serial port with the one line that says how to name it."""
    if not port:
        raise UserError("no serial port given for the pressure box: set --robot-set port=/dev/ttyACM0 (or PORT)")


class BoxDriver:
    """One pressure box on a serial port.

    Args:
        port: the serial device (``/dev/ttyACM0``, ``COM3``, or the rig's pseudo-terminal).
        baud: line speed.
        limit: the highest digit this host may ever send (the spec's upper bound in digits);
            the box's own cap, reported by the hello, lowers it further.
        ack_timeout_s: how long to wait for an acknowledgement before the box counts as stalled.
        boot_s: how long the hello keeps trying (an Arduino resets when its port opens
            and needs about two seconds to boot).
        retries: how many times an unacknowledged set-all is sent again before the box
            counts as stalled.
    """

    def __init__(
        self,
        port: str,
        *,
        baud: int = 250000,
        limit: int = MAX_DIGIT,
        ack_timeout_s: float = 0.05,
        boot_s: float = 3.0,
        retries: int = 1,
    ) -> None:
        require_port(port)
        import serial

        self.port_name = port
        self.limit = int(limit)
        self.ack_timeout_s = float(ack_timeout_s)
        self.boot_s = float(boot_s)
        self.info: BoxInfo | None = None
        self.retries = int(retries)
        self.resent = 0
        self.sent = 0
        self.noise = 0  # lines of no command in flight (a refusal without a sequence number, a late one)
        self.estopped = False  # the box reported its emergency-stop input, at any time since this driver opened
        self.wire_log: IO[str] | None = None  # every line sent (">") and received ("<"), with its time
        # One exchange at a time: the stop key vents from its own thread while the loop may await an ack.
        self._exchange = threading.RLock()
        self._seq = 0
        self._closed = False
        self._buf = b""
        try:
            # exclusive: no second process (or second robot in this one) may drive the same box
            self._ser: Any = serial.Serial(port, baudrate=baud, timeout=_POLL_S, write_timeout=1.0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            busy = "exclusively lock" in str(exc) or "Device or resource busy" in str(exc)
            raise UserError(
                f"cannot open the pressure box's serial port {port}: "
                + ("it is in use by another program or robot" if busy else str(exc))
            ) from None
        fileno = getattr(self._ser, "fileno", None)
        if fileno is not None:
            _set_exclusive(fileno())
        if openers := other_openers(port):
            self._ser.close()
            raise UserError(
                f"the pressure box's serial port {port} is open in {openers_text(openers)} too: it would take "
                "the box's replies; close it (for ModemManager, see docs/hardware.md, 'The serial port')"
            )

    # ------------------------------------------------------------------ lines
    def _write(self, line: bytes) -> None:
        import serial

        try:
            self._ser.write(line)
            self._ser.flush()
        except (serial.SerialException, OSError) as exc:  # a pulled cable, a port gone
            raise BoxStalled(f"cannot write to the pressure box on {self.port_name}: {exc}") from None
        self.sent += 1
        self._log(">", line)

    def _log(self, direction: str, line: bytes) -> None:
        if self.wire_log is not None:
            text = line.rstrip(b"\r\n").decode("ascii", "backslashreplace")
            try:
                self.wire_log.write(f"{time.time():.6f} {direction} {text}\n")
            except (OSError, ValueError):
                self.wire_log = None  # a full disk must not stop the arm's commands; the log ends there

    def _read_line(self, deadline: float) -> bytes | None:
        """One line before ``deadline`` (monotonic), or None; a partial line is kept for the next call.

        At the deadline, what the kernel holds already is read once more without waiting: a
        reply that arrived while this process was not scheduled is not a stalled box."""
        import serial

        last_look = False
        while True:
            nl = self._buf.find(b"\n")
            if nl >= 0:
                line, self._buf = self._buf[: nl + 1], self._buf[nl + 1 :]
                self._log("<", line)
                return line
            if len(self._buf) > 4 * MAX_LINE:
                self._buf = b""  # noise without newlines: drop it rather than grow
            if last_look:
                return None
            try:
                if time.monotonic() >= deadline:
                    last_look = True
                    waiting = self._ser.in_waiting
                    if waiting:
                        self._buf += self._ser.read(waiting)
                    continue
                # The port's timeout stays fixed (changing it reconfigures the tty each time).
                self._buf += self._ser.read(max(1, self._ser.in_waiting))
            except (serial.SerialException, OSError) as exc:
                raise BoxStalled(f"cannot read from the pressure box on {self.port_name}: {exc}") from None

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) % SEQ_MOD
        return self._seq

    # ------------------------------------------------------------------ commands
    def hello(self, channels_needed: int) -> BoxInfo:
        """Vent and arm the box; check its protocol version, channel count and every other field
        of its hello (one out of range is a ``UserError`` naming it)."""
        with self._exchange:
            return self._hello_locked(channels_needed)

    def _hello_locked(self, channels_needed: int) -> BoxInfo:
        self._ser.reset_input_buffer()
        self._buf = b""
        deadline = time.monotonic() + self.boot_s
        while time.monotonic() < deadline:
            self._write(encode("H"))
            retry = min(deadline, time.monotonic() + 0.25)
            while (line := self._read_line(retry)) is not None:
                try:
                    tokens = decode(line)
                except ProtocolError:
                    continue  # boot noise, or the tail of an old line
                if tokens[0] == "E" and tokens[-1] == "ESTOP":
                    self.estopped = True
                    raise EmergencyStop(
                        f"the box on {self.port_name} refuses to arm: its emergency-stop input is active "
                        "(release the stop, then start again)"
                    )
                if tokens[0] == "H":
                    return self._accept(self._parse_hello(tokens), channels_needed)
        raise UserError(
            f"the pressure box on {self.port_name} does not answer the hello within {self.boot_s:g} s "
            "(wrong port or baud rate, or firmware/harness_box not flashed)"
        )

    def _parse_hello(self, tokens: list[str]) -> BoxInfo:
        """The hello's fields, each checked against what protocol 1 allows (a box whose numbers
        are out of range would otherwise size every later command: a ``UserError`` naming the field)."""

        def bad(what: str, token: str, expected: str) -> UserError:
            shown = token if len(token) <= 24 else token[:21] + "..."
            return UserError(
                f"the box on {self.port_name} sent a hello whose {what} is {shown!r}; expected {expected} "
                "(flash firmware/harness_box from this version)"
            )

        def uint(i: int, what: str, low: int, high: int) -> int:
            token = tokens[i]
            try:
                value = parse_uint(token, high)
            except ValueError:
                value = -1
            if value < low:
                raise bad(what, token, f"an integer in {low}..{high}")
            return value

        # The version first: a box of another protocol may well send other fields.
        protocol = uint(1, "protocol version", 0, 65535) if len(tokens) > 1 else -1
        if protocol != PROTOCOL_VERSION:
            raise UserError(
                f"the box on {self.port_name} speaks protocol {tokens[1] if len(tokens) > 1 else '(none)'}, "
                f"this harness speaks {PROTOCOL_VERSION}: flash firmware/harness_box from this version"
            )
        if len(tokens) != 6:
            raise UserError(
                f"the box on {self.port_name} sent a hello of {len(tokens) - 1} fields; protocol "
                f"{PROTOCOL_VERSION} has 5 (protocol channels cap watchdog_ms firmware)"
            )
        channels = uint(2, "channel count", 1, MAX_CHANNELS)
        cap = uint(3, "cap", 0, MAX_DIGIT)
        watchdog_ms = uint(4, "watchdog_ms", 1, MAX_WATCHDOG_MS)
        firmware = tokens[5]
        if not firmware.isprintable() or len(firmware) > MAX_FIRMWARE_NAME:
            raise bad("firmware name", firmware, f"printable ASCII of at most {MAX_FIRMWARE_NAME} characters")
        return BoxInfo(protocol, channels, cap, watchdog_ms, firmware)

    def _accept(self, info: BoxInfo, channels_needed: int) -> BoxInfo:
        if info.channels < channels_needed:
            raise UserError(
                f"the box on {self.port_name} has {info.channels} channels; the arm needs {channels_needed}"
            )
        self.info = info
        self.limit = min(self.limit, info.cap)
        return info

    def check(self, digits: Sequence[int]) -> list[int]:
        """The digits padded to the box's channel count, or ``UnsafeCommand`` (nothing is written)."""
        if self.info is None:
            raise UnsafeCommand("the box has not answered a hello yet")
        if len(digits) > self.info.channels:
            raise UnsafeCommand(f"{len(digits)} digits for a box of {self.info.channels} channels")
        out = []
        for d in digits:
            # bool is an int subclass and numpy ints are not ints: accept only true integers.
            if isinstance(d, bool) or not hasattr(d, "__index__"):
                raise UnsafeCommand(f"digit {d!r} is not an integer")
            v = d.__index__()
            if not 0 <= v <= self.limit:
                raise UnsafeCommand(f"digit {v} is outside 0..{self.limit}")
            out.append(v)
        return out + [0] * (self.info.channels - len(out))

    def set_all(self, digits: Sequence[int]) -> float:
        """Set every chamber at once; return the acknowledgement's latency in seconds.

        A command whose acknowledgement does not come in time is sent once more (a set-all
        is idempotent, and a line can be lost to noise); a second silence is a stalled box.
        """
        full = self.check(digits)
        return self._send_acked(lambda seq: encode("S", seq, *full), full)

    def vent(self) -> float:
        """Every chamber to 0, acknowledged; return the latency. Sent once more when its
        acknowledgement does not come in time (a vent is idempotent too)."""
        n = self.info.channels if self.info else 0
        # A watchdog trip reported before the acknowledgement (the box sat armed without a
        # command, e.g. after a failed case) vented the arm already: not a fault of the vent.
        return self._send_acked(
            lambda seq: encode("X", seq), [0] * n, any_digits=self.info is None, trip_is_fault=False
        )

    def read_pressures(self, timeout_s: float | None = None) -> list[int] | None:
        """The chambers' pressures read back by the box, in digits (0-255, the command's scale),
        or None when the box has no readback (it answers ``NOREAD``, or ``FORMAT``: a firmware
        older than the read). One exchange, under the same lock as every command, waiting
        ``timeout_s`` (default ``ack_timeout_s``) for the answer and asking once more after a
        silence (a read is idempotent); a second silence is a stalled box. A read changes
        nothing on the box and feeds no watchdog."""
        if self.info is None:
            raise UnsafeCommand("the box has not answered a hello yet")
        wait = self.ack_timeout_s if timeout_s is None else float(timeout_s)
        return self._exchange_line(lambda seq: encode("P", seq), lambda seq, sent: self._await_reading(seq, sent, wait))

    def _await_reading(self, seq: int, sent: float, wait: float) -> list[int] | None:
        assert self.info is not None
        for tokens in self._replies(seq, sent, wait, "answer a pressure read"):
            if tokens[0] == "E":
                code = tokens[2] if len(tokens) > 2 else "?"
                if code in ("NOREAD", "FORMAT"):  # no readback fitted, or a firmware older than the read
                    return None
                raise BoxFault(f"the box refused pressure read {seq}: {_shown(code)}")
            if tokens[0] != "R":
                continue
            try:
                got = [parse_uint(t, MAX_DIGIT) for t in tokens[2:]]
            except ValueError:
                raise BoxFault(f"malformed pressure reading {' '.join(tokens)[:80]!r}") from None
            if len(got) != self.info.channels:
                raise BoxFault(f"the box read back {len(got)} pressures for its {self.info.channels} channels")
            return got
        raise AssertionError("unreachable")  # _replies ends only by raising

    def _send_acked(self, line: Callable[[int], bytes], digits: list[int], **ack: bool) -> float:
        """Send ``line(seq)`` until it is acknowledged with ``digits``, ``self.retries`` more
        times at most (every command the box takes is idempotent); return the latency."""
        t0 = time.monotonic()
        self._exchange_line(line, lambda seq, sent: self._await_ack(seq, digits, sent, **ack))
        return time.monotonic() - t0

    def _exchange_line(self, line: Callable[[int], bytes], answer: Callable[[int, float], T]) -> T:
        """Send ``line(seq)`` and return ``answer(seq, sent)`` (which reads the box's reply), under
        the exchange lock; after a silence (``BoxStalled``) sent again, ``self.retries`` times at
        most, with a new sequence number (every line the box takes is idempotent)."""
        with self._exchange:
            for attempt in range(self.retries + 1):
                seq = self._next_seq()
                sent = time.monotonic()
                self._write(line(seq))
                try:
                    return answer(seq, sent)
                except BoxStalled:
                    if attempt == self.retries:
                        raise
                    self.resent += 1
        raise AssertionError("unreachable")

    def _await_ack(
        self, seq: int, digits: list[int], t0: float, any_digits: bool = False, trip_is_fault: bool = True
    ) -> None:
        for tokens in self._replies(seq, t0, self.ack_timeout_s, "acknowledge", trip_is_fault):
            if tokens[0] == "E":
                raise BoxFault(f"the box refused command {seq}: {_shown(tokens[2] if len(tokens) > 2 else '?')}")
            if tokens[0] != "A":
                continue
            try:
                got = [parse_uint(t, MAX_DIGIT) for t in tokens[2:]]
            except ValueError:
                raise BoxFault(f"malformed acknowledgement {' '.join(tokens)[:80]!r}") from None
            if not any_digits and got != digits:
                raise BoxFault(f"the box applied {got} instead of {digits}")
            return

    def _replies(
        self, seq: int, sent: float, wait: float, what: str, trip_is_fault: bool = True
    ) -> Iterator[list[str]]:
        """The tokens of each line that answers line ``seq`` (an ``A`` or ``R`` with its number, or
        its refusal ``E seq CODE``), read for ``wait`` s from ``sent``; a silence is ``BoxStalled`` (``what``
        the box did not do), a watchdog report ``WatchdogTripped`` and the emergency stop
        ``EmergencyStop`` (with ``trip_is_fault`` false, a vent's, both are passed over: the box
        is vented either way). Other lines (noise, late answers to earlier lines) are skipped."""
        while True:
            line = self._read_line(sent + wait)
            if line is None:
                openers = other_openers(self.port_name)
                cause = (
                    f"{openers_text(openers)} has the port open too and takes the box's replies"
                    if openers
                    else f"stalled or disconnected; or {PORT_READERS_HINT}"
                )
                raise BoxStalled(
                    f"the pressure box on {self.port_name} did not {what} within {wait * 1000:.0f} ms ({cause})"
                )
            try:
                tokens = decode(line)
            except ProtocolError as exc:
                raise BoxFault(f"garbled reply from the box: {exc}") from None
            kind = tokens[0]
            if kind == "W" and trip_is_fault:
                raise WatchdogTripped("the box's watchdog vented the arm (no valid command reached it in time)")
            if kind == "E":
                code = tokens[2] if len(tokens) > 2 else "?"
                if code == "ESTOP":  # unsolicited or the answer to this line: the box holds 0 either way
                    self.estopped = True
                    if not trip_is_fault:
                        continue  # a vent: the box is vented already, and this vent is still acknowledged
                    raise EmergencyStop(
                        "the box's emergency-stop input is active: it vented the arm and holds it at 0 until the "
                        "stop is released and the box armed again"
                    )
                if len(tokens) < 2 or tokens[1] != str(seq):
                    # A refusal of no line in flight: noise on the line (``E - FORMAT``), or the
                    # late answer to an earlier one. This line's own answer is still awaited
                    # (and a line of ours that the noise garbled is sent again).
                    self.noise += 1
                    continue
                yield tokens
                continue
            if kind not in ("A", "R"):
                continue  # a trip while venting, or a line of no command of ours
            try:
                got_seq = parse_uint(tokens[1], SEQ_MOD - 1)
            except (IndexError, ValueError):
                raise BoxFault(f"malformed reply {line!r}") from None
            if got_seq == seq:
                yield tokens
            # else: a late answer to an earlier line

    def close(self) -> None:
        """Vent (best effort) and release the port; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.info is not None:
                self.vent()
        except (HardwareError, OSError, ValueError):
            pass  # the watchdog vents a box we cannot reach
        finally:
            try:
                self._ser.close()
            except OSError:
                pass
