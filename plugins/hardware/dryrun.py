"""A dry run of a real arm (``harness hw check``): the tracker read for a while, the box never armed.

:func:`dry_run` takes an opened tracker and what the robot would check its poses with (the
spec, the frame file's transform, the gate limits) and returns one :class:`Finding` per
topic, each ``ok``, ``warn`` or ``fail`` with one line of text:

- ``port``: the box's serial port exists, opens and is not held by another program (the
  lock a robot takes); it is opened without a byte written to it and closed again, so
  the box is never sent a hello (a hello arms it) nor a command;
- ``frame``: the frame file's robot and twin (or that there is none: the tracker's frame
  is then the base frame);
- ``bodies``: the rigid bodies the tracker streams, and each tracked point's body: in
  every frame, in some (occluded), or in none;
- ``rate``: the frames per second measured, against the expected rate (given, else the
  tracker's own: its median frame interval), the arm's control rate and ``max_pose_age``;
- ``gaps``: dropped frames (intervals longer than 1.5 median intervals) and the longest;
- ``latency``: each frame's age since capture when the tracker stamps its frames, else
  the jitter of their arrival;
- ``rest``: the mean pose in the base frame and its distance from the rest pose the
  reset checks (the frame file's, else the spec's), judged against ``rest_tolerance``:
  beyond it fails, which is how a moved tracker frame shows;
- ``gates``: the pose gates (workspace, marker order on a two-point arm) on every frame,
  and the speed gate between consecutive frames.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from harness.errors import UserError
from harness.spec import RobotSpec
from harness_plugins.hardware.driver import openers_text, other_openers
from harness_plugins.hardware.frames import FrameTransform
from harness_plugins.hardware.gates import GateLimits, PoseGates
from harness_plugins.hardware.robot import _gates_for, _stamp
from harness_plugins.hardware.tracker import Frame, Tracker

LEVELS = ("ok", "warn", "fail")
PREFIX = {"ok": "ok", "warn": "warn", "fail": "FAIL"}
MAX_DURATION_S = 600.0
GAP_FACTOR = 1.5  # an interval longer than this many median intervals is a gap (frames dropped)


@dataclass(frozen=True)
class Finding:
    """One result of a dry run: ``level`` (ok, warn, fail), a short ``topic``, one line of ``text``."""

    level: str
    topic: str
    text: str

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"a finding's level is one of {', '.join(LEVELS)}, not {self.level!r}")

    def line(self) -> str:
        """``ok   rate: ...``, ``warn gaps: ...``, ``FAIL rest: ...``."""
        return f"{PREFIX[self.level]:<4} {self.topic}: {self.text}"

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


def _mm(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{round(v * 1000, 1) + 0.0:.1f}" for v in p) + ") mm"  # + 0.0: no "-0.0"


def _ms(s: float) -> str:
    return f"{s * 1000:.1f} ms"


# ---------------------------------------------------------------------------- port


def check_port(port: str) -> Finding:
    """Whether the box's serial port can be opened: it exists, opens read-write and no other
    program holds its lock. Nothing is written to it (and nothing read): it is opened
    non-blocking, without becoming the controlling terminal, and closed at once."""
    import errno

    flags = os.O_RDWR | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(port, flags)
    except FileNotFoundError:
        return Finding("fail", "port", f"{port} does not exist (is the box plugged in? 'ls /dev/tty*' lists ports)")
    except PermissionError:
        return Finding("fail", "port", f"{port}: permission denied (on Linux, join the group that owns it: dialout)")
    except OSError as exc:
        if exc.errno == errno.EBUSY:  # TIOCEXCL: a robot (or another program) holds it
            return Finding("fail", "port", f"{port} is in use by another program or robot")
        return Finding("fail", "port", f"{port} does not open: {exc.strerror or exc}")
    try:
        terminal = os.isatty(fd)
        try:
            import fcntl
        except ImportError:  # no advisory locks on this system: only that it opens
            pass
        else:
            try:
                # The lock pyserial's exclusive open takes: a robot that holds the port holds it.
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_UN)
            except OSError as exc:
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    return Finding("fail", "port", f"{port} is in use by another program or robot")
    finally:
        os.close(fd)
    if openers := other_openers(port):
        return Finding(
            "fail",
            "port",
            f"{port} is open in {openers_text(openers)}: it would take the box's replies (docs/hardware.md, "
            "'The serial port')",
        )
    if not terminal:
        return Finding("warn", "port", f"{port} opens but is no terminal device (a serial port is one)")
    return Finding("ok", "port", f"{port} opens and is not in use (nothing was written to it)")


# ---------------------------------------------------------------------------- frames


def read_frames(tracker: Tracker, duration_s: float) -> tuple[list[Frame], str | None]:
    """Every frame the tracker delivers within ``duration_s`` (from now), and what broke its
    reader, if something did."""
    try:
        start = tracker.latest()
    except RuntimeError as exc:  # the reader died before the dry run began
        return [], str(exc)
    last = start.seq if start is not None else 0
    frames: list[Frame] = []
    deadline = time.monotonic() + duration_s
    while (remaining := deadline - time.monotonic()) > 0:
        tracker.wait_for_frame(min(remaining, 0.1), after_seq=last)
        new = tracker.since(last)
        if new:
            frames.extend(new)
            last = new[-1].seq
        try:
            tracker.latest()
        except RuntimeError as exc:
            return frames, str(exc)
    return frames, None


def _complete(frames: list[Frame], bodies: tuple[str, ...]) -> list[Frame]:
    return [f for f in frames if all(b in f.bodies for b in bodies)]


def _points(frame: Frame, bodies: tuple[str, ...], transform: FrameTransform) -> np.ndarray:
    return transform.apply(np.stack([frame.bodies[b] for b in bodies]))


# ---------------------------------------------------------------------------- findings


def _frame_finding(spec: RobotSpec, frame: FrameTransform | None, frame_path: str | None, twin: str | None) -> Finding:
    if frame is None:
        return Finding(
            "warn",
            "frame",
            "no frame file: the tracker's frame is taken as the base frame and the rest as the spec's "
            "rest position (write one with 'harness calibrate frame')",
        )
    meta = frame.meta
    name = frame_path or "the frame file"
    wrong = [
        f"is for {key} {meta.get(key)!r}, not {ours!r}" if meta.get(key) is not None else f"names no {key}"
        for key, ours in (("robot", spec.name), ("twin", twin))
        if ours is not None and meta.get(key) != ours
    ]
    if wrong:
        return Finding("fail", "frame", f"{name} {' and '.join(wrong)}: calibrate this arm ('harness calibrate frame')")
    written = f", written {meta['created_utc']}" if meta.get("created_utc") else ""
    if meta.get("rest_base") is None and meta.get("rest_base_points") is None:
        return Finding(
            "warn", "frame", f"{name} is {spec.name}'s{written} but holds no rest pose: the spec's rest is checked"
        )
    return Finding("ok", "frame", f"{name} is {spec.name}'s{f' (twin {twin})' if twin else ''}{written}")


def _bodies_finding(tracker: Tracker, spec: RobotSpec, frames: list[Frame]) -> Finding:
    names = getattr(tracker, "names", None)  # a loopback tracker knows the model definition
    if isinstance(names, dict) and names:
        streamed = ", ".join(str(n) for n in names.values())
        head = f"the tracker streams {streamed}"
    else:
        seen = sorted({b for f in frames for b in f.bodies})
        head = f"its frames hold {', '.join(seen) or 'no body'}"
    missing, partly, mapped = [], [], []
    for point, body in zip(spec.tracked_points, tracker.bodies, strict=True):
        n = sum(body in f.bodies for f in frames)
        mapped.append(f"point {point}: body {body!r}")
        if n == 0:
            missing.append(f"{body} ({point})")
        elif n < len(frames):
            partly.append(f"{body} ({point}) in {n} of {len(frames)} frames")
    if missing:
        return Finding("fail", "bodies", f"{head}; no frame holds {', '.join(missing)} (check tip_body / mid_body)")
    if partly:
        return Finding("warn", "bodies", f"{head}; {', '.join(partly)} (occluded?)")
    return Finding("ok", "bodies", f"{head}; {', '.join(mapped)}, in every frame")


def _timing_findings(
    spec: RobotSpec,
    frames: list[Frame],
    *,
    expected_rate_hz: float | None,
    max_pose_age_s: float,
    max_stale_steps: int,
) -> list[Finding]:
    stamps = np.array([_stamp(f) for f in frames])
    span = float(stamps[-1] - stamps[0])
    intervals = np.diff(stamps)
    if span <= 0 or not (intervals > 0).any():
        return [Finding("fail", "rate", f"{len(frames)} frames, all stamped at the same time: no rate to measure")]
    median = float(np.median(intervals[intervals > 0]))
    rate = (len(frames) - 1) / span
    nominal = 1.0 / median
    expected = expected_rate_hz if expected_rate_hz is not None else nominal
    said = (
        f"expected {expected_rate_hz:g} Hz"
        if expected_rate_hz is not None
        else f"the tracker's own {nominal:.0f} Hz from its median frame interval"
    )
    text = f"{rate:.1f} frames/s over {span:.1f} s ({said}; the arm steps at {spec.control_rate_hz:g} Hz)"
    if rate < spec.control_rate_hz:
        rate_f = Finding("fail", "rate", f"{text}: fewer frames than steps, steps would hold stale poses")
    elif median > max_pose_age_s:
        rate_f = Finding(
            "fail",
            "rate",
            f"{text}: a frame every {_ms(median)}, more than max_pose_age_ms {max_pose_age_s * 1000:g}, so steps "
            "would often find no fresh pose",
        )
    elif expected_rate_hz is not None and rate < 0.9 * expected:
        rate_f = Finding("fail", "rate", f"{text}: below the expected rate")
    else:
        rate_f = Finding("ok", "rate", text)

    gaps = intervals[intervals > GAP_FACTOR * median]
    lost = int(sum(max(0, round(g / median) - 1) for g in gaps))
    if len(gaps) == 0:
        gaps_f = Finding(
            "ok", "gaps", f"no dropped frame: {len(frames)} frames, no interval over {GAP_FACTOR:g} times the median"
        )
    else:
        longest = float(gaps.max())
        text = (
            f"{len(gaps)} gap{'s' if len(gaps) != 1 else ''}, about {lost} frames dropped of {len(frames) + lost} "
            f"({100.0 * lost / (len(frames) + lost):.1f} %), the longest {_ms(longest)}"
        )
        if longest > max_stale_steps * spec.dt:
            gaps_f = Finding(
                "fail",
                "gaps",
                f"{text}: longer than max_stale_steps {max_stale_steps} steps of {_ms(spec.dt)}, a case would fail",
            )
        else:
            gaps_f = Finding("warn", "gaps", text)

    captured = [f for f in frames if f.captured is not None]
    if len(captured) == len(frames):
        age = np.array([f.received - f.captured for f in captured])  # type: ignore[operator]
        p50, p99 = float(np.percentile(age, 50)), float(np.percentile(age, 99))
        text = f"{_ms(p50)} since capture (median), {_ms(p99)} (p99), {_ms(float(age.max()))} (max)"
        level = "warn" if p99 > max_pose_age_s else "ok"
        if level == "warn":
            text += f": older than max_pose_age_ms {max_pose_age_s * 1000:g} when they arrive"
    else:
        arrivals = np.diff([f.received for f in frames])
        jitter = np.abs(arrivals - np.median(arrivals))
        p50, p99 = float(np.median(jitter)), float(np.percentile(jitter, 99))
        text = f"frames carry no capture time; arrival jitter {_ms(p50)} (median), {_ms(p99)} (p99)"
        level = "warn" if p99 > 0.5 * median else "ok"
    return [rate_f, gaps_f, Finding(level, "latency", text)]


def _rest_finding(gates: PoseGates, limits: GateLimits, pts: np.ndarray, points: tuple[str, ...]) -> Finding:
    mean = pts.mean(axis=0)
    spread = float(np.linalg.norm(pts - mean, axis=2).max())
    err, worst = gates.rest_error(mean)
    where = ", ".join(f"the {p} at {_mm(mean[i])}" for i, p in enumerate(points))
    far = f"{err * 1000:.1f} mm from {gates.rest_source}"
    far = f"the {worst} is {far}" if len(points) > 1 else far
    text = f"{where} (base frame, mean of {len(pts)} frames); {far}"
    tol = limits.rest_tolerance_m
    if tol is None:
        return Finding("warn", "rest", f"{text}; not judged (rest_tolerance_mm is empty)")
    judged = f"{text} (rest_tolerance_mm {tol * 1000:g})"
    if spread > tol:
        return Finding(
            "warn", "rest", f"{judged}; the arm moved {spread * 1000:.1f} mm while read: it is not at rest, read again"
        )
    if err > tol:
        return Finding(
            "fail",
            "rest",
            f"{judged}: the tracker's frame moved or the frame file is another arm's; calibrate again "
            "('harness calibrate frame')",
        )
    return Finding("ok", "rest", judged)


def _gates_finding(gates: PoseGates, limits: GateLimits, frames: list[Frame], pts: np.ndarray) -> Finding:
    on = [
        name
        for name, active in (
            ("workspace", limits.workspace_margin_m is not None),
            ("marker order", gates.mid is not None),
            ("speed", limits.max_speed_m_s is not None),
        )
        if active
    ]
    if not on:
        return Finding("warn", "gates", f"every per-frame gate is off; {len(frames)} frames not judged")
    tripped, first = 0, None
    for i, frame in enumerate(frames):
        why = gates.pose_reason(pts[i])
        if why is None and i > 0:
            why = gates.move_reason(pts[i - 1], pts[i], _stamp(frame) - _stamp(frames[i - 1]))
        if why is not None:
            tripped += 1
            first = first or why
    gate_names = " and ".join([", ".join(on[:-1]), on[-1]] if len(on) > 1 else on)
    if tripped:
        return Finding(
            "fail", "gates", f"{tripped} of {len(frames)} frames trip a gate ({gate_names}); the first: {first}"
        )
    return Finding("ok", "gates", f"{len(frames)} frames pass the {gate_names} gates")


# ---------------------------------------------------------------------------- the run


def dry_run(
    tracker: Tracker,
    spec: RobotSpec,
    frame: FrameTransform | None,
    limits: GateLimits,
    *,
    duration_s: float = 2.0,
    port: str | None = None,
    frame_path: str | None = None,
    twin: str | None = None,
    expected_rate_hz: float | None = None,
    max_pose_age_s: float = 0.05,
    max_stale_steps: int = 3,
) -> list[Finding]:
    """Read ``tracker`` (opened, its ``bodies`` the spec's tracked points in order) for
    ``duration_s`` and judge what it gave (see the module docstring). ``port``: the box's
    serial port, checked to open without a byte written (None: not checked). ``frame``:
    the frame file's transform (None: the tracker's frame is the base frame), ``frame_path``
    names it in the text; ``twin``: the twin the frame file must name (None: the spec's
    ``extra["twin"]``, where a robot of 0.6 or earlier wrote it; neither: not checked).
    ``max_pose_age_s`` and ``max_stale_steps`` are the robot's."""
    if not 0 < duration_s <= MAX_DURATION_S:
        raise UserError(f"the dry run's duration must be in (0, {MAX_DURATION_S:g}] s, not {duration_s:g}")
    if expected_rate_hz is not None and not 0 < expected_rate_hz <= 10_000:
        raise UserError(f"the expected frame rate must be in (0, 10000] Hz, not {expected_rate_hz:g}")
    if len(tracker.bodies) != spec.n_points:
        raise ValueError("one tracker body per tracked point")
    findings: list[Finding] = []
    if port is not None:
        findings.append(check_port(port))
    if twin is None:
        twin = spec.extra.get("twin")
    findings.append(_frame_finding(spec, frame, frame_path, twin))
    frames, broken = read_frames(tracker, duration_s)
    if broken is not None:
        findings.append(Finding("fail", "tracker", broken))
    if not frames:
        findings.append(Finding("fail", "tracker", f"no frame arrived in {duration_s:g} s"))
        return findings
    findings.append(_bodies_finding(tracker, spec, frames))
    if len(frames) < 2:
        findings.append(Finding("fail", "rate", f"1 frame in {duration_s:g} s"))
    else:
        findings += _timing_findings(
            spec,
            frames,
            expected_rate_hz=expected_rate_hz,
            max_pose_age_s=max_pose_age_s,
            max_stale_steps=max_stale_steps,
        )
    complete = _complete(frames, tracker.bodies)
    if not complete:
        findings.append(Finding("fail", "rest", "no frame holds every tracked body: no pose to judge"))
        return findings
    transform = frame or FrameTransform()
    pts = np.stack([_points(f, tracker.bodies, transform) for f in complete])
    gates = _gates_for(spec, limits, frame)
    findings.append(_rest_finding(gates, limits, pts, spec.tracked_points))
    findings.append(_gates_finding(gates, limits, complete, pts))
    return findings


def failed(findings: list[Any]) -> bool:
    """Whether a finding failed."""
    return any(getattr(f, "level", None) == "fail" for f in findings)
