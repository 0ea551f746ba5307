"""Does the CI gate tell noise from a regression? (``harness compare`` across seeds)

On the ``standard`` suite and the i-support twin:

1. baseline: ``id`` run with seeds 0-4 (one run directory, five seeds);
2. again: the same command once more (what a CI job does with the baseline's seeds);
3. reruns: ``id`` with five other seeds, 5-9;
4. worse: ``id-gain`` (``benchmarks/ci_gate_plugin``: ``id`` with its actuation scaled by
   ``--gain`` about each actuator's low bound) with the baseline's seeds: the same
   training (``id-gain`` trains exactly what ``id`` does), a regression at run time.

``harness compare BASE NEW --fail-on-regression`` should flag nothing for 2 and 3 and every
case for 4. Each seed of a run trains its own artifact, so 3 compares five trainings with
five others. The script prints how much worse each run is, per case.

Every training runs once (the artifact cache, ``--cache``, default a temporary folder);
``--workers 2`` runs the three run directories' trainings two at a time.

    python benchmarks/ci_gate.py [--gain 0.98] [--tolerance 5%] [--cache DIR] [--keep DIR]
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent


def harness_cmd(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harness.cli", *args], env=env, capture_output=True, text=True)


def run_dir(out: Path, controller: str, seeds: list[int], sets: list[str], env: dict[str, str]) -> Path:
    """One ``harness run suite standard`` with several seeds (each seed trains its artifact)."""
    argv = ["run", "suite", "standard", "--controller", controller, "--robot", "i-support", "--out", str(out)]
    argv += [a for s in seeds for a in ("--seed", str(s))] + [a for s in sets for a in ("--set", s)]
    t0 = time.perf_counter()
    proc = harness_cmd([*argv, "--quiet", "--no-plots"], env)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    print(f"{out.name}: {controller} seeds {seeds[0]}-{seeds[-1]} in {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def means(run: Path) -> dict[str, list[float]]:
    """Per case (trajectory), the mean Euclidean error of each seed."""
    rows: dict[str, list[float]] = {}
    with open(run / "results.csv", newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["trajectory"], []).append(float(r["e_mean_mm"]))
    return rows


def gate(base: Path, new: Path, tolerance: str, env: dict[str, str]) -> tuple[int, str]:
    proc = harness_cmd(["compare", str(base), str(new), "--fail-on-regression", "--tolerance", tolerance], env)
    if proc.returncode not in (0, 1):
        sys.exit(f"harness compare failed ({proc.returncode}): {proc.stderr.strip()}")
    return proc.returncode, proc.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain", type=float, default=0.98, help="id-gain's gain (default 0.98)")
    ap.add_argument("--tolerance", default="5%", help="the gate's relative tolerance (default 5%%)")
    ap.add_argument("--workers", type=int, default=2, help="run directories trained at once (default 2)")
    ap.add_argument("--cache", type=Path, help="artifact cache (default: a new temporary folder)")
    ap.add_argument("--keep", type=Path, help="write the run directories here (default: a temporary folder)")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="ci-gate-"))
    out = args.keep or work
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["HARNESS_CACHE_DIR"] = str(args.cache or work / "cache")
    env["HARNESS_PLUGINS"] = ",".join(p for p in (env.get("HARNESS_PLUGINS", ""), "ci_gate_plugin") if p)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(HERE), env.get("PYTHONPATH", "")) if p)

    jobs = [
        (out / "base", "id", [0, 1, 2, 3, 4], []),
        (out / "reruns", "id", [5, 6, 7, 8, 9], []),
        (out / "worse", "id-gain", [0, 1, 2, 3, 4], [f"gain={args.gain}"]),
    ]
    with ThreadPoolExecutor(max(1, args.workers)) as pool:
        base, reruns, worse = pool.map(lambda j: run_dir(*j, env), jobs)
    again = run_dir(out / "again", "id", [0, 1, 2, 3, 4], [], env)

    b, a, r, w = means(base), means(again), means(reruns), means(worse)
    print(f"\n{'case':14s}" + "".join(f"{h:>17s}" for h in ("base (5 seeds)", "again", "reruns", f"gain {args.gain}")))
    for case in b:
        cells = [
            f"{statistics.mean(v):7.3f} ± {statistics.stdev(v):5.3f}" for v in (b[case], a[case], r[case], w[case])
        ]
        ratios = [statistics.mean(v[case]) / statistics.mean(b[case]) for v in (a, r, w)]
        print(f"{case:14s}" + "".join(f"{c:>17s}" for c in cells) + "   x " + " / ".join(f"{x:.3f}" for x in ratios))
    for name, new, want in (("again", again, 0), ("reruns", reruns, 0), ("worse", worse, 1)):
        code, table = gate(base, new, args.tolerance, env)
        flagged = sum(1 for line in table.splitlines() if line.startswith("| + |"))
        verdict = "as expected" if code == want else "NOT AS EXPECTED"
        head = f"harness compare base {name} --tolerance {args.tolerance}"
        print(f"\n{head}: exit {code}, {flagged} of {len(b)} cases flagged ({verdict})")
        print(table.strip())


if __name__ == "__main__":
    main()
