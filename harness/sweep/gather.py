"""Gathering a sweep: its ``results.csv``, ``results.json`` and ``summary.md``, rewritten
from the finished cells' run directories, each checked first."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harness import _atomic
from harness.errors import UserError
from harness.spec import MAX_SEED
from harness.sweep.grid import Cell, SweepSpec, _value_text
from harness.sweep.journal import _short
from harness.sweep.plan import CELLS, Plan

CELL_COLUMNS = ("cell", "variant")


def _setting_columns(spec: SweepSpec) -> list[str]:
    keys = [k for c in spec.controllers for k in spec.settings.get(c, {})]
    rkeys = [k for r in spec.robots for k in spec.robot_settings.get(r, {})]
    return [f"set.{k}" for k in dict.fromkeys(keys)] + [f"robot_set.{k}" for k in dict.fromkeys(rkeys)]


def _cell_rows(plan: Plan, cell: Cell) -> tuple[list[str], list[dict[str, str]], list[dict[str, Any]]]:
    """A finished cell's rows: its CSV header, the CSV rows as text, its results.json rows.

    Both files are checked first (types, ranges, and that they hold the cell's cases: one
    per case of the suite, with the cell's scenario and seed); a damaged cell is a
    ``UserError`` that names the file and the field."""
    from harness.results import load_results

    run_dir = plan.dir / CELLS / cell.id
    try:
        checked = load_results(run_dir)
        _check_cell_cases(run_dir / "results.csv", checked, cell, [c.name for c in plan.spec.suite.cases])
        js = _cell_json(run_dir / "results.json", checked)
    except UserError as exc:
        raise UserError(f"{exc}; delete {run_dir} and the same command runs that cell again") from None
    with open(run_dir / "results.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = list(reader.fieldnames or [])
    return header, rows, js


def _check_cell_cases(path: Path, rows: list[dict[str, Any]], cell: Cell, names: list[str]) -> None:
    """A cell's run holds each case of the suite once, under the cell's scenario and seed."""
    for n, row in enumerate(rows, 2):  # line 1 is the header
        for key, want in (("scenario", cell.scenario), ("seed", cell.seed)):
            if row[key] != want:
                raise UserError(f"{path} line {n}: field '{key}' must be {want!r} (the cell's), got {row[key]!r}")
    got = [row["trajectory"] for row in rows]
    if sorted(got) != sorted(names):
        raise UserError(
            f"{path}: field 'trajectory' must name each case of the suite once ({', '.join(names)}), "
            f"got {', '.join(got) or 'no rows'}"
        )


def _cell_json(path: Path, csv_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A cell's ``results.json``: a list of case objects, the fields the sweep reads checked,
    the same cases as its ``results.csv``."""

    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise UserError(f"{path} is missing (every finished run has one)") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # RecursionError: nested too deep
        raise UserError(f"{path}: not a JSON file ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(data, list):
        raise UserError(f"{path}: must be a JSON array of case objects, got {type(data).__name__}")
    for n, row in enumerate(data, 1):
        where = f"{path} case {n}"
        if not isinstance(row, dict):
            raise UserError(f"{where}: must be a JSON object, got {type(row).__name__}")
        for key in ("trajectory", "scenario", "status"):
            if not isinstance(row.get(key), str):
                raise UserError(f"{where}: field '{key}' must be a string, got {_short(row.get(key))}")
        seed = row.get("seed")
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= MAX_SEED:
            raise UserError(f"{where}: field 'seed' must be an integer in 0..{MAX_SEED}, got {_short(seed)}")
        e = row.get("e_mean_mm")
        if e is not None and not _millimetres(e):
            raise UserError(f"{where}: field 'e_mean_mm' must be a number >= 0 (mm) or null, got {_short(e)}")
        for key in ("error", "log"):
            if not isinstance(row.get(key), (str, type(None))):
                raise UserError(f"{where}: field '{key}' must be a string, got {_short(row.get(key))}")
    keys = sorted((r["trajectory"], r["scenario"], r["seed"]) for r in data)
    if keys != sorted((r["trajectory"], r["scenario"], r["seed"]) for r in csv_rows):
        raise UserError(f"{path}: its cases (trajectory, scenario, seed) are not those of the results.csv beside it")
    return data


def _millimetres(value: Any) -> bool:
    """Whether ``value`` is an error in mm: a finite number >= 0 (an integer too large for a float is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return 0 <= float(value) < math.inf
    except OverflowError:
        return False


class Gatherer:
    """The sweep's ``results.csv``, ``results.json`` and ``summary.md``, rewritten
    atomically from the finished cells' run directories."""

    def __init__(self, plan: Plan, reference: Any = None) -> None:
        self.plan = plan
        self.reference = reference  # harness.results.Reference (--reference), else found in the rows
        self._rows: dict[str, tuple[list[str], list[dict[str, str]], list[dict[str, Any]]]] = {}

    def add(self, cell_id: str) -> None:
        cell = next(c for c in self.plan.cells if c.id == cell_id)
        self._rows[cell_id] = _cell_rows(self.plan, cell)

    def finished(self) -> list[Cell]:
        return [c for c in self.plan.cells if c.id in self._rows]

    def write(self, notes: dict[str, str]) -> None:
        """Rewrite the three files; ``notes`` says why an unfinished cell is missing."""
        from harness.results import COLUMNS

        set_cols = _setting_columns(self.plan.spec)
        header: list[str] = list(CELL_COLUMNS) + set_cols
        run_cols: list[str] = list(COLUMNS)
        for h, _, _ in self._rows.values():
            run_cols += [c for c in h if c not in run_cols]
        header += run_cols
        text_rows, json_rows = [], []
        for cell in self.finished():
            _, rows, js = self._rows[cell.id]
            v = cell.variant
            extra: dict[str, Any] = {"cell": cell.id, "variant": v.label}
            for col in set_cols:
                kind, _, key = col.partition(".")
                config = v.controller_config if kind == "set" else v.robot_config
                extra[col] = _value_text(config[key]) if key in config else ""
            for row in rows:
                text_rows.append({**extra, **row})
            for row in js:
                log = row.get("log")
                json_rows.append({**extra, **row, "log": f"{CELLS}/{cell.id}/{log}" if log else ""})
        d = self.plan.dir
        _atomic.write_text(d / "results.csv", _csv_text(header, text_rows))
        _atomic.write_text(d / "results.json", json.dumps(json_rows, indent=2) + "\n")
        _atomic.write_text(d / "summary.md", summary_markdown(self.plan, json_rows, notes, self.reference))


def _csv_text(header: list[str], rows: list[dict[str, Any]]) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=header, extrasaction="ignore", lineterminator="\r\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def _fmt_interval(values: Sequence[float]) -> tuple[str, str]:
    if not values:
        return "-", "-"
    from harness.stats import mean_interval95

    mean, half = mean_interval95(values)
    return f"{mean:.2f}", "n/a (one seed)" if half is None else f"[{mean - half:.2f}, {mean + half:.2f}]"


def _md(text: Any) -> str:
    return str(text).replace("|", "\\|")


def summary_markdown(plan: Plan, rows: list[dict[str, Any]], notes: dict[str, str], reference: Any = None) -> str:
    """``summary.md``: per variant and scenario the suite's mean error across seeds, then
    per case, each with a 95 % interval; the cells that are not finished, and why.

    Where a reference exists (``reference``, from ``--reference DIR``; else the results of
    the sweep's controllers tagged ``reference``), both tables gain a column ``× ref``: the
    geometric mean of the per-case, per-seed ratios of the error to the reference's for the
    same robot, suite, case, scenario and seed (``—`` where there is none)."""
    from harness.results import NO_RATIO, RATIO_HEADER, format_ratio, geometric_ratio, tagged_reference

    spec = plan.spec
    ref = reference if reference is not None else tagged_reference(rows)

    def ratio_cell(mine: list[dict[str, Any]]) -> str:
        return f" {format_ratio(geometric_ratio(ref.ratio(r) for r in mine))} |" if ref is not None else ""

    ratio_head, ratio_rule = (f" {RATIO_HEADER} |", "---:|") if ref is not None else ("", "")
    ok = [r for r in rows if r.get("status") == "ok" and isinstance(r.get("e_mean_mm"), (int, float))]
    variants = list(dict.fromkeys(c.variant.label for c in plan.cells))
    trajectories = [c.name for c in spec.suite.cases]
    n_done = len({r["cell"] for r in rows})
    out = [
        f"# Sweep {spec.name}: suite {spec.suite.name}",
        "",
        f"{n_done} of {len(plan.cells)} cells finished ({len(variants)} variants x {len(spec.scenarios)} scenarios "
        f"x {len(spec.seeds)} seeds). Error: the Euclidean tracking error of each case, mean over its scored steps "
        "(Eq. 6.15), in mm. Across seeds: the mean of those values and its 95 % confidence interval, Student's t "
        "with n - 1 degrees of freedom, mean ± t(0.975, n-1) · s / √n (s the sample standard deviation, n the "
        "seeds that count).",
        *(
            [
                "",
                f"{RATIO_HEADER}: the geometric mean of each case's error over the reference's "
                f"({_md('; '.join(ref.labels()))}) for the same robot, suite, case, scenario and seed, over the "
                f"cases and seeds where both succeeded; {NO_RATIO} where there is none.",
            ]
            if ref is not None
            else []
        ),
        "",
        "## Per variant and scenario",
        "",
        "Per seed, the mean error over the suite's cases (a seed counts when all of its cases succeeded).",
        "",
        "| variant | scenario | seeds | mean [mm] | 95 % interval [mm] |" + ratio_head,
        "|---|---|---:|---:|---|" + ratio_rule,
    ]
    for v in variants:
        for sc in spec.scenarios:
            per_seed = []
            for s in spec.seeds:
                mine = [r for r in ok if r["variant"] == v and r["scenario"] == sc and r["seed"] == s]
                if mine and len(mine) == len(trajectories):
                    per_seed.append(sum(r["e_mean_mm"] for r in mine) / len(mine))
            mean, ci = _fmt_interval(per_seed)
            mine = [r for r in ok if r["variant"] == v and r["scenario"] == sc]
            out.append(f"| {_md(v)} | {_md(sc)} | {len(per_seed)} | {mean} | {ci} |" + ratio_cell(mine))
    out += [
        "",
        "## Per case",
        "",
        "| variant | scenario | trajectory | seeds | mean [mm] | 95 % interval [mm] | failed |" + ratio_head,
        "|---|---|---|---:|---:|---|---:|" + ratio_rule,
    ]
    for v in variants:
        for sc in spec.scenarios:
            for t in trajectories:
                mine = [r for r in rows if r["variant"] == v and r["scenario"] == sc and r["trajectory"] == t]
                vals = [r["e_mean_mm"] for r in mine if r in ok]
                mean, ci = _fmt_interval(vals)
                out.append(
                    f"| {_md(v)} | {_md(sc)} | {_md(t)} | {len(vals)} | {mean} | {ci} | {len(mine) - len(vals)} |"
                    + ratio_cell(mine)
                )
    failures = [r for r in rows if r.get("status") != "ok"]
    if failures:
        out += ["", "## Failed cases", ""]
        out += [f"- {_md(r['cell'])}: {_md(r['trajectory'])}: {_md(r.get('error', ''))}" for r in failures]
    if notes:
        out += ["", "## Cells not finished", ""]
        out += [f"- {_md(cid)}: {_md(why)}" for cid, why in notes.items()]
    return "\n".join(out) + "\n"


def summary_table(path: Path) -> str:
    """The first table of ``summary.md`` (what the terminal shows at the end)."""
    lines = path.read_text().splitlines()
    try:
        start = lines.index("## Per variant and scenario")
    except ValueError:
        return ""
    table = []
    for line in lines[start + 1 :]:
        if line.startswith("## "):
            break
        if line.startswith("|"):
            table.append(line)
    return "\n".join(table)
