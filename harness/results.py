"""Results tables: the ``results.csv`` contract, JSON and Markdown writers, terminal table.

``results.csv`` is appended to and flushed after every case, and ``results.json`` and
``summary.md`` are rewritten atomically after every case, so an interrupted run keeps
everything it finished.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness import _atomic
from harness.metrics import METRIC_COLUMNS

ID_COLUMNS = ("suite", "trajectory", "scenario", "seed", "controller", "robot", "steps", "status", "error")
COLUMNS = ID_COLUMNS + METRIC_COLUMNS


@dataclass
class CaseResult:
    """One row of ``results.csv``."""

    suite: str
    trajectory: str
    scenario: str
    seed: int
    controller: str
    robot: str
    steps: int = 0
    status: str = "ok"
    error: str = ""
    metrics: dict[str, float] = field(default_factory=dict)
    log: str = ""
    timing: dict[str, Any] | None = None  # real arms: the step clock's summary (results.json only)

    def row(self) -> dict[str, Any]:
        """The CSV row, metrics empty for a failed case."""
        d: dict[str, Any] = {c: getattr(self, c) for c in ID_COLUMNS}
        for c in METRIC_COLUMNS:
            d[c] = self.metrics.get(c, "")
        return d

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class ResultsWriter:
    """Writes ``results.csv``, ``results.json`` and ``summary.md`` into a run directory."""

    def __init__(self, run_dir: str | Path, title: str = "") -> None:
        self.run_dir = Path(run_dir)
        self.title = title
        self.results: list[CaseResult] = []
        self._csv_path = self.run_dir / "results.csv"
        with open(self._csv_path, "w", newline="") as f:
            csv.DictWriter(f, fieldnames=COLUMNS).writeheader()

    def add(self, result: CaseResult) -> None:
        """Record one finished case on disk at once."""
        self.results.append(result)
        with open(self._csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=COLUMNS).writerow(result.row())
            f.flush()
            os.fsync(f.fileno())
        self._rewrite()

    def _rewrite(self) -> None:
        rows = [{**r.row(), "log": r.log, **({"timing": r.timing} if r.timing else {})} for r in self.results]
        for row in rows:
            for c in METRIC_COLUMNS:
                if row[c] == "":
                    row[c] = None
        _atomic.write_text(self.run_dir / "results.json", json.dumps(rows, indent=2) + "\n")
        _atomic.write_text(self.run_dir / "summary.md", markdown_summary(self.results, self.title))


def _pm(mean: Any, std: Any) -> str:
    if mean in ("", None) or (isinstance(mean, float) and math.isnan(mean)):
        return "-"
    return f"{mean:.2f} ± {std:.2f}"


def table_rows(results: Iterable[CaseResult]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the mean ± std table (mm)."""
    header = ["trajectory", "scenario", "seed", "status", "x [mm]", "y [mm]", "z [mm]", "euclid [mm]", "max [mm]"]
    rows = []
    for r in results:
        m = r.metrics
        rows.append(
            [
                r.trajectory,
                r.scenario,
                str(r.seed),
                r.status,
                _pm(m.get("ex_mean_mm"), m.get("ex_std_mm")),
                _pm(m.get("ey_mean_mm"), m.get("ey_std_mm")),
                _pm(m.get("ez_mean_mm"), m.get("ez_std_mm")),
                _pm(m.get("e_mean_mm"), m.get("e_std_mm")),
                f"{m['e_max_mm']:.2f}" if "e_max_mm" in m else "-",
            ]
        )
    return header, rows


def text_table(results: Iterable[CaseResult]) -> str:
    """A plain-text table for the terminal."""
    header, rows = table_rows(results)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def markdown_summary(results: list[CaseResult], title: str = "") -> str:
    """``summary.md``: the table and the failures."""
    header, rows = table_rows(results)
    out = [f"# {title}" if title else "# Results", ""]
    out.append("| " + " | ".join(header) + " |")
    out.append("|" + "---|" * len(header))
    out += ["| " + " | ".join(r) + " |" for r in rows]
    failed = [r for r in results if not r.ok]
    if failed:
        out += ["", "## Failures", ""]
        out += [f"- {r.trajectory} / {r.scenario} / seed {r.seed}: {r.error}" for r in failed]
    return "\n".join(out) + "\n"


def read_csv(path: str | Path) -> list[dict[str, Any]]:
    """Read a ``results.csv`` back, metrics as floats (None when empty)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        row["seed"] = int(row["seed"])
        row["steps"] = int(row["steps"])
        for c in METRIC_COLUMNS:
            row[c] = float(row[c]) if row[c] not in ("", None) else None
    return rows
