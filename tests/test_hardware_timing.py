"""The pacer's schedule and the timing record's verdicts, on a fake clock (no wall time asserted)."""

from __future__ import annotations

import pytest

from harness_plugins.hardware import Pacer, TimingLimits, TimingLog
from harness_plugins.hardware.timing import TimingRow


class FakeClock:
    """A clock that the test moves; ``time.sleep`` is not used below ``spin``."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 1e-5  # reading the clock takes a little time, so spinning ends
        return self.now


def test_nudges_lock_the_pacers_phase_to_another_clock_a_little_each_period():
    """The hardware robot nudges the schedule so that the tracker's frame arrives just after
    each period's end: bounded steps, the rate unchanged once locked."""
    clock = FakeClock()
    pacer = Pacer(0.1, spin_s=1.0, clock=clock)
    pacer.start()
    frames = 0.1 + 0.0071  # a 100 Hz tracker whose frames arrive 7.1 ms after each deadline
    waits, periods = [], []
    for _ in range(40):
        period, _ = pacer.wait()
        tick = clock.now
        arrival = tick + ((frames - tick) % 0.01)  # the next frame of the 10 ms grid
        waits.append(arrival - tick)
        periods.append(period)
        assert abs(pacer.nudge(waits[-1] - 0.002)) <= 0.0005 + 1e-12
    assert waits[0] == pytest.approx(0.0071, abs=2e-4)
    assert waits[-1] == pytest.approx(0.002, abs=6e-4)  # locked: 2 ms after the period's end
    assert all(abs(p - 0.1) <= 0.0006 for p in periods[1:])  # at most 0.5 ms a period, plus the spin


def test_the_pacer_keeps_an_absolute_schedule_and_restarts_after_an_overrun():
    clock = FakeClock()
    pacer = Pacer(0.1, spin_s=1.0, clock=clock)  # spin_s > period: never sleeps, only spins
    pacer.start()
    ends = []
    for work in (0.02, 0.05, 0.099, 0.0):
        clock.now += work  # the step's work before it waits
        period, late = pacer.wait()
        ends.append(clock.now)
        assert period == pytest.approx(0.1, abs=1e-4) and late < 1e-4
    assert ends[-1] == pytest.approx(0.4, abs=1e-3)  # no drift from the work done each step
    clock.now += 0.25  # a step that took two and a half periods
    period, late = pacer.wait()
    assert late == pytest.approx(0.15, abs=1e-3) and period == pytest.approx(0.25, abs=1e-3)
    restart = clock.now
    period, late = pacer.wait()  # the schedule restarted from the late tick: no burst
    assert clock.now - restart == pytest.approx(0.1, abs=1e-3) and late < 1e-4
    clock.now += 0.105  # a small overrun is absorbed by the next period
    pacer.wait()
    t = clock.now
    pacer.wait()
    assert clock.now - t == pytest.approx(0.095, abs=1e-3)


def _row(step: int, period: float, dropped: bool = False) -> TimingRow:
    return TimingRow(step, period, None if step == 0 else period, 0.001, 0.0, 0.002, None, dropped, 0.005, [0])


def test_the_timing_log_counts_overruns_and_drops_and_says_why_a_case_fails():
    log = TimingLog(0.1, TimingLimits(overrun_tolerance_s=0.005, max_overrun_fraction=0.02, max_dropped_fraction=0.05))
    for i in range(100):
        log.add(_row(i, 0.1 + (0.006 if i in (10, 20) else 0.0), dropped=i in (30, 31, 32, 33, 34)))
    s = log.summary()
    assert s["steps"] == 100 and s["overruns"] == 2 and s["dropped"] == 5
    assert s["period_max_ms"] == pytest.approx(106.0) and s["period_p50_ms"] == pytest.approx(100.0)
    assert log.failure() is None  # 2 % overruns and 5 % drops are still allowed
    log.add(_row(100, 0.2))
    assert "3 of 101 steps overran the 100 ms period" in log.failure()
    log.reset()
    for i in range(20):
        log.add(_row(i, 0.1, dropped=i < 2))
    assert "2 of 20 steps had no fresh tracker pose" in log.failure()
    message = log.rows[0].message()
    assert "command_period_s" not in message and "tracker_latency_s" not in message  # absent, not null


def test_commands_are_judged_on_their_own_period_both_ways_with_their_own_tolerance():
    log = TimingLog(0.1, TimingLimits(max_overrun_fraction=0.02, command_tolerance_s=0.02))
    for i in range(100):
        row = _row(i, 0.1)
        if i in (40, 41):  # a late command and the early one after it; the loop's ticks on time
            row.command_period_s = 0.125 if i == 40 else 0.075
        if i == 50:
            row.command_period_s = 0.119  # within 20 ms: not off period
        log.add(row)
    s = log.summary()
    assert s["overruns"] == 0 and s["commands_off_period"] == 2
    assert log.failure() is None  # 2 of 100 is 2 %: allowed
    late = _row(100, 0.1)
    late.command_period_s = 0.152
    log.add(late)
    assert log.failure().startswith("3 of 101 commands came more than 20 ms off the 100 ms period")
