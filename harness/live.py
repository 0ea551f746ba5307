"""A live view of a running case in Foxglove, over its WebSocket protocol.

:class:`LiveView` starts the Foxglove SDK's WebSocket server (``foxglove-sdk``, the
``live`` extra) and streams, while a case runs, the target, the tracked points, the
actuation, the tip error and whatever per-step messages the robot has (an arm's
``/timing`` row, the pose gates' state), so Foxglove (desktop app or browser, *Open
connection* → *Foxglove WebSocket*, ``ws://localhost:8765``) shows the case as it happens;
the layout ``harness/data/foxglove_live_layout.json`` (:data:`LAYOUT_PATH`) has the panels.
docs/live.md lists the topics and their fields.

The control loop must never wait for the view. :meth:`LiveView.step` copies its arguments
into plain lists and puts one tuple into a queue; a daemon thread builds the messages,
serialises them and hands them to the SDK. When the thread falls behind by ``queue_size``
steps, a step is dropped and counted (:attr:`LiveView.dropped`) instead of waiting; with
no client subscribed to a topic, its message is not even built (``has_sinks``).

The thread polls the queue every ``poll_s`` (20 ms) rather than being woken by each
step: waking it (a ``queue.Queue``) let the woken thread take the caller's core, and cost
the caller 30 µs at the median and 1.8 ms at p99 on a loaded 2-core machine, against
15-18 µs and 0.04-0.14 ms for appending to a deque there.

Measured with ``benchmarks/live_overhead.py`` (a loop paced to absolute 100 ms deadlines,
5 ms of work per step, a tip-and-mid robot with three actuators and a ``/timing`` row, 300
steps per condition; a 2-core virtual machine with other work on it, Python 3.11,
foxglove-sdk 0.30.3):

- the loop's period p99: 101.197 ms without the view, 101.018 ms with the view and no
  viewer, 101.028 ms with a viewer subscribed to every topic (an earlier, quieter run:
  100.121, 100.100 and 100.121 ms): unchanged, the spread is the machine's;
- ``step()``: 18 µs at the median, 25-46 µs at p99, with or without a viewer, in that
  paced loop; about 1-2 µs back to back (the difference is what any few µs of Python
  cost right after a sleep on that machine);
- the publishing thread: about 400 µs per step at the median with a viewer (building
  seven messages, ``json.dumps``, the SDK's ``log``, which hands the bytes to a per-client
  buffer that the SDK's own threads send; 66 µs back to back): the work that publishing
  inline would put in the loop. With no viewer it only asks the SDK whether anyone is subscribed.

Positions are metres in the robot's base frame (frame id ``base``), errors millimetres,
actuations the robot's device units (after clipping), as in the case logs.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import UserError
from harness.recording import BASE_FRAME
from harness.spec import RobotSpec

LIVE_HINT = "pip install -c constraints.txt -e '.[live]' in the harness checkout, or pip install foxglove-sdk"
DEFAULT_PORT = 8765
#: The Foxglove layout for the live topics (Foxglove: Layouts → Import from file).
LAYOUT_PATH = Path(__file__).with_name("data") / "foxglove_live_layout.json"
#: Every topic of the view starts with this; a robot's own topics (``/timing``) go under it.
PREFIX = "/live"
MM_PER_M = 1000.0

_log = logging.getLogger(__name__)

_START, _STEP, _END = "start", "step", "end"

_COLORS = {  # rgba: the case logs' and the layout's colours
    "target": (0.12, 0.47, 0.71, 1.0),
    "tip": (1.0, 0.5, 0.05, 1.0),
    "mid": (0.5, 0.5, 0.5, 1.0),
    "path": (0.2, 0.6, 1.0, 1.0),
}

# The publishing thread's case before the first start_case.
_NO_CASE: dict[str, Any] = {
    "name": "",
    "spec": None,
    "mid": None,
    "n_lead_in": 0,
    "size": 0.005,
    "path": None,
    "every": 10,
    "last_resend": None,
    "first": (0, 0),
}

_STEP_FIELDS = {
    "step": {"type": "integer", "description": "control step of the case, from 0 (the lead-in included)"},
    "t": {"type": "number", "description": "case time at the end of the step, s: (step + 1) / control rate"},
}


def _point_schema(name: str) -> dict[str, Any]:
    return {
        "title": "harness.LivePoint",
        "description": f"the {name}: metres, in the robot's base frame",
        "type": "object",
        "properties": {
            **_STEP_FIELDS,
            **{axis: {"type": "number", "description": f"{axis}, m (base frame)"} for axis in "xyz"},
        },
    }


_SCHEMAS: dict[str, dict[str, Any]] = {
    "case": {
        "title": "harness.LiveCase",
        "description": "the case being run: sent when it starts, once a second while it runs, and when it ends",
        "type": "object",
        "properties": {
            "name": {"type": "string", "description": "the case (trajectory, scenario, seed)"},
            "status": {"type": "string", "description": "running, then the case's status (ok, failed, ...)"},
            "reason": {"type": ["string", "null"], "description": "why it failed, when it did"},
            "robot": {"type": "string"},
            "tracked_points": {"type": "array", "items": {"type": "string"}},
            "n_actuators": {"type": "integer"},
            "control_rate_hz": {"type": "number"},
            "n_lead_in": {"type": "integer", "description": "unscored steps before the scored trajectory"},
            "steps": {"type": "integer", "description": "steps streamed so far (dropped ones included)"},
            "dropped": {"type": "integer", "description": "steps the view dropped because it fell behind"},
        },
    },
    "target": _point_schema("target"),
    "tip": _point_schema("tip (the first tracked point)"),
    "mid": _point_schema("mid-section point"),
    "actuation": {
        "title": "harness.LiveActuation",
        "description": "the actuation sent to the robot, in its device units, after clipping to its bounds",
        "type": "object",
        "properties": {
            **_STEP_FIELDS,
            "actuation": {"type": "array", "items": {"type": "number"}, "description": "one per actuator"},
        },
    },
    "error": {
        "title": "harness.LiveError",
        "description": "the tip's distance to the target, mm",
        "type": "object",
        "properties": {
            **_STEP_FIELDS,
            "error_mm": {"type": "number", "description": "Euclidean tip - target distance, mm"},
            "error_xyz_mm": {"type": "array", "items": {"type": "number"}, "description": "tip - target per axis, mm"},
            "lead_in": {"type": "boolean", "description": "an unscored lead-in step"},
        },
    },
}


def import_foxglove() -> Any:
    """The ``foxglove`` module of ``foxglove-sdk``, or a one-line ``UserError`` saying what to install."""
    try:
        import foxglove
        import foxglove.channels
        import foxglove.messages
    except ImportError:
        raise UserError(f"the live view streams to Foxglove through the foxglove-sdk package: {LIVE_HINT}") from None
    return foxglove


def _jsonable(value: Any) -> Any:
    """``json.dumps``'s ``default``: numpy scalars and arrays (a robot's extra messages)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple | set):
        return list(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float as ``None`` (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _dumps(message: dict[str, Any]) -> bytes:
    try:
        return json.dumps(message, allow_nan=False, default=_jsonable).encode()
    except ValueError:  # a NaN (a lost tracker): null in JSON
        return json.dumps(_finite(json.loads(json.dumps(message, default=_jsonable))), allow_nan=False).encode()


def extra_topic(key: str) -> str:
    """The live topic of a robot's per-step message ``key`` (``/timing`` → ``/live/timing``)."""
    return f"{PREFIX}/{key.strip('/')}"


class LiveView:
    """A Foxglove WebSocket server that streams the case being run.

    Args:
        host: the address to listen on (``127.0.0.1``: this machine only; ``0.0.0.0``: every
            interface, for a viewer on another machine).
        port: the TCP port; 0 picks a free one (:attr:`port` is the one bound).
        queue_size: how many steps may wait for the publishing thread before steps are dropped.
        poll_s: how often the publishing thread looks for queued steps (a viewer sees a step
            this much later at most); it is never woken by :meth:`step`.
        name: the server name Foxglove shows.

    Raises:
        UserError: foxglove-sdk is not installed, or the port cannot be bound (in use).

    Call :meth:`start_case` before a case's first step, :meth:`step` once per control step,
    :meth:`end_case` after it, :meth:`close` at the end (also a context manager). Every call
    only queues; :meth:`wait_idle` waits until the thread has published what was queued.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        queue_size: int = 256,
        poll_s: float = 0.02,
        name: str = "harness",
    ) -> None:
        if queue_size < 1 or poll_s <= 0:
            raise ValueError("queue_size must be at least 1 and poll_s positive")
        if not 0 <= port <= 65535:
            raise UserError(f"the live view's port must be 0 to 65535 (0: a free one), not {port}")
        fg = import_foxglove()
        self._fg = fg
        self._context = fg.Context()
        try:
            self._server = fg.start_server(name=name, host=host, port=port, context=self._context)
        except RuntimeError as exc:
            why = " ".join(str(exc).split()).removeprefix("FoxgloveError: ").removeprefix("Failed to bind port: ")
            raise UserError(f"the live view cannot listen on {host}:{port}: {why} (pick another port)") from None
        self.host = host
        self.port: int = self._server.port
        self.queue_size = queue_size
        self.dropped = 0  #: steps not streamed because the publishing thread was behind
        self.steps = 0  #: steps passed to step() (dropped ones included)
        self.errors = 0  #: items the publishing thread failed on (the first is logged)
        self.poll_s = poll_s
        # A deque, not a queue.Queue: append takes no lock and wakes no thread (a woken thread
        # can take the caller's core for tens of µs); the publishing thread polls it.
        self._queue: deque[tuple[Any, ...]] = deque()
        self._stop = threading.Event()
        self._queued = 0  # items put (caller's thread only)
        self._done = 0  # items handled (publishing thread only)
        self._closed = False
        msgs = fg.messages
        self._m = msgs
        ch = fg.Channel
        self._channels: dict[str, Any] = {
            key: ch(f"{PREFIX}/{key}", schema=_SCHEMAS[key], context=self._context)
            for key in ("case", "target", "tip", "actuation", "error")
        }
        self._scene = fg.channels.SceneUpdateChannel(f"{PREFIX}/scene", context=self._context)
        self._extra: dict[str, Any] = {}  # a robot's topics, by the key it logs them under
        self._case: dict[str, Any] | None = None  # publishing thread's state of the case
        self._thread = threading.Thread(target=self._run, name="harness-live-view", daemon=True)
        self._thread.start()

    # -- the caller's side: each call queues and returns -------------------------------------

    @property
    def url(self) -> str:
        """The address to open in Foxglove (``ws://HOST:PORT``)."""
        host = "localhost" if self.host in ("127.0.0.1", "0.0.0.0", "::", "::1") else self.host
        return f"ws://{host}:{self.port}"

    def start_case(
        self,
        name: str,
        spec: RobotSpec,
        target_points: np.ndarray | None,
        *,
        n_lead_in: int = 0,
        channels: dict[str, tuple[str, dict[str, Any]]] | None = None,
    ) -> None:
        """A case starts: ``target_points`` ``(N, 3)`` (m) is drawn as its path (None: no path);
        ``channels`` are the robot's own topics with their schemas (``robot.log_channels()``),
        which :meth:`step`'s ``extra`` then uses (without, they go out schemaless)."""
        path = None if target_points is None else np.array(target_points, dtype=float).reshape(-1, 3).tolist()
        first = (self.steps, self.dropped)  # the counters when the case starts: the case message's are the case's
        self._put((_START, time.time_ns(), name, spec, path, int(n_lead_in), dict(channels or {}), first))

    def step(
        self,
        t: int,
        target: np.ndarray,
        points: np.ndarray,
        actuation: np.ndarray,
        extra: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        """Stream step ``t``: the target ``(3,)``, the tracked points ``(n_points, 3)`` (m, base
        frame, the tip first), the actuation ``(k,)`` sent, and ``extra`` messages by topic
        (``{"/timing": {...}, "/gates": {...}}``). Never waits: when the publishing thread is
        ``queue_size`` steps behind, the step is dropped and counted in :attr:`dropped`."""
        self.steps += 1
        if self._closed or len(self._queue) >= self.queue_size:
            self.dropped += 1
            return
        self._queued += 1
        self._queue.append(
            (
                _STEP,
                time.time_ns(),
                int(t),
                target.tolist(),
                points.tolist(),
                actuation.tolist(),
                None if not extra else {k: dict(v) for k, v in extra.items()},
            )
        )

    def end_case(self, status: str, reason: str | None = None) -> None:
        """The case ended with ``status`` (``ok``, ``failed``, ...) and, when it failed, ``reason``."""
        counts = (self.steps, self.dropped)
        self._put((_END, time.time_ns(), str(status), None if reason is None else str(reason), counts))

    def subscribed(self, topic: str) -> bool:
        """Whether a client is subscribed to ``topic`` (``/live/tip``); False for an unknown topic."""
        for channel in [*list(self._channels.values()), *list(self._extra.values()), self._scene]:
            if channel.topic() == topic:
                return bool(channel.has_sinks())
        return False

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Wait until everything queued so far is handed to the server; False on timeout."""
        target, deadline = self._queued, time.monotonic() + timeout
        while self._done < target:
            if time.monotonic() > deadline or not self._thread.is_alive():
                return False
            time.sleep(0.001)
        return True

    def close(self, timeout: float = 2.0) -> None:
        """Publish what is queued (for at most ``timeout`` s), then stop the server."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout)
        self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _put(self, item: tuple[Any, ...]) -> None:
        if self._closed:
            return
        self._queued += 1
        self._queue.append(item)

    # -- the publishing thread ----------------------------------------------------------------

    def _run(self) -> None:
        while True:
            stopping = self._stop.wait(self.poll_s)
            while self._queue:
                item = self._queue.popleft()
                try:
                    self._publish(item)
                except Exception:  # the view must not take the run down; it reports and goes on
                    self.errors += 1
                    if self.errors == 1:
                        _log.warning("the live view failed to publish a message", exc_info=True)
                finally:
                    self._done += 1
            if stopping:
                return

    def _publish(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == _STEP:
            self._publish_step(*item[1:])
        elif kind == _START:
            self._publish_start(*item[1:])
        elif kind == _END:
            self._publish_end(*item[1:])

    def _log_json(self, channel: Any, log_time: int, message: dict[str, Any]) -> None:
        if channel.has_sinks():
            channel.log(_dumps(message), log_time=log_time)

    def _case_message(
        self, status: str, reason: str | None = None, counts: tuple[int, int] | None = None
    ) -> dict[str, Any]:
        case = self._case or _NO_CASE
        spec: RobotSpec | None = case["spec"]
        steps0, dropped0 = case["first"]
        steps, dropped = counts or (self.steps, self.dropped)
        return {
            "name": case["name"],
            "status": status,
            "reason": reason,
            "robot": spec.name if spec else "",
            "tracked_points": list(spec.tracked_points) if spec else [],
            "n_actuators": spec.n_actuators if spec else 0,
            "control_rate_hz": spec.control_rate_hz if spec else 0.0,
            "n_lead_in": case["n_lead_in"],
            "steps": steps - steps0,
            "dropped": dropped - dropped0,
        }

    def _publish_start(
        self,
        now: int,
        name: str,
        spec: RobotSpec,
        path: list[list[float]] | None,
        n_lead_in: int,
        channels: dict[str, tuple[str, dict[str, Any]]],
        first: tuple[int, int],
    ) -> None:
        m = self._m
        points = spec.tracked_points
        mid = points.index("mid") if "mid" in points else None
        if mid is not None and "mid" not in self._channels:
            self._channels["mid"] = self._fg.Channel(f"{PREFIX}/mid", schema=_SCHEMAS["mid"], context=self._context)
        elif mid is None and "mid" in self._channels:
            self._channels.pop("mid").close()  # unadvertised: this robot has no mid-section
        for key, declared in channels.items():
            if key not in self._extra:
                self._extra[key] = self._extra_channel(key, declared)
        size = max(0.002, spec.trajectory_size / 10.0)
        path_entity = None
        if path:
            r, g, b, a = _COLORS["path"]
            path_entity = m.SceneEntity(
                frame_id=BASE_FRAME,
                id="path",
                frame_locked=True,
                lines=[
                    m.LinePrimitive(
                        type=m.LinePrimitiveLineType.LineStrip,
                        pose=self._pose(0.0, 0.0, 0.0),
                        thickness=2.0,
                        scale_invariant=True,
                        points=[m.Point3(x=p[0], y=p[1], z=p[2]) for p in path],
                        color=m.Color(r=r, g=g, b=b, a=a),
                    )
                ],
            )
        self._case = {
            "name": name,
            "spec": spec,
            "mid": mid,
            "n_lead_in": n_lead_in,
            "size": size,
            "path": path_entity,
            "every": max(1, round(spec.control_rate_hz)),  # the case and the path again once a second
            "last_resend": None,
            "first": first,
        }
        self._scene.log(
            m.SceneUpdate(
                deletions=[m.SceneEntityDeletion(type=m.SceneEntityDeletionType.All)],
                entities=[path_entity] if path_entity is not None else [],
            ),
            log_time=now,
        )
        self._log_json(self._channels["case"], now, self._case_message("running"))

    def _extra_channel(self, key: str, declared: tuple[str, dict[str, Any]] | None) -> Any:
        """The live channel of a robot's topic ``key``, with its schema when it declared one
        the SDK takes (a JSON Schema of an object), schemaless JSON otherwise."""
        if declared is not None:
            schema_name, schema = declared
            try:
                titled = {**schema, "title": schema_name}
                return self._fg.Channel(extra_topic(key), schema=titled, context=self._context)
            except (TypeError, ValueError):
                pass
        return self._fg.Channel(extra_topic(key), context=self._context)

    def _pose(self, x: float, y: float, z: float) -> Any:
        m = self._m
        return m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))

    def _sphere(self, name: str, xyz: list[float], stamp: Any, size: float) -> Any:
        m = self._m
        r, g, b, a = _COLORS[name]
        return m.SceneEntity(
            timestamp=stamp,
            frame_id=BASE_FRAME,
            id=name,
            spheres=[
                m.SpherePrimitive(
                    pose=self._pose(*xyz), size=m.Vector3(x=size, y=size, z=size), color=m.Color(r=r, g=g, b=b, a=a)
                )
            ],
        )

    def _publish_step(
        self,
        now: int,
        t: int,
        target: list[float],
        points: list[list[float]],
        actuation: list[float],
        extra: dict[str, dict[str, Any]] | None,
    ) -> None:
        case = self._case
        if case is None:  # a step before any start_case: streamed all the same, the tip only
            case = self._case = dict(_NO_CASE)
        spec: RobotSpec | None = case["spec"]
        rate = spec.control_rate_hz if spec else 10.0
        head = {"step": t, "t": (t + 1) / rate}
        tip = points[0]
        chans = self._channels
        named = [("target", target), ("tip", tip)]
        if case["mid"] is not None and case["mid"] < len(points):
            named.append(("mid", points[case["mid"]]))
        for key, xyz in named:
            if key in chans:
                self._log_json(chans[key], now, {**head, "x": xyz[0], "y": xyz[1], "z": xyz[2]})
        self._log_json(chans["actuation"], now, {**head, "actuation": actuation})
        if chans["error"].has_sinks():
            d = [(a - b) * MM_PER_M for a, b in zip(tip, target, strict=True)]
            err = math.sqrt(sum(v * v for v in d))
            lead_in = t < case["n_lead_in"]
            self._log_json(chans["error"], now, {**head, "error_mm": err, "error_xyz_mm": d, "lead_in": lead_in})
        for key, message in (extra or {}).items():
            channel = self._extra.get(key)
            if channel is None:  # a topic the robot did not declare: schemaless JSON
                channel = self._extra[key] = self._extra_channel(key, None)
            self._log_json(channel, now, message)
        last = case["last_resend"]
        resend = last is None or not 0 <= t - last < case["every"]  # once a second, for a viewer that joins late
        if self._scene.has_sinks():
            m = self._m
            stamp = m.Timestamp(sec=now // 1_000_000_000, nsec=now % 1_000_000_000)
            entities = [self._sphere(key, xyz, stamp, case["size"]) for key, xyz in named if key in chans]
            if resend and case["path"] is not None:
                entities.append(case["path"])
            self._scene.log(m.SceneUpdate(entities=entities), log_time=now)
        if resend:
            case["last_resend"] = t
            self._log_json(chans["case"], now, self._case_message("running"))

    def _publish_end(self, now: int, status: str, reason: str | None, counts: tuple[int, int]) -> None:
        self._log_json(self._channels["case"], now, self._case_message(status, reason, counts))
