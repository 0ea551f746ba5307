"""The ``motioncapture`` package in a child process: ``python -m harness_plugins.hardware.mocap_bridge``.

Why a process and not a thread: the package's ``connect`` holds the interpreter lock while
it waits for the system (forever, for OptiTrack), and a thread blocked inside its
``waitForNextFrame`` aborts the interpreter at exit. In a child, a connect that never
answers is killed after a timeout, Ctrl-C stays with the harness, and closing the tracker
is ending the child.

Arguments: the system type, a JSON object of its configuration, the body names. The
child writes to its original standard output (the package's own messages go to standard
error): one line ``READY`` or ``ERROR <message>``; at the first frame, one line ``BODIES
<JSON list>`` of every rigid body the system streams (so that a wrong name is refused when
the robot is built, with the names there are: those seen in the first ``NAMES_S``); then
one record per frame:
``<d`` the monotonic time the frame arrived, then per body ``<B`` seen (0/1) and ``<3d``
its position in metres. It exits when its parent is gone.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import sys
import threading
import time

HEADER = struct.Struct("<d")
NAMES_S = 0.3  # how long the names of the bodies streamed are gathered before the first record
BODY = struct.Struct("<B3d")


def record_size(n_bodies: int) -> int:
    """Bytes per frame record for ``n_bodies`` bodies."""
    return HEADER.size + n_bodies * BODY.size


def main(argv: list[str]) -> int:
    """Run the bridge (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and then ends us
    out = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)  # the package prints to stdout; keep the record stream clean
    mocap_type, cfg, bodies = argv[0], json.loads(argv[1]), argv[2:]
    parent = os.getppid()

    def orphan_watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=orphan_watch, daemon=True).start()
    try:
        import motioncapture

        mc = motioncapture.connect(mocap_type, {str(k): str(v) for k, v in cfg.items()})
    except Exception as exc:
        out.write(f"ERROR {type(exc).__name__}: {exc}".replace("\n", " ").encode() + b"\n")
        return 1
    out.write(b"READY\n")
    try:
        # Every body seen in the first NAMES_S: the package lists only bodies tracked in a
        # frame, and one occluded in the first frame is still streamed.
        names: set[str] = set()
        mc.waitForNextFrame()
        until = time.monotonic() + NAMES_S
        while True:
            names.update(str(n) for n in mc.rigidBodies)
            if time.monotonic() >= until:
                break
            mc.waitForNextFrame()
        out.write(b"BODIES " + json.dumps(sorted(names)).encode() + b"\n")
        while True:
            mc.waitForNextFrame()
            t = time.monotonic()
            seen = mc.rigidBodies
            rec = HEADER.pack(t)
            for name in bodies:
                rb = seen.get(name)
                if rb is None:
                    rec += BODY.pack(0, 0.0, 0.0, 0.0)
                else:
                    x, y, z = (float(v) for v in rb.position)
                    rec += BODY.pack(1, x, y, z)
            out.write(rec)
    except (BrokenPipeError, OSError):
        return 0  # the parent closed the stream


if __name__ == "__main__":
    os._exit(main(sys.argv[1:]))  # no interpreter shutdown while the package's threads may be inside C++
