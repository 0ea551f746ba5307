"""How much faster a sweep on N local workers is than the same cells one after another.

The grid of issue 18: controllers static-inverse, ik and id x robots i-support and
am-i-support x scenarios nominal and payload-25g x seeds 0, 1, 2 on the standard suite
(36 cells, 12 trainings: a cell trains with its seed and the two scenarios of a seed
share the training). Each measurement starts from an empty artifact cache, so every
training runs exactly once in each:

- one after another: one process, ``harness.runner.run`` for each cell in the sweep's
  order (a cell whose training is cached by an earlier cell loads it), after the imports;
- the sweep: ``harness sweep FILE --workers N`` (no figures) as a subprocess, its whole
  wall time (interpreter start, planning and worker start-up included);
- with ``--ray``: the same sweep again with ``--executor ray`` (a local cluster of N CPUs).

It prints the wall and CPU times, the speed-up and the load average before and after (the
wall times mean something only on an otherwise idle machine), and checks that the
results.csv are byte-identical: the sequential cells gathered as the sweep gathers them,
the local sweep, and the Ray sweep. On a busy machine the CPU times still tell whether
the sweep does more work than the loop; a projection (the local sweep's per-unit CPU
seconds, from its journal, list-scheduled on N idle workers) says what the wall time
would be without the other load; it is a model, and the wall-time ratio on an idle
machine is the measurement.

    python benchmarks/sweep_speedup.py [--workers 2] [--seeds 0 1 2] [--ray] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GRID = """[sweep]
name = "speedup"
suite = "standard"
controllers = ["static-inverse", "ik", "id"]
robots = ["i-support", "am-i-support"]
scenarios = {scenarios}
seeds = {seeds}
"""


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def sequential(grid: Path, root: Path) -> tuple[float, float, Path]:
    """Every cell one after another in this process; gathered as a sweep gathers them."""
    import torch

    from harness import plugins, runner, sweep

    torch.set_num_threads(1)
    os.environ["HARNESS_CACHE_DIR"] = str(root / "cache-sequential")
    plugins.reset_registry()
    out = root / "sequential"
    plan = sweep.make_plan(sweep.load_file(grid), out)
    t0, c0 = time.perf_counter(), time.process_time()
    for cell in plan.cells:
        runner.run(plan.cell_units[cell.id].request, out / sweep.CELLS / cell.id, progress=False, echo=lambda _: None)
    took, cpu = time.perf_counter() - t0, time.process_time() - c0
    gather = sweep.Gatherer(plan)
    for cell in plan.cells:
        gather.add(cell.id)
    gather.write({})
    return took, cpu, out / "results.csv"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def swept(grid: Path, root: Path, workers: int, executor: str) -> tuple[float, float, Path]:
    """``harness sweep`` as a user runs it, on an empty cache."""
    out = root / f"sweep-{executor}"
    env = {**os.environ, "HARNESS_CACHE_DIR": str(root / f"cache-{executor}")}
    cmd = [sys.executable, "-m", "harness.cli", "sweep", str(grid), "--out", str(out), "--workers", str(workers)]
    cmd += ["--executor", executor, "--quiet"]
    t0, c0 = time.perf_counter(), _children_cpu()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    took, cpu = time.perf_counter() - t0, _children_cpu() - c0  # the driver and the workers it reaped
    if res.returncode != 0:
        sys.exit(f"harness sweep --executor {executor} exited {res.returncode}:\n{res.stdout}\n{res.stderr}")
    return took, cpu, out / "results.csv"


def projected(grid: Path, root: Path, workers: int) -> float:
    """The local sweep's makespan on an idle machine, projected: its units' measured CPU
    seconds (journal.jsonl), list-scheduled on ``workers`` in the order the sweep submits
    them (a unit once its training is done). Start-up is left out. A model, not a measurement."""
    import heapq
    import json

    from harness import sweep

    os.environ["HARNESS_CACHE_DIR"] = str(root / "cache-local")
    plan = sweep.make_plan(sweep.load_file(grid), root / "sweep-local")
    lines = (root / "sweep-local" / sweep.JOURNAL).read_text().splitlines()
    cpu = {r["unit"]: r["cpu_s"] for r in map(json.loads, lines)}
    waiting = list(plan.trainings.values()) + list(plan.cell_units.values())
    done: set[str] = set()
    running: list[tuple[float, str]] = []
    t = 0.0
    while waiting or running:
        for u in [u for u in waiting if all(d in done for d in u.deps)]:
            if len(running) >= workers:
                break
            waiting.remove(u)
            heapq.heappush(running, (t + cpu[u.id], u.id))
        t, uid = heapq.heappop(running)
        done.add(uid)
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--scenarios", nargs="+", default=["nominal", "payload-25g"])
    ap.add_argument("--ray", action="store_true", help="also run the sweep on a local Ray cluster")
    ap.add_argument("--skip-sequential", action="store_true")
    ap.add_argument("--keep", type=Path, help="keep the run directories here (default: a temporary folder)")
    args = ap.parse_args()

    root = args.keep or Path(tempfile.mkdtemp(prefix="sweep-speedup-"))
    root.mkdir(parents=True, exist_ok=True)
    grid = root / "grid.toml"
    quoted = ", ".join(f'"{s}"' for s in args.scenarios)
    grid.write_text(GRID.format(scenarios=f"[{quoted}]", seeds=list(args.seeds)))
    print(f"grid: {grid} ({len(args.scenarios)} scenarios x {len(args.seeds)} seeds x 6 variants)")
    times: dict[str, float] = {}
    cpus: dict[str, float] = {}
    csvs: dict[str, Path] = {}
    steps = [] if args.skip_sequential else [("one after another", lambda: sequential(grid, root))]
    steps.append((f"sweep, {args.workers} local workers", lambda: swept(grid, root, args.workers, "local")))
    if args.ray:
        steps.append((f"sweep, Ray, {args.workers} CPUs", lambda: swept(grid, root, args.workers, "ray")))
    try:
        for name, fn in steps:
            before = loadavg()
            times[name], cpus[name], csvs[name] = fn()
            cpu = cpus[name]
            print(
                f"{name:>28}: {times[name]:7.1f} s wall, {cpu:7.1f} s CPU "
                f"(load average before {before}, after {loadavg()})",
                flush=True,
            )
        local = f"sweep, {args.workers} local workers"
        if local in times:
            span = projected(grid, root, args.workers)
            print(
                f"projection for an idle machine (per-unit CPU seconds list-scheduled on {args.workers} workers): "
                f"{span:.1f} s"
                + (
                    f", {cpus['one after another'] / span:.2f}x the sequential CPU time"
                    if "one after another" in cpus
                    else ""
                )
            )
        seq = times.get("one after another")
        for name, t in times.items():
            if seq and name != "one after another":
                print(f"speed-up of '{name}' over one after another: {seq / t:.2f}x")
        names = list(csvs)
        for other in names[1:]:
            same = csvs[names[0]].read_bytes() == csvs[other].read_bytes()
            print(f"results.csv of '{other}' {'is identical to' if same else 'DIFFERS from'} '{names[0]}'")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
