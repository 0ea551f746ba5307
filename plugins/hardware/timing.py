"""Real time: a pacer that holds the control rate against the wall clock, and a timing record.

:class:`Pacer` keeps an absolute schedule ``t0 + k / rate`` (no drift from summing
sleeps). It sleeps until shortly before each deadline and spins the last ``spin_s``
(``time.sleep`` overshoots by up to a millisecond on a loaded machine). A step that
starts after its deadline is an overrun: the schedule restarts from now instead of
bursting to catch up, because two commands in quick succession are not what a
controller trained at 10 Hz expects.

:class:`TimingLog` holds one row per control step (the loop's actual period from one
step's end to the next, the command-to-command period, the controller's share, lateness,
tracker age, dropped frames, acknowledgement latency) and its summary, which the runner writes
to the case's MCAP (``/timing``) and ``results.json``; :class:`TimingLimits` says when
a case has too many overruns, off-period commands or dropped frames to count. Both
periods are judged: the loop's (an overrun: a tick after its deadline) and the commands'
(what the arm feels: a step that waited long for a late frame sends its command late and the
next one early, while the loop's ticks stay on time).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


class Pacer:
    """``start()`` once, then ``wait()`` before each step: it returns at ``t0 + k * period``."""

    def __init__(self, period_s: float, spin_s: float = 0.001, clock: Any = time.monotonic) -> None:
        if not period_s > 0:
            raise ValueError("period_s must be positive")
        self.period = float(period_s)
        self.spin = float(spin_s)
        self.clock = clock
        self.deadline = 0.0
        self.last = 0.0

    def start(self) -> float:
        """Anchor the schedule now; return the time."""
        self.last = self.clock()
        self.deadline = self.last + self.period
        return self.last

    def wait(self) -> tuple[float, float]:
        """Sleep until the next deadline; return (actual period since the last tick, lateness).

        Lateness > 0 means this tick came after its deadline (an overrun); the schedule
        then restarts from now.
        """
        now = self.clock()
        remaining = self.deadline - now
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while (now := self.clock()) < self.deadline:
            pass
        late = now - self.deadline
        period = now - self.last
        self.last = now
        # An overrun of more than a tenth of a period restarts the schedule; a small one is
        # absorbed by the next period so that the mean rate stays exact.
        self.deadline = (now if late > 0.1 * self.period else self.deadline) + self.period
        return period, late

    def nudge(self, shift_s: float, limit_s: float = 0.0005) -> float:
        """Move the next deadline by ``shift_s``, at most ``limit_s`` either way; return the
        shift applied. Small nudges step by step lock the schedule's phase to another clock
        (the tracker's frames) without changing its rate by more than ``limit_s`` a period."""
        applied = min(max(shift_s, -limit_s), limit_s)
        self.deadline += applied
        return applied


@dataclass(frozen=True)
class TimingLimits:
    """When a case's timing is too poor to score (each a fraction of its steps)."""

    overrun_tolerance_s: float = 0.005  # a loop period longer than 1/rate + this is an overrun
    max_overrun_fraction: float = 0.02  # of the steps, for overruns and for off-period commands alike
    # A command period further than this from 1/rate, either way, is off period. Looser than
    # the loop's: a command carries the controller's and the frame's jitter, a few ms under
    # load, which the arm's pneumatics (a lag of a period and more) do not feel.
    command_tolerance_s: float = 0.02
    max_dropped_fraction: float = 0.05


@dataclass
class TimingRow:
    """One control step as it happened (times in seconds)."""

    step: int
    period_s: float  # since the previous step's end (the first: since its own command): the loop's period
    command_period_s: float | None  # since the previous command (None for the first step)
    compute_s: float | None  # from the previous step's end to this command: controller and harness work
    late_s: float  # this step's end after its deadline (<= 0: on time)
    tracker_age_s: float  # how old the pose was when it was read (since it arrived)
    tracker_latency_s: float | None  # since capture (the rig's stamp) or since the mocap bridge got it
    dropped: bool  # no fresh pose this step: the last one was held
    ack_s: float  # the box's acknowledgement latency
    digits: list[int] = field(default_factory=list)
    applied: list[float] = field(default_factory=list)  # the digits in device units: what the arm got
    readback_s: float | None = None  # the pressure read's latency, right after the acknowledgement
    pressure_digits: list[int] | None = None  # the pressures read back then, in box digits
    pressure: list[float] | None = None  # the same in device units (digits / digits_per_unit)

    def message(self) -> dict[str, Any]:
        """The ``/timing`` MCAP message (fields that do not apply are left out)."""
        return {k: v for k, v in asdict(self).items() if v is not None}


TIMING_SCHEMA = {
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "period_s": {"type": "number", "description": "since the previous step's end: the loop's period, s"},
        "command_period_s": {"type": "number", "description": "since the previous command, s"},
        "compute_s": {"type": "number", "description": "previous step's end to this command, s"},
        "late_s": {"type": "number", "description": "lateness of this step's end against the schedule, s"},
        "tracker_age_s": {"type": "number", "description": "age of the pose read, since it arrived, s"},
        "tracker_latency_s": {"type": "number", "description": "age since capture, when known, s"},
        "dropped": {"type": "boolean", "description": "no fresh pose: the last one was held"},
        "ack_s": {"type": "number", "description": "box acknowledgement latency, s"},
        "digits": {"type": "array", "items": {"type": "integer"}, "description": "box digits sent"},
        "applied": {
            "type": "array",
            "items": {"type": "number"},
            "description": "the digits sent, in device units: the actuation after the slew limit and whole digits",
        },
        "readback_s": {
            "type": "number",
            "description": "latency of the pressure read right after the acknowledgement (pressure_readback), s",
        },
        "pressure_digits": {
            "type": "array",
            "items": {"type": "integer"},
            "description": "the chambers' pressures the box read back right after the command, box digits 0-255",
        },
        "pressure": {
            "type": "array",
            "items": {"type": "number"},
            "description": "pressure_digits in device units (digits / digits_per_unit), beside applied",
        },
    },
}


class TimingLog:
    """The rows of one episode (``reset`` starts a new one) and their summary."""

    def __init__(self, period_s: float, limits: TimingLimits | None = None) -> None:
        self.period = float(period_s)
        self.limits = limits or TimingLimits()
        self.rows: list[TimingRow] = []

    def reset(self) -> None:
        self.rows = []

    def add(self, row: TimingRow) -> None:
        self.rows.append(row)

    @property
    def last(self) -> TimingRow | None:
        return self.rows[-1] if self.rows else None

    def overrun(self, row: TimingRow) -> bool:
        """Whether a step's period exceeded the rate's by more than the tolerance."""
        return row.period_s > self.period + self.limits.overrun_tolerance_s

    def off_period(self, row: TimingRow) -> bool:
        """Whether a step's command came further than the tolerance from one period after the last."""
        cp = row.command_period_s
        return cp is not None and abs(cp - self.period) > self.limits.command_tolerance_s

    def summary(self) -> dict[str, Any]:
        """Period percentiles (ms), overruns, drops and tracker ages of the episode."""
        n = len(self.rows)
        if n == 0:
            return {"steps": 0}

        def ms(values: list[float]) -> np.ndarray:
            return np.asarray(values, dtype=np.float64) * 1000.0

        periods = ms([r.period_s for r in self.rows])
        commands = ms([r.command_period_s for r in self.rows if r.command_period_s is not None] or [self.period])
        compute = ms([r.compute_s for r in self.rows if r.compute_s is not None] or [0.0])
        ages, acks = ms([r.tracker_age_s for r in self.rows]), ms([r.ack_s for r in self.rows])
        lat = [r.tracker_latency_s for r in self.rows if r.tracker_latency_s is not None]
        out: dict[str, Any] = {
            "steps": n,
            "period_target_ms": self.period * 1000.0,
            "period_mean_ms": float(periods.mean()),
            "period_p50_ms": float(np.percentile(periods, 50)),
            "period_p99_ms": float(np.percentile(periods, 99)),
            "period_max_ms": float(periods.max()),
            "command_period_p1_ms": float(np.percentile(commands, 1)),
            "command_period_p99_ms": float(np.percentile(commands, 99)),
            "compute_p99_ms": float(np.percentile(compute, 99)),
            "overruns": sum(self.overrun(r) for r in self.rows),
            "commands_off_period": sum(self.off_period(r) for r in self.rows),
            "dropped": sum(r.dropped for r in self.rows),
            "tracker_age_p99_ms": float(np.percentile(ages, 99)),
            "tracker_age_max_ms": float(ages.max()),
            "ack_p99_ms": float(np.percentile(acks, 99)),
        }
        if lat:
            out["tracker_latency_p99_ms"] = float(np.percentile(ms(lat), 99))
        return out

    def failure(self) -> str | None:
        """Why this episode's timing fails the case, or None."""
        n = len(self.rows)
        if n == 0:
            return None
        s = self.summary()
        lim = self.limits
        if s["overruns"] > math.floor(lim.max_overrun_fraction * n):
            return (
                f"{s['overruns']} of {n} steps overran the {self.period * 1000:.0f} ms period by more than "
                f"{lim.overrun_tolerance_s * 1000:.0f} ms (at most {lim.max_overrun_fraction:.0%} allowed; "
                f"p99 period {s['period_p99_ms']:.1f} ms)"
            )
        if s["commands_off_period"] > math.floor(lim.max_overrun_fraction * n):
            return (
                f"{s['commands_off_period']} of {n} commands came more than {lim.command_tolerance_s * 1000:.0f} ms "
                f"off the {self.period * 1000:.0f} ms period (at most {lim.max_overrun_fraction:.0%} allowed; "
                f"command period p1 {s['command_period_p1_ms']:.1f} ms, p99 {s['command_period_p99_ms']:.1f} ms)"
            )
        if s["dropped"] > math.floor(lim.max_dropped_fraction * n):
            return (
                f"{s['dropped']} of {n} steps had no fresh tracker pose (at most {lim.max_dropped_fraction:.0%} "
                "allowed): the held poses make the case's errors meaningless"
            )
        return None
