"""Progress reporting for long work: a live bar with ETA on a terminal, quiet lines in logs.

On a TTY the line is redrawn in place with ``\\r``; elsewhere (CI logs, pipes) a plain
line is printed at most every ``log_every_s`` seconds and at the end, with no escape
codes or carriage returns.

A pipeline of several long steps (a training: babbling, model fits, RL) numbers them with
:class:`Stages` (``[2/4] fit fm-lstm: ...`` before the step's own bar), and a step ends
with what a reader needs from it in a plain line (:meth:`Progress.note`): why it stopped
early, the error it reached.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _fmt_s(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    m, s = divmod(seconds, 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """``with Progress(total, "fitting") as p: p.update(1, info="loss 0.1")``."""

    def __init__(
        self,
        total: int | None,
        desc: str,
        *,
        stream: TextIO | None = None,
        enabled: bool = True,
        log_every_s: float = 10.0,
    ) -> None:
        self.total = total
        self.desc = desc
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log_every_s = log_every_s
        self.n = 0
        self.info = ""
        self._t0 = time.monotonic()
        self._last = -1e9
        self._emitted_n = -1  # n at the last printed line, so close() never repeats it
        self._closed = False

    def update(self, n: int = 1, info: str | None = None) -> None:
        """Advance by ``n`` units; ``info`` replaces the trailing text (e.g. a metric)."""
        self.n += n
        if info is not None:
            self.info = info
        now = time.monotonic()
        interval = 0.1 if self.tty else self.log_every_s
        if now - self._last >= interval:
            self._last = now
            self._emit(final=False)

    def line(self) -> str:
        """The current progress text."""
        elapsed = time.monotonic() - self._t0
        if self.total:
            frac = min(1.0, self.n / self.total)
            eta = elapsed / frac * (1 - frac) if frac > 0 else float("nan")
            eta_s = _fmt_s(eta) if frac > 0 else "--:--"
            text = f"{self.desc}: {self.n}/{self.total} ({100 * frac:3.0f}%) {_fmt_s(elapsed)} elapsed"
            # a bar closed short of its total (an early stop) has no time left to estimate
            text += "" if self._closed and self.n < self.total else f", ETA {eta_s}"
        else:
            text = f"{self.desc}: {self.n} {_fmt_s(elapsed)} elapsed"
        return f"{text}  {self.info}".rstrip()

    def _emit(self, final: bool) -> None:
        if not self.enabled:
            return
        if final and not self.tty and self._emitted_n == self.n:
            return  # the last update already printed this line
        self._emitted_n = self.n
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K" + ("\n" if final else ""))
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        """Print the final line."""
        if not self._closed:
            self._closed = True
            self._emit(final=True)

    def note(self, text: str) -> None:
        """A plain line under the bar (after ``close``): how the step ended, what it reached."""
        say("  " + text, stream=self.stream, enabled=self.enabled)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def say(text: str, *, stream: TextIO | None = None, enabled: bool = True) -> None:
    """One plain line on the progress stream (stderr by default), nothing when not ``enabled``."""
    if not enabled:
        return
    out = stream if stream is not None else sys.stderr
    out.write(text + "\n")
    out.flush()


class Stages:
    """The numbered steps of a pipeline, announced as they start, each with what it will do.

    ``stages = Stages(4)``, then ``stages.start("fit fm-lstm", "at most 300 epochs on 10000
    samples")`` prints ``[2/4] fit fm-lstm: at most 300 epochs on 10000 samples`` before
    the step's own progress bar; ``stages.skip(...)`` numbers a step whose output is
    already there (a resumed training) without running it.
    """

    def __init__(self, total: int, *, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.total = total
        self.n = 0
        self.stream = stream
        self.enabled = enabled

    def start(self, what: str, detail: str = "") -> None:
        """Announce the next step: its number of the total, its name and what it will do."""
        self.n += 1
        text = f"[{self.n}/{self.total}] {what}" + (f": {detail}" if detail else "")
        say(text, stream=self.stream, enabled=self.enabled)

    def skip(self, what: str, why: str = "done already (in the work folder), skipped") -> None:
        """Number a step that does not run (its output is there from an interrupted training)."""
        self.start(what, why)
