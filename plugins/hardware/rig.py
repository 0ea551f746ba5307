"""The simulated rig: a fake pressure box on a pseudo-terminal driving a twin in real time,
and a fake motion-capture system streaming the twin's tracked points.

For tests and for a lab to rehearse: the hardware robot talks to the rig exactly as to
the real arm (the same driver, protocol, watchdog, tracker client, frames and pacing).

- **Box** (:class:`FakeBox`): :class:`harness_plugins.hardware.protocol.BoxLogic` behind a
  pseudo-terminal; the robot opens its slave side as a serial port. It records every
  byte it receives (``received``) and every event (applied digits, vents, watchdog
  trips, refusals) with its time, and can emulate the serial line's byte time (``baud``)
  or stall (stop answering and applying: a hung or unplugged box). ``estop(True)`` presses
  its emergency-stop input (vented and latched, ``E - ESTOP`` on the line), ``estop(False)``
  releases it. With ``RigOptions.readback`` (``harness rig --readback``) it has a pressure
  readback: a read (``P``) answers the twin's chamber pressures in box digits (the twin's
  own pneumatic state, delay and lag included, not the digits commanded); without it (the
  default, as an old box) a read is refused ``NOREAD``.
- **Arm**: the twin, obtained through the plugin registry (``harness.plugins``), steps one
  control period per set-all command, from the command's arrival: one command, one twin
  step, as on the twin itself, with the periods phase-locked to the host's (a late command
  shortens the wall time of the previous period, not the physics). With no command for
  three periods it steps on its own clock with what the box holds (a real arm keeps
  moving, and relaxes once the watchdog vents), and a vent steps it at once. A different
  command less than a fifth of a period after one (a burst) takes effect a period after
  the first; the same command again changes nothing. Box digits become the twin's device
  units through ``units_per_digit``.
- **Tracker** (:class:`FakeTracker`): a NatNet server (``harness_plugins.hardware.natnet``) on
  localhost at ``rate_hz``, speaking NatNet ``natnet_version`` (3.0, 4.0 or 4.1) and
  sending its frames by unicast to each client (the default) or, as Motive usually
  streams, to a ``multicast_group`` (on the loopback interface, at ``data_port``).
  Each frame shows the arm at ``now - latency`` (plus uniform ``jitter``), linearly
  interpolated between the twin's step ends, moved into
  the tracker's frame by ``frame_offset`` (the base frame's pose in the tracker frame);
  a fraction ``drop_rate`` of frames is not sent (in bursts of ``drop_burst``). Faults
  for the plausibility gates: ``drop_next`` (an occlusion), ``jump_next`` (a false pose
  of one point) and ``swap_next`` (two bodies exchanged), the faulty frames' send times
  in ``fault_sent``.

The box and the tracker run in threads; what ends one of them is kept (``Rig.failure``,
``Rig.check()``), so that ``harness rig`` stops with that reason rather than serving on
with half a rig.
"""

from __future__ import annotations

import gc
import os
import random
import select
import socket
import threading
import time
import traceback
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.errors import UserError
from harness_plugins.hardware import natnet
from harness_plugins.hardware.facts import ARMS, for_twin, pa_per_unit
from harness_plugins.hardware.frames import FrameTransform
from harness_plugins.hardware.protocol import BoxLogic

FULL_SCALE_BAR = {a.twin: a.full_scale_bar for a in ARMS}
"""Box full scale (bar at digit 255) by twin, from ``facts`` (the rig reads ``for_twin``)."""
BAR = 1.0e5
MAX_OFFSET_M = 10.0  # the base frame's distance from the tracker's origin: a room, not a float's range
MAX_BODY_NAME = 64


class FakeBox:
    """:class:`BoxLogic` on a pseudo-terminal, in its own thread.

    ``on_command(digits, now, kind)`` is called (in the box thread, after the reply went
    out) for every set-all applied and every vent, hello, watchdog trip or emergency stop
    (``kind`` says which); ``poll(now)`` every few ms; ``readback(now)``, when given, for
    every pressure read (one reading per channel, in digits; None: no readback fitted).
    """

    def __init__(
        self,
        channels: int,
        *,
        cap: int = 255,
        watchdog_s: float = 0.5,
        baud: int | None = 250000,
        on_command: Callable[[list[int], float, str], None] | None = None,
        poll: Callable[[float], None] | None = None,
        readback: Callable[[float], list[float]] | None = None,
    ) -> None:
        self.logic = BoxLogic(
            channels=channels, cap=cap, watchdog_s=watchdog_s, firmware="harness-rig-1", readback=readback
        )
        self.baud = baud
        self.on_command = on_command
        self.on_poll = poll
        self.received = bytearray()  # every byte the host wrote, in order
        self.lines: list[tuple[float, bytes]] = []  # every complete line with its arrival time
        self.stalled = False  # True: the link is cut (no byte reaches the logic, no reply leaves)
        self.max_gap_s = 0.0  # the longest the box loop went without looking at its line (a busy machine)
        self._lock = threading.Lock()
        # The emergency-stop input, read by the box loop as the firmware reads its pin: the
        # level, how many times it was set, and up to which of those the loop has acted.
        self._estop = threading.Condition()
        self._estop_input = False
        self._estop_set = 0
        self._estop_read = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: bytes pass as they are
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self.error: BaseException | None = None  # what stopped the box's thread, if anything did
        self.error_traceback = ""
        self._thread = threading.Thread(target=_guarded(self, self._run), name="fake-box", daemon=True)

    def start(self) -> FakeBox:
        self._thread.start()
        return self

    def estop(self, active: bool = True, timeout_s: float = 1.0) -> None:
        """Press (``True``) or release (``False``) the box's emergency-stop input.

        The box's loop reads it as the firmware reads its pin: a press vents at once,
        latches the box stopped and writes ``E - ESTOP`` to the line; a release lets the
        next hello re-arm it. Returns once the box has acted on it (within ``timeout_s``);
        where the box's thread is not running (not started, or stopped), it acts here.
        """
        with self._estop:
            self._estop_input = bool(active)
            self._estop_set += 1
            wanted = self._estop_set
            self._estop.wait_for(lambda: self._estop_read >= wanted or not self._thread.is_alive(), timeout_s)
            done = self._estop_read >= wanted
        if not done and not self._thread.is_alive():
            self._read_estop()

    def _read_estop(self) -> None:
        with self._estop:
            level, seen = self._estop_input, self._estop_set
        now = time.monotonic()
        with self._lock:
            e = self.logic.estop(level, now)
        if e:
            self._reply(e)
            if self.on_command is not None:
                self.on_command(list(self.logic.outputs), now, "estop")
        with self._estop:
            self._estop_read = max(self._estop_read, seen)
            self._estop.notify_all()

    def _byte_time(self, n: int) -> None:
        if self.baud:
            time.sleep(n * 10.0 / self.baud)  # 8N1: ten bits per byte

    def _run(self) -> None:
        pending = b""
        last = time.monotonic()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.002)
            t = time.monotonic()
            self.max_gap_s, last = max(self.max_gap_s, t - last), t
            self._read_estop()  # before the line, as the firmware's loop: a command after a stop is refused
            if ready:
                try:
                    chunk = os.read(self._master, 4096)
                except OSError:  # no slave open at the moment (the host closed its port)
                    chunk = b""
                    time.sleep(0.002)
                with self._lock:
                    self.received += chunk
                if not self.stalled and chunk:
                    self._byte_time(len(chunk))  # the bytes take this long to arrive at the box
                    self._feed(chunk)
                    pending += chunk
                    *done, pending = pending.split(b"\n")
                    now = time.monotonic()
                    self.lines.extend((now, line + b"\n") for line in done)
            # The watchdog runs on the box's side of the line, stalled link or not.
            with self._lock:
                w = self.logic.poll(time.monotonic())
            if w:
                self._reply(w)
                if self.on_command is not None:
                    self.on_command(list(self.logic.outputs), time.monotonic(), "trip")
            if self.on_poll is not None:
                self.on_poll(time.monotonic())

    def _feed(self, chunk: bytes) -> None:
        now = time.monotonic()
        with self._lock:
            n_events = len(self.logic.events)
            reply = self.logic.feed(chunk, now)
            applied = [e for e in self.logic.events[n_events:] if e.kind in ("set", "vent", "hello")]
        if reply:
            self._reply(reply)
        if self.on_command is not None:
            for e in applied:
                self.on_command(list(e.digits), now, e.kind)

    def _reply(self, data: bytes) -> None:
        if self.stalled:
            return
        self._byte_time(len(data))
        try:
            os.write(self._master, data)
        except OSError:
            pass

    def events(self, kind: str | None = None) -> list[Any]:
        """The box's events so far (optionally of one kind)."""
        with self._lock:
            return [e for e in self.logic.events if kind is None or e.kind == kind]

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class FakeTracker:
    """A NatNet server on localhost streaming named rigid bodies from ``pose_at(t)``.

    ``natnet_version`` (major, minor): 3.0, 4.0 or 4.1 (``natnet.VERSIONS``). Unicast (no
    ``multicast_group``): a connect subscribes the sender's host at ``data_port`` (where the
    ``motioncapture`` package listens), a keep-alive the socket it came from (the loopback
    tracker's). Multicast: every frame goes to
    ``multicast_group:data_port`` on the interface of ``host``, subscribed or not, and the
    server info says so; connect, model definition and keep-alive are answered as in
    unicast, and subscribe nothing. ``data_port`` 0: a free one.
    """

    def __init__(
        self,
        bodies: tuple[str, ...],
        pose_at: Callable[[float], np.ndarray | None],
        *,
        rate_hz: float = 100.0,
        latency_s: float = 0.0,
        jitter_s: float = 0.0,
        drop_rate: float = 0.0,
        drop_burst: int = 1,
        frame_offset: FrameTransform | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        seed: int = 0,
        natnet_version: tuple[int, int] = (3, 0),
        multicast_group: str | None = None,
        data_port: int = 0,
    ) -> None:
        if tuple(natnet_version) not in natnet.VERSIONS:
            raise UserError(f"the rig serves NatNet {', '.join(f'{a}.{b}' for a, b in natnet.VERSIONS)}")
        self.natnet_version = (int(natnet_version[0]), int(natnet_version[1]), 0, 0)
        try:
            self.multicast_group = natnet.check_multicast_group(multicast_group) if multicast_group else None
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self.bodies = bodies
        self.pose_at = pose_at
        self.rate_hz = float(rate_hz)
        self.latency_s = float(latency_s)
        self.jitter_s = float(jitter_s)
        self.drop_rate = float(drop_rate)
        self.drop_burst = max(1, int(drop_burst))
        # frame_offset is the base frame's pose in the tracker frame: tracker = offset(base).
        self.to_tracker = frame_offset or FrameTransform()
        self._rng = random.Random(seed)
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cmd.bind((host, port))
        self.address = self._cmd.getsockname()
        self.data_port = int(data_port) or _free_udp_port()
        if self.multicast_group is not None:
            # Out of the rig's own interface (loopback), looped back to this host's listeners.
            self._cmd.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.address[0]))
            self._cmd.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self._cmd.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        self.subscribers: list[tuple[str, int]] = []
        self.sent = 0
        self.dropped = 0
        self.frame_number = 0
        self._drop_left = 0
        # Injected faults (tests, rehearsals): a false pose of one point, or two bodies exchanged.
        self._jump: tuple[int, np.ndarray, int] | None = None  # (frames left, offset in m, point)
        self._swap_left = 0
        self.fault_sent: list[float] = []  # monotonic times the faulty frames were sent
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.error: BaseException | None = None  # what stopped the tracker's thread, if anything did
        self.error_traceback = ""
        self._thread = threading.Thread(target=_guarded(self, self._run), name="fake-tracker", daemon=True)

    def start(self) -> FakeTracker:
        self._thread.start()
        return self

    def drop_next(self, n: int) -> None:
        """Do not send the next ``n`` frames (a test's occlusion or network loss)."""
        with self._lock:
            self._drop_left += int(n)

    def jump_next(self, offset_m: tuple[float, float, float], frames: int, point: int = 0) -> None:
        """Show tracked point ``point`` moved by ``offset_m`` (base frame) in the next ``frames``
        frames, then where it is again: a reflection or a mislabelled marker."""
        with self._lock:
            self._jump = (int(frames), np.asarray(offset_m, dtype=np.float64), int(point))

    def swap_next(self, frames: int) -> None:
        """Send the first two bodies' positions exchanged in the next ``frames`` frames."""
        with self._lock:
            self._swap_left = int(frames)

    def _faulty(self, points: np.ndarray) -> tuple[np.ndarray, bool]:
        with self._lock:
            faulty = False
            if self._jump is not None:
                left, offset, point = self._jump
                points = points.copy()
                points[point] += offset
                self._jump = (left - 1, offset, point) if left > 1 else None
                faulty = True
            if self._swap_left > 0 and len(points) > 1:
                points = points[[1, 0, *range(2, len(points))]]
                self._swap_left -= 1
                faulty = True
        return points, faulty

    def _serve_commands(self) -> None:
        while True:
            try:
                ready, _, _ = select.select([self._cmd], [], [], 0)
                if not ready:
                    return
                packet, addr = self._cmd.recvfrom(natnet.MAX_PACKET)
                msg_id, _ = natnet.split(packet)
            except (OSError, ValueError):
                return
            if msg_id in (natnet.NAT_CONNECT, natnet.NAT_KEEPALIVE):
                # Unicast: a connect subscribes the data port the server info names (where the
                # motioncapture package listens); a keep-alive subscribes the socket it came
                # from (the loopback client), never before its model definition arrived.
                # Multicast: the group gets every frame, nobody is subscribed.
                if self.multicast_group is None:
                    sub = (addr[0], self.data_port) if msg_id == natnet.NAT_CONNECT else (addr[0], addr[1])
                    if sub not in self.subscribers:
                        self.subscribers.append(sub)
                    del self.subscribers[:-16]
                if msg_id == natnet.NAT_CONNECT:
                    info = natnet.pack_server_info(
                        self.data_port, version=self.natnet_version, multicast_group=self.multicast_group
                    )
                    self._cmd.sendto(info, addr)
            elif msg_id == natnet.NAT_REQUEST_MODELDEF:
                bodies = list(enumerate(self.bodies, start=1))
                self._cmd.sendto(natnet.pack_modeldef(bodies, version=self.natnet_version), addr)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            # Sleep in select until the next frame is due or a client asks something: frames
            # leave on time, not on a polling grid.
            ready, _, _ = select.select([self._cmd], [], [], max(0.0, min(next_t - time.monotonic(), 0.05)))
            if ready:
                self._serve_commands()
            now = time.monotonic()
            if now >= next_t:
                next_t = max(next_t + period, now - period)  # no burst after a stall
                self._frame(now)

    def _frame(self, now: float) -> None:
        self.frame_number += 1
        with self._lock:
            drop = self._drop_left > 0
            if drop:
                self._drop_left -= 1
        if not drop and self.drop_rate > 0 and self._rng.random() < self.drop_rate / self.drop_burst:
            drop = True
            with self._lock:
                self._drop_left += self.drop_burst - 1
        if drop:
            self.dropped += 1
            return
        captured = now - self.latency_s - (self._rng.uniform(0.0, self.jitter_s) if self.jitter_s else 0.0)
        points = self.pose_at(captured)
        if points is None:
            return
        points, faulty = self._faulty(np.asarray(points, dtype=np.float64))
        points = self.to_tracker.apply(points)
        bodies = [natnet.BodyPose(i, tuple(float(v) for v in p)) for i, p in enumerate(points, start=1)]
        packet = natnet.pack_frame(
            self.frame_number, bodies, int(captured * 1e9), time.monotonic_ns(), version=self.natnet_version
        )
        if self.multicast_group is not None:
            # No client to lose here: a failed send is the rig's own fault (it ends the tracker, Rig.failure).
            self._cmd.sendto(packet, (self.multicast_group, self.data_port))
        for sub in list(self.subscribers):
            try:
                self._cmd.sendto(packet, sub)
            except OSError:  # a client gone (its port refused): the others still get their frames
                pass
        self.sent += 1
        if faulty:
            self.fault_sent.append(time.monotonic())

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        self._cmd.close()


def _guarded(part: FakeBox | FakeTracker, run: Callable[[], None]) -> Callable[[], None]:
    """``run`` for a thread, keeping what ends it in ``part.error``: a rig whose box or tracker
    died must say so (``Rig.failure``), not go on serving half a rig."""

    def target() -> None:
        try:
            run()
        except BaseException as exc:
            part.error_traceback = "".join(traceback.format_exception(exc))
            part.error = exc

    return target


def _free_udp_port(host: str = "0.0.0.0") -> int:
    """A UDP port free at ``host`` (default: on every interface, where the motioncapture
    package binds its data port)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    return port


class RigFailure(RuntimeError):
    """A thread of the rig (its box or its tracker) died: the rig no longer is one."""


def _check_bodies(bodies: tuple[str, ...]) -> None:
    """Rigid-body names the NatNet model definition can carry: printable ASCII, distinct."""
    for name in bodies:
        if not name or not name.isascii() or not name.isprintable() or len(name) > MAX_BODY_NAME:
            raise UserError(f"rigid-body name {name[:24]!r} must be 1..{MAX_BODY_NAME} printable ASCII characters")
    if len(set(bodies)) != len(bodies):
        raise UserError(f"the tracked points need distinct rigid-body names, got {', '.join(bodies)}")


@dataclass
class RigOptions:
    """How the simulated rig behaves (``harness rig`` flags)."""

    robot: str = "i-support"
    robot_config: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    watchdog_s: float = 0.5
    cap: int = 255
    baud: int | None = 250000
    full_scale_bar: float | None = None  # default: the first-party arm's (facts.for_twin(robot))
    rate_hz: float = 100.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    drop_rate: float = 0.0
    drop_burst: int = 1
    frame_offset: FrameTransform | None = None
    body_names: dict[str, str] = field(default_factory=dict)  # tracked point -> rigid-body name (default: same)
    tracker_port: int = 0
    natnet_version: tuple[int, int] = (3, 0)  # 3.0, 4.0 or 4.1
    multicast_group: str | None = None  # None: unicast to each client
    data_port: int = 0  # where frames go (0: a free port)
    readback: bool = False  # the box has a pressure readback (P answered R); False: refused NOREAD


class Rig:
    """The twin behind a fake box and a fake tracker (see the module docstring).

    ``Rig(options).start()``; ``port`` and ``tracker_address`` are what a hardware robot
    needs; ``close()`` stops everything. Also a context manager.
    """

    def __init__(self, options: RigOptions | None = None) -> None:
        import torch

        from harness import plugins
        from harness.interfaces import Robot
        from harness.spec import NOMINAL

        self.options = o = options or RigOptions()
        if o.frame_offset is not None and np.abs(o.frame_offset.translation).max() > MAX_OFFSET_M:
            raise UserError(f"the rig's frame offset must be within {MAX_OFFSET_M:g} m of the tracker's origin")
        twin = plugins.instantiate(plugins.get_robot(o.robot), o.robot_config)
        if not isinstance(twin, Robot) or twin.spec.hardware:
            raise UserError(f"the rig simulates a twin; {o.robot} is not one")
        try:
            _check_bodies(tuple(o.body_names.get(p, p) for p in twin.spec.tracked_points))
        except UserError:
            twin.close()
            raise
        self.twin = twin
        self.spec = twin.spec
        arm = for_twin(o.robot)
        full_scale = o.full_scale_bar
        if full_scale is None and arm is not None:
            full_scale = arm.full_scale_bar
        pa = pa_per_unit(self.spec)
        if full_scale is None or pa is None:
            twin.close()
            raise UserError(f"the rig needs the box's full scale for {o.robot}: pass --full-scale-bar")
        self._pa_per_unit = pa
        # digit d drives d/255 of the full scale; the twin takes pressure / pa_per_unit.
        self.units_per_digit = full_scale * BAR / 255.0 / pa
        self._torch = torch
        self._k = self.spec.n_actuators
        self._lock = threading.Lock()
        obs = twin.reset(seed=o.seed, scenario=NOMINAL, batch_size=1)
        first = obs[0].detach().cpu().numpy().astype(np.float64)
        now = time.monotonic()
        self._knots: list[tuple[float, np.ndarray]] = [(now, first)]
        self._held = [0] * self._k
        self._last_tick = now
        self._free = True
        self._pending = False
        self._hard = False
        self.ticks = 0
        self.self_ticks = 0
        self.max_tick_s = 0.0  # the slowest twin step
        self._pressure: tuple[float, np.ndarray, np.ndarray] | None = None  # the last tick's (start, from, to)
        self.box = FakeBox(
            self._k,
            cap=o.cap,
            watchdog_s=o.watchdog_s,
            baud=o.baud,
            on_command=self._command,
            poll=self._poll,
            readback=self.pressure_digits if o.readback else None,
        )
        bodies = tuple(o.body_names.get(p, p) for p in self.spec.tracked_points)
        self.tracker = FakeTracker(
            tuple(bodies),
            self.pose_at,
            rate_hz=o.rate_hz,
            latency_s=o.latency_s,
            jitter_s=o.jitter_s,
            drop_rate=o.drop_rate,
            drop_burst=o.drop_burst,
            frame_offset=o.frame_offset,
            port=o.tracker_port,
            seed=o.seed,
            natnet_version=o.natnet_version,
            multicast_group=o.multicast_group,
            data_port=o.data_port,
        )

    # ------------------------------------------------------------------ life
    def start(self) -> Rig:
        # As the hardware robot does at each reset: a full garbage collection with the twin
        # loaded stalls the process for tens of ms, so do it now and freeze what survives.
        gc.collect()
        gc.freeze()
        self.box.start()
        self.tracker.start()
        return self

    def close(self) -> None:
        self.tracker.close()
        self.box.close()
        self.twin.close()

    def __enter__(self) -> Rig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def failure(self) -> str | None:
        """Why the rig stopped working (its box's or tracker's thread died), or None."""
        for what, part in (("fake box", self.box), ("fake tracker", self.tracker)):
            if part.error is not None:
                return f"the {what} stopped: {type(part.error).__name__}: {part.error}"
        return None

    def check(self) -> None:
        """Raise :class:`RigFailure` if a thread of the rig died."""
        if (why := self.failure) is not None:
            raise RigFailure(why)

    @property
    def port(self) -> str:
        """The pseudo-terminal to open as the box's serial port."""
        return self.box.port

    @property
    def tracker_address(self) -> tuple[str, int]:
        """(host, port) of the fake tracker's command port."""
        return self.tracker.address[0], self.tracker.address[1]

    def robot_settings(self) -> dict[str, Any]:
        """``--robot-set`` values that point a hardware robot at this rig (loopback tracker)."""
        host, port = self.tracker_address
        return {"port": self.port, "tracker": "loopback", "tracker_host": host, "tracker_port": port}

    # ------------------------------------------------------------------ physics
    def _command(self, digits: list[int], now: float, kind: str) -> None:
        """One set-all, one period of the twin from its arrival (see the module docstring)."""
        digits = list(digits[: self._k])
        with self._lock:
            changed, self._held = digits != self._held, digits
        if kind != "set":  # a vent, a hello or a trip: the chambers empty now, the arm relaxes
            self._tick(now, hard=False)
            self._free = True
            return
        burst = now - self._last_tick < 0.2 * self.spec.dt
        if not burst or (changed and not self._hard):
            self._tick(now, hard=True)
        elif changed:
            self._pending = True  # a burst right after a command: it takes effect one period later
        # (the same command again right after a tick changes nothing)

    def _poll(self, now: float) -> None:
        dt = self.spec.dt
        # No command for three periods (the host is gone, or between cases): the arm keeps
        # moving under what the box holds, period by period, on the rig's own clock.
        due = self._last_tick + (dt if (self._free or self._pending) else 3.0 * dt)
        if now >= due:
            pending = self._pending
            if not pending:
                self._free = True
                self.self_ticks += 1
            self._tick(now, hard=pending)

    def _tick(self, now: float, hard: bool) -> None:
        """Step the twin one period with the held command, starting now. ``hard``: started by a
        command (a burst right after it waits); soft ticks (its own clock, vents) yield to the
        next command at once."""
        torch = self._torch
        with self._lock:
            u = torch.tensor([self._held], dtype=torch.float64) * self.units_per_digit
        t0 = time.monotonic()
        p_from = self._chamber_pa()
        obs = self.twin.step(u)[0].detach().cpu().numpy().astype(np.float64)
        self.max_tick_s = max(self.max_tick_s, time.monotonic() - t0)
        p_to = self._chamber_pa()
        with self._lock:
            if p_from is not None and p_to is not None:
                self._pressure = (now, p_from, p_to)
            start = self.pose_at_locked(now)
            # The segment from now to now + dt replaces whatever the last one planned beyond now.
            self._knots = [k for k in self._knots if k[0] < now][-4:] + [(now, start), (now + self.spec.dt, obs)]
            self._last_tick = now
            self._pending = False
            self._hard = hard
            if hard:
                self._free = False
            self.ticks += 1

    def _chamber_pa(self) -> np.ndarray | None:
        """The twin's chamber pressures (Pa), one per actuator, or None for a twin that keeps none."""
        p = getattr(self.twin, "_p", None)
        if p is None or tuple(p.shape[-1:]) != (self._k,):
            return None
        return p[0].detach().cpu().numpy().astype(np.float64)

    def pressure_digits(self, t: float) -> list[float]:
        """What the box's readback shows at monotonic time ``t``: the twin's chamber pressures
        in box digits (digit = pressure / (full scale / 255)), linear between the pressure at the
        start and the end of the period being stepped (the twin steps a period at once). A twin
        without a pneumatic state reads back the digits it holds."""
        with self._lock:
            held, pressure = list(self._held), self._pressure
        if pressure is not None:
            t0, p_from, p_to = pressure
            w = min(max((t - t0) / self.spec.dt, 0.0), 1.0)
            pa = p_from + w * (p_to - p_from)
        elif (now := self._chamber_pa()) is not None:
            pa = now  # no period stepped yet: the twin's state since its reset
        else:
            return [float(d) for d in held]
        pa_per_digit = self.units_per_digit * self._pa_per_unit
        return [float(v) for v in pa / pa_per_digit]

    def pose_at(self, t: float) -> np.ndarray | None:
        """The arm's tracked points ``(n_points, 3)`` at monotonic time ``t``, base frame."""
        with self._lock:
            return self.pose_at_locked(t)

    def pose_at_locked(self, t: float) -> np.ndarray:
        knots = self._knots
        if t <= knots[0][0]:
            return knots[0][1]
        for (t0, p0), (t1, p1) in zip(knots, knots[1:], strict=False):
            if t0 <= t <= t1:
                w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
                return p0 + w * (p1 - p0)
        return knots[-1][1]

    # ------------------------------------------------------------------ inspection
    def sent_set_commands(self) -> list[list[str]]:
        """The tokens of every S line the box received (valid or not), in order."""
        out = []
        for line in bytes(self.box.received).split(b"\n"):
            if line.startswith(b"S"):
                out.append(line.split(b"*")[0].decode("ascii", "replace").split(" "))
        return out
