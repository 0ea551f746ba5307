"""``harness report``: a self-contained HTML page of one or more run directories.

Both read only what a run directory holds: ``results.csv`` for the numbers (the
contract a CI baseline keeps), ``results.json`` for the case logs, ``plots/`` for the
figures (drawn on the fly, outside the run directory, where a run has none), and
``config.toml`` / ``env.json`` as written. Cases of different runs are matched by
(trajectory, scenario, seed) and, in a sweep directory (``harness.sweep``), its
``variant`` column: the controller, robot and settings of the case's cell.

Several runs in one report get a comparison table whose ratios are coloured beyond the
tolerance, each run labelled by what tells it apart from the others (controller, robot,
suite, seeds, settings; its folder only when those are all alike); ``harness compare``
(``harness.compare``) is the CI gate. Where a reference exists (``--reference DIR``, or a
controller tagged ``reference`` among the runs), each case's error is also given, and
plotted, as a ratio to the reference's (``× ref``).
"""

from __future__ import annotations

import argparse
import base64
import datetime as _dt
import html
import json
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.results import (
    NO_RATIO,
    RATIO_HEADER,
    Key,
    Reference,
    case_key,
    chained,
    format_key,
    format_mm,
    format_ratio,
    geometric_ratio,
    load_reference,
    load_results,
    merged,
    run_robot_settings,
    safe_name,
    tagged_reference,
)
from harness.stats import DEFAULT_TOLERANCE  # the gate's default, one for every command


def _ok(row: dict[str, Any] | None) -> bool:
    return row is not None and row.get("status") == "ok" and _finite(row.get("e_mean_mm"))


def _finite(v: Any) -> bool:
    return isinstance(v, float) and math.isfinite(v)


def _cell(row: dict[str, Any] | None, unit: bool = False) -> str:
    """A case's Euclidean mean ± std (``format_mm``, as the results table and summary.md)."""
    if row is None:
        return "n/a"
    if not _ok(row):
        return "failed"
    return format_mm(row["e_mean_mm"], row.get("e_std_mm"), unit=unit, missing="n/a")


def _ratio(before: float, after: float) -> float:
    """``after / before``; 1 when both are 0, inf when only ``before`` is."""
    if before == 0:
        return 1.0 if after == 0 else math.inf
    return after / before


# --------------------------------------------------------------------------- report


@dataclass
class _Run:
    path: Path
    rows: list[dict[str, Any]]
    logs: dict[Key, Path]
    config: str
    env: str
    label: str = ""
    figures: dict[Key, list[tuple[str, bytes]]] = field(default_factory=dict)
    suite_png: bytes | None = None
    curve_png: bytes | None = None
    reference: Reference | None = None  # what ``× ref`` divides by (None: no column)
    ratios: dict[Key, float | None] = field(default_factory=dict)
    ratio_png: bytes | None = None

    def ratio(self, row: dict[str, Any]) -> float | None:
        return self.ratios.get(case_key(row))

    def with_ratios(self, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Copies of ``rows`` carrying their ratio (for ``plots.plot_error_and_ratio``)."""
        from harness.plots import RATIO_KEY

        return [{**r, RATIO_KEY: self.ratio(r)} for r in rows]

    @property
    def title(self) -> str:
        if not self.rows:
            return str(self.path)
        r = self.rows[0]
        if r.get("variant"):
            return f"{r.get('suite', '')}: sweep of {len({x['variant'] for x in self.rows})} variants"
        return f"{r.get('suite', '')}: {r.get('controller', '')} on {r.get('robot', '')}"


def _read_text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _logs(run: Path, rows: list[dict[str, Any]]) -> dict[Key, Path]:
    """Each case's log: named in ``results.json``, else found in ``cases/`` by its name."""
    out: dict[Key, Path] = {}
    try:
        for r in json.loads((run / "results.json").read_text()):
            if r.get("log"):
                out[case_key(r)] = run / r["log"]
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        pass
    for r in rows:
        key = case_key(r)
        if key not in out:
            hits = sorted((run / "cases").glob(f"*-{safe_name(key[0])}-{safe_name(key[1])}-s{key[2]}.mcap*"))
            if hits:
                out[key] = hits[0]
    return {k: p for k, p in out.items() if p.is_file()}


def _load_run(path: Path) -> _Run:
    rows = load_results(path)
    run = path if path.is_dir() else path.parent
    env = _read_text(run / "env.json")
    try:
        env = json.dumps(json.loads(env), indent=2)
    except ValueError:
        pass
    config = _read_text(run / "config.toml") or _read_text(run / "sweep.toml")
    return _Run(run, rows, _logs(run, rows), config, env)


def _seeds_text(seeds: Sequence[int]) -> str:
    """``seed 0``, ``seeds 0-4`` (a range), ``seeds 0, 2, 7``."""
    seeds = sorted(set(seeds))
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(map(str, seeds))


def _run_config(run: _Run) -> dict[str, Any]:
    """The ``[run]`` table of a run's ``config.toml`` (empty when it has none or it does not parse)."""
    import tomllib

    try:
        table = tomllib.loads(run.config).get("run")
    except tomllib.TOMLDecodeError:
        return {}
    return table if isinstance(table, dict) else {}


def _facets(run: _Run) -> dict[str, str]:
    """What may tell a run apart from another, in the order a label names it: controller,
    robot, suite, seeds, then each setting (``k=v``; a robot's as ``robot.k=v``)."""
    config = _run_config(run)

    def values(column: str) -> str:
        """The column's values in the rows (a sweep has several), else what config.toml says."""
        seen = dict.fromkeys(str(r[column]) for r in run.rows if r.get(column))
        return "+".join(seen) or str(config.get(column, ""))

    out = {"controller": values("controller"), "robot": values("robot"), "suite": values("suite")}
    out["seeds"] = _seeds_text([int(r["seed"]) for r in run.rows]) if run.rows else ""
    for table, prefix in (("controller_config", ""), ("robot_config", "robot.")):
        settings = config.get(table)
        for k, v in (settings if isinstance(settings, dict) else {}).items():
            out[f"setting {prefix}{k}"] = f"{prefix}{k}={v}"
    return out


def _run_labels(runs: Sequence[_Run]) -> list[str]:
    """Each run named by what tells it apart from the others: its controller, robot, suite,
    seeds and the settings that differ (``trpo on i-support, seeds 0-2, steps=4096``); where
    those are all alike, by the shortest trailing part of its folder (the run's time)."""
    facets = [_facets(r) for r in runs]
    names = list(dict.fromkeys(k for f in facets for k in f))
    differ = [k for k in names if len({f.get(k, "") for f in facets}) > 1]
    labels = []
    for f in facets:
        parts = []
        who = [f[k] for k in ("controller", "robot") if k in differ and f.get(k)]
        if who:
            parts.append(" on ".join(who) if len(who) == 2 else who[0])
        parts += [f[k] for k in ("suite", "seeds") if k in differ and f.get(k)]
        # a setting one run has and another lacks: the lacking run is at that setting's default
        parts += [f.get(k) or f"{k.removeprefix('setting ')}=default" for k in differ if k.startswith("setting ")]
        labels.append(", ".join(parts))
    if len(runs) > 1 and all(labels) and len(set(labels)) == len(labels):
        return labels
    folders = _labels([r.path for r in runs])
    if len(runs) == 1 or not any(labels):
        return folders
    return [f"{label} ({folder})" if label else folder for label, folder in zip(labels, folders, strict=True)]


def _labels(paths: Sequence[Path]) -> list[str]:
    """The shortest trailing part of each path that tells the runs apart."""
    parts = [p.resolve().parts for p in paths]
    for n in range(1, max((len(p) for p in parts), default=1) + 1):
        labels = ["/".join(p[-n:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    return [f"{label} #{i + 1}" for i, label in enumerate("/".join(p[-2:]) for p in parts)]


def _figures(run: _Run, tmp: Path, progress: Any) -> None:
    """Fill a run's figures: the PNGs in ``plots/`` where present, else drawn into ``tmp``."""
    from harness import plots

    plots_dir = run.path / plots.PLOTS_DIR
    for row in run.rows:
        key = case_key(row)
        log = run.logs.get(key)
        if log is not None:
            # the run directory holding the log: a sweep's cases live in cells/<cell>/
            paths = plots.case_plot_paths(log.parent.parent / plots.PLOTS_DIR, log)
            if not all(p.is_file() for p in paths.values()):
                try:
                    plots.plot_case(log, tmp)
                    paths = plots.case_plot_paths(tmp, log)
                except Exception as exc:  # a damaged log loses its figures, not the report
                    plots._warn(f"no figures for {log}: {type(exc).__name__}: {exc}")
            run.figures[key] = [(kind, p.read_bytes()) for kind, p in paths.items() if p.is_file()]
        progress.update(1, info=format_key(key))
    suite = plots_dir / plots.SUITE_PNG
    if not suite.is_file() and run.rows:
        by_variant: dict[str, list[dict[str, Any]]] = {}  # a sweep: one bar colour per variant
        for row in run.rows:
            by_variant.setdefault(str(row.get("variant") or run.title), []).append(row)
        suite = plots.plot_error_bars(list(by_variant.items()), tmp / f"{id(run)}-suite.png", title=run.title)
    run.suite_png = suite.read_bytes() if suite.is_file() else None
    curve = plots_dir / plots.LEARNING_CURVE_PNG
    if not curve.is_file():
        csv_path = plots.learning_curve_csv(run.path)
        if csv_path is not None:
            try:
                curve = plots.plot_learning_curve(csv_path, tmp / f"{id(run)}-curve.png")
            except Exception as exc:
                plots._warn(f"no learning curve for {run.path}: {type(exc).__name__}: {exc}")
    run.curve_png = curve.read_bytes() if curve.is_file() else None
    if run.reference is not None and any(q is not None for q in run.ratios.values()):
        groups: dict[str, list[dict[str, Any]]] = {}
        for row in run.with_ratios(run.rows):
            groups.setdefault(str(row.get("variant") or run.title), []).append(row)
        png = plots.plot_error_and_ratio(
            list(groups.items()), tmp / f"{id(run)}-ratio.png", title=f"{run.title}: error and {RATIO_HEADER}"
        )
        run.ratio_png = png.read_bytes()


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.5em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.25em; border-bottom: 1px solid #ddd; padding-bottom: .2em; }
h3 { font-size: 1.05em; margin-bottom: .3em; }
table { border-collapse: collapse; margin: .5em 0 1em; font-size: .9em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: right; }
th { background: #f3f3f3; } td.l, th.l { text-align: left; }
tr.failed td { background: #fde8e8; } td.worse { background: #fde2e2; } td.better { background: #e2f5e2; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(420px, 1fr)); gap: .5em; }
img { max-width: 100%; height: auto; border: 1px solid #eee; }
pre { background: #f7f7f7; padding: .6em; overflow-x: auto; font-size: .8em; }
.meta { color: #666; font-size: .9em; } details { margin: .4em 0; } summary { cursor: pointer; }
"""


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{data}">'


def _pm(row: dict[str, Any], stem: str) -> str:
    return format_mm(row.get(f"{stem}_mean_mm"), row.get(f"{stem}_std_mm"), unit=False)


def _results_table(rows: list[dict[str, Any]], run: _Run | None = None) -> str:
    """The results table; with a ``run`` that has a reference, a last column ``× ref``."""
    sweep = any(r.get("variant") for r in rows)
    ratios = run is not None and run.reference is not None
    head = ["variant"] * sweep + ["trajectory", "scenario", "seed", "status"]
    n_text = len(head)
    head += ["x [mm]", "y [mm]", "z [mm]", "‖Δx‖ [mm]", "max", "rmse"] + [RATIO_HEADER] * ratios
    out = ["<table><tr>" + "".join(f'<th class="{"l" if i < n_text else ""}">{_e(h)}</th>' for i, h in enumerate(head))]
    out[0] += "</tr>"
    for r in rows:
        cls = "" if r.get("status") == "ok" else ' class="failed"'
        cells = [r.get("variant", "")] * sweep + [r["trajectory"], r["scenario"], r["seed"], r.get("status", "")]
        tds = "".join(f'<td class="l">{_e(c)}</td>' for c in cells)
        tds += "".join(f"<td>{_e(_pm(r, s))}</td>" for s in ("ex", "ey", "ez", "e"))
        for c in ("e_max_mm", "e_rmse_mm"):
            tds += f"<td>{_e(f'{r[c]:.2f}' if _finite(r.get(c)) else '-')}</td>"
        if ratios:
            tds += f"<td>{_e(format_ratio(run.ratio(r)))}</td>"  # type: ignore[union-attr]
        out.append(f"<tr{cls}>{tds}</tr>")
        if r.get("status") != "ok" and r.get("error"):
            out.append(f'<tr class="failed"><td class="l" colspan="{len(head)}">{_e(r["error"])}</td></tr>')
    out.append("</table>")
    return "\n".join(out)


def _robustness_html(rows: list[dict[str, Any]]) -> str:
    """Each scenario's error and its ratio to nominal (a run of several scenarios)."""
    from harness.results import robustness_table

    table = robustness_table(rows)
    if table is None:
        return ""
    head, body = table
    out = ["<h3>Robustness: mean error [mm] (ratio to nominal)</h3><table><tr>"]
    out[0] += "".join(f'<th class="{"l" if i == 0 else ""}">{_e(h)}</th>' for i, h in enumerate(head)) + "</tr>"
    for r in body:
        out.append("<tr>" + f'<td class="l">{_e(r[0])}</td>' + "".join(f"<td>{_e(c)}</td>" for c in r[1:]) + "</tr>")
    return "\n".join([*out, "</table>"])


def _comparison_table(runs: list[_Run], tolerance: float) -> str:
    keys: list[Key] = []
    tables = []
    for run in runs:
        t = {case_key(r): r for r in run.rows}
        keys += [k for k in t if k not in keys]
        tables.append(t)
    refs = any(r.reference is not None for r in runs)  # then each run's error gets its × ref beside it
    ref_th = f"<th>{_e(RATIO_HEADER)}</th>" if refs else ""

    def ref_td(run: _Run, key: Key) -> str:
        return f"<td>{_e(format_ratio(run.ratios.get(key)))}</td>" if refs else ""

    head = '<tr><th class="l">case</th>' + f"<th>{_e(runs[0].label)} [mm]</th>" + ref_th
    head += "".join(f"<th>{_e(r.label)} [mm]</th><th>ratio</th>{ref_th}" for r in runs[1:]) + "</tr>"
    out = [f"<table>{head}"]
    for key in keys:
        base = tables[0].get(key)
        tds = f'<td class="l">{_e(format_key(key))}</td><td>{_e(_cell(base))}</td>' + ref_td(runs[0], key)
        for run, t in zip(runs[1:], tables[1:], strict=True):
            row = t.get(key)
            tds += f"<td>{_e(_cell(row))}</td>"
            if _ok(base) and _ok(row):
                r = _ratio(base["e_mean_mm"], row["e_mean_mm"])  # type: ignore[index]
                cls = "worse" if r > 1 + tolerance else "better" if r < 1 - tolerance else ""
                tds += f'<td class="{cls}">{_e("inf" if math.isinf(r) else f"{r:.2f}")}</td>'
            else:
                tds += "<td>n/a</td>"
            tds += ref_td(run, key)
        out.append(f"<tr>{tds}</tr>")
    out.append("</table>")
    return "\n".join(out)


def _run_section(run: _Run, multi: bool) -> str:
    rows = run.rows
    n_ok = sum(r.get("status") == "ok" for r in rows)
    out = [
        f"<section><h2>{_e(run.label + ': ' if multi else '')}{_e(run.title)}</h2>",
        f'<p class="meta">{_e(run.path)} — {len(rows)} case(s), {n_ok} ok, {len(rows) - n_ok} failed</p>',
        _results_table(rows, run),
        _reference_note([run]) if run.reference is not None else "",
        _robustness_html(rows),
    ]
    if run.suite_png:
        out.append(_img(run.suite_png, f"{run.title}: Euclidean error per case"))
    if run.ratio_png:
        out.append(_img(run.ratio_png, f"{run.title}: Euclidean error and ratio to the reference per case"))
    if run.curve_png:
        out.append("<h3>Learning curve</h3>" + _img(run.curve_png, f"{run.title}: learning curve"))
    for row in rows:
        key = case_key(row)
        figs = run.figures.get(key, [])
        ratio = f", {format_ratio(run.ratio(row))} ref" if run.ratio(row) is not None else ""
        out.append(
            f"<details open><summary><b>{_e(format_key(key))}</b> — {_e(_cell(row, unit=True) + ratio)}</summary>"
        )
        if figs:
            out.append('<div class="grid">' + "".join(_img(png, f"{format_key(key)}: {k}") for k, png in figs))
            out.append("</div>")
        else:
            out.append('<p class="meta">no log to draw from</p>')
        out.append("</details>")
    out.append(f"<details><summary>config.toml</summary><pre>{_e(run.config or '(missing)')}</pre></details>")
    out.append(f"<details><summary>env.json</summary><pre>{_e(run.env or '(missing)')}</pre></details>")
    out.append("</section>")
    return "\n".join(out)


def _reference_note(runs: Sequence[_Run]) -> str:
    """What ``× ref`` is, under a table that has it."""
    labels = "; ".join(dict.fromkeys(x for r in runs if r.reference is not None for x in r.reference.labels()))
    found = [q for r in runs for q in r.ratios.values() if q is not None]
    mean = f" Geometric mean over the {len(found)} ratios: {format_ratio(geometric_ratio(found))}." if found else ""
    return (
        f"<p class=\"meta\">{_e(RATIO_HEADER)}: each case's Euclidean mean error over the reference's "
        f"({_e(labels)}) for the same robot, suite, case, scenario and seed; {_e(NO_RATIO)} where the reference "
        f"has no result for it or either failed.{_e(mean)}</p>"
    )


def render_html(
    runs: list[_Run],
    tolerance: float = DEFAULT_TOLERANCE,
    overlay_png: bytes | None = None,
    ratio_png: bytes | None = None,
) -> str:
    """The report page: everything inline (CSS, base64 PNGs), every text escaped."""
    from harness import __version__

    multi = len(runs) > 1
    title = "harness report: " + (f"{len(runs)} runs" if multi else runs[0].title)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f'<p class="meta">harness {_e(__version__)}, generated {_e(stamp)}. Errors in mm, mean ± population '
        "std over the scored steps (thesis Eqs. 6.14, 6.15).</p>",
    ]
    if multi:
        parts.append("<h2>Comparison</h2>")
        parts.append(
            f'<p class="meta">Euclidean error per case; ratio to the first run ({_e(runs[0].label)}), '
            f"coloured beyond {100 * tolerance:g} %.</p>"
        )
        parts.append(_comparison_table(runs, tolerance))
        if any(r.reference is not None for r in runs):
            parts.append(_reference_note(runs))
        if overlay_png:
            parts.append(_img(overlay_png, "Euclidean error per case, all runs"))
        if ratio_png:
            parts.append(_img(ratio_png, "Euclidean error and ratio to the reference per case, all runs"))
    parts += [_run_section(run, multi) for run in runs]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(
    run_dirs: Sequence[Path],
    out: Path | None = None,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    progress: bool = True,
    reference: Reference | Path | None = None,
) -> Path:
    """Write ``report.html`` for one or more run directories; return its path.

    ``out`` defaults to ``RUN_DIR/report.html`` for one run and ``./report.html`` for
    several. The run directories are only read: missing figures are drawn elsewhere.
    ``reference`` (a ``Reference`` or the run or sweep directory ``--reference`` names)
    gives every case a ratio to it; without one, the results of controllers tagged
    ``reference`` in the runs do (each run's own first, then the others').
    """
    from harness import _atomic, plots
    from harness.progress import Progress

    if not run_dirs:
        raise UserError("give at least one run directory")
    runs = [_load_run(Path(p)) for p in run_dirs]
    for run, label in zip(runs, _run_labels(runs), strict=True):
        run.label = label
    if reference is not None and not isinstance(reference, Reference):
        reference = load_reference(reference)
    _set_references(runs, reference)
    if out is None:
        out = runs[0].path / "report.html" if len(runs) == 1 else Path("report.html")
    check_out(out)  # before the figures are drawn: they are most of the work
    total = sum(len(r.rows) for r in runs)
    with (
        tempfile.TemporaryDirectory(prefix="harness-report-") as tmp,
        Progress(total, "report", enabled=progress) as bar,
    ):
        tmp_dir = Path(tmp)
        for i, run in enumerate(runs):
            sub = tmp_dir / str(i)
            sub.mkdir()
            _figures(run, sub, bar)
        overlay = None
        if len(runs) > 1:
            png = plots.plot_error_bars(
                [(r.label, r.rows) for r in runs], tmp_dir / "overlay.png", title="Euclidean error per case"
            )
            overlay = png.read_bytes()
        ratio_png = None
        if len(runs) > 1 and any(q is not None for r in runs for q in r.ratios.values()):
            png = plots.plot_error_and_ratio(
                [(r.label, r.with_ratios(r.rows)) for r in runs],
                tmp_dir / "overlay-ratio.png",
                title=f"Euclidean error and {RATIO_HEADER} per case",
            )
            ratio_png = png.read_bytes()
        page = render_html(runs, tolerance, overlay, ratio_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    _atomic.write_text(out, page)
    return out


def _set_references(runs: list[_Run], reference: Reference | None) -> None:
    """Each run's reference and every case's ratio to it (``reference`` for all, else the
    tagged reference controllers' results: the run's own first, then those of every run)."""
    settings = [run_robot_settings(r.path) for r in runs]
    if reference is None:
        own = [tagged_reference(r.rows, s) for r, s in zip(runs, settings, strict=True)]
        pooled = merged(own)
        refs = [chained(o, pooled) for o in own]
    else:
        refs = [reference] * len(runs)
    for run, ref, s in zip(runs, refs, settings, strict=True):
        run.reference = ref
        run.ratios = {case_key(r): ref.ratio(r, s) for r in run.rows} if ref is not None else {}


def check_out(out: Path) -> None:
    """Refuse, before any work, a report file that cannot be written: a folder in its place,
    a parent that is a file, or a folder no file can be made in (read-only, or a file
    system such as /proc: tried with a file made and removed at once, as the mode bits do
    not tell, for root or on a read-only mount)."""
    from harness import _atomic

    _atomic.check_writable(out)
    folder = next((q for q in (out.parent, *out.parent.parents) if q.exists()), Path("."))
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".harness-report-", suffix=".tmp")
    except OSError as exc:
        raise UserError(f"cannot write {out}: {folder}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)


# --------------------------------------------------------------------------- CLI


def _cmd_report(args: argparse.Namespace) -> int:
    from harness.compare import parse_tolerance

    if args.out is not None:
        check_out(args.out)
    tolerance = parse_tolerance(args.tolerance)
    reference = load_reference(args.reference) if args.reference is not None else None
    path = write_report(args.run_dirs, args.out, tolerance=tolerance, progress=not args.quiet, reference=reference)
    print(f"report: {path}")
    return 0


def register(sub: Any) -> dict[str, Callable[[argparse.Namespace], int]]:
    """Add ``report`` to the ``harness`` subcommands; return its handler."""
    rp = sub.add_parser("report", help="write a self-contained report.html for one or more run directories")
    rp.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR", help="run directories (the first is the base)")
    rp.add_argument("--out", type=Path, help="output file (default RUN_DIR/report.html, or ./report.html for several)")
    rp.add_argument("--tolerance", default="10%", help="ratios coloured beyond this change (default 10%%)")
    rp.add_argument(
        "--reference",
        type=Path,
        metavar="DIR",
        help="a run or sweep directory whose results (any controller's) are the reference: every case's error "
        "is also shown, and plotted, as a ratio to it (× ref), matched by robot, suite, case, scenario and seed "
        "(default: the results of controllers tagged 'reference' in the runs, if any)",
    )
    rp.add_argument("--quiet", action="store_true", help="no progress lines")
    return {"report": _cmd_report}
