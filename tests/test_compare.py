"""``harness compare`` and ``harness check``: the CI gate, with seeds and tolerances."""

from __future__ import annotations

import csv
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from test_report import _edit_csv, _scaled, sh

from harness import compare
from harness.errors import UserError
from harness.results import load_results


@pytest.fixture
def pair(base_run, tmp_path) -> tuple[Path, Path]:
    """(base, new): the circle twice as bad, the star half, the infinity unchanged."""
    return base_run, _scaled(base_run, tmp_path / "new", {"circle-v1": 2.0, "star-v1": 0.5})


def _table(markdown: str) -> dict[str, list[str]]:
    """Rows of the compare table by case, cells stripped."""
    rows = {}
    for line in markdown.splitlines():
        if line.startswith("|") and "(nominal, seed" in line:
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[4]] = cells
    return rows


def test_compare_gives_the_ratio_and_marks_changes_like_asv(pair):
    base, new = pair
    text, comps = compare.compare_markdown(base, new)
    assert text.splitlines()[0] == "| Change | Before | After | Ratio | Case |"
    rows = _table(text)
    assert rows["circle-v1 (nominal, seed 0)"][0] == "+" and rows["circle-v1 (nominal, seed 0)"][3] == "2.00"
    assert rows["star-v1 (nominal, seed 0)"][0] == "-" and rows["star-v1 (nominal, seed 0)"][3] == "0.50"
    assert rows["infinity-v1 (nominal, seed 0)"][0] == "" and rows["infinity-v1 (nominal, seed 0)"][3] == "1.00"
    before = load_results(base)[0]["e_mean_mm"]
    assert rows["circle-v1 (nominal, seed 0)"][1].startswith(f"{before:.3f}")
    assert [c.worse for c in comps if not c.suite] == [True, False, False]
    assert "1 worse, 1 better, 1 unchanged" in text
    # the suite row: the geometric mean over the cases, 2 x 1 x 0.5 -> unchanged
    suite = comps[-1]
    assert suite.suite and suite.ratio == pytest.approx(1.0) and suite.change == " "


def test_the_tolerances_decide_what_is_flagged(pair):
    text, _ = compare.compare_markdown(*pair, tolerance=1.5)  # a factor 2 is +100 %
    assert all(cells[0] == "" for cells in _table(text).values())
    text, comps = compare.compare_markdown(*pair, tolerance=0.1, only_changed=True)
    assert len(_table(text)) == 2 and "infinity-v1 (nominal, seed 0)" not in _table(text)
    assert sum(c.change != " " for c in comps) == 2 and len(comps) == 4 and comps[-1].suite
    big = 10 * max(r["e_mean_mm"] for r in load_results(pair[0]))
    _, comps = compare.compare_markdown(*pair, tolerance=0.0, tolerance_mm=big)
    assert all(c.change == " " for c in comps)
    assert compare.parse_tolerance("5%") == 0.05 and compare.parse_tolerance("0.2") == 0.2
    for bad in ("-1%", "x", "nan"):
        with pytest.raises(UserError, match="--tolerance"):
            compare.parse_tolerance(bad)


def test_a_failed_case_is_a_regression_and_a_missing_one_too_unless_allowed(base_run, tmp_path):
    new = Path(shutil.copytree(base_run, tmp_path / "new"))

    def edit(row):
        if row["trajectory"] == "star-v1":
            row.update(status="failed", error="boom", e_mean_mm="", e_std_mm="")
        if row["trajectory"] == "infinity-v1":
            row["seed"] = "7"

    _edit_csv(new, edit)
    text, comps = compare.compare_markdown(base_run, new)
    rows = _table(text)
    assert rows["star-v1 (nominal, seed 0)"][:4] == ["!", rows["star-v1 (nominal, seed 0)"][1], "failed", "n/a"]
    assert rows["infinity-v1 (nominal, seed 0 against seed 7)"][0] == ""  # another seed is another sample
    assert sum(c.worse for c in comps) == 1 and sum(c.missing for c in comps) == 0

    def drop(row):
        if row["trajectory"] == "infinity-v1":
            row["trajectory"] = "infinity-v2"

    _edit_csv(new, drop)
    text, comps = compare.compare_markdown(base_run, new)
    rows = _table(text)
    assert rows["infinity-v1 (nominal, seed 0)"][0] == "x" and rows["infinity-v2 (nominal, seed 7)"][0] == "x"
    assert sum(c.missing for c in comps) == 1
    assert compare.regressed(comps) and compare.regressed([c for c in comps if not c.worse])
    assert not compare.regressed([c for c in comps if not c.worse], allow_missing=True)


@pytest.mark.parametrize("kept", [0, 1])
def test_an_empty_or_cut_short_run_fails_the_gate(base_run, tmp_path, kept):
    new = Path(shutil.copytree(base_run, tmp_path / "new"))
    lines = (new / "results.csv").read_text().splitlines()
    (new / "results.csv").write_text("\n".join(lines[: 1 + kept]) + "\n")  # the header, and `kept` cases
    out = sh("compare", str(base_run), str(new), "--fail-on-regression")
    verdict = "CASES MISSING FROM THE NEW RUN." if kept else "NOTHING COMPARED: no case is in both runs."
    assert out.returncode == 1 and verdict in out.stdout
    assert f"{3 - kept} missing from the new run" in out.stdout
    allowed = sh("compare", str(base_run), str(new), "--fail-on-regression", "--allow-missing")
    # Missing cases may pass; a comparison of nothing never does.
    assert allowed.returncode == (0 if kept else 1), allowed.stdout


def _seeded(base: Path, dest: Path, values: dict[int, float]) -> Path:
    """A copy of ``base`` whose every case ran with the seeds of ``values``, errors scaled by them."""
    new = Path(shutil.copytree(base, dest))
    path = new / "results.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    fields = list(rows[0])
    out = []
    for row in rows:
        for seed, factor in values.items():
            out.append({**row, "seed": str(seed), "e_mean_mm": repr(float(row["e_mean_mm"]) * factor)})
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(out)
    return new


def test_with_several_seeds_only_a_significant_change_beyond_tolerance_is_flagged(base_run, tmp_path):
    base = _seeded(base_run, tmp_path / "b", {0: 1.00, 1: 1.04, 2: 0.97, 3: 1.02, 4: 0.99})
    rerun = _seeded(base_run, tmp_path / "r", {5: 1.03, 6: 0.98, 7: 1.01, 8: 0.96, 9: 1.05})  # noise
    worse = _seeded(base_run, tmp_path / "w", {5: 1.13, 6: 1.08, 7: 1.11, 8: 1.06, 9: 1.15})  # 10 % worse
    noisy = _seeded(base_run, tmp_path / "n", {5: 0.65, 6: 1.75, 7: 0.95, 8: 1.6, 9: 0.85})  # x1.08, no signal
    _, comps = compare.compare_markdown(base, rerun, tolerance=0.05)
    assert [c.change for c in comps] == [" "] * 4
    text, comps = compare.compare_markdown(base, worse, tolerance=0.05)
    assert [c.change for c in comps] == ["+"] * 4 and all(c.p_value < 0.05 for c in comps)
    assert "circle-v1 (nominal, seeds 0-4 against seeds 5-9)" in text
    _, comps = compare.compare_markdown(base, noisy, tolerance=0.05)
    assert [c.change for c in comps] == [" "] * 4 and all(c.p_value >= 0.05 for c in comps)
    # the table shows the mean over seeds and its 95 % interval
    row = next(line for line in text.splitlines() if line.startswith("| + |"))
    assert row.count("[") == 2 and " mm" in row


def test_junit_xml_has_one_test_case_per_suite_case(pair, tmp_path):
    junit = tmp_path / "gate.xml"
    out = sh("compare", *map(str, pair), "--fail-on-regression", "--junit", str(junit))
    assert out.returncode == 1
    root = ET.parse(junit).getroot()
    assert root.tag == "testsuite" and root.get("tests") == "4" and root.get("failures") == "1"
    failed = [c.get("name") for c in root if c.find("failure") is not None]
    assert failed == ["circle-v1 (nominal, seed 0)"]


@pytest.mark.slow
def test_check_runs_the_baselines_suite_and_gates(base_run, tmp_path):
    arm = ["--robot", "test-arm"]
    same = sh("check", str(base_run), "--controller", "test-inverse", *arm, "--out", str(tmp_path / "a"))
    assert same.returncode == 0, same.stderr
    assert "No case got worse." in same.stdout
    bad = sh("check", str(base_run), "--controller", "test-huge", *arm, "--out", str(tmp_path / "b"))
    assert bad.returncode == 1 and "ERRORS INCREASED." in bad.stdout
    assert sh("check", str(tmp_path / "nope"), "--controller", "x", "--robot", "y").returncode == 2
