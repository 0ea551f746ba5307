"""A pytest plugin for a harness plugin's own tests (registered through ``pytest11``).

It gives a fixture that runs a suite and a marker that declares one::

    def test_my_controller_tracks(harness_run):
        run = harness_run("standard", controller="my-controller", robot="i-support")
        run.assert_ok()
        run.assert_max_error(5.0)            # mean Euclidean error of every case, mm
        run.check_baseline()                 # with --harness-baseline DIR: no regression

    @pytest.mark.harness_suite("standard", controller="my-controller", robot="i-support")
    def test_declared(harness_suite_run):
        assert harness_suite_run.errors_mm()["circle-v1"] < 5.0

``--harness-baseline DIR`` compares every run with ``DIR/<suite>/<controller>--<robot>``
(a run directory, e.g. written by ``harness run suite ... --out``), with the tolerances of
``harness compare`` (``--harness-tolerance 5%``, ``--harness-tolerance-mm 0.2``). A run
directory lives under pytest's temporary folder, kept after a failure, and a failing
test's report names it.

Importing this module is cheap (pytest loads it in every session where the harness is
installed): the harness itself is imported only when a fixture runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest


def pytest_addoption(parser: Any) -> None:
    group = parser.getgroup("harness", "soft-robot benchmark runs (harness)")
    group.addoption("--harness-baseline", metavar="DIR", help="compare harness runs with the run directories in DIR")
    from harness.stats import DEFAULT_TOLERANCE

    default = f"{DEFAULT_TOLERANCE:.0%}"
    group.addoption(
        "--harness-tolerance",
        default=default,
        help=f"relative tolerance of a regression (default {default.replace('%', '%%')})",
    )
    group.addoption("--harness-tolerance-mm", type=float, default=0.0, help="absolute tolerance in mm (default 0)")


def pytest_configure(config: Any) -> None:
    config.addinivalue_line(
        "markers",
        "harness_suite(suite, controller=..., robot=..., **options): the suite the harness_suite_run fixture runs",
    )


@dataclass
class HarnessRun:
    """A finished harness run: its directory and its ``results.csv`` rows."""

    run_dir: Path
    rows: list[dict[str, Any]]
    suite: str
    controller: str
    robot: str
    baseline_root: Path | None = None
    tolerance: str = "10%"
    tolerance_mm: float = 0.0

    def errors_mm(self) -> dict[str, float]:
        """Mean Euclidean error (mm) per case name (one seed and scenario) or per
        ``trajectory/scenario/seed`` when the run has several."""
        many = len({(r["scenario"], r["seed"]) for r in self.rows}) > 1
        return {
            (f"{r['trajectory']}/{r['scenario']}/{r['seed']}" if many else r["trajectory"]): r["e_mean_mm"]
            for r in self.rows
        }

    def assert_ok(self) -> None:
        """Every case ran to the end."""
        failed = [f"{r['trajectory']}: {r['error']}" for r in self.rows if r["status"] != "ok"]
        assert not failed, f"failed cases in {self.run_dir}: " + "; ".join(failed)

    def assert_max_error(self, mm: float) -> None:
        """Every case's mean Euclidean error is at most ``mm``."""
        self.assert_ok()
        worse = ", ".join(f"{k} {v:.2f}" for k, v in self.errors_mm().items() if v > mm)
        assert not worse, f"cases above {mm} mm in {self.run_dir}: {worse}"

    def check_baseline(self, baseline: str | Path | None = None) -> list[Any]:
        """Compare with the baseline run (``--harness-baseline``, or ``baseline``); fail on a
        regression (a case worse beyond the tolerance, failed, or missing). Returns the
        comparisons. Without a baseline the test is skipped here, saying so (a gate that
        compared nothing must not read as passed): call it last."""
        import pytest

        from harness import compare

        root = Path(baseline) if baseline is not None else self.baseline_root
        if root is None:
            pytest.skip("no baseline to compare with (run pytest with --harness-baseline DIR)")
        base = root if baseline is not None else root / self.suite / f"{self.controller}--{self.robot}"
        text, comps = compare.compare_markdown(
            base, self.run_dir, tolerance=compare.parse_tolerance(self.tolerance), tolerance_mm=self.tolerance_mm
        )
        assert not compare.regressed(comps), f"regression against {base}:\n{text}"
        return comps


def _runner(tmp_path_factory: Any, config: Any, request: Any) -> Callable[..., HarnessRun]:
    baseline = config.getoption("--harness-baseline")

    def run(
        suite: str = "standard",
        *,
        controller: str,
        robot: str,
        seeds: tuple[int, ...] | None = None,
        scenarios: tuple[str, ...] | None = None,
        settings: dict[str, Any] | None = None,
        robot_settings: dict[str, Any] | None = None,
        train: bool = True,
    ) -> HarnessRun:
        from harness import suite as suites
        from harness.results import load_results
        from harness.runner import RunRequest
        from harness.runner import run as run_suite

        req = RunRequest(
            suite=suites.load(suite),
            controller=controller,
            robot=robot,
            controller_config=dict(settings or {}),
            robot_config=dict(robot_settings or {}),
            seeds=seeds,
            scenarios=scenarios,
            train=train,
        )
        out = tmp_path_factory.mktemp("harness-run") / "run"
        request.node.harness_run_dirs = [*getattr(request.node, "harness_run_dirs", []), out]
        run_dir, _ = run_suite(req, out, echo=lambda m: None, progress=False)
        return HarnessRun(
            run_dir,
            load_results(run_dir),
            req.suite.name,
            controller,
            robot,
            Path(baseline) if baseline else None,
            config.getoption("--harness-tolerance"),
            config.getoption("--harness-tolerance-mm"),
        )

    return run


@pytest.fixture
def harness_run(tmp_path_factory: Any, pytestconfig: Any, request: Any) -> Callable[..., HarnessRun]:
    """``harness_run(suite, controller=..., robot=..., **options) -> HarnessRun``."""
    return _runner(tmp_path_factory, pytestconfig, request)


@pytest.fixture
def harness_suite_run(tmp_path_factory: Any, pytestconfig: Any, request: Any) -> HarnessRun:
    """The run of the test's ``@pytest.mark.harness_suite(...)``."""
    marker = request.node.get_closest_marker("harness_suite")
    if marker is None:
        raise pytest.UsageError("harness_suite_run needs @pytest.mark.harness_suite(suite, controller=..., robot=...)")
    return _runner(tmp_path_factory, pytestconfig, request)(*marker.args, **marker.kwargs)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: Any, call: Any) -> Any:
    report = yield
    dirs = getattr(item, "harness_run_dirs", [])
    if report.failed and dirs:
        report.sections.append(("harness", "run directories (kept): " + ", ".join(map(str, dirs))))
    return report
