"""Progress reporting for long work: a live bar with ETA on a terminal, quiet lines in logs.

On a TTY the line is redrawn in place with ``\\r``; elsewhere (CI logs, pipes) a plain
line is printed at most every ``log_every_s`` seconds and at the end, with no escape
codes or carriage returns.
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
            text = f"{self.desc}: {self.n}/{self.total} ({100 * frac:3.0f}%) {_fmt_s(elapsed)} elapsed, ETA {eta_s}"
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

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
