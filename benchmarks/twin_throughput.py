"""Throughput of the physical twins: 10 Hz control steps per second at batch 1, 64, 1024.

``steps/s = batch x step() calls per second``, on one thread (the twins are meant to be
cheap enough that a suite run takes seconds; a PyElastica Cosserat rod of similar size
manages about 20-200 such steps/s). Run: ``python benchmarks/twin_throughput.py``.
"""

from __future__ import annotations

import argparse
import time

import torch

from harness import NOMINAL, plugins


def throughput(name: str, batch: int, seconds: float = 2.0) -> float:
    """10 Hz steps per second of robot ``name`` at ``batch``, random actuations in bounds."""
    robot = plugins.instantiate(plugins.get_robot(name))
    spec = robot.spec
    g = torch.Generator().manual_seed(0)
    lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(spec.actuation_high, dtype=torch.float64)
    acts = [lo + (hi - lo) * torch.rand(batch, spec.n_actuators, generator=g, dtype=torch.float64) for _ in range(8)]
    robot.reset(0, NOMINAL, batch)
    robot.step(acts[0])  # warm-up
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or calls < 3:
        robot.step(acts[calls % len(acts)])
        calls += 1
    return batch * calls / (time.perf_counter() - t0)


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="i-support,am-i-support")
    ap.add_argument("--batches", default="1,64,1024")
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{'robot':<14} {'batch':>6} {'steps/s':>12}")
    for name in args.robots.split(","):
        for b in (int(x) for x in args.batches.split(",")):
            print(f"{name:<14} {b:>6} {throughput(name, b, args.seconds):>12.0f}", flush=True)


if __name__ == "__main__":
    main()
