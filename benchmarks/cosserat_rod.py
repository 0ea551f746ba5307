"""The Cosserat I-Support (``i-support-cr``): its time step, its speed and its statics.

Prints, for docs/robots.md ("The Cosserat I-Support"):

1. the time step: for each candidate step that divides the 100 ms period, the largest tip
   deviation from a 10x finer step over 3 s of random actuation (4 rods), or "unstable";
   the default is the largest under 0.1 mm;
2. throughput: control steps per second of the robot (``step``) at batch 1, 8 and 64;
3. the static solver against PyElastica's rods settled for 4 s (tip difference, mm);
4. ``describe()``: task space, the static inverse played at 10 Hz, delta_m of 25 g.

Run by hand: ``python benchmarks/cosserat_rod.py [--quick]`` (needs the ``cosserat`` extra).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

import harness
from harness_plugins.robots.cosserat import CosseratISupport, RodBatch, isupport_rod
from harness_plugins.robots.cosserat_statics import RodStatics

torch.set_num_threads(1)
F64 = torch.float64


def play(dt_ms: float, u: torch.Tensor) -> np.ndarray | None:
    """Tips ``(T, B, 3)`` of a noise-free rod under ``u (T, B, 3)``; None if it diverged."""
    try:
        robot = CosseratISupport(noise_mm=0.0, dt_ms=dt_ms)
        robot.reset(0, harness.NOMINAL, u.shape[1])
        return np.stack([robot.step(u[t])[:, 0].numpy() for t in range(u.shape[0])])
    except FloatingPointError:
        return None


def time_step(seconds: float) -> None:
    print("1. time step: tip deviation from a 10x finer step (3 s of random actuation, 4 rods)")
    g = np.random.default_rng(0)
    u = torch.tensor(g.uniform(0, 100, size=(int(seconds * 10), 4, 3)), dtype=F64)
    for dt in (0.1, 0.2, 0.25, 0.4, 0.5):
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
        robot = CosseratISupport(noise_mm=0.0)
        robot.reset(0, harness.NOMINAL, b)
        u = torch.full((b, 3), 40.0, dtype=F64)
        robot.step(u)
        t0 = time.perf_counter()
        for _ in range(periods):
            robot.step(u)
        el = time.perf_counter() - t0
        print(f"   batch {b:3d}: {periods / el:7.1f} steps/s, {b * periods / el:7.1f} rod-steps/s", flush=True)


def statics() -> None:
    print("3. static solver against PyElastica settled 4 s (digits -> tip difference, mm)")
    rod = isupport_rod()
    u = np.array([[0, 0, 0], [100, 0, 0], [0, 60, 30], [100, 100, 100], [100, 100, 0], [50, 20, 0]], dtype=float)
    f = u * 1.5e5 / 255 * rod.area
    expected = RodStatics(rod, gravity=9.81).solve(torch.tensor(f, dtype=F64)).numpy()
    rods = RodBatch(rod, elements=20, b=len(u), dt=2e-4, damping=6.0, gravity=9.81, shear_ratio=10.0)
    for _ in range(800):
        rods.actuate(f, 1.0)
        rods.advance(25)
    err = np.linalg.norm(rods.tips() - expected, axis=1) * 1000
    for row, e in zip(u, err, strict=True):
        print(f"   {row.astype(int).tolist()}: {e:.2f} mm")


def describe() -> None:
    print("4. describe()")
    t0 = time.perf_counter()
    for k, v in CosseratISupport().describe().items():
        print(f"   {k}: {v:.3f}" if isinstance(v, float) else f"   {k}: {v}")
    print(f"   ({time.perf_counter() - t0:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 s for the step study, 10 periods for throughput")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    time_step(1.0 if a.quick else 3.0)
    throughput(10 if a.quick else 40)
    statics()
    describe()


if __name__ == "__main__":
    main()
