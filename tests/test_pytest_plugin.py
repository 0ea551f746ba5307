"""The pytest plugin a harness plugin's own tests use (fixtures, marker, --harness-baseline)."""

from __future__ import annotations

import shutil

import pytest

pytest_plugins = ["pytester"]

TESTS = """
import pytest

def test_tracks(harness_run):
    run = harness_run("standard", controller="test-inverse", robot="test-arm")
    run.assert_ok()
    run.assert_max_error(5.0)
    assert set(run.errors_mm()) == {"circle-v1", "infinity-v1", "star-v1"}
    run.check_baseline()

@pytest.mark.harness_suite("standard", controller="test-inverse", robot="test-arm")
def test_declared(harness_suite_run):
    assert harness_suite_run.errors_mm()["circle-v1"] < 5.0

def test_too_strict(harness_run):
    harness_run("standard", controller="test-inverse", robot="test-arm").assert_max_error(1e-6)
"""


@pytest.fixture
def harness_tests(pytester, monkeypatch, tmp_path):
    import os
    from pathlib import Path

    tests = str(Path(__file__).parent)  # the test plugin (test-arm) lives here
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    pytester.makepyfile(test_plugin_suite=TESTS)
    return pytester


@pytest.mark.slow
def test_the_fixtures_run_suites_and_a_failure_names_the_kept_run_directory(harness_tests):
    result = harness_tests.runpytest_subprocess("-p", "no:cacheprovider", "-rs")
    # test_tracks: its asserts pass, then check_baseline() has no baseline and says so as a skip
    result.assert_outcomes(passed=1, failed=1, skipped=1)
    result.stdout.fnmatch_lines(
        ["*cases above 1e-06 mm*", "*run directories (kept): *harness-run*", "*no baseline to compare with*"]
    )


@pytest.mark.slow
def test_a_baseline_gates_the_run(harness_tests, tmp_path):
    from harness import runner, suite
    from harness.runner import RunRequest

    base = tmp_path / "baseline" / "standard" / "test-inverse--test-arm"
    req = RunRequest(suite=suite.load("standard"), controller="test-inverse", robot="test-arm")
    runner.run(req, base, progress=False)
    ok = harness_tests.runpytest_subprocess("-k", "test_tracks", f"--harness-baseline={tmp_path / 'baseline'}")
    ok.assert_outcomes(passed=1)
    # a baseline far better than the controller is: a regression
    lines = (base / "results.csv").read_text().splitlines()
    head = lines[0].split(",")
    col = head.index("e_mean_mm")
    better = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        cells[col] = repr(float(cells[col]) / 3)
        better.append(",".join(cells))
    (base / "results.csv").write_text("\n".join(better) + "\n")
    bad = harness_tests.runpytest_subprocess("-k", "test_tracks", f"--harness-baseline={tmp_path / 'baseline'}")
    bad.assert_outcomes(failed=1)
    bad.stdout.fnmatch_lines(["*regression against*", "*ERRORS INCREASED*"])
    shutil.rmtree(tmp_path / "baseline")
