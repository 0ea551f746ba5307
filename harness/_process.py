"""A child process tied to its parent's life: the sweep's worker processes and the helper
that draws half of a run's figures both end when the process that made them dies."""

from __future__ import annotations

import contextlib
import os
import sys


def die_with_parent(parent: int, sig: int) -> None:
    """On Linux, have the kernel send ``sig`` to this process when its parent dies
    (``PR_SET_PDEATHSIG``); if ``parent`` is already gone (it died before that took
    effect), end now."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, sig)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)
