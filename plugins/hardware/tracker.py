"""Trackers: the motion-capture side of a hardware robot.

A :class:`Tracker` runs a reader thread and keeps only the newest frame; the robot reads
it once per control step (:meth:`Tracker.latest`) and judges its age itself. Positions
are in metres in the tracker's own frame (``harness_plugins.hardware.frames`` turns them into the
base frame). Two kinds:

- :class:`MotionCaptureTracker`: the ``motioncapture`` package (one API over Vicon,
  OptiTrack, Qualisys, VRPN), the optional extra ``hardware``; imported only when such a
  tracker is built, with a one-line error naming what to install when it is missing.
  Rigid bodies are read by name (its Python API, version 1.1, exposes rigid bodies:
  ``connect(type, {"hostname": ...})``, ``waitForNextFrame()``, ``rigidBodies`` ->
  ``{name: RigidBody(name, position, rotation)}``; no timestamps, so a frame's age is
  measured from its arrival). The package runs in a child process
  (``harness_plugins.hardware.mocap_bridge``).
- :class:`LoopbackTracker`: a small client of the NatNet subset that the simulated rig
  serves (``harness_plugins.hardware.natnet``), for rehearsals and tests without that package.
  It follows the server info: the NatNet version (3.0, 4.0, 4.1) and, when the server
  multicasts, its group (joined on the interface that reaches the server). The rig stamps
  each frame with its capture time on the shared monotonic clock, so this tracker also
  reports the latency since capture.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.errors import UserError
from harness_plugins.hardware import natnet

MOTIONCAPTURE_HINT = (
    "pip install -c constraints.txt -e '.[hardware]' in the harness checkout, or pip install motioncapture"
)
MOCAP_TYPES = ("vicon", "optitrack", "qualisys", "vrpn", "mock")


@dataclass(frozen=True)
class Frame:
    """One motion-capture frame: the bodies seen, in metres, tracker frame."""

    seq: int  # counts frames received by this tracker, from 1
    received: float  # time.monotonic() when it arrived
    bodies: dict[str, np.ndarray] = field(default_factory=dict)
    captured: float | None = None  # time.monotonic() of the capture, when the tracker says


RECENT_FRAMES = 256  # frames kept for the robot's plausibility checks: 2.5 s at 100 Hz, 10 steps at 250 Hz


class Tracker:
    """Base class: a reader thread fills ``_latest``; subclasses implement ``_read_frame``.

    The newest ``RECENT_FRAMES`` frames are kept too (:meth:`since`): the robot reads one
    pose per step, but checks every frame in between, so that a glitch between two steps
    is seen as well."""

    def __init__(self, bodies: tuple[str, ...]) -> None:
        self.bodies = tuple(bodies)
        self._latest: Frame | None = None
        self._recent: deque[Frame] = deque(maxlen=RECENT_FRAMES)
        self._lock = threading.Lock()
        self._new_frame = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.frames = 0

    def start(self) -> None:
        """Start the reader thread (after the connection is up)."""
        self._thread = threading.Thread(target=self._run, name=f"{type(self).__name__}-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                got = self._read_frame()
            except Exception as exc:  # the robot reports it; a reader thread must not die silently
                if not self._stop.is_set():
                    self._error = exc
                return
            if got is None:
                continue
            bodies, captured = got
            with self._lock:
                self.frames += 1
                self._latest = Frame(self.frames, time.monotonic(), bodies, captured)
                self._recent.append(self._latest)
                self._new_frame.notify_all()

    def _read_frame(self) -> tuple[dict[str, np.ndarray], float | None] | None:
        """Block for the next frame: (bodies seen, capture time or None), or None to retry."""
        raise NotImplementedError

    def latest(self) -> Frame | None:
        """The newest frame so far (None before the first); raises what broke the reader."""
        if self._error is not None:
            raise RuntimeError(f"the tracker's reader stopped: {type(self._error).__name__}: {self._error}")
        with self._lock:
            return self._latest

    def since(self, seq: int) -> list[Frame]:
        """The kept frames newer than ``seq``, oldest first (the oldest may be gone already)."""
        with self._lock:
            if not self._recent or self._recent[-1].seq <= seq:
                return []
            return [f for f in self._recent if f.seq > seq]

    def wait_for_frame(self, timeout_s: float, after_seq: int = 0) -> Frame | None:
        """The first frame newer than ``after_seq`` within ``timeout_s``, or None."""
        deadline = time.monotonic() + timeout_s
        with self._new_frame:
            while self._latest is None or self._latest.seq <= after_seq:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._error is not None:
                    return None
                self._new_frame.wait(remaining)
            return self._latest

    def close(self) -> None:
        """Stop reading (the thread ends at its next frame or timeout)."""
        self._stop.set()


def import_motioncapture() -> Any:
    """The ``motioncapture`` module, or a one-line ``UserError`` saying what to install."""
    try:
        import motioncapture
    except ImportError:
        raise UserError(
            f"hardware robots read motion capture through the motioncapture package: {MOTIONCAPTURE_HINT}"
        ) from None
    return motioncapture


class MotionCaptureTracker(Tracker):
    """Rigid bodies from a motion-capture system through the ``motioncapture`` package.

    The package runs in a child process (``harness_plugins.hardware.mocap_bridge``: its connect
    holds the interpreter lock while it waits, and a thread inside its frame wait aborts
    the interpreter at exit); this tracker reads the child's frame records.

    Args:
        mocap_type: ``vicon``, ``optitrack``, ``qualisys``, ``vrpn`` (or ``mock``, the
            package's static test source).
        host: the system's address (``hostname`` in the package's configuration).
        bodies: the rigid-body names to read, in the order of the robot's tracked points.
        options: further configuration keys of the package (strings), e.g.
            ``{"port_command": "1510"}`` for OptiTrack or ``{"port": "22222"}`` for Qualisys.
        connect_timeout_s: how long the system may take to answer.
    """

    def __init__(
        self,
        mocap_type: str,
        host: str,
        bodies: tuple[str, ...],
        options: dict[str, str] | None = None,
        connect_timeout_s: float = 5.0,
    ) -> None:
        import json
        import subprocess
        import sys

        from harness_plugins.hardware import mocap_bridge

        super().__init__(bodies)
        import_motioncapture()  # the one-line install hint, before a child is started
        if mocap_type not in MOCAP_TYPES:
            raise UserError(f"unknown motion-capture type {mocap_type!r}; known: {', '.join(MOCAP_TYPES)}")
        cfg = {"hostname": host, **{str(k): str(v) for k, v in (options or {}).items()}}
        self._size = mocap_bridge.record_size(len(bodies))
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "harness_plugins.hardware.mocap_bridge", mocap_type, json.dumps(cfg), *bodies],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
        )
        line = self._line(connect_timeout_s)
        if line != b"READY\n":
            self._kill()
            why = line.decode(errors="replace").strip().removeprefix("ERROR ") or (
                f"no answer within {connect_timeout_s:g} s"
            )
            raise UserError(f"cannot connect to the {mocap_type} motion-capture system at {host}: {why}")
        # The bodies streamed (seen in the first frames): a wrong name is refused now, with those names.
        line = self._line(connect_timeout_s)
        streamed: list[str] | None = None
        if line.startswith(b"BODIES "):
            try:
                streamed = [str(n) for n in json.loads(line.removeprefix(b"BODIES "))]
            except ValueError:
                streamed = None
        if streamed is None:
            self._kill()
            raise UserError(
                f"the {mocap_type} motion-capture system at {host} sent no frame within {connect_timeout_s:g} s "
                "(is it streaming? for OptiTrack: Motive's streaming on, to this host)"
            )
        self.names = {i: name for i, name in enumerate(streamed)}
        missing = [b for b in self.bodies if b not in streamed]
        if missing:
            self._kill()
            raise UserError(
                f"the {mocap_type} motion-capture system at {host} streams no body {', '.join(missing)}; it has: "
                f"{', '.join(streamed) or 'none'}"
            )
        self.start()

    def _line(self, timeout_s: float) -> bytes:
        """One line of the bridge's, or b"" when none came within ``timeout_s``."""
        got: dict[str, bytes] = {}
        reader = threading.Thread(target=lambda: got.update(line=self._proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout_s)
        return got.get("line", b"")

    def _read_frame(self) -> tuple[dict[str, np.ndarray], float | None] | None:
        from harness_plugins.hardware import mocap_bridge

        data = self._proc.stdout.read(self._size)  # blocks in the OS, not holding the interpreter
        if len(data) < self._size:
            raise RuntimeError("the motion-capture bridge process ended")
        (received,) = mocap_bridge.HEADER.unpack_from(data, 0)
        bodies = {}
        for i, name in enumerate(self.bodies):
            seen, x, y, z = mocap_bridge.BODY.unpack_from(data, mocap_bridge.HEADER.size + i * mocap_bridge.BODY.size)
            p = np.array((x, y, z))
            if seen and np.isfinite(p).all():
                bodies[name] = p
        return bodies, received  # arrival at the bridge, on the shared monotonic clock

    def _kill(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait(2.0)

    def close(self) -> None:
        super().close()
        self._kill()
        if self._proc.stdout is not None:
            self._proc.stdout.close()


class LoopbackTracker(Tracker):
    """A client of the simulated rig's tracker (the NatNet subset of ``harness_plugins.hardware.natnet``).

    Unicast: frames come to the socket that asked (its keep-alives, every second,
    subscribe it). Multicast (the server info says so): a second socket at the server's
    data port joins its group on ``interface``; no keep-alive is sent.

    Args:
        host, port: the rig's command port (``harness rig`` prints it).
        bodies: rigid-body names to read.
        connect_timeout_s: how long to wait for the rig's answers.
        interface: the local IPv4 address to join a multicast group on (default: the one
            this host reaches ``host`` from: 127.0.0.1 for a rig on localhost).
    """

    def __init__(
        self,
        host: str,
        port: int,
        bodies: tuple[str, ...],
        connect_timeout_s: float = 2.0,
        interface: str | None = None,
    ) -> None:
        super().__init__(bodies)
        self.address = (host, int(port))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("0.0.0.0", 0))
        self._sock.settimeout(connect_timeout_s)
        try:
            info = self._request(natnet.NAT_CONNECT, natnet.NAT_SERVERINFO)
            self.server = natnet.unpack_server_info(info)
            self.version = self.server.natnet_version[:2]
            if self.version in natnet.VERSIONS:
                payload = self._request(natnet.NAT_REQUEST_MODELDEF, natnet.NAT_MODELDEF)
                self.names = natnet.unpack_modeldef(payload, self.version)
        except (TimeoutError, OSError, ValueError) as exc:
            self._sock.close()
            raise UserError(
                f"no tracker answers at {host}:{port} ({exc or 'timeout'}); is 'harness rig' running?"
            ) from None
        if self.version not in natnet.VERSIONS:
            self._sock.close()
            raise UserError(
                f"the tracker at {host}:{port} speaks NatNet {'.'.join(map(str, self.version))}; the loopback "
                f"tracker reads {', '.join(f'{a}.{b}' for a, b in natnet.VERSIONS)}"
            )
        missing = [b for b in self.bodies if b not in self.names.values()]
        if missing:
            self._sock.close()
            raise UserError(
                f"the tracker at {host}:{port} streams no body {', '.join(missing)}; it has: "
                f"{', '.join(self.names.values()) or 'none'}"
            )
        self._sock.settimeout(0.2)
        self._data = self._sock
        self.interface: str | None = None
        if self.server.multicast:
            self.interface = interface or _local_address(host, int(port))
            self._data = self._join(self.server.multicast_group, self.server.data_port, self.interface)
        else:
            # The keep-alive subscribes this socket to the frames (and keeps it subscribed).
            self._sock.sendto(natnet.message(natnet.NAT_KEEPALIVE), self.address)
        self._last_keepalive = time.monotonic()
        self.start()

    def _join(self, group: str, port: int, interface: str) -> socket.socket:
        """A socket at ``port`` that joined ``group`` on ``interface``; a one-line UserError otherwise."""
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # other listeners of the group may share it
            try:
                data.bind((group, port))  # only this group's datagrams (Linux, macOS)
            except OSError:
                data.bind(("0.0.0.0", port))
            mreq = socket.inet_aton(group) + socket.inet_aton(interface)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        except OSError as exc:
            data.close()
            self._sock.close()
            raise UserError(
                f"cannot join the tracker's multicast group {group} (data port {port}) on interface {interface}: "
                f"{exc.strerror or exc}"
            ) from None
        data.settimeout(0.2)
        return data

    def _request(self, msg_id: int, reply_id: int) -> bytes:
        self._sock.sendto(natnet.message(msg_id), self.address)
        deadline = time.monotonic() + (self._sock.gettimeout() or 1.0)
        while time.monotonic() < deadline:
            packet, _ = self._sock.recvfrom(natnet.MAX_PACKET)
            got, payload = natnet.split(packet)
            if got == reply_id:
                return payload
        raise TimeoutError(f"no NatNet message {reply_id}")

    def _read_frame(self) -> tuple[dict[str, np.ndarray], float | None] | None:
        now = time.monotonic()
        if not self.server.multicast and now - self._last_keepalive > 1.0:
            self._sock.sendto(natnet.message(natnet.NAT_KEEPALIVE), self.address)
            self._last_keepalive = now
        sock = self._data
        try:
            packet, _ = sock.recvfrom(natnet.MAX_PACKET)
        except TimeoutError:
            return None
        # Drain to the newest frame: an old one is worth nothing once a newer one is here.
        sock.setblocking(False)
        try:
            while True:
                packet, _ = sock.recvfrom(natnet.MAX_PACKET)
        except (BlockingIOError, InterruptedError):
            pass
        finally:
            sock.settimeout(0.2)
        msg_id, payload = natnet.split(packet)
        if msg_id != natnet.NAT_FRAMEOFDATA:
            return None
        data = natnet.unpack_frame(payload, self.version)
        bodies = {}
        for b in data.bodies:
            name = self.names.get(b.body_id)
            if b.tracked and name in self.bodies:
                bodies[name] = np.array(b.position, dtype=np.float64)
        captured = data.stamp_ns / natnet.CLOCK_HZ
        # The stamp is the rig's monotonic clock: meaningful only on the same host.
        return bodies, captured if 0.0 <= time.monotonic() - captured < 10.0 else None

    def close(self) -> None:
        super().close()
        for sock in {self._sock, self._data}:
            try:
                sock.close()
            except OSError:
                pass


def _local_address(host: str, port: int) -> str:
    """The local IPv4 address this host reaches ``host`` from (no datagram is sent)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((host, port))
        return str(probe.getsockname()[0])
    except OSError:
        return "0.0.0.0"  # let the kernel choose
    finally:
        probe.close()


def open_tracker(
    kind: str,
    *,
    host: str,
    port: int | None,
    bodies: tuple[str, ...],
    mocap_type: str = "vicon",
    options: dict[str, str] | None = None,
) -> Tracker:
    """A started tracker of ``kind`` (``motioncapture`` or ``loopback``) reading ``bodies``."""
    if kind == "loopback":
        if port is None:
            raise UserError("the loopback tracker needs tracker_port (the rig prints it)")
        return LoopbackTracker(host, port, bodies)
    if kind != "motioncapture":
        raise UserError(f"unknown tracker kind {kind!r}; use motioncapture or loopback")
    opts = dict(options or {})
    if port is not None:
        if mocap_type == "optitrack":
            opts.setdefault("port_command", str(port))
        elif mocap_type == "qualisys":
            opts.setdefault("port", str(port))
        elif mocap_type in ("vicon", "vrpn"):
            host = f"{host}:{port}"  # their SDKs take host:port
    return MotionCaptureTracker(mocap_type, host, bodies, opts)
