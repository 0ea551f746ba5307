"""Results tables: the ``results.csv`` contract, JSON and Markdown writers, terminal table.

``results.csv`` is appended to and flushed after every case, and ``results.json`` and
``summary.md`` are rewritten atomically after every case, so an interrupted run keeps
everything it finished.

``Reference`` holds a reference controller's errors (``--reference DIR``, or the results of
controllers tagged ``reference``), which every report divides by: ``× ref``
(docs/reports.md).
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness import _atomic
from harness.errors import UserError
from harness.metrics import METRIC_COLUMNS
from harness.spec import MAX_SEED

Key = tuple[str, str, int, str]  # trajectory, scenario, seed, variant ("" outside a sweep)
REQUIRED_COLUMNS = ("trajectory", "scenario", "seed", "status", "e_mean_mm", "e_std_mm")
ID_COLUMNS = ("suite", "trajectory", "scenario", "seed", "controller", "robot", "steps", "status", "error")
COLUMNS = ID_COLUMNS + METRIC_COLUMNS
"""The columns of a run without plugin metrics; a plugin's metric columns follow these."""


def safe_name(text: str) -> str:
    """``text`` as one safe path component (case logs, run directories): runs of other
    characters become ``_``, and a name that starts with a dot gets a ``_`` first."""
    out = re.sub(r"[^A-Za-z0-9._@-]+", "_", text)
    return "_" + out if out.startswith(".") or not out else out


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

    def row(self, metric_columns: Sequence[str] | None = None) -> dict[str, Any]:
        """The CSV row; a failed case's metrics are empty, unless it ran to its end and failed a
        check after it (a real arm's timing, a plugin's metric: see ``status`` and ``error``).
        ``metric_columns`` default: ``METRIC_COLUMNS``, then any other column it measured."""
        d: dict[str, Any] = {c: getattr(self, c) for c in ID_COLUMNS}
        if metric_columns is None:
            metric_columns = [*METRIC_COLUMNS, *(c for c in self.metrics if c not in METRIC_COLUMNS)]
        for c in metric_columns:
            d[c] = self.metrics.get(c, "")
        return d

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class ResultsWriter:
    """Writes ``results.csv``, ``results.json`` and ``summary.md`` into a run directory."""

    def __init__(
        self,
        run_dir: str | Path,
        title: str = "",
        reference: Reference | None = None,
        robot_config: dict[str, Any] | None = None,
        metric_columns: Sequence[str] | None = None,
    ) -> None:
        from harness import metrics

        self.run_dir = Path(run_dir)
        self.title = title
        self.reference = reference  # --reference DIR: summary.md's ``× ref`` column
        self.robot_config = robot_config
        # Every registered metric's columns (the built-in ones, then the plugins').
        self.metric_columns = tuple(metric_columns) if metric_columns is not None else metrics.columns()
        self.columns = ID_COLUMNS + self.metric_columns
        self.results: list[CaseResult] = []
        self._csv_path = self.run_dir / "results.csv"
        with open(self._csv_path, "w", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns).writeheader()

    def add(self, result: CaseResult) -> None:
        """Record one finished case on disk at once."""
        self.results.append(result)
        with open(self._csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns).writerow(result.row(self.metric_columns))
            f.flush()
            os.fsync(f.fileno())
        self._rewrite()

    def _rewrite(self) -> None:
        rows = [
            {**r.row(self.metric_columns), "log": r.log, **({"timing": r.timing} if r.timing else {})}
            for r in self.results
        ]
        for row in rows:
            for c in self.metric_columns:
                if row[c] == "":
                    row[c] = None
        _atomic.write_text(self.run_dir / "results.json", json.dumps(rows, indent=2) + "\n")
        summary = markdown_summary(self.results, self.title, self.reference, self.robot_config)
        _atomic.write_text(self.run_dir / "summary.md", summary)


def format_mm(mean: Any, std: Any = None, *, unit: bool = True, missing: str = "-") -> str:
    """An error as every human-readable output writes it (the terminal table, ``summary.md``,
    ``report.html``, progress lines): two decimals, spaced, ``6.69 ± 0.60 mm`` and ``0.76 ±
    0.30 mm`` (a hundredth of a mm is finer than any arm here is measured); without the
    unit under a header that says ``[mm]``; ``missing`` when there is no finite mean."""
    if not isinstance(mean, int | float) or isinstance(mean, bool) or not math.isfinite(mean):
        return missing
    text = f"{mean:.2f}"
    if isinstance(std, int | float) and not isinstance(std, bool) and math.isfinite(std):
        text += f" ± {std:.2f}"
    return text + (" mm" if unit else "")


def _pm(mean: Any, std: Any) -> str:
    return format_mm(mean, std, unit=False)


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


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]


def robustness_table(rows: Iterable[dict[str, Any]]) -> tuple[list[str], list[list[str]]] | None:
    """Each scenario's mean Euclidean error per shape and its ratio to nominal, with a
    mean over the shapes (robustness at a glance); None unless the run played nominal and
    another scenario. ``rows`` are results rows (``CaseResult.row()`` or ``results.csv``)."""
    cells: dict[tuple[str, str], list[float]] = {}
    shapes: list[str] = []
    scenarios: list[str] = []
    for r in rows:
        if r["trajectory"] not in shapes:
            shapes.append(r["trajectory"])
        if r["scenario"] not in scenarios:
            scenarios.append(r["scenario"])
        v = r.get("e_mean_mm")
        if r.get("status") == "ok" and isinstance(v, float) and math.isfinite(v):
            cells.setdefault((r["trajectory"], r["scenario"]), []).append(v)
    if "nominal" not in scenarios or len(scenarios) < 2:
        return None
    scenarios = ["nominal"] + [s for s in scenarios if s != "nominal"]

    def mean(vals: list[float] | None) -> float | None:
        return sum(vals) / len(vals) if vals else None

    def cell(v: float | None, nominal: float | None) -> str:
        if v is None:
            return "failed"
        return f"{v:.2f}" + (f" (×{v / nominal:.2f})" if nominal and nominal > 0 else "")

    out = []
    for shape in [*shapes, "mean over shapes"]:
        if shape == "mean over shapes":
            per = {sc: [mean(cells.get((t, sc))) for t in shapes] for sc in scenarios}
            means = {sc: (None if None in v else sum(v) / len(v)) for sc, v in per.items()}  # type: ignore[arg-type]
        else:
            means = {sc: mean(cells.get((shape, sc))) for sc in scenarios}
        out.append([shape] + [cell(means[sc], means["nominal"]) for sc in scenarios])
    return ["trajectory", *scenarios], out


def markdown_summary(
    results: list[CaseResult],
    title: str = "",
    reference: Reference | None = None,
    robot_config: dict[str, Any] | None = None,
) -> str:
    """``summary.md``: the table, robustness (a run of several scenarios) and the failures.

    With a ``reference`` (``harness run --reference DIR``) the table gains a column ``× ref``:
    each case's error over the reference's for the same robot, suite, case, scenario and
    seed (``—`` where the reference has none), and a line below says what it is;
    ``robot_config`` (the run's robot settings) picks the reference's results on the same
    robot settings where it holds several."""
    header, rows = table_rows(results)
    note: list[str] = []
    if reference is not None:
        settings = settings_key(robot_config or {})
        ratios = [reference.ratio(r.row(), settings) for r in results]
        header = [*header, RATIO_HEADER]
        rows = [[*row, format_ratio(q)] for row, q in zip(rows, ratios, strict=True)]
        note = ["", reference_note(reference, [q for q in ratios if q is not None], len(results))]
    out = [f"# {title}" if title else "# Results", "", *_md_table(header, rows), *note]
    robust = robustness_table(r.row() for r in results)
    if robust is not None:
        out += ["", "## Robustness", "", "Mean Euclidean error (mm) and its ratio to nominal (over seeds).", ""]
        out += _md_table(*robust)
    failed = [r for r in results if not r.ok]
    if failed:
        out += ["", "## Failures", ""]
        out += [f"- {r.trajectory} / {r.scenario} / seed {r.seed}: {r.error}" for r in failed]
    return "\n".join(out) + "\n"


def results_csv_path(run: Path) -> Path:
    """``RUN/results.csv`` (or ``run`` itself when it is a CSV file); a clear error otherwise."""
    run = Path(run)
    if not run.exists():
        raise UserError(f"{run} does not exist")
    if run.is_file():
        if run.suffix == ".csv":
            return run
        raise UserError(f"{run} is not a run directory (expected a folder holding results.csv)")
    path = run / "results.csv"
    if not path.is_file():
        raise UserError(f"{run} has no results.csv; is it a harness run directory?")
    return path


def load_results(run: Path) -> list[dict[str, Any]]:
    """The rows of a run's ``results.csv``, validated: seed int, metrics float or None (an
    installed plugin's metric columns too; other extra columns stay text).

    A missing file, a missing column, a non-numeric value or two rows for the same
    (trajectory, scenario, seed) is a ``UserError`` naming the file and the line.
    """
    path = results_csv_path(run)
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            missing = [c for c in REQUIRED_COLUMNS if c not in header]
            if missing:
                raise UserError(f"{path}: malformed results table: missing column(s) {', '.join(missing)}")
            rows = []
            seen: set[Key] = set()
            extra = [c for c in plugin_metric_columns() if c in header] if set(header) - set(COLUMNS) else []
            for row in reader:
                line = reader.line_num
                if None in row or any(v is None for v in row.values()):
                    raise UserError(f"{path} line {line}: malformed row (wrong number of fields)")
                _check_row(row, f"{path} line {line}", extra)
                key = case_key(row)
                if key in seen:
                    raise UserError(f"{path} line {line}: case {format_key(key)} appears twice")
                seen.add(key)
                rows.append(row)
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise UserError(f"{path}: malformed CSV ({exc})") from None
    return rows


def _integer(row: dict[str, Any], column: str, high: int, where: str) -> int:
    """``row[column]`` as an integer in ``0..high``, or a ``UserError`` naming the place."""
    text = row[column].strip()
    if not (text.isascii() and text.isdigit()) or len(text) > len(str(high)) or int(text) > high:
        raise UserError(f"{where}: {column} must be an integer in 0..{high}, got {text[:40]!r}")
    return int(text)


def plugin_metric_columns() -> tuple[str, ...]:
    """The columns the installed plugins' metrics add (none when the registry does not
    load: a table of old runs must still be read)."""
    try:
        from harness import metrics

        return tuple(c for c in metrics.columns() if c not in METRIC_COLUMNS)
    except Exception:
        return ()


def _check_row(row: dict[str, Any], where: str, extra: Sequence[str] = ()) -> None:
    """Type- and range-check one row of ``results.csv`` in place: the seed an integer in
    ``0..MAX_SEED``, the steps a count, every metric a number >= 0 (or empty: a failed case);
    each ``extra`` column (an installed plugin's metric) a finite number of either sign, or empty."""
    row["seed"] = _integer(row, "seed", MAX_SEED, where)
    if row.get("steps") not in (None, ""):
        row["steps"] = _integer(row, "steps", 10**12, where)
    for c in extra:
        if c not in row:
            continue
        text = row[c].strip()
        try:
            value = None if text == "" else float(text)
        except ValueError:
            value = math.nan
        if value is not None and not math.isfinite(value):
            raise UserError(f"{where}: {c} must be a number, got {row[c][:40]!r}")
        row[c] = value
    for c in METRIC_COLUMNS:
        if c not in row:
            continue
        if row[c] == "":
            row[c] = None
            continue
        try:
            value = float(row[c])
        except ValueError:
            raise UserError(f"{where}: {c} must be a number in mm, got {row[c][:40]!r}") from None
        if value < 0:  # every column is a mean, spread or norm of an error: never negative
            raise UserError(f"{where}: {c} must be a number >= 0 (mm), got {row[c][:40]!r}")
        row[c] = value


def case_key(row: dict[str, Any]) -> Key:
    """What matches a case across runs: (trajectory, scenario, seed, sweep variant)."""
    return (str(row["trajectory"]), str(row["scenario"]), int(row["seed"]), str(row.get("variant") or ""))


def format_key(key: Key) -> str:
    """``circle-v1 (nominal, seed 0)``, as asv writes ``benchmark (parameters)``; in a
    sweep prefixed with the variant (``ik--i-support: circle-v1 (nominal, seed 0)``)."""
    return (f"{key[3]}: " if key[3] else "") + f"{key[0]} ({key[1]}, seed {key[2]})"


def write_curve(rows: list[dict[str, Any]], path: str | Path) -> None:
    """A learning curve as ``learning_curve.csv`` (columns from the first row, ``step``
    first), written atomically; nothing for an empty curve."""
    if not rows:
        return
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    _atomic.write_text(path, buf.getvalue())


# --------------------------------------------------------------------------- × reference

REFERENCE_TAG = "reference"
"""The capability tag (``ControllerRecord(capabilities=(...))``) of a reference controller: a
privileged bound whose results, where a report, comparison or sweep holds them, are the
denominators of ``× ref``."""
RATIO_HEADER = "× ref"
NO_RATIO = "—"
RefKey = tuple[str, str, str, str, int]  # robot, suite, trajectory (case), scenario, seed
RobotSettings = frozenset[tuple[str, str]]  # a robot's settings, each value as text


def format_ratio(ratio: float | None) -> str:
    """A ratio to the reference as every output writes it: ``2.31×``; ``—`` for none (no
    reference result for the case, or either side failed), never a made-up 1."""
    if ratio is None or not math.isfinite(ratio):
        return NO_RATIO
    return f"{ratio:.2f}×"


def _value_text(v: Any) -> str:
    """A setting's value as text, as a sweep's ``robot_set.<key>`` column writes it."""
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


def settings_key(config: dict[str, Any]) -> RobotSettings:
    """Robot settings (``--robot-set``, ``[run.robot_config]``) as what ``Reference`` matches."""
    return frozenset((str(k), _value_text(v)) for k, v in config.items())


def row_settings(row: dict[str, Any]) -> RobotSettings:
    """A sweep row's robot settings: its non-empty ``robot_set.<key>`` columns."""
    return frozenset(
        (k.removeprefix("robot_set."), str(v))
        for k, v in row.items()
        if k.startswith("robot_set.") and v not in ("", None)
    )


def run_robot_settings(run: Path) -> RobotSettings | None:
    """A run directory's robot settings (``[run.robot_config]`` of its ``config.toml``), or
    None where it has no ``config.toml`` (a sweep directory: its rows carry them)."""
    import tomllib

    run = Path(run)
    config = (run if run.is_dir() else run.parent) / "config.toml"
    try:
        data = tomllib.loads(config.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    table = data.get("run", {})
    settings = table.get("robot_config", {}) if isinstance(table, dict) else {}
    return settings_key(settings) if isinstance(settings, dict) else frozenset()


def _finite_error(row: dict[str, Any]) -> float | None:
    """A row's Euclidean mean error when it ran to the end, else None."""
    v = row.get("e_mean_mm")
    if row.get("status") != "ok" or isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v) if math.isfinite(v) else None


def reference_key(row: dict[str, Any]) -> RefKey:
    """What a case is matched on against the reference: robot, suite, case, scenario, seed."""
    return (
        str(row.get("robot") or ""),
        str(row.get("suite") or ""),
        str(row["trajectory"]),
        str(row["scenario"]),
        int(row["seed"]),
    )


@dataclass
class Reference:
    """The reference's Euclidean mean errors, by (robot, suite, case, scenario, seed).

    Where several results match a case (a sweep of several reference variants or robot
    settings), those on the same robot settings as the case are taken if there are any,
    and of those the lowest error: the reference is the best result there is. A case the
    reference does not hold is looked up in ``fallback`` (for a report or comparison: each
    run's own reference results first, then those of the others)."""

    errors: dict[RefKey, list[tuple[RobotSettings, float]]]
    label: str
    fallback: Reference | None = None

    @classmethod
    def from_rows(cls, rows: Iterable[dict[str, Any]], label: str, settings: RobotSettings | None = None) -> Reference:
        """The finished cases of ``rows`` (results rows); ``settings`` the robot settings of
        all of them (a run's ``config.toml``), else each row's ``robot_set.*`` columns."""
        errors: dict[RefKey, list[tuple[RobotSettings, float]]] = {}
        for r in rows:
            e = _finite_error(r)
            if e is not None:
                own = settings if settings is not None else row_settings(r)
                errors.setdefault(reference_key(r), []).append((own, e))
        return cls(errors, label)

    def __len__(self) -> int:
        return len(self.errors)

    def error(self, row: dict[str, Any], settings: RobotSettings | None = None) -> float | None:
        """The reference's error for ``row``'s case (None where it has none)."""
        found = self.errors.get(reference_key(row))
        if not found:
            return self.fallback.error(row, settings) if self.fallback is not None else None
        own = settings if settings is not None else row_settings(row)
        same = [e for s, e in found if s == own]
        return min(same or [e for _, e in found])

    def ratio(self, row: dict[str, Any], settings: RobotSettings | None = None) -> float | None:
        """``row``'s error over the reference's; None where either is missing or failed (or
        the reference's is 0: no ratio to a perfect score)."""
        e = _finite_error(row)
        if e is None:
            return None
        ref = self.error(row, settings)
        return e / ref if ref is not None and ref > 0 else None

    def labels(self) -> list[str]:
        """What the reference is, this one's and its fallback's."""
        out = [self.label] + (self.fallback.labels() if self.fallback is not None else [])
        return list(dict.fromkeys(out))


def merged(refs: Iterable[Reference | None]) -> Reference | None:
    """One reference holding every result of ``refs`` (None when there is none)."""
    found = [r for r in refs if r is not None]
    if not found:
        return None
    errors: dict[RefKey, list[tuple[RobotSettings, float]]] = {}
    for r in found:
        for key, values in r.errors.items():
            errors.setdefault(key, []).extend(values)
    return Reference(errors, "; ".join(dict.fromkeys(label for r in found for label in r.labels())))


def chained(first: Reference | None, then: Reference | None) -> Reference | None:
    """``first``, looking up in ``then`` what it does not hold (either may be None)."""
    if first is None or then is None:
        return first if then is None else then
    return Reference(first.errors, first.label, then)


def geometric_ratio(ratios: Iterable[float | None]) -> float | None:
    """The geometric mean of the ratios there are (how per-seed ratios are aggregated), or None."""
    from harness.stats import geometric_mean

    found = [q for q in ratios if q is not None]
    return geometric_mean(found) if found else None


def reference_note(reference: Reference, ratios: list[float], cases: int) -> str:
    """The sentence under a table with a ``× ref`` column: what it is, and the geometric mean."""
    text = (
        f"{RATIO_HEADER}: each case's Euclidean mean error over the reference's ({'; '.join(reference.labels())}) "
        f"for the same robot, suite, case, scenario and seed; {NO_RATIO} where the reference has no result for it "
        "or either failed."
    )
    if ratios:
        mean = format_ratio(geometric_ratio(ratios))
        text += f" Geometric mean over the {len(ratios)} of {cases} cases with a ratio: {mean}."
    return text


def reference_controllers(rows: Iterable[dict[str, Any]]) -> list[str]:
    """The controllers among ``rows`` whose registry record carries the ``reference`` tag (an
    uninstalled controller, or a registry that does not load, tags none)."""
    names = sorted({str(r["controller"]) for r in rows if r.get("controller")})
    if not names:
        return []
    try:
        from harness import plugins

        records = plugins.registry().records("controller")
    except Exception:  # a report of old runs must not fail on a broken plugin
        return []
    return [n for n in names if n in records and REFERENCE_TAG in getattr(records[n], "capabilities", ())]


def tagged_reference(rows: Sequence[dict[str, Any]], settings: RobotSettings | None = None) -> Reference | None:
    """The results of the tagged reference controllers among ``rows``, or None without any."""
    names = reference_controllers(rows)
    if not names:
        return None
    ref = Reference.from_rows((r for r in rows if r.get("controller") in names), ", ".join(names), settings)
    return ref if len(ref) else None


def load_reference(path: str | Path) -> Reference:
    """``--reference DIR``: every finished case of a run or sweep directory (whatever its
    controllers), labelled by its controllers and the path; a ``UserError`` for a path that
    does not exist, is no run or sweep directory, or holds no finished case."""
    path = Path(path)
    try:
        rows = load_results(path)
    except UserError as exc:
        raise UserError(f"--reference: {exc}") from None
    ref = Reference.from_rows(rows, "", run_robot_settings(path))
    if not len(ref):
        raise UserError(f"--reference: {path} holds no finished case (no row of its results.csv is ok)")
    finished = [r for r in rows if _finite_error(r) is not None]
    controllers = ", ".join(dict.fromkeys(str(r.get("controller") or "?") for r in finished))
    ref.label = f"{controllers} in {path}"
    return ref
