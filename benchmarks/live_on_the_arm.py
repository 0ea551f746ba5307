"""The live view on a real-time run: the arm's loop with and without ``--live`` and a viewer.

Starts ``harness rig --robot i-support`` in its own process and runs, through the command
line, one case (a circle of ``--points`` steps) with ``jacobian`` (no training) on
``i-support-hw`` against it, alternating: without the view, and with ``--live`` and a
viewer (a Foxglove WebSocket client in another process, ``benchmarks/live_overhead.py
--client``, subscribed to every topic). Prints each run's loop period p99, command period
p1/p99, compute p99 and overruns from its ``results.json``, with the load average.

Run: ``python benchmarks/live_on_the_arm.py [--rounds 3] [--points 200]``.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HARNESS = [sys.executable, "-m", "harness.cli"]
HERE = Path(__file__).resolve().parent


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--points", type=int, default=200, help="steps of the case")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="live-arm-"))
    (work / "suite.toml").write_text(
        '[suite]\nname = "live-arm"\nseeds = [0]\nscenarios = ["nominal"]\nlead_in_s = 0.5\n[[cases]]\n'
        f'trajectory = "circle-v1"\nparams = {{ laps = 1, points_per_lap = {args.points} }}\n'
    )
    rig = subprocess.Popen([*HARNESS, "rig", "--robot", "i-support"], stdout=subprocess.PIPE, text=True)
    lines = [rig.stdout.readline() for _ in range(5)]
    use = next(x for x in lines if x.strip().startswith("use:")).split("use:", 1)[1].split()[2:]
    print(f"load average before {loadavg()}")
    print("| live view | loop period p99 (ms) | command period p1, p99 (ms) | compute p99 (ms) | overruns | load |")
    print("| --- | --- | --- | --- | --- | --- |")
    try:
        for r in range(args.rounds):
            for live in (False, True):
                out = work / f"run-{r}-{int(live)}"
                argv = [*HARNESS, "run", "suite", str(work / "suite.toml"), "--controller", "jacobian"]
                argv += ["--robot", "i-support-hw", *use, "--robot-set", "reset_settle_s=1.0"]
                argv += ["--out", str(out), "--no-plots", "--quiet"]
                viewer = None
                if live:
                    port = free_port()
                    argv += ["--live", str(port)]
                proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True)
                if live:
                    proc.stderr.readline()  # "live view: ws://..." once it listens
                    viewer = subprocess.Popen([sys.executable, str(HERE / "live_overhead.py"), "--client", str(port)])
                _, err = proc.communicate(timeout=600)
                if viewer is not None:
                    viewer.wait(10)
                if proc.returncode not in (0, 1):
                    raise SystemExit(f"the run failed ({proc.returncode}): {err}")
                (row,) = json.loads((out / "results.json").read_text())
                t = row["timing"]
                print(
                    f"| {'on, viewer' if live else 'off'} | {t['period_p99_ms']:.1f} | "
                    f"{t['command_period_p1_ms']:.1f}, {t['command_period_p99_ms']:.1f} | {t['compute_p99_ms']:.1f} | "
                    f"{t['overruns']} of {t['steps']} | {loadavg()} |",
                    flush=True,
                )
                time.sleep(0.5)
    finally:
        rig.terminate()
        rig.wait(10)


if __name__ == "__main__":
    main()
