"""Build docs/leaderboard.md (and the HTML report) from the leaderboard sweep.

    harness sweep examples/leaderboard.toml --out sweeps/leaderboard --workers 2
    python benchmarks/leaderboard.py sweeps/leaderboard [--out docs/leaderboard.md] [--no-report]

Per robot, one row per controller, from the sweep's ``results.csv`` (cases that finished
``ok``; a controller with failed cases says how many):

- **error**: per seed, the mean of ``e_mean_mm`` (Eq. 6.15, the mean Euclidean tip error)
  over every case and scenario; then the mean over seeds and its 95 % interval (Student's
  t, ``harness.stats.mean_interval95``);
- **x reference**: per (case, scenario, seed), the error over the reference controller's
  (a controller whose record is tagged ``reference``: ``oracle``), the geometric mean of
  those ratios;
- **worst scenario**: the scenario with the largest mean error (over cases and seeds), and
  that error;
- **nominal**: the same error under ``nominal`` alone.

It prints the page and writes it (``--out``), then runs ``harness report`` on the sweep
directory for the HTML report (``SWEEP/report.html``) unless ``--no-report``. The sweep's
wall time comes from its journal (first start to last finish, trainings included) and the
summed CPU seconds of its units.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.results import (
    Reference,
    format_ratio,
    geometric_ratio,
    load_results,
    reference_controllers,
    tagged_reference,
)
from harness.stats import mean_interval95


def read_rows(sweep: Path) -> list[dict[str, Any]]:
    """The sweep's ``results.csv``, validated and typed (seed int, metrics float or None)."""
    try:
        return load_results(sweep)
    except UserError as exc:
        raise SystemExit(f"{exc} (run the sweep first: harness sweep examples/leaderboard.toml)") from None


def journal_times(sweep: Path) -> tuple[float | None, float]:
    """(wall seconds from the first unit's start to the last one's end, summed unit
    seconds), from ``journal.jsonl`` (each line: ``utc`` when the unit ended, ``seconds``)."""
    path = sweep / "journal.jsonl"
    if not path.is_file():
        return None, 0.0
    starts, ends, total = [], [], 0.0
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
            end = _dt.datetime.fromisoformat(entry["utc"]).timestamp()
            seconds = float(entry.get("seconds") or 0.0)
        except (ValueError, KeyError, TypeError):
            continue
        starts.append(end - seconds)
        ends.append(end)
        total += seconds
    return ((max(ends) - min(starts)) if starts else None), total


def table(rows: list[dict[str, Any]], robot: str, ref: Reference | None, refs: set[str]) -> tuple[list[str], list[str]]:
    """The markdown rows for ``robot`` and notes (missing references, failures); ``ref``
    the reference's results, ``refs`` the reference controllers' names."""
    ok = [r for r in rows if r["robot"] == robot and r["status"] == "ok" and r["e_mean_mm"] is not None]
    failed: dict[str, int] = defaultdict(int)
    for r in rows:
        if r["robot"] == robot and r["status"] != "ok":
            failed[r["controller"]] += 1
    by_controller: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in ok:
        by_controller[r["controller"]].append(r)
    out, ranked = [], []
    for name, rs in by_controller.items():
        per_seed: dict[int, list[float]] = defaultdict(list)
        per_scenario: dict[str, list[float]] = defaultdict(list)
        for r in rs:
            per_seed[r["seed"]].append(r["e_mean_mm"])
            per_scenario[r["scenario"]].append(r["e_mean_mm"])
        mean, half = mean_interval95([sum(v) / len(v) for v in per_seed.values()])
        worst = max(per_scenario, key=lambda s: sum(per_scenario[s]) / len(per_scenario[s]))
        worst_e = sum(per_scenario[worst]) / len(per_scenario[worst])
        nominal = per_scenario.get("nominal")
        ratio = geometric_ratio(ref.ratio(r) for r in rs) if ref is not None and name not in refs else None
        ranked.append((mean, name, half, ratio, worst, worst_e, nominal, len(per_seed)))
    for mean, name, half, ratio, worst, worst_e, nominal, n_seeds in sorted(ranked):
        interval = f"± {half:.2f}" if half is not None else "(1 seed)"
        ref_text = "reference" if name in refs else format_ratio(ratio)
        nom = f"{sum(nominal) / len(nominal):.2f}" if nominal else "—"
        fails = f" ({failed[name]} failed)" if failed.get(name) else ""
        out.append(
            f"| {name}{fails} | {mean:.2f} {interval} | {ref_text} | {nom} | {worst} ({worst_e:.2f}) | {n_seeds} |"
        )
    for name in sorted(set(failed) - set(by_controller)):
        out.append(f"| {name} ({failed[name]} failed) | — | — | — | — | 0 |")
    held = ref is not None and any(ref.error(r) is not None for r in ok)
    notes = [] if held else [f"No reference results on {robot}: no × reference column."]
    return out, notes


SWEEP_FILE = Path(__file__).resolve().parent.parent / "examples" / "leaderboard.toml"


def full_grid() -> dict[str, set[Any]]:
    """The controllers, robots and seeds of the leaderboard's sweep file."""
    import tomllib

    from harness.sweep import parse_seeds

    grid = tomllib.loads(SWEEP_FILE.read_text())["sweep"]
    seeds = grid["seeds"] if isinstance(grid["seeds"], list) else [grid["seeds"]]
    return {"controllers": set(grid["controllers"]), "robots": set(grid["robots"]), "seeds": set(parse_seeds(seeds))}


def beaten(rows: list[dict[str, Any]], ref: Reference | None, refs: set[str]) -> list[str]:
    """Markdown rows: every (robot, case, scenario, seed) where a controller's error is
    below the reference's, which a reference bound should not allow."""
    if ref is None:
        return []
    out = []
    for r in rows:
        theirs = ref.error(r) if r["controller"] not in refs and r["e_mean_mm"] is not None else None
        if r["status"] == "ok" and theirs is not None and r["e_mean_mm"] < theirs:
            out.append(
                f"| {r['robot']} | {r['trajectory']} | {r['scenario']} | {r['seed']} | {r['controller']} | "
                f"{r['e_mean_mm']:.3f} | {theirs:.3f} |"
            )
    return sorted(out)


def page(rows: list[dict[str, Any]], sweep: Path) -> str:
    refs = set(reference_controllers(rows))  # tagged "reference" (oracle), as the reports use
    ref = tagged_reference(rows)
    names = ", ".join(sorted(refs)) or "none"
    wall, unit_s = journal_times(sweep)
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    seeds = sorted({int(r["seed"]) for r in rows})
    held = {"controllers": set(controllers), "robots": set(robots), "seeds": set(seeds)}
    lines = [
        "# Leaderboard",
        "",
        "Generated by `python benchmarks/leaderboard.py SWEEP_DIR` from a run of the sweep "
        "`examples/leaderboard.toml` (`harness sweep examples/leaderboard.toml --out sweeps/leaderboard --workers 2`); "
        "do not edit by hand.",
        "",
    ]
    full = full_grid()
    missing = {k: sorted(map(str, full[k] - held[k])) for k in full if full[k] - held[k]}
    if missing:
        lines += [
            "**This page holds part of the leaderboard grid**: the sweep it was built from left out "
            + "; ".join(f"{k} {', '.join(v)}" for k, v in missing.items())
            + ".",
            "",
        ]
    lines += [
        f"Controllers {', '.join(controllers)} on {', '.join(robots)}. Suite `{rows[0]['suite']}` (circle, infinity "
        f"and star, two laps each) under {len(scenarios)} scenarios ({', '.join(scenarios)}), seeds "
        f"{', '.join(map(str, seeds))}. Errors are Eq. 6.15's mean Euclidean tip error in mm: per seed the mean "
        "over every case and scenario, then the mean over seeds ± its 95 % interval (with one seed, no interval). "
        "× reference: the geometric mean, over every case, scenario and seed, of the error over the reference "
        f"controller's ({names}: MPPI planning on a noiseless clone of the robot, "
        "docs/controllers.md). Worst scenario: the one with the largest mean error.",
        "",
    ]
    if wall is not None:
        lines += [
            f"The sweep took {wall / 3600:.2f} h of wall time on this machine (2 cores; the trainings it ran "
            f"included, not those it found in the cache), its units {unit_s / 3600:.2f} h summed.",
            "",
        ]
    for robot in robots:
        body, notes = table(rows, robot, ref, refs)
        lines += [
            f"## {robot}",
            "",
            "| controller | error (mm) | × reference | nominal (mm) | worst scenario (mm) | seeds |",
            "| --- | --- | --- | --- | --- | --- |",
            *body,
            "",
            *notes,
        ]
        if notes:
            lines.append("")
    below = beaten(rows, ref, refs)
    lines += ["## Where a controller beat the reference", ""]
    if below:
        lines += [
            "| robot | case | scenario | seed | controller | error (mm) | reference (mm) |",
            "| --- | --- | --- | --- | --- | --- | --- |",
            *below,
        ]
    else:
        lines.append("Nowhere: on every case, scenario and seed above, the reference's error is the lowest.")
    return "\n".join(lines).rstrip() + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", type=Path, help="the leaderboard sweep's directory")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "leaderboard.md")
    ap.add_argument("--no-report", action="store_true", help="do not write the HTML report")
    args = ap.parse_args()
    rows = read_rows(args.sweep)
    if not rows:
        raise SystemExit(f"{args.sweep / 'results.csv'} holds no results")
    text = page(rows, args.sweep)
    print(text, end="")
    args.out.write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    if not args.no_report:
        subprocess.run(["harness", "report", str(args.sweep), "--quiet"], check=True)


if __name__ == "__main__":
    main()
