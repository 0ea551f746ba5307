"""``harness compare`` and ``harness check``: the CI gate on tracking errors.

Cases of two runs are matched by (trajectory, scenario, sweep variant); the seeds of a
case are its samples, and each seed of a trained controller is its own training, which
moves every case of the suite together. The gate works on the log scale
(``harness.stats``): a case's value is the geometric mean of its seeds' errors, its
interval a ratio band that stays positive, a change a ratio. A change counts only when
it is over the relative tolerance *and* over ``--tolerance-mm`` (a floor: changes of a
few micrometres on a tiny error are no regression). Each case is flagged as in asv's
``asv compare``:

- ``+`` worse: over the tolerances and, when the runs hold two or more seeds of the
  case, significantly so: a one-sided t-test of the log ratio against the case's seed
  spread pooled over both runs, at ``alpha`` divided by the number of rows tested
  (Bonferroni: a reseed fails the gate at most ``alpha`` of the time; seeds that give
  identical errors make the difference exact). Not a rank test, as asv uses: with the
  3-5 seeds a CI job affords, Mann-Whitney U cannot reach 5 %;
- ``-`` better, the same the other way;
- ``?`` over the tolerance, but not judged: one seed a side of a trained controller, whose
  reseed alone moves a case by up to half (the suite row below judges instead);
- ``!`` a seed failed in the new run while every seed of the base run worked;
- ``x`` the new run has fewer seeds of the case than the base run, or none (it was cut
  short, or lost cases: a regression for the gate unless ``--allow-missing``), or the
  case is only in the new run. The seeds themselves need not be the same.
- blank: no change beyond noise and tolerance.

A last row, ``all cases``, judges the suite as a whole: per seed the geometric mean over
the cases both runs hold, tested the same way against the spread of those seed means,
which is where a training seed shows. With one seed a side there is no spread: an
untrained controller's cases are judged by the tolerances alone, a trained one's suite
row against at least ``ONE_SEED_TOLERANCE``, with a warning. The summary states the
smallest ratio the gate detects at the seeds it was given.
``--junit FILE`` writes one JUnit test case per suite case for CI dashboards.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

from harness import stats
from harness.argtypes import nonempty_path
from harness.errors import UserError
from harness.results import (
    NO_RATIO,
    RATIO_HEADER,
    Reference,
    RobotSettings,
    chained,
    format_ratio,
    geometric_ratio,
    load_reference,
    load_results,
    run_robot_settings,
    tagged_reference,
)
from harness.stats import DEFAULT_TOLERANCE  # one default: the gate, the report, the pytest plugin

DEFAULT_ALPHA = 0.05
# The suite row's tolerance with one seed a side of a trained controller. Reseeds of `id`
# on i-support's standard suite move single cases by up to 1.5x but the suite's geometric
# mean far less: at 25 %, 1 % of reseed pairs of seeds 0-9 were flagged and 1.5x was
# flagged in 94.5 % of them (docs/reports.md, benchmarks/gate_power.py).
ONE_SEED_TOLERANCE = 0.25
GroupKey = tuple[str, str, str]  # trajectory, scenario, variant
SUITE_ROW = "all cases"


def parse_tolerance(text: str | float) -> float:
    """``"5%"`` or ``0.05`` -> 0.05. A bare number of 1 or more (``5``: 500 %?), a
    negative, NaN or unreadable one is a ``UserError``."""
    raw = str(text).strip()
    try:
        value = float(raw[:-1]) / 100.0 if raw.endswith("%") else float(raw)
    except ValueError:
        raise UserError(f"--tolerance must be a fraction or a percentage (0.05 or 5%), got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise UserError(f"--tolerance must be at least 0, got {text!r}")
    if not raw.endswith("%") and value >= 1:
        raise UserError(
            f"--tolerance {raw} would be {100 * value:g} %: write a percentage ({raw}%) or a fraction below 1"
        )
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
        """The geometric mean over seeds, mm."""
        return stats.geometric_mean(self.values)

    def interval(self) -> tuple[float, float] | None:
        """The 95 % interval of the geometric mean over seeds (log scale), or None."""
        return stats.log_interval(self.values)

    def cell(self) -> str:
        """The table cell: geometric mean [95 % interval] over seeds, or one seed's error."""
        if not self.rows:
            return "n/a"
        if not self.values:
            return "failed"
        ci = self.interval()
        if ci is not None:
            return f"{_num(self.mean)} [{_num(ci[0])}, {_num(ci[1])}] mm"
        return f"{_num(self.mean)} mm"


def _num(v: float) -> str:
    """Three significant digits."""
    if not math.isfinite(v):
        return "n/a"
    digits = min(max(2 - math.floor(math.log10(abs(v))) if v else 2, 0), 6)
    return f"{v:.{digits}f}"


def _seeds(seeds: Sequence[int]) -> str:
    """``seed 0``, ``seeds 0-4``, ``seeds 0,2,7``."""
    s = sorted(seeds)
    if len(s) == 1:
        return f"seed {s[0]}"
    if s == list(range(s[0], s[-1] + 1)):
        return f"seeds {s[0]}-{s[-1]}"
    return "seeds " + ",".join(map(str, s))


@dataclass
class Comparison:
    """One suite case of ``harness compare`` (all its seeds), before and after; or, with
    ``suite``, the row of the whole suite (per seed, the geometric mean over the cases)."""

    key: GroupKey
    before: Side
    after: Side
    change: str = " "  # "+", "-", "?", "!", "x" or " "
    p_value: float | None = None
    suite: bool = False
    before_ref: float | None = None  # × ref: geometric mean over seeds of the ratios (None: no reference)
    after_ref: float | None = None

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
        return not self.suite and len(self.after.rows) < len(self.before.rows)

    @property
    def name(self) -> str:
        """``circle-v1 (nominal, seeds 0-4)``; other seeds in the new run: ``(nominal,
        seeds 0-4 against seeds 5-9)``; in a sweep prefixed with the variant."""
        traj, scen, variant = self.key
        b, a = sorted(self.before.rows), sorted(self.after.rows)
        which = f"{_seeds(b)} against {_seeds(a)}" if a and b and a != b else _seeds(b or a)
        if self.suite:
            return f"{SUITE_ROW} ({which}, geometric mean)"
        return (f"{variant}: " if variant else "") + f"{traj} ({scen}, {which})"


def _groups(rows: Sequence[dict[str, Any]]) -> dict[GroupKey, Side]:
    out: dict[GroupKey, Side] = {}
    for r in rows:
        key = (str(r["trajectory"]), str(r["scenario"]), str(r.get("variant") or ""))
        out.setdefault(key, Side()).rows[int(r["seed"])] = r
    return out


@dataclass(frozen=True)
class Rule:
    """How the gate judges a comparison: the tolerances, the significance, and the seed
    spreads it found (``case`` over cases, ``seed`` over the suite's seed means)."""

    tolerance: float
    tolerance_mm: float
    alpha: float
    case: stats.Spread
    seed: stats.Spread
    trained: bool
    tests: int = 1
    """How many rows are tested (cases both runs hold, and the suite row): each is tested
    at ``alpha / tests`` (Bonferroni), so a reseed fails the whole gate at most ``alpha``."""

    @property
    def one_seed(self) -> bool:
        """No seed spread to test against: one seed a side in every case."""
        return not self.case.known

    @property
    def suite_tolerance(self) -> float:
        """The suite row's tolerance: with one seed a side of a trained controller, at least
        ``ONE_SEED_TOLERANCE``."""
        return max(self.tolerance, ONE_SEED_TOLERANCE) if self.one_seed and self.trained else self.tolerance


def own_spread(c: Comparison) -> stats.Spread:
    """A case's seed spread, pooled over its two runs (cases differ: a fast turn spreads
    more over trainings than a slow one)."""
    return stats.pooled([c.before.values, c.after.values])


def _judge(c: Comparison, rule: Rule) -> None:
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
    tolerance = rule.suite_tolerance if c.suite else rule.tolerance
    ratio = a.mean / b.mean if b.mean > 0 else math.inf
    over = ratio > 1 + tolerance or ratio < 1 / (1 + tolerance)
    if not over or abs(a.mean - b.mean) <= rule.tolerance_mm:
        return
    spread = rule.seed if c.suite else own_spread(c)
    side = "greater" if ratio > 1 else "less"
    if spread.known:
        se = spread.sd * math.sqrt(1 / len(a.values) + 1 / len(b.values))
        c.p_value = stats.p_worse(math.log(ratio), se, spread.df, side)
        if c.p_value >= rule.alpha / rule.tests:
            return
    elif rule.trained and not c.suite:
        c.change = "?"  # one seed a side of a trained controller: the suite row judges
        return
    c.change = "+" if ratio > 1 else "-"


def _suite_row(cases: list[Comparison]) -> Comparison | None:
    """Per seed, the geometric mean over the cases both runs hold with that seed's
    error, for the seeds that have all of them (None under two such cases)."""
    both = [c for c in cases if c.before.values and c.after.values]
    if len(both) < 2:
        return None

    def side(pick: Callable[[Comparison], Side]) -> Side:
        seeds = set.intersection(*({s for s, r in pick(c).rows.items() if _ok(r)} for c in both))
        rows = {
            s: {"status": "ok", "e_mean_mm": stats.geometric_mean([pick(c).rows[s]["e_mean_mm"] for c in both])}
            for s in sorted(seeds)
        }
        return Side(rows)

    return Comparison(("", "", ""), side(lambda c: c.before), side(lambda c: c.after), suite=True)


def compare_rows(base: Sequence[dict[str, Any]], new: Sequence[dict[str, Any]], **options: Any) -> list[Comparison]:
    """Match cases (base order, then cases only in ``new``), then the suite row, and mark
    each change (the options of ``judged``)."""
    return judged(base, new, **options)[0]


def judged(
    base: Sequence[dict[str, Any]],
    new: Sequence[dict[str, Any]],
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    tolerance_mm: float = 0.0,
    alpha: float = DEFAULT_ALPHA,
    trained: bool = False,
) -> tuple[list[Comparison], Rule]:
    """``compare_rows`` with the rule it judged by. ``trained``: the runs' seeds are
    trainings (see ``Rule``)."""
    if not (0 < alpha < 1):
        raise UserError(f"--alpha must be in (0, 1), got {alpha}")
    if not (math.isfinite(tolerance_mm) and tolerance_mm >= 0):
        raise UserError(f"--tolerance-mm must be at least 0, got {tolerance_mm}")
    b, n = _groups(base), _groups(new)
    cases = [Comparison(key, b.get(key, Side()), n.get(key, Side())) for key in list(b) + [k for k in n if k not in b]]
    both = [c for c in cases if c.before.values and c.after.values]
    suite = _suite_row(cases)
    rule = Rule(
        tolerance,
        tolerance_mm,
        alpha,
        case=stats.pooled([v for c in both for v in (c.before.values, c.after.values)]),
        seed=stats.pooled([suite.before.values, suite.after.values]) if suite else stats.Spread(math.nan, 0),
        trained=trained,
        tests=max(len(both) + (suite is not None), 1),
    )
    out = [*cases, *([suite] if suite else [])]
    for c in out:
        _judge(c, rule)
    return out, rule


def compared(comps: list[Comparison]) -> int:
    """How many cases both runs hold: what the gate actually compared."""
    return sum(bool(c.before.rows and c.after.rows) for c in comps if not c.suite)


def regressed(comps: list[Comparison], allow_missing: bool = False) -> bool:
    """What the gate fails on: a case (or the suite) worse or failed, missing unless
    allowed, or no case in both runs at all (an empty or disjoint comparison proves nothing)."""
    return not compared(comps) or any(c.worse or (c.missing and not allow_missing) for c in comps)


def _identity(run: Path, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """What a run measured, beyond its cases' names: its suites and robots (from the rows),
    its controllers, and each case's trajectory and parameters (from ``config.toml``)."""
    import tomllib

    out: dict[str, Any] = {
        col: sorted({str(r[col]) for r in rows if r.get(col)}) for col in ("suite", "robot", "controller")
    }
    cases: dict[str, str] = {}
    out["trained"] = False
    config = (run if run.is_dir() else run.parent) / "config.toml"
    try:
        data = tomllib.loads(config.read_text())
        listed = data.get("cases", [])
        run_table = data.get("run", {})
        # A run that used trained artifacts records them: each of its seeds is a training.
        out["trained"] = isinstance(run_table, dict) and any(k in run_table for k in ("artifact", "given_artifact"))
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


def _side_ratio(
    side: Side, ref: Reference | None, settings: RobotSettings | None, seeds: set[int] | None = None
) -> list[float | None]:
    """The ratio to ``ref`` of each seed of ``side`` (of ``seeds`` only, when given)."""
    if ref is None:
        return []
    return [ref.ratio(r, settings) for s, r in sorted(side.rows.items()) if seeds is None or s in seeds]


def set_reference_ratios(
    comps: list[Comparison],
    before: Reference | None,
    after: Reference | None,
    before_settings: RobotSettings | None = None,
    after_settings: RobotSettings | None = None,
) -> None:
    """Fill each comparison's ``before_ref`` and ``after_ref``: the geometric mean over the
    case's seeds of each seed's error over the reference's for the same robot, suite, case,
    scenario and seed (None where no seed has one). The suite row: over the cases both runs
    hold, at the seeds its geometric means were taken over. ``*_settings``: each run's robot
    settings (a run's ``config.toml``; None: a sweep's rows carry them)."""
    cases = [c for c in comps if not c.suite]
    for c in cases:
        c.before_ref = geometric_ratio(_side_ratio(c.before, before, before_settings))
        c.after_ref = geometric_ratio(_side_ratio(c.after, after, after_settings))
    suite = next((c for c in comps if c.suite), None)
    if suite is not None:
        both = [c for c in cases if c.before.values and c.after.values]
        b_seeds, a_seeds = set(suite.before.rows), set(suite.after.rows)
        suite.before_ref = geometric_ratio(
            q for c in both for q in _side_ratio(c.before, before, before_settings, b_seeds)
        )
        suite.after_ref = geometric_ratio(q for c in both for q in _side_ratio(c.after, after, after_settings, a_seeds))


def references(
    base_dir: Path,
    new_dir: Path,
    base_rows: Sequence[dict[str, Any]],
    new_rows: Sequence[dict[str, Any]],
    reference: Reference | None = None,
) -> tuple[Reference | None, Reference | None]:
    """The reference of each side: ``reference`` (``--reference DIR``) for both; else the
    results of the controllers tagged ``reference``, each side's own first, then the other's."""
    if reference is not None:
        return reference, reference
    b = tagged_reference(base_rows, run_robot_settings(base_dir))
    n = tagged_reference(new_rows, run_robot_settings(new_dir))
    return chained(b, n), chained(n, b)


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def _tolerance_text(tolerance: float, tolerance_mm: float) -> str:
    """The floor rule in words: a change counts when it is over both."""
    rel = f"over {100 * tolerance:g} %"
    return rel + (f" and over {tolerance_mm:g} mm" if tolerance_mm else "")


def _pct(log_sd: float) -> str:
    """A standard deviation of logs as the relative spread it means."""
    return f"{100 * (math.exp(log_sd) - 1):.1f} %"


def describe_rule(rule: Rule, comps: list[Comparison]) -> list[str]:
    """What the gate could and could not detect at the seeds it was given (asv states its
    test and its minimum samples): the test, the seed spread, the smallest ratio flagged."""
    cases = [c for c in comps if not c.suite and c.before.values and c.after.values]
    suite = next((c for c in comps if c.suite), None)
    seeds = sorted({(len(c.before.values), len(c.after.values)) for c in cases})
    counts = ", ".join(f"{b} against {a}" for b, a in seeds) or "none"
    out = [f"Seeds a side: {counts}. A change counts when it is {_tolerance_text(rule.tolerance, rule.tolerance_mm)}."]
    if rule.one_seed:
        if rule.trained:
            out.append(
                "One seed a side of a trained controller: no seed spread to test against, and a reseed alone moves "
                f"a case by up to half, so no case is judged alone (`?`); the suite's geometric mean over its cases "
                f"is held against {100 * rule.suite_tolerance:g} %. Run 3 or more seeds a side for per-case verdicts."
            )
        else:
            out.append("One seed a side: no seed spread to test against; the tolerances alone decide.")
        return out
    level = rule.alpha / rule.tests
    text = f"One-sided t-tests on the log ratio, each at alpha {rule.alpha:g} / {rule.tests} rows = {level:.3g}"

    def floor(c: Comparison, spread: stats.Spread) -> float:
        se = spread.sd * math.sqrt(1 / len(c.after.values) + 1 / len(c.before.values))
        return stats.detectable(se, spread.df, level, 1 + rule.tolerance)

    judged_alone = [(floor(c, own_spread(c)), c.key[0]) for c in cases if own_spread(c).known]
    if judged_alone:
        (lo, lo_name), (hi, hi_name) = min(judged_alone), max(judged_alone)
        text += f"; with 80 % power a case is flagged from x{lo:.2f} ({lo_name}) to x{hi:.2f} ({hi_name})"
    if suite is not None and rule.seed.known and suite.before.values and suite.after.values:
        text += f", the whole suite from x{floor(suite, rule.seed):.2f} (its seed means spread {_pct(rule.seed.sd)})"
    return [*out, text + "."]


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
    reference: Reference | None = None,
) -> tuple[str, list[Comparison]]:
    """The Markdown of ``harness compare`` and every comparison (shown or not).

    Runs of different benchmarks are refused unless ``allow_different``; ``warn`` is told
    what may differ on purpose (another controller) and what the seeds cannot show. Where a
    reference exists (``reference``, from ``--reference DIR``, else a controller tagged
    ``reference`` in either run), the table gains ``Before × ref`` and ``After × ref``."""
    base_rows, new_rows = load_results(base_dir), load_results(new_dir)
    b_id, n_id = _identity(base_dir, base_rows), _identity(new_dir, new_rows)
    if not allow_different:
        for line in check_same_benchmark(base_dir, new_dir, base_rows, new_rows):
            if warn is not None:
                warn(line)
    comps, rule = judged(
        base_rows,
        new_rows,
        tolerance=tolerance,
        tolerance_mm=tolerance_mm,
        alpha=alpha,
        trained=b_id["trained"] or n_id["trained"],
    )
    if rule.one_seed and rule.trained and compared(comps) and warn is not None:
        warn("one seed a side of a trained controller: only the whole suite is judged; run 3 or more seeds a side")
    b_ref, n_ref = references(base_dir, new_dir, base_rows, new_rows, reference)
    set_reference_ratios(comps, b_ref, n_ref, run_robot_settings(base_dir), run_robot_settings(new_dir))
    with_ref = b_ref is not None or n_ref is not None
    if with_ref:
        head = f"| Change | Before | After | Ratio | Before {RATIO_HEADER} | After {RATIO_HEADER} | Case |"
        lines = [head, "|:------:|-------:|------:|------:|------:|------:|:-----|"]
    else:
        lines = ["| Change | Before | After | Ratio | Case |", "|:------:|-------:|------:|------:|:-----|"]
    for c in comps:
        if only_changed and c.change == " ":
            continue
        r = "n/a" if c.ratio is None else "inf" if math.isinf(c.ratio) else f"{c.ratio:.2f}"
        refs = f" {format_ratio(c.before_ref)} | {format_ratio(c.after_ref)} |" if with_ref else ""
        lines.append(f"| {c.change} | {c.before.cell()} | {c.after.cell()} | {r} |{refs} {_md(c.name)} |")
    cases = [c for c in comps if not c.suite]
    worse = sum(c.worse for c in cases)
    better = sum(c.change == "-" for c in cases)
    untested = sum(c.change == "?" for c in cases)
    missing = sum(c.missing for c in cases)
    new_only = sum(not c.before.rows for c in cases)
    same = len(cases) - worse - better - untested - missing - new_only
    suite = next((c for c in comps if c.suite), None)
    summary = (
        f"Euclidean tracking error (Eq. 6.15), geometric mean over seeds [95 % interval, from 2 seeds]. "
        f"Before: `{_md(str(base_dir))}`; after: `{_md(str(new_dir))}`. "
        f"{worse} worse, {better} better, {same} unchanged"
        + (f", {untested} not judged alone" if untested else "")
        + (f", {missing} missing from the new run" if missing else "")
        + (f", {new_only} only in the new run" if new_only else "")
        + (f"; the whole suite {_SUITE_WORDS.get(suite.change, 'unchanged')}" if suite is not None else "")
        + "."
    )
    if with_ref:
        labels = "; ".join(dict.fromkeys(x for ref in (b_ref, n_ref) if ref is not None for x in ref.labels()))
        summary += (
            f" {RATIO_HEADER}: each seed's error over the reference's ({_md(labels)}) for the same robot, suite, "
            f"case, scenario and seed, geometric mean over the seeds (the suite row: over its cases too); "
            f"{NO_RATIO} where there is none."
        )
    lost = missing and not allow_missing
    if not compared(comps):
        verdict = "NOTHING COMPARED: no case is in both runs."
    elif worse or (suite is not None and suite.worse):
        verdict = "ERRORS INCREASED."
    else:
        verdict = "CASES MISSING FROM THE NEW RUN." if lost else "No case got worse."
    return "\n".join([*lines, "", summary, "", *describe_rule(rule, comps), "", verdict]) + "\n", comps


_SUITE_WORDS = {"+": "worse", "-": "better", "!": "failed", "x": "missing"}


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


def _gate(args: argparse.Namespace, base: Path, new: Path, reference: Reference | None = None) -> int:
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
        reference=reference,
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
    reference = load_reference(args.reference) if args.reference is not None else None
    return _gate(args, args.base, args.new, reference)


def _cmd_check(args: argparse.Namespace) -> int:
    """Run what the baseline ran (its suite, seeds, scenarios) with this controller and
    robot, then gate on the comparison (exit 1 on a regression)."""
    from harness import _atomic, argtypes, runner

    if args.junit is not None:
        _atomic.check_writable(args.junit)
    # Everything the gate will read or parse is checked before the suite runs (minutes).
    compare_rows([], [], tolerance=parse_tolerance(args.tolerance), tolerance_mm=args.tolerance_mm, alpha=args.alpha)
    base = runner.read_config(args.baseline)
    baseline = args.baseline.parent if args.baseline.name == "config.toml" else args.baseline
    base_rows = load_results(baseline)
    if not base_rows:
        raise UserError(f"{baseline} holds no case (an interrupted run?): there is nothing to gate against")
    reference = load_reference(args.reference) if args.reference is not None else None
    request = runner.RunRequest(
        suite=base.suite,
        controller=args.controller,
        robot=args.robot,
        controller_config=argtypes.parse_sets(args.sets, "--set"),
        robot_config=argtypes.parse_sets(args.robot_sets, "--robot-set"),
        seeds=base.resolved_seeds(),
        scenarios=base.resolved_scenarios(),
        train=not args.no_train,
        artifact=args.artifact,
    )
    run_dir, results = runner.run(request, args.out, progress=not args.quiet, confirm=argtypes.confirm(False))
    argtypes.finish(run_dir, results, plots=False, quiet=args.quiet)
    print()
    return _gate(args, baseline, run_dir, reference)


def _gate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tolerance",
        default="10%",
        help="relative tolerance: a change counts only when its ratio is over it AND the change is over "
        "--tolerance-mm; 5%% or 0.05, a bare number must be below 1 (default 10%%)",
    )
    p.add_argument(
        "--tolerance-mm",
        type=float,
        default=0.0,
        help="absolute floor in mm: a change of at most this many mm never counts, whatever its ratio (default 0)",
    )
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA, help="significance with several seeds (0.05)")
    p.add_argument("--allow-missing", action="store_true", help="cases missing from the new run are no regression")
    p.add_argument(
        "--allow-different",
        action="store_true",
        help="compare runs of other robots, suites or trajectory parameters (refused otherwise)",
    )
    p.add_argument("--only-changed", action="store_true", help="list only the flagged cases")
    p.add_argument("--junit", type=Path, metavar="FILE", help="also write JUnit XML, one test case per suite case")
    p.add_argument(
        "--reference",
        type=nonempty_path,
        metavar="DIR",
        help="a run or sweep directory whose results (any controller's) are the reference: each side's error is "
        "also shown as a ratio to it (Before/After × ref), matched by robot, suite, case, scenario and seed "
        "(default: a controller tagged 'reference' in either run, if any); the gate's verdict does not use it",
    )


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
