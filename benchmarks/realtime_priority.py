"""The control loop on the arm under load, at normal priority and under SCHED_FIFO, measured.

Starts ``harness rig --robot i-support`` in its own process (its box, tracker and twin at
normal priority, as a box and a motion-capture system are outside the host), loads the
machine with ``--load N`` busy processes, and drives ``i-support-hw`` against the rig in
this process for ``--steps`` steps of a slow sine, once with ``realtime=off`` and once with
``realtime=fifo`` (alternating ``--repeats`` times). Prints the loop's period p99, the
command period's p1 and p99, the box's acknowledgement p99 and the overruns of each, with
the load average. SCHED_FIFO needs the right to it (docs/hardware.md, "Real time").

Run: ``python benchmarks/realtime_priority.py [--load 4] [--steps 300] [--repeats 2]``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().split(" 1")[0].strip()
    except OSError:
        return "n/a"


def burn(stop: multiprocessing.Event) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def start_rig() -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", "rig", "--robot", "i-support"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    settings: dict = {}
    for line in proc.stdout:
        if line.strip().startswith("use:"):
            words = line.split()
            from harness import argtypes

            settings = argtypes.parse_sets([w for w in words if "=" in w], "--robot-set")
            break
    if not settings:
        proc.kill()
        raise SystemExit(f"the rig did not start: {proc.stderr.read()}")
    return proc, settings


def drive(settings: dict, mode: str, steps: int) -> dict:
    import torch

    from harness import plugins

    torch.set_num_threads(1)
    config = {**settings, "realtime": mode, "reset_settle_s": 0.5, "stop_key": False}
    robot = plugins.instantiate(plugins.get_robot("i-support-hw"), config)
    try:
        robot.reset()
        for t in range(steps):
            level = 40.0 + 30.0 * math.sin(2 * math.pi * t / 60.0)
            robot.step(torch.tensor([[level, 0.0, level / 2]], dtype=torch.float64))
        summary = robot.timing_summary()
        summary["fifo"] = robot.priority.active
    finally:
        robot.close()
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--load", type=int, default=4, help="busy processes beside the loop (default 4)")
    ap.add_argument("--steps", type=int, default=300, help="control steps per measurement (default 300: 30 s)")
    ap.add_argument("--repeats", type=int, default=2, help="measurements per mode, alternating (default 2)")
    args = ap.parse_args()
    rig, settings = start_rig()
    stop = multiprocessing.Event()
    burners = [multiprocessing.Process(target=burn, args=(stop,), daemon=True) for _ in range(args.load)]
    for b in burners:
        b.start()
    print(f"cores {os.cpu_count()}, {args.load} busy processes, load average before {loadavg()}")
    print("| mode | loop period p99 (ms) | command period p1, p99 (ms) | ack p99 (ms) | overruns | load |")
    print("| --- | --- | --- | --- | --- | --- |")
    try:
        for _ in range(args.repeats):
            for mode in ("off", "fifo"):
                s = drive(settings, mode, args.steps)
                print(
                    f"| {mode} | {s['period_p99_ms']:.1f} | {s['command_period_p1_ms']:.1f}, "
                    f"{s['command_period_p99_ms']:.1f} | {s['ack_p99_ms']:.1f} | {s['overruns']} of {s['steps']} | "
                    f"{loadavg()} |",
                    flush=True,
                )
    finally:
        stop.set()
        for b in burners:
            b.join(2)
        rig.terminate()
        rig.wait(10)


if __name__ == "__main__":
    main()
