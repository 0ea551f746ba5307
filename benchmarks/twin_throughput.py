"""Throughput of the physical twins: 10 Hz control steps per second at batch 1, 64, 1024.

``steps/s = batch x step() calls per second``, on one thread (the twins are meant to be
cheap enough that a suite run takes seconds; a PyElastica Cosserat rod of similar size
manages about 20-200 such steps/s). Robots are measured interleaved, round after round
(``--rounds``), so that a clean twin and its realistic variant see the same machine
load; the table gives each robot's median over the rounds and, for every ``-r1`` robot,
its ratio to the clean twin of the same arm. The load average is printed with it.

Run: ``python benchmarks/twin_throughput.py [--robots ...] [--batches 1,64,1024] [--rounds 3]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from harness import NOMINAL, plugins


def throughput(robot: object, batch: int, seconds: float = 2.0) -> float:
    """10 Hz steps per second of ``robot`` at ``batch``, random actuations in bounds."""
    spec = robot.spec  # type: ignore[attr-defined]
    g = torch.Generator().manual_seed(0)
    lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(spec.actuation_high, dtype=torch.float64)
    acts = [lo + (hi - lo) * torch.rand(batch, spec.n_actuators, generator=g, dtype=torch.float64) for _ in range(8)]
    robot.reset(0, NOMINAL, batch)  # type: ignore[attr-defined]
    robot.step(acts[0])  # type: ignore[attr-defined]  # warm-up
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or calls < 3:
        robot.step(acts[calls % len(acts)])  # type: ignore[attr-defined]
        calls += 1
    return batch * calls / (time.perf_counter() - t0)


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="i-support,i-support-r1,am-i-support,am-i-support-r1")
    ap.add_argument("--batches", default="1,64,1024")
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    names = args.robots.split(",")
    batches = [int(x) for x in args.batches.split(",")]
    robots = {n: plugins.instantiate(plugins.get_robot(n)) for n in names}
    runs: dict[tuple[str, int], list[float]] = {(n, b): [] for n in names for b in batches}
    load = [os.getloadavg()[0]]
    for _ in range(args.rounds):
        for b in batches:
            for n in names:  # interleaved: each round measures every robot at this batch
                runs[(n, b)].append(throughput(robots[n], b, args.seconds))
        load.append(os.getloadavg()[0])
    print(f"load average (1 min) during the runs: {min(load):.2f}-{max(load):.2f} on {os.cpu_count()} cores")
    print(f"{'robot':<16} {'batch':>6} {'steps/s':>12} {'vs clean':>9}")
    for n in names:
        for b in batches:
            med = statistics.median(runs[(n, b)])
            clean = n.removesuffix("-r1")
            ratio = ""
            if clean != n and (clean, b) in runs:
                ratio = f"{med / statistics.median(runs[(clean, b)]):.2f}"
            print(f"{n:<16} {b:>6} {med:>12.0f} {ratio:>9}", flush=True)


if __name__ == "__main__":
    main()
