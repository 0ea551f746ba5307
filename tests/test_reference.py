"""``× ref``: each error as a ratio to a reference controller's, in summary.md (run and
sweep), ``harness report`` and ``harness compare``; ``--reference DIR`` and the tag."""

from __future__ import annotations

import base64
import csv
import dataclasses
import io
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import cli_env

from harness import compare, plots, plugins, report, runner, sweep
from harness import suite as suites
from harness.results import RATIO_HEADER, load_reference, load_results, markdown_summary
from harness.runner import RunRequest

HARNESS = [sys.executable, "-m", "harness.cli"]
# Two cases of one lap of 30 points after half a second of lead-in, two seeds: a run of
# static-inverse on i-support takes about a second.
SUITE = """
[suite]
name = "tiny"
seeds = [0, 1]
lead_in_s = 0.5

[[cases]]
trajectory = "circle-v1"
params = { laps = 1, points_per_lap = 30 }

[[cases]]
trajectory = "star-v1"
params = { laps = 1, points_per_lap = 30 }
"""
# A controller whose record carries the "reference" tag: it aims past the target by half of
# the tip's last error, which leads the test arm's lag (and so beats test-inverse).
PLUGIN = """
import numpy as np
import torch

from harness import Controller, ControllerRecord, hookimpl
from harness_testplugin import GAIN, REST


class Lead(Controller):
    def act(self, obs, target_next):
        tip = obs[:, -1, :].numpy()
        target = target_next.numpy()
        goal = target + 0.5 * (target - tip)
        u = np.linalg.solve(GAIN, (goal - np.array(REST)).T).T * 100.0
        return torch.as_tensor(np.clip(u, 0.0, 100.0))


@hookimpl
def harness_controllers():
    return [ControllerRecord("test-ref", Lead, "a tagged reference for tests", "1", ("reference",))]
"""
PLUGINS = "harness_testplugin,harness_reftest"
FAST_PNEUMATICS = {"pressure_tau": 0.05, "delay_s": 0.0}  # a better static-inverse: the reference


def sh(*args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([*HARNESS, *args], capture_output=True, text=True, env=cli_env(**env), timeout=120)


def errors(run: Path) -> dict[tuple[str, int], float]:
    """(case, seed) -> e_mean_mm of an ok row, read from results.csv."""
    return {(r["trajectory"], r["seed"]): r["e_mean_mm"] for r in load_results(run) if r["status"] == "ok"}


def geo(values) -> float:
    values = list(values)
    return math.exp(sum(math.log(v) for v in values) / len(values))


def shown(value: float) -> str:
    return f"{value:.2f}×"


def md_rows(text: str, first: str) -> list[list[str]]:
    """The cells of the Markdown table rows that start with ``| first |``."""
    lines = [x for x in text.splitlines() if x.startswith(f"| {first} |")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines]


def table_header(text: str, first: str) -> list[str]:
    line = next(x for x in text.splitlines() if x.startswith(f"| {first} |"))
    return [c.strip() for c in line.strip("|").split("|")]


@pytest.fixture(scope="module")
def isup_runs(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(suite file, reference run, other run): static-inverse on i-support with fast
    pneumatics (the reference), and the reference's first seed only (one seed missing)."""
    mp = pytest.MonkeyPatch()
    tmp = tmp_path_factory.mktemp("isup")
    mp.setenv("HARNESS_PLUGINS", "harness_testplugin")
    mp.setenv("HARNESS_CACHE_DIR", str(tmp / "cache"))
    plugins.reset_registry()
    try:
        path = tmp / "tiny.toml"
        path.write_text(SUITE)
        suite = suites.load(str(path))
        fast = RunRequest(suite=suite, controller="static-inverse", robot="i-support", robot_config=FAST_PNEUMATICS)
        ref = runner.run(fast, tmp / "ref", progress=False)[0]
        one = dataclasses.replace(fast, seeds=(0,))
        ref_seed0 = runner.run(one, tmp / "ref-seed0", progress=False)[0]
        return path, ref, ref_seed0
    finally:
        mp.undo()
        plugins.reset_registry()


@pytest.fixture(scope="module")
def isup_plain(isup_runs, tmp_path_factory) -> Path:
    """static-inverse on i-support with its default pneumatics, run by the command line with
    ``--reference`` the fast-pneumatics run."""
    path, ref, _ = isup_runs
    out = tmp_path_factory.mktemp("plain") / "run"
    done = sh(
        "run",
        "suite",
        str(path),
        "--controller",
        "static-inverse",
        "--robot",
        "i-support",
        "--out",
        str(out),
        "--reference",
        str(ref),
        "--no-plots",
        "--quiet",
        HARNESS_CACHE_DIR=str(out.parent / "cache"),
    )
    assert done.returncode == 0, done.stderr
    return out


def test_run_reference_puts_the_ratio_of_each_case_into_summary_md(isup_runs, isup_plain):
    _, ref, _ = isup_runs
    mine, theirs = errors(isup_plain), errors(ref)
    assert len(mine) == len(theirs) == 4
    text = (isup_plain / "summary.md").read_text()
    assert text.startswith("# tiny: static-inverse on i-support\n")  # the run's title is kept
    assert table_header(text, "trajectory")[-1] == RATIO_HEADER
    ratios = {}
    for case in ("circle-v1", "star-v1"):
        for cells in md_rows(text, case):
            seed = int(cells[2])
            ratios[(case, seed)] = mine[(case, seed)] / theirs[(case, seed)]
            assert cells[-1] == shown(ratios[(case, seed)])
    assert len(ratios) == 4 and all(q > 1.2 for q in ratios.values())  # slow pneumatics lag more
    assert f"Geometric mean over the 4 of 4 cases with a ratio: {shown(geo(ratios.values()))}." in text
    assert f"static-inverse in {ref}" in text


def test_a_case_the_reference_lacks_or_failed_shows_no_ratio(isup_runs, isup_plain, tmp_path):
    _, ref, ref_seed0 = isup_runs
    damaged = Path(shutil.copytree(ref, tmp_path / "damaged"))
    path = damaged / "results.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        if r["trajectory"] == "star-v1" and r["seed"] == "0":
            r.update(status="failed", error="boom", e_mean_mm="", e_std_mm="")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    results = runner.run(
        RunRequest(suite=suites.load(str(isup_runs[0])), controller="static-inverse", robot="i-support", seeds=(0,)),
        tmp_path / "mine",
        progress=False,
    )[1]
    mine = {(r.trajectory, r.seed): r.metrics["e_mean_mm"] for r in results}
    text = markdown_summary(results, "t", load_reference(damaged))
    cells = {(c[0], int(c[2])): c[-1] for case in ("circle-v1", "star-v1") for c in md_rows(text, case)}
    assert cells[("star-v1", 0)] == "—"  # the reference failed there: no ratio, and no 1.00×
    assert cells[("circle-v1", 0)] == shown(mine[("circle-v1", 0)] / errors(ref)[("circle-v1", 0)])
    assert "1 of 2 cases with a ratio" in text
    # the reference has seed 0 only: the run's seed 1 has no ratio
    other = markdown_summary(_case_results(isup_plain), "t", load_reference(ref_seed0))
    got = {(c[0], int(c[2])): c[-1] for case in ("circle-v1", "star-v1") for c in md_rows(other, case)}
    assert got[("circle-v1", 1)] == got[("star-v1", 1)] == "—"
    assert got[("circle-v1", 0)] == shown(errors(isup_plain)[("circle-v1", 0)] / errors(ref_seed0)[("circle-v1", 0)])


def _case_results(run: Path):
    """A run's results.csv as CaseResults (what ``markdown_summary`` takes)."""
    from harness.metrics import METRIC_COLUMNS
    from harness.results import CaseResult

    out = []
    for r in load_results(run):
        metrics = {c: r[c] for c in METRIC_COLUMNS if r.get(c) is not None}
        out.append(
            CaseResult(
                r["suite"],
                r["trajectory"],
                r["scenario"],
                r["seed"],
                r["controller"],
                r["robot"],
                r["steps"],
                r["status"],
                r["error"],
                metrics,
            )
        )
    return out


def test_compare_shows_each_sides_ratio_to_the_reference(isup_runs, isup_plain):
    _, ref, _ = isup_runs
    out = sh("compare", str(isup_plain), str(ref), "--reference", str(ref))
    assert out.returncode == 0, out.stderr
    head = table_header(out.stdout, "Change")
    assert head == ["Change", "Before", "After", "Ratio", f"Before {RATIO_HEADER}", f"After {RATIO_HEADER}", "Case"]
    mine, theirs = errors(isup_plain), errors(ref)
    rows = {c[-1]: c for c in (line_cells(x) for x in out.stdout.splitlines() if "(nominal, seeds 0-1)" in x)}
    for case in ("circle-v1", "star-v1"):
        cells = rows[f"{case} (nominal, seeds 0-1)"]
        assert cells[4] == shown(geo(mine[(case, s)] / theirs[(case, s)] for s in (0, 1)))  # geometric mean over seeds
        assert cells[5] == shown(1.0)  # the reference against itself
    suite = next(line_cells(x) for x in out.stdout.splitlines() if "all cases" in x)
    assert suite[4] == shown(geo(mine[k] / theirs[k] for k in mine))
    assert f"static-inverse in {ref}" in out.stdout
    # without --reference and no tagged controller in either run: the table as it always was
    plain = sh("compare", str(isup_plain), str(ref))
    assert table_header(plain.stdout, "Change") == ["Change", "Before", "After", "Ratio", "Case"]
    assert RATIO_HEADER not in plain.stdout


def line_cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _images(page: str) -> dict[str, bytes]:
    return {
        alt: base64.b64decode(data)
        for alt, data in re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    }


def _check_png(png: bytes) -> None:
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png))
    assert img.shape[0] >= 400 and img[..., :3].std() > 0.02  # two panels, not blank


def _cells(page: str) -> list[list[str]]:
    return [re.findall(r"<td[^>]*>([^<]*)</td>", row) for row in re.findall(r"<tr[^>]*>(.*?)</tr>", page)]


@pytest.fixture
def no_case_figures(monkeypatch):
    """Skip drawing the per-case figures (seconds each); record what the ratio figure is given."""
    drawn: list[list[tuple[str, list[dict]]]] = []
    real = plots.plot_error_and_ratio

    def record(runs, out_png, title=""):
        drawn.append([(label, list(rows)) for label, rows in runs])
        return real(runs, out_png, title)

    monkeypatch.setattr(plots, "plot_case", lambda log, out: [])
    monkeypatch.setattr(plots, "plot_error_and_ratio", record)
    return drawn


def test_report_has_a_ratio_column_and_plots_error_and_ratio(isup_runs, isup_plain, tmp_path, no_case_figures):
    _, ref, _ = isup_runs
    page = report.write_report([isup_plain], tmp_path / "r.html", progress=False, reference=ref).read_text()
    mine, theirs = errors(isup_plain), errors(ref)
    assert re.search(f"<th[^>]*>{RATIO_HEADER}</th>", page)
    rows = [c for c in _cells(page) if c and c[0] in ("circle-v1", "star-v1")]
    assert len(rows) == 4
    for cells in rows:
        key = (cells[0], int(cells[2]))
        assert cells[-1] == shown(mine[key] / theirs[key])
    # the figure: errors and ratios of every case, from the same numbers
    [(label, plotted)] = no_case_figures[-1]
    for r in plotted:
        key = (r["trajectory"], r["seed"])
        assert r["e_mean_mm"] == mine[key] and r[plots.RATIO_KEY] == pytest.approx(mine[key] / theirs[key])
    figures = [png for alt, png in _images(page).items() if "ratio to the reference" in alt]
    assert len(figures) == 1
    _check_png(figures[0])
    # two runs: the comparison gives each run's × ref beside its error
    page = report.write_report([isup_plain, ref], tmp_path / "two.html", progress=False, reference=ref).read_text()
    compared = next(c for c in _cells(page) if c and c[0] == "circle-v1 (nominal, seed 1)")
    key = ("circle-v1", 1)
    assert compared[2] == shown(mine[key] / theirs[key]) and compared[-1] == shown(1.0)
    assert any("all runs" in alt and "ratio" in alt for alt in _images(page))
    # no reference: the page has no such column and no such figure
    page = report.write_report([isup_plain], tmp_path / "none.html", progress=False).read_text()
    assert RATIO_HEADER not in page and not any("ratio to the reference" in a for a in _images(page))


# --------------------------------------------------------------------------- the tag


@pytest.fixture
def tagged(tmp_path, monkeypatch) -> Path:
    """The plugin of ``test-ref`` (tagged "reference") importable and registered."""
    folder = tmp_path / "plugin"
    folder.mkdir()
    (folder / "harness_reftest.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("HARNESS_PLUGINS", PLUGINS)
    plugins.reset_registry()
    return folder


def _arm_run(tmp_path: Path, controller: str, name: str, **robot_config) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(SUITE)
    req = RunRequest(suite=suites.load(str(path)), controller=controller, robot="test-arm", robot_config=robot_config)
    return runner.run(req, tmp_path / name, progress=False)[0]


def test_a_controller_tagged_reference_is_found_in_compare_and_report(tagged, tmp_path, no_case_figures):
    assert "reference" in plugins.get_controller("test-ref").capabilities
    inverse, lead = _arm_run(tmp_path, "test-inverse", "inverse"), _arm_run(tmp_path, "test-ref", "lead")
    mine, theirs = errors(inverse), errors(lead)
    assert all(mine[k] > theirs[k] for k in mine)  # leading the lag is better
    text, comps = compare.compare_markdown(inverse, lead)  # another controller: warned about, compared
    assert f"After {RATIO_HEADER}" in text
    circle = next(c for c in comps if c.key[0] == "circle-v1")
    assert circle.before_ref == pytest.approx(geo(mine[("circle-v1", s)] / theirs[("circle-v1", s)] for s in (0, 1)))
    assert circle.after_ref == pytest.approx(1.0)
    assert "(test-ref)" in text
    # the report of both: the tagged run is every run's reference
    page = report.write_report([inverse, lead], tmp_path / "r.html", progress=False).read_text()
    compared = next(c for c in _cells(page) if c and c[0] == "star-v1 (nominal, seed 0)")
    assert compared[2] == shown(mine[("star-v1", 0)] / theirs[("star-v1", 0)])
    # a report of the untagged run alone has no reference
    page = report.write_report([inverse], tmp_path / "alone.html", progress=False).read_text()
    assert RATIO_HEADER not in page


class _Inline:
    """A sweep executor that runs each unit here, one after the other (no worker processes)."""

    def describe(self) -> str:
        return "this process"

    def start(self, env) -> None:
        pass

    def stop(self) -> None:
        pass

    def run(self, units, echo):
        for u in units:
            yield u, sweep.run_unit(u)


def _sweep(tmp_path: Path, controllers: str, name: str, reference=None) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(
        f'[sweep]\ncontrollers = [{controllers}]\nrobots = ["test-arm"]\nseeds = [0, 1]\n'
        f"[robot_settings.test-arm]\nalpha = [0.4, 0.8]\n{SUITE}"
    )
    plan = sweep.make_plan(sweep.load_file(path), tmp_path / name)
    outcome = sweep.run(plan, _Inline(), echo=lambda line: None, reference=reference)
    assert outcome.code == 0 and outcome.finished == outcome.total
    return plan.dir


def test_a_sweep_summary_gives_the_ratio_to_its_tagged_controller_on_the_same_robot_settings(tagged, tmp_path):
    d = _sweep(tmp_path, '"test-inverse", "test-ref"', "s")
    rows = [r for r in load_results(d) if r["status"] == "ok"]
    refs = [r for r in rows if r["controller"] == "test-ref"]
    ref = {(r["robot_set.alpha"], r["trajectory"], r["seed"]): r["e_mean_mm"] for r in refs}
    text = (d / "summary.md").read_text()
    assert table_header(text, "variant")[-1] == RATIO_HEADER and "(test-ref)" in text
    for alpha in ("0.4", "0.8"):
        label = f"test-inverse--test-arm[alpha={alpha}]"
        mine = {(r["trajectory"], r["seed"]): r["e_mean_mm"] for r in rows if r["variant"] == label}
        ratios = {k: v / ref[(alpha, *k)] for k, v in mine.items()}
        per_case = {c[2]: c for c in md_rows(text, label) if len(c) == 8}
        for case in ("circle-v1", "star-v1"):
            assert per_case[case][-1] == shown(geo(ratios[(case, s)] for s in (0, 1)))
        [per_variant] = [c for c in md_rows(text, label) if len(c) == 6]
        assert per_variant[-1] == shown(geo(ratios.values()))
        # the reference on its own robot settings is its own bound
        [own] = [c for c in md_rows(text, f"test-ref--test-arm[alpha={alpha}]") if len(c) == 6]
        assert own[-1] == shown(1.0)
    # the two robot settings have different references: a mix-up would give other numbers
    assert ref[("0.4", "circle-v1", 0)] != ref[("0.8", "circle-v1", 0)]


def test_a_sweep_takes_reference_dir_and_one_without_any_reference_is_unchanged(tagged, tmp_path):
    lead = _arm_run(tmp_path, "test-ref", "lead", alpha=0.4)
    d = _sweep(tmp_path, '"test-inverse"', "s", reference=load_reference(lead))
    text = (d / "summary.md").read_text()
    rows = [r for r in load_results(d) if r["status"] == "ok"]
    theirs = errors(lead)
    for alpha in ("0.4", "0.8"):  # the reference ran at alpha 0.4 only: both variants use it
        label = f"test-inverse--test-arm[alpha={alpha}]"
        ratios = [r["e_mean_mm"] / theirs[(r["trajectory"], r["seed"])] for r in rows if r["variant"] == label]
        [per_variant] = [c for c in md_rows(text, label) if len(c) == 6]
        assert per_variant[-1] == shown(geo(ratios))
    assert f"test-ref in {lead}" in text
    plain = _sweep(tmp_path, '"test-inverse"', "plain")
    text = (plain / "summary.md").read_text()
    assert table_header(text, "variant") == ["variant", "scenario", "seeds", "mean [mm]", "95 % interval [mm]"]
    assert RATIO_HEADER not in text


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("command", ["report", "compare", "run", "sweep"])
@pytest.mark.parametrize("kind", ["missing", "no results"])
def test_a_bad_reference_is_one_line_exit_2_before_any_work(base_run, tmp_path, command, kind):
    bad = tmp_path / "ref"
    if kind == "no results":
        bad.mkdir()
        header = (base_run / "results.csv").read_text().splitlines()[0]
        (bad / "results.csv").write_text(header + "\n")  # an interrupted run: the header only
    out = tmp_path / "out"
    args = {
        "report": ["report", str(base_run), "--out", str(out / "r.html")],
        "compare": ["compare", str(base_run), str(base_run)],
        "run": ["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--out", str(out)],
        "sweep": ["sweep", "--controller", "test-inverse", "--robot", "test-arm", "--out", str(out)],
    }[command]
    done = sh(*args, "--reference", str(bad))
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harness: error: --reference") and "Traceback" not in done.stderr
    assert ("does not exist" if kind == "missing" else "holds no finished case") in lines[0]
    assert not out.exists()  # nothing ran, nothing was written


def test_the_help_names_the_option():
    for command in (["report"], ["compare"], ["run", "suite"], ["sweep"]):
        text = sh(*command, "--help").stdout
        assert "\n  --reference DIR" in text, command
        said = " ".join(text.split("\n  --reference DIR", 1)[1].split())
        assert "are the reference" in said and "× ref" in said and "robot, suite, case, scenario and seed" in said
