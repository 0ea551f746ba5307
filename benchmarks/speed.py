"""The waits a user meets, timed on this checkout against an older commit in the same run.

Each figure is a command as a user types it, timed from the outside (interpreter start
included), on this checkout and on ``--base`` (by default 6afce45, release 0.6.0, the
commit before the speed work began), one after the other in the same run so that both
see the same machine. It prints the median of ``--rounds`` for each, the ratio (base /
this; above 1 is faster now), the target where the work set one, and the load average
before and after each figure: the times mean something only on an otherwise idle machine.

The base is checked out with ``git archive`` into a temporary folder and installed into a
virtual environment of its own (``pip install -c constraints.txt -e BASE[hardware]``, about
a minute from the package index); ``--base-dir DIR`` keeps it there for the next run. Figures:

- ``refuse-unknown``: ``harness run suite standard --controller nope``, refused (exit 2);
- ``refuse-port``: a real arm on a serial port that does not exist, refused (exit 2);
- ``standard-static``: ``harness run suite standard --controller static-inverse --robot
  i-support`` with its figures, and ``standard-static-no-plots`` without;
- ``sweep-1``, ``sweep-2``: 18 short cells (static-inverse x i-support, am-i-support x
  nominal, payload-25g x seeds 0-2) with 1 and 2 workers, the speed-up of 2 over 1, and the
  worker-seconds a cell spent outside the cells (start-up, planning, bookkeeping and, with
  2 workers, waiting: the wall time times the workers, less the cells' own seconds from
  the sweep's journal, per cell);
- with ``--pipelines``: ``harness train`` from an empty artifact cache of ``trpo`` on
  ``i-support`` and ``am-i-support``, ``trpo-robust`` and ``id`` on ``i-support`` (minutes
  each, one round unless ``--pipeline-rounds``).

    python benchmarks/speed.py [--base COMMIT] [--base-dir DIR] [--rounds 3] [--pipelines]
        [--only NAME ...]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BASE = "6afce45"

SWEEP = """[sweep]
controllers = ["static-inverse"]
robots = ["i-support", "am-i-support"]
scenarios = ["nominal", "payload-25g"]
seeds = [0, 1, 2]
"""
CELLS = 18

# name -> (argv after `harness`, the exit code it must end with, target in words)
QUICK: dict[str, tuple[list[str], int, str]] = {
    "refuse-unknown": (
        ["run", "suite", "standard", "--controller", "nope", "--robot", "i-support"], 2, "within 1 s"
    ),
    "refuse-port": (
        ["run", "suite", "standard", "--controller", "static-inverse", "--robot", "i-support-hw",
         "--robot-set", "port=/dev/harness-no-such-port"], 2, "within 1 s",
    ),
    "standard-static": (
        ["run", "suite", "standard", "--controller", "static-inverse", "--robot", "i-support", "--quiet"], 0, "<= 3 s"
    ),
    "standard-static-no-plots": (
        ["run", "suite", "standard", "--controller", "static-inverse", "--robot", "i-support", "--quiet",
         "--no-plots"], 0, "",
    ),
}  # fmt: skip
PIPELINES: dict[str, tuple[list[str], str]] = {
    "train-trpo-i-support": (["train", "--controller", "trpo", "--robot", "i-support", "--quiet"], "<= 30 s"),
    "train-trpo-am-i-support": (["train", "--controller", "trpo", "--robot", "am-i-support", "--quiet"], "<= 45 s"),
    "train-trpo-robust-i-support": (
        ["train", "--controller", "trpo-robust", "--robot", "i-support", "--quiet"],
        "<= 1.3x trpo",
    ),
    "train-id-i-support": (["train", "--controller", "id", "--robot", "i-support", "--quiet"], "<= 60 s"),
}


def _harness(python: str) -> list[str]:
    return [python, "-c", "import sys; from harness.cli import main; sys.exit(main(sys.argv[1:]))"]


def _timed(argv: list[str], env: dict[str, str], cwd: Path, want: int) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if done.returncode != want:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise SystemExit(f"{' '.join(argv[3:])} exited {done.returncode}, not {want}: {' | '.join(tail)}")
    return wall


def _base_python(base: str, folder: Path) -> str:
    """A virtual environment with ``base`` installed (editable, from its own constraints),
    in ``folder``; one made there before for the same commit is used again."""
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", base], capture_output=True, text=True, check=True
    ).stdout.strip()
    py = str(folder / "venv" / "bin" / "python")
    if (folder / "commit").is_file() and (folder / "commit").read_text() == commit and Path(py).exists():
        return py
    (folder / "commit").unlink(missing_ok=True)  # another commit's, or a half-made one, goes
    shutil.rmtree(folder / "src", ignore_errors=True)
    shutil.rmtree(folder / "venv", ignore_errors=True)
    src = folder / "src"
    src.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", base], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    venv = folder / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    print(f"installing {base} into {venv} ...", file=sys.stderr)
    subprocess.run(
        [py, "-m", "pip", "install", "-q", "-c", str(src / "constraints.txt"), "-e", f"{src}[hardware]"], check=True
    )
    (folder / "commit").write_text(commit)
    return py


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=DEFAULT_BASE, help=f"the commit to compare with (default {DEFAULT_BASE})")
    ap.add_argument("--base-dir", type=Path, help="keep the base's checkout and environment here (and reuse them)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--pipelines", action="store_true", help="also the trainings from nothing (minutes each)")
    ap.add_argument("--pipeline-rounds", type=int, default=1)
    ap.add_argument("--only", nargs="+", metavar="NAME", help="these figures only")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="harness-speed-") as tmp:
        root = Path(tmp)
        pythons = {"base": _base_python(args.base, args.base_dir or root / "base"), "this": sys.executable}
        (root / "grid.toml").write_text(SWEEP)
        overhead: dict[tuple[int, str], list[float]] = collections.defaultdict(list)
        figures: dict[str, tuple[Callable[[str, Path], float], int, str]] = {}
        for name, (argv, want, target) in QUICK.items():

            def quick(py: str, work: Path, argv: list[str] = argv, want: int = want) -> float:
                return _timed([*_harness(py), *argv, *(["--out", str(work / "run")] if want == 0 else [])],
                              _env(work), work, want)  # fmt: skip

            figures[name] = (quick, args.rounds, target)
        for workers in (1, 2):

            def sweep(py: str, work: Path, workers: int = workers) -> float:
                argv = [
                    "sweep",
                    str(root / "grid.toml"),
                    "--workers",
                    str(workers),
                    "--out",
                    str(work / "sw"),
                    "--quiet",
                ]
                wall = _timed([*_harness(py), *argv], _env(work), work, 0)
                with open(work / "sw" / "journal.jsonl") as journal:
                    inside = sum(json.loads(line).get("seconds", 0.0) for line in journal if line.strip())
                overhead[(workers, py)].append((wall * workers - inside) / CELLS)  # worker-seconds outside cells
                return wall

            figures[f"sweep-{workers}"] = (sweep, args.rounds, "2 workers >= 1.7x 1; <= 0.5 s a cell of overhead")
        if args.pipelines:
            for name, (argv, target) in PIPELINES.items():

                def train(py: str, work: Path, argv: list[str] = argv) -> float:
                    return _timed([*_harness(py), *argv], _env(work), work, 0)  # a fresh cache: from nothing

                figures[name] = (train, args.pipeline_rounds, target)
        chosen = [n for n in figures if not args.only or n in args.only]
        rows = []
        for name in chosen:
            measure, rounds, target = figures[name]
            load = os.getloadavg()[0]
            times: dict[str, list[float]] = {"base": [], "this": []}
            for r in range(rounds):
                for which in ("base", "this") if r % 2 == 0 else ("this", "base"):  # alternate who goes first
                    work = Path(tempfile.mkdtemp(dir=root))
                    times[which].append(measure(pythons[which], work))
            med = {k: statistics.median(v) for k, v in times.items()}
            rows.append((name, med["base"], med["this"], target, load, os.getloadavg()[0]))
            print(f"{name}: base {med['base']:.2f} s, this {med['this']:.2f} s", file=sys.stderr)
    print(f"| figure | {args.base} (s) | this checkout (s) | ratio | target | load before / after |")
    print("| --- | --- | --- | --- | --- | --- |")
    by_name = {r[0]: r for r in rows}
    for name, base_s, this_s, target, l0, l1 in rows:
        cell = ""
        if name.startswith("sweep-"):
            n = int(name.split("-")[1])
            out = {k: statistics.median(overhead[(n, pythons[k])]) for k in ("base", "this")}
            cell = f"; {this_s / CELLS:.2f} s a cell, {out['this']:.2f} outside cells ({out['base']:.2f} before)"
        ratio = f"{base_s / this_s:.2f}x"
        print(f"| {name} | {base_s:.2f} | {this_s:.2f}{cell} | {ratio} | {target} | {l0:.2f} / {l1:.2f} |")
    if "sweep-1" in by_name and "sweep-2" in by_name:
        for col, label in ((1, args.base), (2, "this checkout")):
            speedup = by_name["sweep-1"][col] / by_name["sweep-2"][col]
            print(f"sweep speed-up, 2 workers over 1, {label}: {speedup:.2f}x")


def _env(work: Path) -> dict[str, str]:
    """The environment of one timed command: its own artifact cache and no progress bars."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("HARNESS_")}
    env["HARNESS_CACHE_DIR"] = str(work / "cache")
    return env


if __name__ == "__main__":
    main()
