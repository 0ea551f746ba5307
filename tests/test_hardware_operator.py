"""The operator's side of a real arm: the stop key on a terminal, and the loop's real-time priority."""

from __future__ import annotations

import os
import subprocess
import sys
import termios
import threading
import time

import pytest
from conftest import cli_env, sigint_default
from test_hardware_cli import robot_args, suite_file, wait_for_second_case

from harness import UserError
from harness_plugins.hardware.operator import RealTimePriority, StopKey
from harness_plugins.hardware.rig import Rig, RigOptions


def test_space_or_esc_on_the_terminal_calls_the_stop_and_the_terminal_comes_back_as_it_was():
    master, slave = os.openpty()
    stream = os.fdopen(slave, "rb", buffering=0)
    before = termios.tcgetattr(slave)
    pressed = threading.Event()
    key = StopKey(pressed.set, stream=stream)
    try:
        assert key.enabled
        key.start()
        cbreak = termios.tcgetattr(slave)
        assert not cbreak[3] & termios.ECHO and not cbreak[3] & termios.ICANON and cbreak[3] & termios.ISIG
        os.write(master, b"q")  # not a stop key
        time.sleep(0.15)
        assert not pressed.is_set()
        for k in (b" ", b"\x1b"):
            pressed.clear()
            t0 = time.monotonic()
            os.write(master, k)
            assert pressed.wait(1.0) and time.monotonic() - t0 < 0.2
        key.stop()
        assert termios.tcgetattr(slave) == before
        os.write(master, b" ")
        time.sleep(0.15)
        assert not key.listening  # stopped: the key is nobody's business any more
    finally:
        key.stop()
        stream.close()
        os.close(master)


def test_no_terminal_no_stop_key(tmp_path):
    with open(tmp_path / "stdin", "wb+") as f:
        key = StopKey(lambda: None, stream=f)
        key.start()
        assert not key.enabled and not key.listening


def test_realtime_modes(monkeypatch):
    said: list[str] = []
    with pytest.raises(ValueError, match="realtime is 'auto', 'fifo' or 'off'"):
        RealTimePriority("sometimes")
    assert not RealTimePriority("off").permitted

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    monkeypatch.setattr("harness_plugins.hardware.operator._warned", [])
    with pytest.raises(UserError, match="realtime=fifo: this process may not use SCHED_FIFO"):
        RealTimePriority("fifo")
    auto = RealTimePriority("auto", warn=said.append)
    RealTimePriority("auto", warn=said.append)
    assert not auto.permitted and len(said) == 1 and "runs at normal priority" in said[0]  # said once
    auto.enter()
    auto.leave()  # nothing to do, nothing raised


@pytest.mark.slow
def test_the_stop_key_vents_the_arm_at_once_and_stops_the_run_keeping_finished_cases(tmp_path):
    with Rig(RigOptions(watchdog_s=0.5)) as rig:
        master, slave = os.openpty()
        cmd = [sys.executable, "-m", "harness.cli", "run", "suite", str(suite_file(tmp_path))]
        cmd += ["--controller", "test-inverse", "--robot", "i-support-hw", *robot_args(rig)]
        cmd += ["--out", str(tmp_path / "run"), "--no-plots", "--quiet"]
        proc = subprocess.Popen(
            cmd,
            env=cli_env(),
            stdin=slave,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=sigint_default,
        )
        os.close(slave)
        try:
            wait_for_second_case(rig, tmp_path)
            n_events = len(rig.box.events())
            os.write(master, b" ")
            t_key = time.monotonic()
            out, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
            os.close(master)
        assert proc.returncode == 130, err
        assert "stop key pressed: venting the arm" in err and "interrupted; every finished case" in err
        vent = next(e for e in rig.box.events()[n_events:] if e.kind == "vent")
        print(f"\nstop key: vented {(vent.t - t_key) * 1000:.1f} ms after the key")
        assert vent.t - t_key < 0.2 and vent.digits == (0, 0, 0) and rig.box.logic.outputs == [0, 0, 0]
        assert not [e for e in rig.box.events("set") if e.t > vent.t]  # not one command after it
        assert len((tmp_path / "run" / "results.csv").read_text().splitlines()) == 2  # the first case kept


def test_a_background_job_has_no_stop_key(monkeypatch):
    master, slave = os.openpty()
    stream = os.fdopen(slave, "rb", buffering=0)
    before = termios.tcgetattr(slave)
    monkeypatch.setattr(os, "tcgetpgrp", lambda fd: os.getpgrp() + 1)  # another group holds the terminal
    key = StopKey(lambda: None, stream=stream)
    try:
        key.start()
        assert not key.listening and termios.tcgetattr(slave) == before  # the terminal untouched: no SIGTTOU
    finally:
        key.stop()
        stream.close()
        os.close(master)
