"""The gate's power table: for 1-5 seeds a side, how often a reseed is flagged (false
alarms) and the smallest regression flagged, measured on real trainings.

    python benchmarks/gate_power.py                      # trains id seeds 0-9 on i-support first
    python benchmarks/gate_power.py --run DIR            # a run of 10 seeds or more, already made

It needs one ``harness run suite standard`` of many seeds (each seed its own training):
``id`` on ``i-support`` by default. Then, for each seed count k, it draws ``--splits``
pairs of disjoint k-seed sets from that run: the first is the baseline, the second the
new run. A reseed is the pair as it is; a regression of factor f is the new run with
every error multiplied by f (a controller that got f times worse on every case). Each
pair goes through the gate's own judgement (``harness.compare.judged``, the rows of a
trained controller, the default tolerance and alpha unless given). Prints, per k: the
false-alarm rate on reseeds, the rate at which 1.5x is flagged, and the smallest f
(in steps of 0.05) flagged in at least 80 % of the pairs.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
from pathlib import Path

from harness import compare
from harness.results import load_results


def _make_run(out: Path, controller: str, robot: str, seeds: int, cache: Path | None) -> Path:
    env = dict(os.environ)
    if cache is not None:
        env["HARNESS_CACHE_DIR"] = str(cache)
    argv = ["run", "suite", "standard", "--controller", controller, "--robot", robot, "--out", str(out)]
    argv += [a for s in range(seeds) for a in ("--seed", str(s))] + ["--quiet", "--no-plots"]
    print(f"harness {' '.join(argv)}", flush=True)
    subprocess.run([sys.executable, "-m", "harness.cli", *argv], env=env, check=True)
    return out


def _flagged(base: list[dict], new: list[dict], factor: float, tolerance: float, alpha: float) -> bool:
    scaled = [{**r, "e_mean_mm": r["e_mean_mm"] * factor} for r in new]
    comps, _ = compare.judged(base, scaled, tolerance=tolerance, alpha=alpha, trained=True)
    return compare.regressed(comps)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="a run directory with 10 or more seeds (made if not given)")
    ap.add_argument("--controller", default="id")
    ap.add_argument("--robot", default="i-support")
    ap.add_argument("--cache", type=Path, help="artifact cache for the trainings (default: the user's)")
    ap.add_argument("--splits", type=int, default=200, help="seed-set pairs drawn per seed count")
    ap.add_argument("--tolerance", default="10%")
    ap.add_argument("--alpha", type=float, default=compare.DEFAULT_ALPHA)
    args = ap.parse_args()
    run = args.run or _make_run(Path(tempfile.mkdtemp()) / "run", args.controller, args.robot, 10, args.cache)
    rows = load_results(run)
    seeds = sorted({r["seed"] for r in rows})
    tolerance = compare.parse_tolerance(args.tolerance)
    print(f"{run}: {len(seeds)} seeds, tolerance {100 * tolerance:g} %, alpha {args.alpha:g}")
    rng = random.Random(0)
    print("| seeds a side | false alarms on reseeds | 1.5x flagged | smallest flagged (80 %) |")
    print("|---:|---:|---:|---:|")
    for k in range(1, min(5, len(seeds) // 2) + 1):
        pairs = []
        for _ in range(args.splits):
            pick = rng.sample(seeds, 2 * k)
            pairs.append(({*pick[:k]}, {*pick[k:]}))
        sides = [([r for r in rows if r["seed"] in b], [r for r in rows if r["seed"] in n]) for b, n in pairs]

        def rate(factor: float, sides: list = sides) -> float:
            return sum(_flagged(b, n, factor, tolerance, args.alpha) for b, n in sides) / len(sides)

        smallest = next((f / 100 for f in range(100, 305, 5) if rate(f / 100) >= 0.8), float("nan"))
        print(f"| {k} | {100 * rate(1.0):.1f} % | {100 * rate(1.5):.1f} % | x{smallest:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
