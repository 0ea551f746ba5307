"""A real arm: a pressure box and a tracker behind the ``harness.Robot`` interface, in real time.

:class:`HardwareRobot` is what the first-party ``i-support-hw`` / ``am-i-support-hw``
build, and what a lab with another box-and-mocap arm can build too. One step::

    digits = quantise(actuation * digits_per_unit)  # after an optional slew-rate limit
    box.set_all(digits)                           # checked, acknowledged (or BoxStalled)
    box.read_pressures()                          # with Safety.pressure_readback: beside the command
    pacer.wait()                                  # until the period's end, wall clock
    pose = the next tracker frame                 # fresh? else hold the last one and count
    pacer.nudge(...)                              # keep that frame just after the period's end

so ``step`` returns once per period, with the pose at the period's end, as a twin's does.
The box takes whole digits; by default the rounding error of each chamber is carried into
its next command (first-order error diffusion), so that the digits applied average to the
actuation asked for over a few periods, which the regulators' lag smooths; plain rounding
(``quantise="round"``) instead holds a bias of up to half a digit for as long as the
command stays.
Each step's timing goes into ``timing`` (a :class:`~harness_plugins.hardware.timing.TimingLog`),
which the runner writes to the case's ``/timing`` channel and ``results.json`` and
judges at the end of the case (too many overruns or dropped frames fail it).

Arming, as a lifecycle (``HardwareRobot.state``, an :class:`ArmState`)::

    open      built: the box answered its hello and was vented (disarmed)
    inactive  reset: vented and disarmed, the arm coming to rest; only the tracker is read
    armed     from the episode's first command (a hello right before it): the box's
              watchdog guards the commands, and a trip fails the case
    vented    the episode ended (the runner vents at the end of each case) or failed
    closed    ``close()``: vented, the port released

so the box is never armed while nothing commands it (the wait for the first pose, a
controller planning its trajectory, the work between two cases), and a watchdog report
read while vented is no error. It is vented when the robot is closed (normal exit,
exception, a failed case), when a step or a plausibility gate fails (stalled box, lost
tracker, a pose the arm cannot be in: ``harness_plugins.hardware.gates``), and at once on SIGTERM,
which is turned into an interruption (``Terminated``, a ``KeyboardInterrupt``) while the
robot is open so that the run's cleanup and the finished cases' files happen as on Ctrl-C.
The stop key (space or Esc on the terminal, while an episode runs:
``harness_plugins.hardware.operator``) and the box's emergency-stop input end the run the same
way, vented. While armed, the loop runs under ``SCHED_FIFO`` where permitted
(``Safety.realtime``). The firmware's watchdog covers what no code can: a killed process,
a pulled cable.
"""

from __future__ import annotations

import gc
import signal
import sys
import threading
import time
import weakref
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import Terminated, UserError
from harness.interfaces import Robot
from harness.spec import RobotSpec, Scenario
from harness_plugins.hardware.driver import (
    BoxDriver,
    BoxFault,
    EmergencyStop,
    HardwareError,
    UnsafeCommand,
    WatchdogTripped,
)
from harness_plugins.hardware.frames import FrameTransform
from harness_plugins.hardware.gates import MIN_DT_S, GateLimits, PoseGates
from harness_plugins.hardware.operator import RealTimePriority, StopKey
from harness_plugins.hardware.timing import TIMING_SCHEMA, Pacer, TimingLimits, TimingLog, TimingRow
from harness_plugins.hardware.tracker import Frame, Tracker

GATES_SCHEMA = {
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "frames_checked": {"type": "integer", "description": "tracker frames the gates passed since the last step"},
        "max_speed_mm_s": {"type": "number", "description": "fastest tracked point between two of them, mm/s"},
        "speed_limit_mm_s": {"type": "number", "description": "the speed gate's limit (max_speed_mm_s), mm/s"},
    },
}


class TrackerLost(HardwareError):
    """The tracker gave no fresh pose for too long (the case fails: never act on a stale pose)."""


class PoseImplausible(HardwareError):
    """A measured pose the arm cannot be in (a moved frame, a marker glitch, swapped markers):
    the arm is vented and the case fails with the gate's reason."""


class ArmState(StrEnum):
    """Where a hardware robot is in its arming lifecycle (see the module docstring)."""

    OPEN = "open"
    INACTIVE = "inactive"
    ARMED = "armed"
    VENTED = "vented"
    CLOSED = "closed"


@dataclass(frozen=True)
class Safety:
    """What the robot refuses or limits on top of the spec's bounds."""

    max_slew: float | None = None  # device units per step and actuator; None: no limit
    max_stale_steps: int = 3  # consecutive steps without a fresh pose before the case fails
    max_pose_age_s: float = 0.05  # a pose older than this (since it arrived) is not fresh
    reset_settle_s: float = 3.0  # vented wait in reset, for the arm to come to rest
    first_pose_timeout_s: float = 2.0
    # Read the first frame that arrives after each period's end (waiting at most one
    # max_pose_age) rather than the newest one before it: the pose is then sampled at the
    # period's end, not up to a frame period earlier, which at 100 Hz is 10 % of a step.
    # The schedule's phase is then locked so that this frame arrives ``frame_margin_s``
    # after the period's end: with frames arriving right at it, a little jitter would flip
    # between this frame and the next one, a whole frame period later.
    sync_to_frame: bool = True
    frame_margin_s: float = 0.002
    # "diffuse": carry each chamber's rounding error into its next command (the digits then
    # average to what was asked); "round": round each command on its own.
    quantise: str = "diffuse"
    gates: GateLimits = field(default_factory=GateLimits)
    # The control loop under SCHED_FIFO while armed: "auto" when permitted, "fifo" required, "off".
    realtime: str = "auto"
    # Space or Esc on the terminal vents at once and interrupts the run (while an episode runs).
    stop_key: bool = True
    # Read the chambers' pressures back after each acknowledged command (the box must have a
    # readback fitted: one without is refused when the robot is built) and record them in /timing.
    pressure_readback: bool = False


def whole_digits(
    wanted: np.ndarray, residual: np.ndarray, low: np.ndarray, high: np.ndarray, *, diffuse: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Box digits for ``wanted`` (fractional digits inside ``[low, high]``) and the residual
    to carry into the next command. ``diffuse``: ``residual`` is added first and the new
    one returned (first-order error diffusion); otherwise each command is rounded on its
    own and the residual stays 0. The digits are whole and inside the bounds (a bound that
    is not a whole digit rounds inwards)."""
    if diffuse:
        wanted = wanted + residual
    digits = np.clip(np.rint(wanted), np.ceil(low - 1e-9), np.floor(high + 1e-9))
    # At most half a digit carried: where a bound clipped a command, its excess is dropped.
    carried = np.clip(wanted - digits, -0.5, 0.5) if diffuse else np.zeros_like(digits)
    return digits, carried


class HardwareRobot(Robot):
    """A box-and-tracker arm (see the module docstring).

    Args:
        spec: the arm's spec (``hardware=True``); bounds in device units.
        box: the pressure box driver (its ``limit`` already at the spec's top in digits).
        tracker: the motion-capture source; ``bodies[i]`` is ``spec.tracked_points[i]``.
        digits_per_unit: box digits per device unit, per actuator or one for all.
        frame: tracker frame -> base frame (``harness calibrate frame`` writes it); its
            ``rest_base`` (and ``rest_base_points``) are the rest pose the reset checks.
        limits: when a case's timing fails it.
        safety: slew limit, staleness, reset and plausibility-gate settings.
    """

    def __init__(
        self,
        spec: RobotSpec,
        box: BoxDriver,
        tracker: Tracker,
        *,
        digits_per_unit: float | Sequence[float],
        frame: FrameTransform | None = None,
        limits: TimingLimits | None = None,
        safety: Safety | None = None,
    ) -> None:
        if not spec.hardware:
            raise ValueError("a HardwareRobot needs a spec with hardware=True")
        if len(tracker.bodies) != spec.n_points:
            raise ValueError("one tracker body per tracked point")
        safety = safety or Safety()
        if safety.quantise not in ("diffuse", "round"):
            raise ValueError(f"quantise is 'diffuse' or 'round', not {safety.quantise!r}")
        self.spec = spec
        self.box = box
        self.tracker = tracker
        self.frame = frame or FrameTransform()
        self.safety = safety
        self.gates = _gates_for(spec, safety.gates, frame)
        k = spec.n_actuators
        self.digits_per_unit = np.broadcast_to(np.asarray(digits_per_unit, dtype=np.float64), (k,)).copy()
        self.timing = TimingLog(spec.dt, limits)
        self.pacer = Pacer(spec.dt)
        self._low = np.asarray(spec.actuation_low, dtype=np.float64)
        self._high = np.asarray(spec.actuation_high, dtype=np.float64)
        self._prev_units = np.zeros(k)
        self._residual = np.zeros(k)  # digits asked for but not yet applied (error diffusion)
        self._last_obs: np.ndarray | None = None
        self._last_seq = 0
        self._checked: tuple[Frame, np.ndarray] | None = None  # the last frame the gates passed, base frame
        self._stale = 0
        self._t_send = self._t_end = 0.0
        self._step_i = 0
        self._closed = False
        self._old_sigterm: Any = None
        self.state = ArmState.OPEN
        self.tripped: tuple[float, str] | None = None  # when (monotonic) and why a gate last vented the arm
        self._serial_log: Any = None
        self._gate_state: dict[str, float] = {"frames": 0, "max_speed_mm_s": 0.0}  # the last step's
        self._stop_requested = False
        self.priority = RealTimePriority(safety.realtime)
        self.stop_key = StopKey(_weak(self._stop_pressed), enabled=safety.stop_key)
        box.hello(k)  # is it a box of this protocol, with enough channels? (one line if not)
        self._vent_quietly()  # disarmed until the first command (see _arm): no watchdog trip while idle
        self._check_cap()
        self._check_readback()
        self._install_sigterm()

    def _check_cap(self) -> None:
        """Refuse, now rather than at the first large command mid-case, a box whose firmware caps
        the chambers below the spec's upper bounds (the firmware's ``CAP``)."""
        info = self.box.info
        if info is None:
            return
        top = np.floor(self._high * self.digits_per_unit + 1e-6)
        over = np.flatnonzero(top > info.cap)
        if over.size:
            i = int(over[0])
            fits = info.cap / self.digits_per_unit[i]
            raise UserError(
                f"{self.spec.name}: the box's firmware caps every chamber at digit {info.cap} ({fits:g} device "
                f"units), below actuation_high {self._high[i]:g} ({top[i]:.0f} digits): lower actuation_high to "
                f"{np.floor(fits * 1000) / 1000:g} or flash the firmware with CAP {top[i]:.0f}"
            )

    def _check_readback(self) -> None:
        """With ``pressure_readback`` on, ask the box once now: one without a readback (its
        firmware has no READBACK_PINS, or predates the read) is refused in one line."""
        if not self.safety.pressure_readback:
            return
        try:
            reading = self.box.read_pressures()
        except HardwareError as exc:
            raise UserError(f"{self.spec.name}: the box did not answer a pressure read: {exc}") from None
        if reading is None:
            raise UserError(
                f"{self.spec.name}: pressure_readback is on but the box on {self.box.port_name} has no pressure "
                "readback (set READBACK_PINS in firmware/harness_box and flash it, or set pressure_readback=false)"
            )

    def _read_back(self) -> tuple[list[int] | None, float | None]:
        """The pressures read right after the command (the first ``n_actuators`` channels) and
        how long the read took; ``(None, None)`` when the robot does not read them."""
        if not self.safety.pressure_readback:
            return None, None
        t0 = time.monotonic()
        reading = self.box.read_pressures()
        return (None if reading is None else reading[: self.spec.n_actuators]), time.monotonic() - t0

    def open_serial_log(self, path: Path) -> None:
        """From now on, write every line sent to and received from the box, with its time
        (seconds since the epoch), to ``path`` (appended; line-buffered, so a crash keeps all
        but the line being written)."""
        self._close_serial_log()
        self._serial_log = open(path, "a", buffering=1, encoding="ascii", errors="backslashreplace")  # noqa: SIM115
        self._serial_log.write(f"# {self.spec.name}: the box on {self.box.port_name}; '>' sent, '<' received\n")
        self.box.wire_log = self._serial_log

    def log_to(self, folder: Path) -> None:
        """The runner's call with its run directory: the raw serial log goes to ``serial.log`` there."""
        self.open_serial_log(Path(folder) / "serial.log")

    def _close_serial_log(self) -> None:
        if self._serial_log is not None:
            self.box.wire_log = None
            try:
                self._serial_log.close()
            except OSError:
                pass
            self._serial_log = None

    # ------------------------------------------------------------------ signals
    def _install_sigterm(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signals reach only the main thread; a robot used elsewhere keeps the default

        def handler(signum: int, frame: Any) -> None:
            raise Terminated("SIGTERM")

        self._old_sigterm = signal.signal(signal.SIGTERM, handler)

    def _stop_pressed(self) -> None:
        """The stop key (in its thread): no further command, the run interrupted as by Ctrl-C,
        and the arm vented now (the box driver serialises this vent with the loop's command)."""
        self._stop_requested = True
        print("harness: stop key pressed: venting the arm", file=sys.stderr, flush=True)
        main = threading.main_thread().ident
        if main is not None:
            signal.pthread_kill(main, signal.SIGINT)  # the loop's thread, so that a sleep there ends too
        try:
            self.box.vent()
        except (HardwareError, OSError, ValueError):
            pass  # the loop's own vent on its way out (and the firmware's watchdog) remain

    # ------------------------------------------------------------------ conversions
    def to_digits(self, units: np.ndarray) -> list[int]:
        """Device units ``(k,)`` -> box digits, refusing anything outside the spec's bounds.

        With ``quantise="diffuse"`` the rounding error of the last command is added first
        (and the result kept inside the bounds), so this call has a state: the robot resets
        it with every episode.
        """
        if units.shape != (self.spec.n_actuators,) or not np.isfinite(units).all():
            raise UnsafeCommand(f"actuation {units!r} is not {self.spec.n_actuators} finite numbers")
        tol = 1e-9 * np.maximum(1.0, np.abs(self._high))
        if (units < self._low - tol).any() or (units > self._high + tol).any():
            raise UnsafeCommand(
                f"actuation {units.tolist()} is outside the bounds {self._low.tolist()}..{self._high.tolist()}"
            )
        digits, self._residual = whole_digits(
            np.clip(units, self._low, self._high) * self.digits_per_unit,
            self._residual,
            self._low * self.digits_per_unit,
            self._high * self.digits_per_unit,
            diffuse=self.safety.quantise == "diffuse",
        )
        return [int(d) for d in digits]

    def _observe(self, frame: Frame) -> np.ndarray:
        pts = np.stack([frame.bodies[b] for b in self.tracker.bodies])
        return self.frame.apply(pts)

    def _fresh(self, frame: Frame | None, now: float) -> bool:
        return (
            frame is not None
            and frame.seq > self._last_seq
            and now - frame.received <= self.safety.max_pose_age_s
            and all(b in frame.bodies for b in self.tracker.bodies)
        )

    # ------------------------------------------------------------------ plausibility
    def _gate(self) -> None:
        """Run every frame that arrived since the last one checked through the gates; a gate
        that trips vents the arm at once and raises ``PoseImplausible`` with its reason."""
        last = self._checked
        for frame in self.tracker.since(last[0].seq if last is not None else 0):
            if not all(b in frame.bodies for b in self.tracker.bodies):
                continue  # a body unseen: the staleness rules deal with it
            pts = self._observe(frame)
            why = self.gates.pose_reason(pts)
            if why is None and last is not None:
                dt = _stamp(frame) - _stamp(last[0])
                why = self.gates.move_reason(last[1], pts, dt)
                speed = float(np.linalg.norm(pts - last[1], axis=1).max()) / max(dt, MIN_DT_S)
                self._gate_state["max_speed_mm_s"] = max(self._gate_state["max_speed_mm_s"], speed * 1000.0)
            self._gate_state["frames"] += 1
            if why is not None:
                self._trip(why)
            last = self._checked = (frame, pts)

    def _trip(self, why: str) -> None:
        self.tripped = (time.monotonic(), why)
        self._vent_quietly()
        raise PoseImplausible(f"{why}; vented")

    def _await_rest(self, frame: Frame) -> Frame:
        """After the vented settle: wait (at most ``rest_wait_s``) until every checked point is
        within ``rest_tolerance_mm`` of the rest pose; the frame that is, or a trip."""
        t0 = time.monotonic()
        while True:
            self._gate()
            reason = self.gates.rest_reason(self._observe(frame), self.safety.reset_settle_s + time.monotonic() - t0)
            if reason is None:
                return frame
            if time.monotonic() - t0 >= self.safety.gates.rest_wait_s:
                self._trip(reason)
            nxt = self._first_fresh_frame(self.safety.first_pose_timeout_s, after=frame.seq)
            if nxt is None:
                self._vent_quietly()
                raise TrackerLost("the tracker lost the arm while it came to rest; vented")
            frame = nxt

    def _first_fresh_frame(self, timeout_s: float, after: int | None = None) -> Frame | None:
        """The first fresh frame with every body (newer than ``after``, default the last one
        used) within ``timeout_s``, or None: the newest frame when the reset asks may be an old
        one (a dropout), and is then waited past."""
        deadline = time.monotonic() + timeout_s
        after = self._last_seq if after is None else after
        while (remaining := deadline - time.monotonic()) > 0:
            frame = self.tracker.wait_for_frame(remaining, after_seq=after)
            if frame is None:
                return None
            if self._fresh(frame, time.monotonic()):
                return frame
            after = frame.seq
        return None

    @contextmanager
    def measuring_in_tracker_frame(self) -> Iterator[HardwareRobot]:
        """For a frame calibration: poses in the tracker's own frame, and only the gate that
        needs no base frame (the speed limit); the frame and every gate return afterwards."""
        saved = self.frame, self.gates
        self.frame, self.gates = FrameTransform(), self.gates.tracker_frame_only()
        self._checked = None
        try:
            yield self
        finally:
            self.frame, self.gates = saved
            self._checked = None

    # ------------------------------------------------------------------ Robot
    def _reset(self, seed: int, scenario: Scenario, batch_size: int) -> Any:
        import torch

        if self.state is ArmState.CLOSED:
            raise RuntimeError("reset() of a closed hardware robot")
        self.timing.reset()
        # A full garbage collection scans every object of the process (tens of ms with torch
        # loaded): do it now, vented, and freeze what survives, so that one during the case
        # scans only what the case allocates (measured: a 41 ms stall mid-case, without).
        gc.collect()
        gc.freeze()
        self.box.vent()  # a box that does not answer fails the reset, and so the case
        self.state = ArmState.INACTIVE
        if self.box.estopped:
            self._emergency_stop()  # pressed since the last episode: the run ends, not just this case
        self.stop_key.start()  # from now until the episode's vent: space or Esc vents at once
        if self.safety.reset_settle_s > 0:
            time.sleep(self.safety.reset_settle_s)  # vented: the arm comes to rest
        # The box stays disarmed until the first command (see _arm): what comes between, the
        # first pose and the controller's reset, may take longer than the box's watchdog.
        self._prev_units = np.zeros(self.spec.n_actuators)
        self._residual = np.zeros(self.spec.n_actuators)
        frame = self._first_fresh_frame(self.safety.first_pose_timeout_s)
        if frame is None:
            self._vent_quietly()
            raise TrackerLost(
                f"no fresh pose of {', '.join(self.tracker.bodies)} from the tracker within "
                f"{self.safety.first_pose_timeout_s:g} s of the reset"
            )
        assert frame is not None
        # The gates start over with this episode's first frame: the arm relaxed while vented, and
        # the frames before (the last case's, a glitch that failed it) were judged then.
        self._checked = None
        first_pts = self._observe(frame)
        if (why := self.gates.pose_reason(first_pts)) is not None:
            self._trip(why)
        self._checked = (frame, first_pts)
        frame = self._await_rest(frame) if self.gates.checks_rest else frame
        self._gate()
        self._last_seq = frame.seq
        self._last_obs = self._observe(frame)
        self._stale = 0
        self._step_i = 0
        return torch.as_tensor(self._last_obs[None], dtype=torch.float64)

    def _step(self, actuation: Any) -> Any:
        import torch

        if self.state in (ArmState.OPEN, ArmState.CLOSED) or self._last_obs is None:
            raise RuntimeError(f"step() of a hardware robot that is {self.state} (reset it first)")
        units = actuation.detach().cpu().numpy().astype(np.float64)[0]
        if self.safety.max_slew is not None:
            units = self._prev_units + np.clip(units - self._prev_units, -self.safety.max_slew, self.safety.max_slew)
        digits = self.to_digits(units)
        if self._stop_requested:  # the stop key: not one command more
            self._vent_quietly()
            raise KeyboardInterrupt
        if self.box.estopped:
            self._emergency_stop()
        first = self.state is not ArmState.ARMED  # the episode's first command, or the first after a vent
        if first:
            self._arm()
        t_send = time.monotonic()
        if first:
            self.pacer.start()  # the schedule starts with the first command, not at the reset
        try:
            ack = self.box.set_all(digits)
            pressures, readback_s = self._read_back()
        except EmergencyStop:
            self._emergency_stop()
        except WatchdogTripped as exc:
            self._vent_quietly()
            gap = f"{(t_send - self._t_send) * 1000:.0f} ms after the previous command" if not first else "at arming"
            wd = self.box.info.watchdog_ms if self.box.info is not None else "?"
            raise WatchdogTripped(f"{exc}: {gap}, the box's watchdog is {wd} ms; vented") from None
        except HardwareError:
            self._vent_quietly()
            raise
        self._prev_units = units
        command_period = None if first else t_send - self._t_send
        compute = None if first else t_send - self._t_end
        self._t_send = t_send
        period, late = self.pacer.wait()
        frame = self.tracker.latest()
        if self.safety.sync_to_frame:
            synced = self.tracker.wait_for_frame(self.safety.max_pose_age_s, frame.seq if frame else 0)
            if synced is not None:  # lock the phase: the next such frame frame_margin_s after the tick
                self.pacer.nudge(synced.received - self.pacer.last - self.safety.frame_margin_s)
            frame = synced or frame
        now = self._t_end = time.monotonic()
        self._gate_state = {"frames": 0, "max_speed_mm_s": 0.0}  # this step's (for /gates)
        self._gate()  # every frame since the last step, before the controller sees any of them
        fresh = self._fresh(frame, now)
        if fresh:
            assert frame is not None
            self._last_seq = frame.seq
            self._last_obs = self._observe(frame)
            self._stale = 0
        else:
            self._stale += 1  # hold the last pose, and say so in the timing row
        age = now - frame.received if frame is not None else float("inf")
        latency = now - frame.captured if frame is not None and frame.captured is not None else None
        self.timing.add(
            TimingRow(
                self._step_i,
                period,
                command_period,
                compute,
                late,
                min(age, 1e6),
                latency,
                not fresh,
                ack,
                digits,
                [float(d) for d in np.asarray(digits) / self.digits_per_unit],
                readback_s=readback_s,
                pressure_digits=pressures,
                pressure=None if pressures is None else [float(v) for v in np.divide(pressures, self.digits_per_unit)],
            )
        )
        self._step_i += 1
        if self._stale > self.safety.max_stale_steps:
            self._vent_quietly()
            raise TrackerLost(
                f"no fresh pose for {self._stale} steps (the last is {age * 1000:.0f} ms old): "
                "the tracker lost the arm; vented"
            )
        assert self._last_obs is not None
        return torch.as_tensor(self._last_obs[None], dtype=torch.float64)

    # ------------------------------------------------------------------ safety
    def _arm(self) -> None:
        """Arm the box (a hello: chambers at 0, its watchdog running from now) right before an
        episode's first command, so that its watchdog guards the commands, not the wait for them."""
        try:
            self.box.hello(self.spec.n_actuators)
        except EmergencyStop:
            self._emergency_stop()
        except (HardwareError, UserError) as exc:
            self._vent_quietly()
            raise BoxFault(f"the box did not arm for the first command: {exc}") from None
        self.state = ArmState.ARMED
        self.priority.enter()  # the loop under SCHED_FIFO while armed, when permitted

    def _emergency_stop(self) -> None:
        """The box's emergency-stop input was active: vented, and the run interrupted as by
        Ctrl-C (its finished cases kept), rather than one case after another failing. The box
        re-arms only for a robot built anew, once the stop is released."""
        self._vent_quietly()
        print(
            "harness: the box's emergency stop was pressed: the arm is vented and the run stops",
            file=sys.stderr,
            flush=True,
        )
        raise KeyboardInterrupt

    def _vent_quietly(self) -> None:
        if self.state not in (ArmState.OPEN, ArmState.CLOSED):
            self.state = ArmState.VENTED
        try:
            self.box.vent()
        except (HardwareError, OSError, ValueError):
            pass  # the firmware watchdog vents a box we cannot reach
        finally:
            self.priority.leave()

    def vent(self) -> None:
        """Vent and disarm at once (best effort): the runner calls it when a case ends, ok or
        failed, so that the arm never holds a case's last command while nothing commands it.
        The stop key listens again from the next reset."""
        self._vent_quietly()
        self.stop_key.stop()

    def timing_summary(self) -> dict[str, Any]:
        """This episode's timing (see ``TimingLog.summary``)."""
        return self.timing.summary()

    def timing_failure(self) -> str | None:
        """Why this episode's timing fails the case, or None."""
        return self.timing.failure()

    # The real_time capability (harness.RealTime): what the runner asks of a real arm.

    def log_channels(self) -> dict[str, tuple[str, dict[str, Any]]]:
        """Each step's period, tracker age and overruns go to ``/timing``; what the pose gates
        checked since the previous step to ``/gates``."""
        return {"/timing": ("harness.Timing", TIMING_SCHEMA), "/gates": ("harness.Gates", GATES_SCHEMA)}

    def step_log(self) -> dict[str, dict[str, Any]]:
        """The last step's timing row and what the gates checked in it (the frames since the step before)."""
        last = self.timing.last
        if last is None:
            return {}
        limit = self.gates.limits.max_speed_m_s
        gates = {
            "step": last.step,
            "frames_checked": int(self._gate_state["frames"]),
            "max_speed_mm_s": self._gate_state["max_speed_mm_s"],
            **({"speed_limit_mm_s": limit * 1000.0} if limit is not None else {}),
        }
        return {"/timing": last.message(), "/gates": gates}

    def end_case(self, failed: bool) -> str | None:
        """Vent (a real arm never holds a case's last command while nothing commands it);
        when the case has not failed already, why its timing fails it, or None."""
        self.vent()
        return None if failed else self.timing_failure()

    def case_summary(self) -> dict[str, Any]:
        """The case's timing, for ``results.json``."""
        return self.timing_summary()

    def exclusive(self) -> bool:
        """One process at a time holds the serial port."""
        return True

    def close(self) -> None:
        """Vent, release the port and stop the tracker; safe to call twice, also mid-interrupt."""
        if self._closed:
            return
        self._closed = True
        self.state = ArmState.CLOSED
        main = threading.current_thread() is threading.main_thread()
        # A second Ctrl-C or a SIGTERM must not cut the vent short.
        old = (
            (signal.signal(signal.SIGINT, signal.SIG_IGN), signal.signal(signal.SIGTERM, signal.SIG_IGN))
            if main
            else None
        )
        try:
            self.stop_key.stop()
            self.box.close()
            self.priority.leave()
            self.tracker.close()
            self._close_serial_log()
        finally:
            if old is not None:
                signal.signal(signal.SIGINT, old[0])
                signal.signal(signal.SIGTERM, self._old_sigterm if self._old_sigterm is not None else old[1])
                self._old_sigterm = None


def _weak(method: Any) -> Any:
    """``method`` called through a weak reference: a robot that its user drops unclosed is
    freed (and its port released) at once, not kept alive by its own stop key."""
    ref = weakref.WeakMethod(method)

    def call() -> None:
        bound = ref()
        if bound is not None:
            bound()

    return call


def _stamp(frame: Frame) -> float:
    """When a frame was captured, or else when it arrived (monotonic seconds)."""
    return frame.captured if frame.captured is not None else frame.received


def _gates_for(spec: RobotSpec, limits: GateLimits, frame: FrameTransform | None) -> PoseGates:
    """The gates of an arm whose base frame is ``frame`` (None: the tracker's): the rest pose
    the frame file recorded, else the spec's rest position."""
    meta = frame.meta if frame is not None else {}
    rest = np.full((spec.n_points, 3), np.nan)
    points = meta.get("rest_base_points")
    if points is not None and np.shape(points) == (spec.n_points, 3):
        rest[:] = np.asarray(points, dtype=np.float64)
        return PoseGates(spec, limits, rest, "the frame file's rest pose")
    if meta.get("rest_base") is not None and np.shape(meta["rest_base"]) == (3,):
        rest[0] = np.asarray(meta["rest_base"], dtype=np.float64)
        return PoseGates(spec, limits, rest, "the frame file's rest pose")
    return PoseGates(spec, limits)
