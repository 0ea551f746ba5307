"""The lab's workflow on the arm, over and over against the simulated rig, with the box's
default 500 ms watchdog: does anything fail from an idle trip (or from anything else)?

One ``harness rig --robot i-support`` in its own process for the whole benchmark; each round,
through the command line, as a lab runs it:

1. ``harness hw check`` (the dry run: the box must receive nothing);
2. ``harness calibrate frame`` (short settles) into a frame file;
3. ``harness collect dynamic`` (``--samples``, Alg. 2 at 10 Hz);
4. ``harness train --controller trpo`` on the arm from nothing (tiny settings, its own cache);
5. ``harness run suite`` (two short cases) with that ``trpo``, found in the cache, using the
   frame file.

Prints one line per command (exit code, seconds, and the stderr line of a failure), then the
totals and the rig's watchdog trips and vents, with the load average. Run: ``python
benchmarks/arm_workflow.py [--rounds 10] [--samples 100]``.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HARNESS = [sys.executable, "-m", "harness.cli"]
SUITE = """[suite]
name = "arm-workflow"
seeds = [0]
scenarios = ["nominal"]
lead_in_s = 0.5
[[cases]]
name = "circle-a"
trajectory = "circle-v1"
params = { laps = 1, points_per_lap = 40 }
[[cases]]
name = "circle-b"
trajectory = "circle-v1"
params = { laps = 1, points_per_lap = 60 }
"""


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def main() -> None:
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.stdout.reconfigure(line_buffering=True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--samples", type=int, default=100, help="dynamic babbling samples of collect and of trpo")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="arm-workflow-"))
    rig_log = work / "rig.json"
    rig = subprocess.Popen(
        [*HARNESS, "rig", "--robot", "i-support", "--log", str(rig_log)], stdout=subprocess.PIPE, text=True
    )
    lines = [rig.stdout.readline() for _ in range(5)]
    use = next(x for x in lines if x.strip().startswith("use:")).split("use:", 1)[1].split()[2:]
    (work / "suite.toml").write_text(SUITE)
    print(f"work {work}; load average {loadavg()}")
    failures: dict[str, int] = {}
    counts: dict[str, int] = {}
    try:
        for r in range(args.rounds):
            frame = work / f"frame-{r}.toml"
            arm = [*use, "--robot-set", "reset_settle_s=1.0"]
            trpo = max(args.samples, 150)  # the forward models' windows need that many
            small = ["samples=" + str(trpo), "fm_epochs=2", "steps=128", "steps_per_batch=64", "n_envs=4"]
            steps = {
                "hw check": ["hw", "check", "--robot", "i-support-hw", *use, "--duration", "1"],
                "calibrate": [
                    *("calibrate", "frame", "--robot", "i-support-hw", *arm, "--out", str(frame)),
                    *("--settle", "1.5", "--samples", "5"),
                ],
                "collect": [
                    *("collect", "dynamic", "--robot", "i-support-hw", *arm, "--robot-set", f"frame={frame}"),
                    *("--samples", str(args.samples), "--out", str(work / f"babble-{r}.mcap")),
                ],
                "train trpo": [
                    *("train", "--controller", "trpo", "--robot", "i-support-hw", *arm),
                    *("--robot-set", f"frame={frame}", *[f"--set={s}" for s in small], "--train", "--yes"),
                ],
                "run": [
                    *("run", "suite", str(work / "suite.toml"), "--controller", "trpo"),
                    *("--robot", "i-support-hw", *arm, "--robot-set", f"frame={frame}"),
                    *[f"--set={s}" for s in small],
                    *("--out", str(work / f"run-{r}"), "--no-plots"),
                ],
            }
            for name, argv in steps.items():
                t0 = time.monotonic()
                out = subprocess.run(
                    [*HARNESS, *argv, "--quiet"] if name in ("collect", "train trpo", "run") else [*HARNESS, *argv],
                    capture_output=True,
                    text=True,
                    env={**__import__("os").environ, "HARNESS_CACHE_DIR": str(work / f"cache-{r}")},
                )
                took = time.monotonic() - t0
                ok = out.returncode == 0
                if name == "run" and ok:
                    rows = json.loads((work / f"run-{r}" / "results.json").read_text())
                    bad = [row for row in rows if row["status"] != "ok"]
                    ok = not bad
                    detail = "; ".join(f"{row['trajectory']}: {row['error']}" for row in bad)
                else:
                    detail = (out.stderr.strip().splitlines() or [""])[-1] if not ok else ""
                counts[name] = counts.get(name, 0) + 1
                if not ok:
                    failures[name] = failures.get(name, 0) + 1
                print(f"round {r + 1} {name}: {'ok' if ok else 'FAILED'} rc={out.returncode} {took:.1f} s {detail}")
    finally:
        rig.send_signal(signal.SIGTERM)
        rig.communicate(timeout=30)
    events = json.loads(rig_log.read_text())["events"]
    trips = sum(e["kind"] == "trip" for e in events)
    vents = sum(e["kind"] == "vent" for e in events)
    sets = sum(e["kind"] == "set" for e in events)
    print("| command | runs | failed |\n| --- | --- | --- |")
    for name, n in counts.items():
        print(f"| {name} | {n} | {failures.get(name, 0)} |")
    print(f"rig: {sets} set-all commands, {vents} vents, {trips} watchdog trips; load average after {loadavg()}")


if __name__ == "__main__":
    main()
