"""The hardware path end to end against the simulated rig, from the command line, measured.

1. ``harness train --controller id --robot i-support`` (cached after the first time);
2. ``harness run suite standard --controller id --robot i-support``: the twin's errors;
3. ``harness rig --robot i-support`` in its own process, then ``harness run suite standard
   --controller id --robot i-support-hw --artifact <the twin's id>`` against it: every case
   ok? errors within 10 % of the twin's (and of the twin fed whole digits, as the 8-bit box
   applies them)? p99 step period (the loop's, and command to command) within 5 ms of 100 ms?
4. a hardware run killed with SIGKILL mid-case: how long until the box's watchdog vented;
5. a hardware run interrupted with SIGINT (Ctrl-C): how long until the harness vented, its
   exit code, and the finished cases on disk.

Prints the numbers and the load average before and after (wall-clock timings depend on
what else the machine runs). Run: ``python benchmarks/hardware_rig.py [--work DIR]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HARNESS = [sys.executable, "-m", "harness.cli"]


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().split(" 1")[0].strip()
    except OSError:
        return "n/a"


def harness(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    out = subprocess.run([*HARNESS, *args], capture_output=True, text=True, env=env)
    if out.returncode not in (0, 1):
        raise SystemExit(f"harness {' '.join(args)} failed ({out.returncode}):\n{out.stderr}")
    return out


def results(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "results.json").read_text())


class RigProcess:
    """``harness rig`` in its own process; ``use`` is the robot arguments it prints."""

    def __init__(self, work: Path, env: dict[str, str], extra: list[str]) -> None:
        self.log = work / f"rig-{time.monotonic_ns()}.json"
        self.proc = subprocess.Popen(
            [*HARNESS, "rig", "--robot", "i-support", "--log", str(self.log), *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        lines = [self.proc.stdout.readline() for _ in range(5)]
        self.use = next(x for x in lines if x.strip().startswith("use:")).split("use:", 1)[1].split()[2:]

    def stop(self) -> dict:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.communicate(timeout=30)
        return json.loads(self.log.read_text())


def twin_with_whole_digits(artifact: str, suite_name: str, mode: str) -> dict[str, float]:
    """The same controller on the twin fed whole box digits, as the 8-bit box applies them
    (``mode`` as the hardware robot's ``quantise``): how much of a gap to the twin is the
    box's quantisation, and how much of that the error diffusion takes back."""
    import numpy as np
    import torch

    from harness import NOMINAL, Controller, plugins, runner, suite
    from harness import trajectories as trajs
    from harness_plugins.hardware.robot import whole_digits

    torch.set_num_threads(1)

    class WholeDigits(Controller):
        """The hardware robot's digits (I-Support: one digit per unit, the spec's bounds)."""

        def __init__(self, inner: Controller, spec) -> None:  # type: ignore[no-untyped-def]
            self.inner = inner
            self.low, self.high = np.asarray(spec.actuation_low), np.asarray(spec.actuation_high)

        def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):  # type: ignore[no-untyped-def]
            self.inner.reset(spec, trajectory, seed)
            self.residual = np.zeros_like(self.low)

        def act(self, obs, target_next):  # type: ignore[no-untyped-def]
            wanted = self.inner.act(obs, target_next).detach().numpy()[0]
            digits, self.residual = whole_digits(wanted, self.residual, self.low, self.high, diffuse=mode == "diffuse")
            return torch.as_tensor(digits[None], dtype=torch.float64)

    twin = plugins.instantiate(plugins.get_robot("i-support"), {})
    s = suite.load(suite_name)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case in s.cases:
            controller = runner.make_controller("id", {}, twin.spec)
            controller.load(Path(artifact))
            traj = trajs.build(case.trajectory, twin.spec, case.params, seed=s.seeds[0], lead_in_s=s.lead_in_s)
            digits = WholeDigits(controller, twin.spec)
            _, m = runner.run_case(twin, digits, traj, seed=s.seeds[0], scenario=NOMINAL, log_path=Path(tmp) / "c.mcap")
            out[case.name] = m["e_mean_mm"]
    return out


def hw_run_args(
    suite: str, artifact: str, rig: RigProcess, out: Path, settle_s: float, extra: list[str] | None = None
) -> list[str]:
    """``harness`` arguments: ``id`` (the twin's artifact) on ``i-support-hw`` through ``rig``."""
    return [
        *("run", "suite", suite, "--controller", "id", "--robot", "i-support-hw", "--artifact", artifact),
        *rig.use,
        *("--robot-set", f"reset_settle_s={settle_s}", *(extra or [])),
        *("--out", str(out), "--no-plots", "--quiet"),
    ]


def wait_for_lines(path: Path, n: int, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and len(path.read_text().splitlines()) >= n:
            return
        time.sleep(0.02)
    raise SystemExit(f"timed out waiting for {path}")


def main() -> None:
    # Started in the background, this script inherits SIGINT ignored, and so would the
    # harness it starts (Python then never raises KeyboardInterrupt): restore it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.stdout.reconfigure(line_buffering=True)  # progress shows in a log file too
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, help="folder for run directories (default: a temporary one)")
    ap.add_argument("--suite", default="standard")
    ap.add_argument("--rig-args", default="", help="extra 'harness rig' flags, e.g. '--latency-ms 4 --jitter-ms 2'")
    ap.add_argument("--settle", type=float, default=3.0, help="the hardware robot's reset_settle_s")
    ap.add_argument("--robot-set", action="append", default=[], help="more i-support-hw settings, KEY=VALUE")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="hw-rig-"))
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    print(f"load average at start: {loadavg()}   work: {work}")

    t0 = time.monotonic()
    out = harness("train", "--controller", "id", "--robot", "i-support", "--quiet", env=env)
    artifact = next(line.split(": ", 1)[1] for line in out.stdout.splitlines() if line.startswith("id for i-support"))
    print(f"id on the twin: {artifact} ({time.monotonic() - t0:.0f} s, cached after the first run)")

    twin_dir = work / "twin"
    harness(
        "run",
        "suite",
        args.suite,
        "--controller",
        "id",
        "--robot",
        "i-support",
        "--out",
        str(twin_dir),
        "--no-plots",
        "--quiet",
        env=env,
    )
    twin = {r["trajectory"]: r for r in results(twin_dir)}
    rounded = twin_with_whole_digits(artifact, args.suite, "round")
    diffused = twin_with_whole_digits(artifact, args.suite, "diffuse")

    rig = RigProcess(work, env, args.rig_args.split())
    hw_dir = work / "hw"
    t0 = time.monotonic()
    extra = [a for kv in args.robot_set for a in ("--robot-set", kv)]
    harness(*hw_run_args(args.suite, artifact, rig, hw_dir, args.settle, extra), env=env)
    took = time.monotonic() - t0
    load_after_run = loadavg()
    rig.stop()
    hw = results(hw_dir)

    print(f"\n{args.suite} on the rig ({took:.0f} s wall clock; load average after: {load_after_run})")
    head = ("case", "status", "twin mm", "twin rnd", "twin dif", "rig mm", "ratio")
    head += ("p99 loop", "p99 cmd", "p1 cmd", "overruns")
    print(f"{head[0]:<13}{head[1]:<8}" + "".join(f"{h:>10}" for h in head[2:]) + f"{'dropped':>9}")
    worst_ratio, worst_p99 = 0.0, 0.0
    for r in hw:
        t, tw, name = r["timing"], twin[r["trajectory"]], r["trajectory"]
        ratio = r["e_mean_mm"] / tw["e_mean_mm"] if r["status"] == "ok" else float("nan")
        worst_ratio = max(worst_ratio, abs(ratio - 1.0))
        worst_p99 = max(worst_p99, abs(t["period_p99_ms"] - 100.0), abs(t["command_period_p99_ms"] - 100.0))
        cells = (tw["e_mean_mm"], rounded[name], diffused[name], r["e_mean_mm"] or 0.0, ratio)
        times = (t["period_p99_ms"], t["command_period_p99_ms"], t["command_period_p1_ms"])
        print(
            f"{name:<13}{r['status']:<8}"
            + "".join(f"{c:>10.3f}" for c in cells)
            + "".join(f"{c:>10.2f}" for c in times)
            + f"{t['overruns']:>10}{t['dropped']:>9}"
        )
    ok = all(r["status"] == "ok" for r in hw)
    print(
        f"every case ok: {ok}; largest error difference to the twin: {worst_ratio:.1%} (target < 10 %); "
        f"largest p99 deviation from 100 ms: {worst_p99:.2f} ms (target < 5 ms)"
    )
    print(
        "('twin rnd', 'twin dif': the twin fed whole digits, as the 8-bit box applies them, rounded or "
        "with the rounding error diffused as the hardware robot does by default; 'p99 loop': the schedule's period "
        "between its ticks; 'p99 cmd', 'p1 cmd': command to command)"
    )

    # SIGKILL mid-case: the box's watchdog must vent.
    rig = RigProcess(work, env, args.rig_args.split())
    kill_dir = work / "killed"
    proc = subprocess.Popen(
        [*HARNESS, *hw_run_args(args.suite, artifact, rig, kill_dir, 0.5)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(8.0)  # into the first case
    proc.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    proc.wait()
    time.sleep(1.5)
    log = rig.stop()
    trips = [e for e in log["events"] if e["kind"] == "trip"]
    sets = [e for e in log["events"] if e["kind"] == "set" and (not trips or e["t"] < trips[0]["t"])]
    if trips:
        trip = trips[0]["t"]
        print(
            f"\nSIGKILL mid-case: the box vented {1000 * (trip - t_kill):.0f} ms after the kill, "
            f"{1000 * (trip - sets[-1]['t']):.0f} ms after the last command (watchdog 500 ms)"
        )
    else:
        print("\nSIGKILL mid-case: NO watchdog vent recorded")

    # Ctrl-C mid-case: vented at once, finished cases on disk, exit 130.
    rig = RigProcess(work, env, args.rig_args.split())
    int_dir = work / "interrupted"
    proc = subprocess.Popen(
        [*HARNESS, *hw_run_args(args.suite, artifact, rig, int_dir, 0.5)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for_lines(int_dir / "results.csv", 2)  # the first case is finished
    time.sleep(5.0)  # into the second
    proc.send_signal(signal.SIGINT)
    t_int = time.monotonic()
    _, err = proc.communicate(timeout=30)
    log = rig.stop()
    vents = [e for e in log["events"] if e["kind"] == "vent" and e["t"] >= t_int]
    with open(int_dir / "results.csv") as f:
        done = [r["trajectory"] for r in csv.DictReader(f)]
    parts = sorted(p.name for p in (int_dir / "cases").glob("*.part"))
    delay = f"{1000 * (vents[0]['t'] - t_int):.1f} ms" if vents else "NO VENT"
    print(
        f"Ctrl-C mid-case: exit {proc.returncode}, vented {delay} after the signal, finished cases on disk: "
        f"{done}, partial logs: {parts}; stderr: {err.strip()}"
    )
    print(f"\nload average at the end: {loadavg()}")


if __name__ == "__main__":
    main()
