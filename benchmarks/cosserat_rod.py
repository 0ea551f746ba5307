"""The Cosserat twins (``i-support-cr``, ``am-i-support-cr``): time step, speed, statics.

Prints, for docs/robots.md ("The Cosserat I-Support", "The Cosserat AM-I-Support"):

1. the time step: for each candidate step that divides the 100 ms period, the largest tip
   deviation from a 10x finer step over 3 s of random actuation (4 rods), or "unstable"
   (diverged, or refused by the robot's stress test); the default is the largest under
   0.1 mm that the stress test passes;
2. throughput: control steps per second of the robot (``step``) at batch 1, 8 and 64;
3. the static solver against PyElastica's rods settled for 4 s (tip difference, mm);
4. ``describe()``: task space, the static inverse played at 10 Hz, delta_m of 25 g (and
   Fig. 2.4 per module on the AM).

Run by hand: ``python benchmarks/cosserat_rod.py [--robot am-i-support-cr] [--quick]``
(needs the ``cosserat`` extra).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

import harness
from harness_plugins.robots.cosserat import CosseratAMISupport, CosseratISupport, CosseratTwin, RodBatch
from harness_plugins.robots.cosserat_statics import RodStatics

torch.set_num_threads(1)
F64 = torch.float64
ROBOTS: dict[str, type[CosseratTwin]] = {"i-support-cr": CosseratISupport, "am-i-support-cr": CosseratAMISupport}
# The candidate steps (ms), each dividing the 100 ms period and 1 ms.
STEPS = {"i-support-cr": (0.1, 0.2, 0.25, 0.4, 0.5), "am-i-support-cr": (0.05, 0.0625, 0.1, 0.125, 0.2)}
ROBOT = CosseratISupport


def play(dt_ms: float, u: torch.Tensor) -> np.ndarray | None:
    """Tips ``(T, B, 3)`` of a noise-free rod under ``u (T, B, k)``; None if it diverged."""
    try:
        robot = ROBOT(noise_mm=0.0, dt_ms=dt_ms)
        robot.reset(0, harness.NOMINAL, u.shape[1])
        return np.stack([robot.step(u[t])[:, 0].numpy() for t in range(u.shape[0])])
    except (FloatingPointError, harness.UserError):
        return None


def time_step(name: str, seconds: float) -> None:
    print(f"1. time step: tip deviation from a 10x finer step ({seconds:g} s of random actuation, 4 rods)")
    g = np.random.default_rng(0)
    k = 6 if name.startswith("am") else 3
    u = torch.tensor(g.uniform(0, 100, size=(int(seconds * 10), 4, k)), dtype=F64)
    for dt in STEPS[name]:
        coarse = play(dt, u)
        if coarse is None:
            print(f"   dt {dt:5.3f} ms: unstable")
            continue
        fine = play(dt / 10, u)
        dev = np.abs(coarse - fine).max() * 1000 if fine is not None else float("nan")
        print(f"   dt {dt:5.3f} ms: {dev:.3f} mm", flush=True)


def throughput(periods: int) -> None:
    print("2. throughput (control steps of 100 ms per second, all rods together)")
    for b in (1, 8, 64):
        robot = ROBOT(noise_mm=0.0)
        robot.reset(0, harness.NOMINAL, b)
        u = torch.full((b, robot.n_chambers), 40.0, dtype=F64)
        robot.step(u)
        t0 = time.perf_counter()
        for _ in range(periods):
            robot.step(u)
        el = time.perf_counter() - t0
        print(f"   batch {b:3d}: {periods / el:7.1f} steps/s, {b * periods / el:7.1f} rod-steps/s", flush=True)


def statics(name: str) -> None:
    print("3. static solver against PyElastica settled 4 s (actuation -> tip difference, mm)")
    robot = ROBOT(noise_mm=0.0)
    if name.startswith("am"):
        one, both = [100, 0, 0, 0, 0, 0], [100, 0, 0, 100, 0, 0]
        u = np.array([[0] * 6, one, one[3:] + one[:3], both, [100] * 6, [0, 60, 30, 30, 0, 60]], dtype=float)
    else:
        u = np.array([[0, 0, 0], [100, 0, 0], [0, 60, 30], [100, 100, 100], [100, 100, 0], [50, 20, 0]], dtype=float)
    f = u * robot.pa_per_unit * robot._areas
    expected = RodStatics(robot.arm.modules, gravity=9.81).solve(torch.tensor(f, dtype=F64)).numpy()
    s = robot.settings
    rods = RodBatch(
        robot.arm.modules,
        elements=s.elements,
        b=len(u),
        dt=s.dt_ms / 1000,
        damping=s.damping,
        gravity=9.81,
        shear_ratio=s.shear_ratio,
    )
    per_ms = int(round(1.0 / s.dt_ms))
    for _ in range(4000):
        rods.actuate(f, 1.0)
        rods.advance(per_ms)
    err = np.linalg.norm(rods.tips() - expected, axis=1) * 1000
    for row, e in zip(u, err, strict=True):
        print(f"   {row.astype(int).tolist()}: {e:.2f} mm")


def describe() -> None:
    print("4. describe()")
    t0 = time.perf_counter()
    for k, v in ROBOT().describe().items():
        print(f"   {k}: {v:.3f}" if isinstance(v, float) else f"   {k}: {v}")
    print(f"   ({time.perf_counter() - t0:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", choices=sorted(ROBOTS), default="i-support-cr")
    ap.add_argument("--quick", action="store_true", help="1 s for the step study, 10 periods for throughput")
    ap.add_argument("--part", type=int, choices=(1, 2, 3, 4), action="append", help="only these parts")
    a = ap.parse_args()
    global ROBOT
    ROBOT = ROBOTS[a.robot]
    parts = set(a.part or (1, 2, 3, 4))
    print(f"{a.robot}; load average {os.getloadavg()[0]:.2f}")
    if 1 in parts:
        time_step(a.robot, 1.0 if a.quick else 3.0)
    if 2 in parts:
        throughput(10 if a.quick else 40)
    if 3 in parts:
        statics(a.robot)
    if 4 in parts:
        describe()


if __name__ == "__main__":
    main()
