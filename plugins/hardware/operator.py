"""What a real arm's control loop asks of the host around it: a real-time scheduling class
for the loop while the arm is armed, and a stop key on the operator's terminal.

:class:`RealTimePriority` runs the calling thread (the control loop's) under ``SCHED_FIFO``
from the first command of an episode to its vent, and at normal priority otherwise, so that
a training or a figure between cases is not run at real-time priority. Linux only; the
process needs the right to it (root, ``CAP_SYS_NICE``, or an ``rtprio`` limit: the one-time
setup is in docs/hardware.md, "Real time"). ``mode``: ``"auto"`` uses it when permitted and
says once, in one line, when it is not; ``"fifo"`` refuses to start without it; ``"off"``.

:class:`StopKey` reads the controlling terminal while an episode runs (from its reset to its
vent): space or Esc calls ``on_press`` in the key's thread (the robot vents the arm there
and interrupts the run, as Ctrl-C does). The terminal is in cbreak mode meanwhile (keys are
read one by one and not echoed; Ctrl-C still interrupts) and restored afterwards; without a
terminal on stdin (a script, a CI job), and in a job in the background of its terminal,
there is no stop key.
"""

from __future__ import annotations

import os
import select
import sys
import threading
from collections.abc import Callable
from typing import Any

from harness.errors import UserError

FIFO_PRIORITY = 40  # 1-99; below the kernel's threaded interrupt handlers (50), so the USB and network IRQs run
STOP_KEYS = (b" ", b"\x1b")
_warned: list[str] = []
FIFO_SETUP = "docs/hardware.md, 'Real time' (an rtprio limit, or CAP_SYS_NICE)"


class RealTimePriority:
    """``SCHED_FIFO`` for the control loop's thread between :meth:`enter` and :meth:`leave`."""

    def __init__(self, mode: str = "auto", priority: int = FIFO_PRIORITY, warn: Callable[[str], None] | None = None):
        if mode not in ("auto", "fifo", "off"):
            raise ValueError(f"realtime is 'auto', 'fifo' or 'off', not {mode!r}")
        self.mode = mode
        self.priority = int(priority)
        self.permitted = False
        self.active = False
        self._saved: tuple[int, Any] | None = None
        if mode == "off":
            return
        why = self._probe()
        if why is None:
            self.permitted = True
        elif mode == "fifo":
            raise UserError(f"realtime=fifo: {why}; see {FIFO_SETUP}, or set realtime=auto")
        elif not _warned:
            _warned.append(why)  # said once a process: a run builds its robot again after a training
            (warn or _stderr)(f"harness: the control loop runs at normal priority: {why} (see {FIFO_SETUP})")

    def _probe(self) -> str | None:
        """Why ``SCHED_FIFO`` cannot be had (None: it can): tried once now, and undone."""
        if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
            return "this system has no SCHED_FIFO"
        try:
            old = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except PermissionError:
            return "this process may not use SCHED_FIFO"
        except OSError as exc:
            return f"SCHED_FIFO refused ({exc.strerror or exc})"
        os.sched_setscheduler(0, old[0], old[1])
        return None

    def enter(self) -> None:
        """The calling thread under ``SCHED_FIFO`` (when permitted; nothing otherwise)."""
        if not self.permitted or self.active:
            return
        try:
            self._saved = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except OSError:
            return  # a limit lowered since the probe: the loop runs as it would have without
        self.active = True

    def leave(self) -> None:
        """Back to the policy the thread had (safe to call when not entered)."""
        if not self.active or self._saved is None:
            return
        try:
            os.sched_setscheduler(0, self._saved[0], self._saved[1])
        except OSError:
            pass
        self.active = False


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class StopKey:
    """Space or Esc on the terminal calls ``on_press`` (in the key's thread), while listening."""

    def __init__(self, on_press: Callable[[], None], enabled: bool = True, stream: Any = None) -> None:
        self.on_press = on_press
        self.stream = stream if stream is not None else sys.stdin
        self.enabled = bool(enabled) and _is_terminal(self.stream) and sys.platform != "win32"
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._saved: Any = None

    @property
    def listening(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        """Listen from now on (the terminal in cbreak mode); nothing without a terminal."""
        if not self.enabled or self._thread is not None:
            return
        import termios
        import tty

        fd = self.stream.fileno()
        if _in_background(fd):
            return  # setting or reading the terminal would stop the process (SIGTTOU, SIGTTIN)
        try:
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd, termios.TCSANOW)
        except (termios.error, OSError):
            self.enabled = False  # not a terminal we may set after all: no stop key
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(fd,), name="stop-key", daemon=True)
        self._thread.start()

    def _run(self, fd: int) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], 0.05)
                data = os.read(fd, 64) if ready else b""
            except OSError:
                return  # the terminal is gone: nothing to listen to
            if ready and not data:
                return  # end of input
            if any(k in data for k in STOP_KEYS) and not self._stop.is_set():
                self.on_press()

    def stop(self) -> None:
        """Stop listening and give the terminal back as it was (safe to call twice)."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        if thread is not threading.current_thread():
            thread.join(1.0)
        if self._saved is not None:
            import termios

            try:
                termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            except (termios.error, OSError, ValueError):
                pass
            self._saved = None


def _in_background(fd: int) -> bool:
    """Whether this process is a background job of its controlling terminal ``fd`` (a terminal
    that is not its controlling one has no job control over it: False)."""
    try:
        return os.tcgetpgrp(fd) != os.getpgrp()
    except OSError:
        return False


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False
