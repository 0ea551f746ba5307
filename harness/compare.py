"""``harness compare`` and ``harness check``: the CI gate on tracking errors.

Cases of two runs are matched by (trajectory, scenario, sweep variant); the seeds of a
case are its samples. A case is flagged as in asv's ``asv compare``:

- ``+`` worse: the mean Euclidean error grew by more than the tolerance,
  ``max(tolerance x before, tolerance_mm)``, and, when both runs have two or more seeds,
  significantly so (one-sided Welch t-test at ``alpha``; seeds that give identical
  errors make the difference exact; with one seed a side there is no spread to test,
  and the tolerance alone decides). Not a rank test, as asv uses: with the 3-5 seeds a
  CI job affords, Mann-Whitney U cannot reach 5 % (3 against 3: p >= 0.05);
- ``-`` better, the same the other way;
- ``!`` a seed failed in the new run while every seed of the base run worked;
- ``x`` the new run has fewer seeds of the case than the base run, or none (it was cut
  short, or lost cases: a regression for the gate unless ``--allow-missing``), or the
  case is only in the new run. The seeds themselves need not be the same: reruns with
  other seeds are new samples of the same case.
- blank: no change beyond noise and tolerance.

The table shows each case's mean over seeds and, with two or more seeds, its 95 %
confidence interval (Student's t); with one seed, the mean and the std over the steps.
``--junit FILE`` writes one JUnit test case per suite case for CI dashboards.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

from harness.argtypes import nonempty_path
from harness.errors import UserError
from harness.results import load_results

DEFAULT_TOLERANCE = 0.10  # like asv compare's factor 1.1
DEFAULT_ALPHA = 0.05
GroupKey = tuple[str, str, str]  # trajectory, scenario, variant


def parse_tolerance(text: str | float) -> float:
    """``"5%"`` or ``0.05`` -> 0.05; a negative, NaN or unreadable one is a ``UserError``."""
    raw = str(text).strip()
    try:
        value = float(raw[:-1]) / 100.0 if raw.endswith("%") else float(raw)
    except ValueError:
        raise UserError(f"--tolerance must be a fraction or a percentage (0.05 or 5%), got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise UserError(f"--tolerance must be at least 0, got {text!r}")
    return value


def _ok(row: dict[str, Any]) -> bool:
    v = row.get("e_mean_mm")
    return row.get("status") == "ok" and isinstance(v, float) and math.isfinite(v)


@dataclass
class Side:
    """One run's rows of a case, one per seed."""

    rows: dict[int, dict[str, Any]] = field(default_factory=dict)

    @property
    def values(self) -> list[float]:
        """The mean Euclidean error of every seed that ran to the end, mm."""
        return [r["e_mean_mm"] for _, r in sorted(self.rows.items()) if _ok(r)]

    @property
    def mean(self) -> float:
        return statistics.fmean(self.values) if self.values else math.nan

    def interval(self) -> tuple[float, float] | None:
        """The 95 % confidence interval of the mean over seeds (Student's t), or None."""
        v = self.values
        if len(v) < 2:
            return None
        from scipy import stats

        half = stats.t.ppf(0.975, len(v) - 1) * statistics.stdev(v) / math.sqrt(len(v))
        m = statistics.fmean(v)
        return m - half, m + half

    def cell(self) -> str:
        """The table cell: mean [95 % interval] over seeds, or mean ± std of one seed."""
        if not self.rows:
            return "n/a"
        if not self.values:
            return "failed"
        ci = self.interval()
        if ci is not None:
            return f"{_num(self.mean)} [{_num(ci[0])}, {_num(ci[1])}] mm"
        row = next(r for _, r in sorted(self.rows.items()) if _ok(r))
        std = row.get("e_std_mm")
        return f"{_num(self.mean)}" + (f"±{_num(std)}" if isinstance(std, float) else "") + " mm"


def _num(v: float) -> str:
    """Three significant digits."""
    if not math.isfinite(v):
        return "n/a"
    digits = min(max(2 - math.floor(math.log10(abs(v))) if v else 2, 0), 6)
    return f"{v:.{digits}f}"


@dataclass
class Comparison:
    """One suite case of ``harness compare`` (all its seeds), before and after."""

    key: GroupKey
    before: Side
    after: Side
    change: str = " "  # "+", "-", "!", "x" or " "
    p_value: float | None = None

    @property
    def ratio(self) -> float | None:
        b, a = self.before.mean, self.after.mean
        if not (math.isfinite(b) and math.isfinite(a)):
            return None
        return 1.0 if a == b == 0 else math.inf if b == 0 else a / b

    @property
    def worse(self) -> bool:
        """Got worse beyond tolerance and noise, or failed where it used to work."""
        return self.change in ("+", "!")

    @property
    def missing(self) -> bool:
        """The new run has fewer seeds of this case than the base run."""
        return len(self.after.rows) < len(self.before.rows)

    @property
    def name(self) -> str:
        """``circle-v1 (nominal, seed 0)``; several seeds: ``(nominal, seeds 0-4)``; in a
        sweep prefixed with the variant."""
        traj, scen, variant = self.key
        seeds = sorted(set(self.before.rows) | set(self.after.rows))
        if len(seeds) == 1:
            which = f"seed {seeds[0]}"
        elif seeds == list(range(seeds[0], seeds[-1] + 1)):
            which = f"seeds {seeds[0]}-{seeds[-1]}"
        else:
            which = "seeds " + ",".join(map(str, seeds))
        return (f"{variant}: " if variant else "") + f"{traj} ({scen}, {which})"


def _groups(rows: Sequence[dict[str, Any]]) -> dict[GroupKey, Side]:
    out: dict[GroupKey, Side] = {}
    for r in rows:
        key = (str(r["trajectory"]), str(r["scenario"]), str(r.get("variant") or ""))
        out.setdefault(key, Side()).rows[int(r["seed"])] = r
    return out


def _judge(c: Comparison, tolerance: float, tolerance_mm: float, alpha: float) -> None:
    """Set ``c.change`` (and ``c.p_value``) by the rules of the module docstring."""
    b, a = c.before, c.after
    if not b.rows or c.missing:
        c.change = "x"
        return
    if all(_ok(r) for r in b.rows.values()) and not all(_ok(r) for r in a.rows.values()):
        c.change = "!"
        return
    if not b.values or not a.values:
        c.change = "-" if a.values else " "  # it used to fail and now works
        return
    tol = max(tolerance * b.mean, tolerance_mm)
    diff = a.mean - b.mean
    if abs(diff) <= tol:
        return
    if len(b.values) >= 2 and len(a.values) >= 2:
        c.p_value = _p_value(a.values, b.values, "greater" if diff > 0 else "less")
        if c.p_value >= alpha:
            return
    c.change = "+" if diff > 0 else "-"


def _p_value(after: list[float], before: list[float], side: str) -> float:
    """One-sided Welch t-test of ``after`` against ``before``; 0 when neither has spread."""
    if statistics.pstdev(after) == 0 and statistics.pstdev(before) == 0:
        return 0.0  # deterministic seeds: the difference is exact
    from scipy import stats

    return float(stats.ttest_ind(after, before, equal_var=False, alternative=side).pvalue)


def compare_rows(
    base: Sequence[dict[str, Any]],
    new: Sequence[dict[str, Any]],
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    tolerance_mm: float = 0.0,
    alpha: float = DEFAULT_ALPHA,
) -> list[Comparison]:
    """Match cases (base order, then cases only in ``new``) and mark each change."""
    if not (0 < alpha < 1):
        raise UserError(f"--alpha must be in (0, 1), got {alpha}")
    if not (math.isfinite(tolerance_mm) and tolerance_mm >= 0):
        raise UserError(f"--tolerance-mm must be at least 0, got {tolerance_mm}")
    b, n = _groups(base), _groups(new)
    out = []
    for key in list(b) + [k for k in n if k not in b]:
        c = Comparison(key, b.get(key, Side()), n.get(key, Side()))
        _judge(c, tolerance, tolerance_mm, alpha)
        out.append(c)
    return out


def compared(comps: list[Comparison]) -> int:
    """How many cases both runs hold: what the gate actually compared."""
    return sum(bool(c.before.rows and c.after.rows) for c in comps)


def regressed(comps: list[Comparison], allow_missing: bool = False) -> bool:
    """What the gate fails on: a case worse or failed, missing unless allowed, or no case
    in both runs at all (an empty or disjoint comparison proves nothing)."""
    return not compared(comps) or any(c.worse or (c.missing and not allow_missing) for c in comps)


def _identity(run: Path, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """What a run measured, beyond its cases' names: its suites and robots (from the rows),
    its controllers, and each case's trajectory and parameters (from ``config.toml``)."""
    import tomllib

    out: dict[str, Any] = {
        col: sorted({str(r[col]) for r in rows if r.get(col)}) for col in ("suite", "robot", "controller")
    }
    cases: dict[str, str] = {}
    config = (run if run.is_dir() else run.parent) / "config.toml"
    try:
        listed = tomllib.loads(config.read_text()).get("cases", [])
        for case in listed if isinstance(listed, list) else []:
            if isinstance(case, dict) and "name" in case:
                what = {"trajectory": case.get("trajectory"), "params": case.get("params", {})}
                cases[str(case["name"])] = json.dumps(what, sort_keys=True, default=str)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, AttributeError):
        pass  # a sweep, or a run without its config: the rows still name suite and robot
    out["cases"] = cases
    return out


def check_same_benchmark(
    base: Path, new: Path, base_rows: Sequence[dict[str, Any]], new_rows: Sequence[dict[str, Any]]
) -> list[str]:
    """Refuse (``UserError``) two runs of different benchmarks: other robots, other suites,
    or a case of the same name with another trajectory or parameters. Return warnings for
    what may differ on purpose (another controller)."""
    b, n = _identity(base, base_rows), _identity(new, new_rows)
    hint = "; pass --allow-different to compare them anyway"
    for col, what in (("robot", "robots"), ("suite", "suites")):
        if b[col] and n[col] and b[col] != n[col]:
            raise UserError(
                f"{base} and {new} ran on different {what} ({', '.join(b[col])} against {', '.join(n[col])}){hint}"
            )
    for name in sorted(set(b["cases"]) & set(n["cases"])):
        if b["cases"][name] != n["cases"][name]:
            raise UserError(
                f"case {name!r} is another trajectory in {new} ({n['cases'][name]} against {b['cases'][name]}){hint}"
            )
    if b["controller"] and n["controller"] and b["controller"] != n["controller"]:
        return [f"comparing controller {', '.join(n['controller'])} against {', '.join(b['controller'])}'s baseline"]
    return []


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def _tolerance_text(tolerance: float, tolerance_mm: float) -> str:
    return f"{100 * tolerance:g} %" + (f" or {tolerance_mm:g} mm" if tolerance_mm else "")


def compare_markdown(
    base_dir: Path,
    new_dir: Path,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    tolerance_mm: float = 0.0,
    alpha: float = DEFAULT_ALPHA,
    only_changed: bool = False,
    allow_missing: bool = False,
    allow_different: bool = False,
    warn: Callable[[str], None] | None = None,
) -> tuple[str, list[Comparison]]:
    """The Markdown of ``harness compare`` and every comparison (shown or not).

    Runs of different benchmarks are refused unless ``allow_different``; ``warn`` is told
    what may differ on purpose (another controller)."""
    base_rows, new_rows = load_results(base_dir), load_results(new_dir)
    if not allow_different:
        for line in check_same_benchmark(base_dir, new_dir, base_rows, new_rows):
            if warn is not None:
                warn(line)
    comps = compare_rows(base_rows, new_rows, tolerance=tolerance, tolerance_mm=tolerance_mm, alpha=alpha)
    lines = ["| Change | Before | After | Ratio | Case |", "|:------:|-------:|------:|------:|:-----|"]
    for c in comps:
        if only_changed and c.change == " ":
            continue
        r = "n/a" if c.ratio is None else "inf" if math.isinf(c.ratio) else f"{c.ratio:.2f}"
        lines.append(f"| {c.change} | {c.before.cell()} | {c.after.cell()} | {r} | {_md(c.name)} |")
    worse = sum(c.worse for c in comps)
    better = sum(c.change == "-" for c in comps)
    missing = sum(c.missing for c in comps)
    new_only = sum(not c.before.rows for c in comps)
    same = len(comps) - worse - better - missing - new_only
    summary = (
        f"Euclidean tracking error (Eq. 6.15), mean over seeds [95 % interval]. Before: `{_md(str(base_dir))}`; "
        f"after: `{_md(str(new_dir))}`. Tolerance {_tolerance_text(tolerance, tolerance_mm)}, alpha {alpha:g}: "
        f"{worse} worse, {better} better, {same} unchanged"
        + (f", {missing} missing from the new run" if missing else "")
        + (f", {new_only} only in the new run" if new_only else "")
        + "."
    )
    lost = missing and not allow_missing
    if not compared(comps):
        verdict = "NOTHING COMPARED: no case is in both runs."
    elif worse:
        verdict = "ERRORS INCREASED."
    else:
        verdict = "CASES MISSING FROM THE NEW RUN." if lost else "No case got worse."
    return "\n".join([*lines, "", summary, "", verdict]) + "\n", comps


def junit_xml(comps: list[Comparison], suite: str = "harness", allow_missing: bool = False) -> str:
    """JUnit XML: one test case per suite case; a regression is a failure with its numbers."""
    cases = []
    for c in comps:
        body = ""
        if c.worse or (c.missing and not allow_missing):
            why = {"+": "error increased", "!": "failed in the new run"}.get(c.change, "missing from the new run")
            detail = f"before {c.before.cell()}, after {c.after.cell()}" + (
                f", p = {c.p_value:.3g}" if c.p_value is not None else ""
            )
            body = f"<failure message={quoteattr(why)}>{escape(detail)}</failure>"
        cases.append(f"  <testcase classname={quoteattr(suite)} name={quoteattr(c.name)}>{body}</testcase>")
    if not compared(comps):  # a dashboard must not show an empty comparison as green
        why = "no case is in both runs: nothing was compared"
        body = f"<failure message={quoteattr(why)}>{escape(why)}</failure>"
        cases.append(f"  <testcase classname={quoteattr(suite)} name={quoteattr('cases compared')}>{body}</testcase>")
    failures = sum(1 for x in cases if "<failure" in x)
    head = f'<testsuite name={quoteattr(suite)} tests="{len(cases)}" failures="{failures}">'
    return '<?xml version="1.0" encoding="utf-8"?>\n' + "\n".join([head, *cases, "</testsuite>"]) + "\n"


def write_junit(path: Path, comps: list[Comparison], suite: str, allow_missing: bool) -> None:
    from harness import _atomic

    _atomic.write_text(path, junit_xml(comps, suite, allow_missing))


# --------------------------------------------------------------------------- CLI


def _warn(line: str) -> None:
    import sys

    print(f"harness: warning: {line}", file=sys.stderr)


def _gate(args: argparse.Namespace, base: Path, new: Path) -> int:
    """Print the comparison, write the JUnit file, and the gate's exit code."""
    text, comps = compare_markdown(
        base,
        new,
        tolerance=parse_tolerance(args.tolerance),
        tolerance_mm=args.tolerance_mm,
        alpha=args.alpha,
        only_changed=args.only_changed,
        allow_missing=args.allow_missing,
        allow_different=args.allow_different,
        warn=_warn,
    )
    print(text, end="")
    if args.junit is not None:
        write_junit(args.junit, comps, re.sub(r"\s+", "_", str(new)), args.allow_missing)
    if not compared(comps):  # nothing compared is never a pass, whatever else was asked
        return 1
    return 1 if getattr(args, "fail_on_regression", True) and regressed(comps, args.allow_missing) else 0


def _cmd_compare(args: argparse.Namespace) -> int:
    if args.junit is not None:
        from harness import _atomic

        _atomic.check_writable(args.junit)
    return _gate(args, args.base, args.new)


def _cmd_check(args: argparse.Namespace) -> int:
    """Run what the baseline ran (its suite, seeds, scenarios) with this controller and
    robot, then gate on the comparison (exit 1 on a regression)."""
    from harness import _atomic, runner
    from harness.cli import _confirm, _finish, _parse_sets

    if args.junit is not None:
        _atomic.check_writable(args.junit)
    # Everything the gate will read or parse is checked before the suite runs (minutes).
    compare_rows([], [], tolerance=parse_tolerance(args.tolerance), tolerance_mm=args.tolerance_mm, alpha=args.alpha)
    base = runner.read_config(args.baseline)
    baseline = args.baseline.parent if args.baseline.name == "config.toml" else args.baseline
    base_rows = load_results(baseline)
    if not base_rows:
        raise UserError(f"{baseline} holds no case (an interrupted run?): there is nothing to gate against")
    request = runner.RunRequest(
        suite=base.suite,
        controller=args.controller,
        robot=args.robot,
        controller_config=_parse_sets(args.sets, "--set"),
        robot_config=_parse_sets(args.robot_sets, "--robot-set"),
        seeds=base.resolved_seeds(),
        scenarios=base.resolved_scenarios(),
        train=not args.no_train,
        artifact=args.artifact,
    )
    run_dir, results = runner.run(request, args.out, progress=not args.quiet, confirm=_confirm(False))
    _finish(run_dir, results, plots=False, quiet=args.quiet)
    print()
    return _gate(args, baseline, run_dir)


def _gate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tolerance", default="10%", help="relative tolerance of a change: 5%% or 0.05 (default 10%%)")
    p.add_argument("--tolerance-mm", type=float, default=0.0, help="absolute tolerance in mm (default 0)")
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA, help="significance with several seeds (0.05)")
    p.add_argument("--allow-missing", action="store_true", help="cases missing from the new run are no regression")
    p.add_argument(
        "--allow-different",
        action="store_true",
        help="compare runs of other robots, suites or trajectory parameters (refused otherwise)",
    )
    p.add_argument("--only-changed", action="store_true", help="list only the flagged cases")
    p.add_argument("--junit", type=Path, metavar="FILE", help="also write JUnit XML, one test case per suite case")


def register(sub: Any) -> dict[str, Callable[[argparse.Namespace], int]]:
    """Add ``compare`` and ``check`` to the ``harness`` subcommands; return their handlers."""
    cp = sub.add_parser("compare", help="Markdown table of the tracking error per case, base vs new (asv style)")
    cp.add_argument("base", type=nonempty_path, metavar="BASE_RUN", help="the run (or sweep) to compare against")
    cp.add_argument("new", type=nonempty_path, metavar="NEW_RUN", help="the new run")
    cp.add_argument(
        "--fail-on-regression", action="store_true", help="exit 1 when a case got worse, failed, or is missing"
    )
    _gate_args(cp)

    ck = sub.add_parser("check", help="run a baseline's suite with a controller and robot, and gate on the errors")
    ck.add_argument("baseline", type=Path, metavar="BASELINE_DIR", help="a committed run directory (its config.toml)")
    ck.add_argument("--controller", required=True)
    ck.add_argument("--robot", required=True)
    ck.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="controller setting")
    ck.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot setting")
    ck.add_argument("--artifact", type=Path, help="use this trained artifact instead of the cache")
    ck.add_argument("--no-train", action="store_true", help="fail instead of training")
    ck.add_argument("--out", type=nonempty_path, help="run directory of the new run (new or empty)")
    ck.add_argument("--quiet", action="store_true")
    _gate_args(ck)
    return {"compare": _cmd_compare, "check": _cmd_check}
