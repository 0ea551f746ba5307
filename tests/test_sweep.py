"""``harness sweep``: the grid, the plan, the local and Ray executors, resume, kills, report/compare."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import TESTS, cli_env, sigint_default

from harness import plugins, report, runner, sweep
from harness.artifacts import Cache
from harness.errors import UserError

HARNESS = [sys.executable, "-m", "harness.cli"]
# One lap of 30 points after half a second of lead-in: a cell is a fraction of a second.
SUITE = """
[suite]
name = "quick"
seeds = [0]
lead_in_s = 0.5

[[cases]]
trajectory = "circle-v1"
params = { laps = 1, points_per_lap = 30 }

[[cases]]
trajectory = "star-v1"
params = { laps = 1, points_per_lap = 30 }
"""
IK_SMALL = {"static_samples": 400, "ik_epochs": 60}


def sweep_file(tmp_path: Path, head: str, tail: str = "", name: str = "grid.toml") -> Path:
    path = tmp_path / name
    path.write_text(f"[sweep]\n{head}\n{tail}\n{SUITE}")
    return path


def grid(tmp_path: Path, seeds: str = "[0, 1]", epochs: int = 60, controllers: str = '"test-inverse", "ik"') -> Path:
    return sweep_file(
        tmp_path,
        f'controllers = [{controllers}]\nrobots = ["test-arm"]\nscenarios = ["nominal", "payload-25g"]\n'
        f"seeds = {seeds}",
        f"[settings.ik]\nstatic_samples = 400\nik_epochs = {epochs}\n" if "ik" in controllers else "",
    )


def sh(*args: str, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*HARNESS, *args], capture_output=True, text=True, env=env or cli_env(), timeout=timeout)


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def quiet(_line: str) -> None:
    pass


# --------------------------------------------------------------------------- the grid


def test_flags_and_a_file_describe_the_same_grid(tmp_path):
    suite_path = tmp_path / "quick.toml"
    suite_path.write_text(SUITE)
    flags = sweep.from_flags(
        controllers=["test-inverse", "ik"],
        robots=["test-arm"],
        suite=str(suite_path),
        scenarios=["nominal", "payload-25g"],
        seeds=["0-1"],
        sets=["ik.static_samples=400", "ik.ik_epochs=60,120"],
    )
    spec = sweep.load_file(
        sweep_file(
            tmp_path,
            'controllers = ["test-inverse", "ik"]\nrobots = ["test-arm"]\nscenarios = ["nominal", "payload-25g"]\n'
            'seeds = "0-1"',
            "[settings.ik]\nstatic_samples = 400\nik_epochs = [60, 120]\n",
        )
    )
    assert spec.same_grid(flags) and spec.name == "grid" and flags.name == f"quick-{flags.digest()}"
    labels = [v.label for v in spec.variants()]
    assert labels == [
        "test-inverse--test-arm",
        "ik[static_samples=400,ik_epochs=60]--test-arm",
        "ik[static_samples=400,ik_epochs=120]--test-arm",
    ]
    cells = spec.cells()
    assert len(cells) == 3 * 2 * 2 and len({c.id for c in cells}) == len(cells)
    assert cells[0].id == "test-inverse--test-arm--nominal--s0"
    assert cells[4].id == "ik@static_samples=400,ik_epochs=60--test-arm--nominal--s0"
    # sweep.toml holds the grid with the suite inline and reads back as the same grid
    import tomli_w

    (tmp_path / "saved.toml").write_text(tomli_w.dumps(spec.to_dict()))
    assert sweep.load_file(tmp_path / "saved.toml").same_grid(spec)


def test_a_bare_setting_goes_to_the_only_controller_and_a_robot_setting_to_its_robot(tmp_path):
    spec = sweep.from_flags(
        controllers=["ik"], robots=["test-arm"], sets=["ik_epochs=[5, 6]"], robot_sets=["alpha=0.5,0.7"]
    )
    assert [(v.controller_config, v.robot_config) for v in spec.variants()] == [
        ({"ik_epochs": 5}, {"alpha": 0.5}),
        ({"ik_epochs": 5}, {"alpha": 0.7}),
        ({"ik_epochs": 6}, {"alpha": 0.5}),
        ({"ik_epochs": 6}, {"alpha": 0.7}),
    ]
    assert spec.seeds == (0,) and spec.scenarios == ("nominal",)  # the standard suite's


@pytest.mark.parametrize(
    ("items", "expected"),
    [([0, 1, 2], (0, 1, 2)), (["0-4"], (0, 1, 2, 3, 4)), (["0,3", "7-8"], (0, 3, 7, 8)), (["5"], (5,))],
)
def test_seeds_are_lists_and_ranges(items, expected):
    assert sweep.parse_seeds(items) == expected


@pytest.mark.parametrize(
    ("items", "match"),
    [(["-1"], "non-negative"), (["4-2"], "backwards"), (["0-1", "1"], "twice"), (["0-5000"], "at most"), ([], "one")],
)
def test_bad_seeds_are_refused(items, match):
    with pytest.raises(UserError, match=match):
        sweep.parse_seeds(items)


@pytest.mark.parametrize(
    ("head", "tail", "match"),
    [
        ('controllers = ["ik"]\nrobots = ["test-arm"]\ncolour = 1', "", "unknown key 'colour'"),
        ('controllers = ["ik"]\nrobots = ["test-arm"]', "[settings.trpo]\nsteps = 1\n", "trpo is not in the sweep"),
        ('controllers = ["ik"]\nrobots = ["test-arm"]', "[settings.ik]\nik_epochs = []\n", "empty list"),
        ('controllers = ["ik"]\nrobots = ["test-arm"]', "[settings.ik]\nik_epochs = [1, 1]\n", "listed twice"),
        ('controllers = ["ik"]\nrobots = ["test-arm"]', "[settings.ik]\nik_epochs = nan\n", "string, number"),
        (
            'controllers = ["ik"]\nrobots = ["test-arm"]\nseeds = "0-999"',
            "[settings.ik]\na = [1,2,3,4,5,6,7,8,9,10,11]\n",
            "at most 10000",
        ),
        ('controllers = []\nrobots = ["test-arm"]', "", "non-empty array"),
        ('controllers = ["ik"]\nrobots = ["test-arm"]\nsuite = "standard"', "", "not both"),
        ('controllers = ["ik"]\nrobots = ["test-arm"]\nscenarios = ["payload-lots"]', "", "payload"),
        ('robots = ["test-arm"]', "", r"\[sweep\]: missing required key 'controllers'"),
        ('controllers = ["ik", "ik"]\nrobots = ["test-arm"]', "", "key 'controllers' lists a name twice"),
        ('controllers = [1]\nrobots = ["test-arm"]', "", "key 'controllers' must be an array of strings, got \\[1\\]"),
        ('controllers = "ik"\nrobots = "test-arm"\nname = " "', "", "key 'name' must be a non-empty string"),
        ('controllers = "ik"\nrobots = "test-arm"\nsuite = 3', "", "key 'suite' must be a string"),
        ('controllers = "ik"\nrobots = "test-arm"\nsuite = ""', "", "key 'suite' must be a suite name or a path"),
    ],
)
def test_bad_sweep_files_are_one_user_error(tmp_path, head, tail, match):
    with pytest.raises(UserError, match=match):
        sweep.load_file(sweep_file(tmp_path, head, tail))


def test_a_single_name_in_a_sweep_file_is_a_list_of_one(tmp_path):
    spec = sweep.load_file(sweep_file(tmp_path, 'controllers = "ik"\nrobots = "test-arm"\nscenarios = "nominal"'))
    assert (spec.controllers, spec.robots, spec.scenarios, spec.name) == (("ik",), ("test-arm",), ("nominal",), "grid")


def test_bad_variants_are_refused_before_anything_runs(tmp_path):
    for head, match in [
        ('controllers = ["nope"]\nrobots = ["test-arm"]', "unknown controller"),
        (
            'controllers = ["test-inverse"]\nrobots = ["test-arm"]\nscenarios = ["chamber-loss-1-50"]',
            "does not support",
        ),
    ]:
        spec = sweep.load_file(sweep_file(tmp_path, head))
        with pytest.raises(UserError, match=match):
            sweep.make_plan(spec, tmp_path / "out")
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- the plan


def test_the_plan_trains_each_cache_key_once_and_it_is_the_key_a_run_uses(tmp_path):
    plan = sweep.make_plan(sweep.load_file(grid(tmp_path)), tmp_path / "s")
    # ik x 2 seeds: the two scenarios of a seed share a training; test-inverse trains nothing
    assert len(plan.trainings) == 2 and len(plan.cells) == 8
    ik_cells = [c for c in plan.cells if c.variant.controller == "ik"]
    assert {plan.training_of[c.id] for c in ik_cells} == set(plan.trainings)
    assert all(plan.training_of[c.id] is None for c in plan.cells if c.variant.controller == "test-inverse")
    # a plain run of one ik cell fills exactly the cache entry the plan names
    cell = ik_cells[0]
    runner.run(plan.cell_units[cell.id].request, tmp_path / "plain", progress=False, echo=quiet)
    assert [e["key"] for e in Cache().entries()] == [plan.training_of[cell.id]]
    assert plan.cached() == {plan.training_of[cell.id]}


# --------------------------------------------------------------------------- the local executor


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One sweep run to the end on two local workers: (plan, outcome, its cache)."""
    mp = pytest.MonkeyPatch()
    tmp = tmp_path_factory.mktemp("sweep")
    mp.setenv("HARNESS_PLUGINS", "harness_testplugin")
    mp.setenv("HARNESS_CACHE_DIR", str(tmp / "cache"))
    plugins.reset_registry()
    try:
        plan = sweep.make_plan(sweep.load_file(grid(tmp)), tmp / "s")
        lines: list[str] = []
        outcome = sweep.run(plan, sweep.LocalExecutor(2), echo=lines.append)
        yield plan, outcome, lines, tmp / "cache"
    finally:
        mp.undo()
        plugins.reset_registry()


@pytest.mark.slow
def test_a_local_sweep_writes_a_run_directory_per_cell_and_gathers_them(finished, tmp_path):
    plan, outcome, lines, _ = finished
    assert outcome.code == 0 and outcome.finished == outcome.total == 8
    d = plan.dir
    for c in plan.cells:
        run_dir = d / "cells" / c.id
        assert {"results.csv", "results.json", "summary.md", "config.toml", "env.json"} <= set(os.listdir(run_dir))
    rows = read_rows(d / "results.csv")
    assert len(rows) == 8 * 2
    assert list(rows[0])[:4] == ["cell", "variant", "set.static_samples", "set.ik_epochs"]
    assert [r["cell"] for r in rows[::2]] == [c.id for c in plan.cells]  # plan order, not finishing order
    ik = [r for r in rows if r["controller"] == "ik"]
    assert {r["set.ik_epochs"] for r in ik} == {"60"} and {r["set.ik_epochs"] for r in rows} == {"60", ""}
    # each row is exactly what the cell's own run directory holds
    for r in rows:
        own = [x for x in read_rows(d / "cells" / r["cell"] / "results.csv") if x["trajectory"] == r["trajectory"]]
        assert own == [{k: v for k, v in r.items() if k in own[0]}]
    # progress came back to the driver, one line per training and cell
    assert sum(line.startswith("[") for line in lines) == 2 + 8
    assert [json.loads(x)["status"] for x in (d / "journal.jsonl").read_text().splitlines()] == ["done"] * 10


@pytest.mark.slow
def test_a_cell_gives_the_numbers_a_plain_run_gives(finished, tmp_path, monkeypatch):
    plan, _, _, cache = finished
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(cache))  # the sweep's trained artifacts
    cell = next(c for c in plan.cells if c.variant.controller == "ik" and c.scenario == "payload-25g")
    _, results = runner.run(plan.cell_units[cell.id].request, tmp_path / "plain", progress=False, echo=quiet)
    mine = [r for r in read_rows(plan.dir / "results.csv") if r["cell"] == cell.id]
    assert [float(r["e_mean_mm"]) for r in mine] == [r.metrics["e_mean_mm"] for r in results]


@pytest.mark.slow
def test_the_summary_gives_the_mean_and_students_t_interval_across_seeds(finished):
    import statistics

    from scipy import stats

    def interval(vals: list[float]) -> str:
        mean, half = (
            statistics.mean(vals),
            stats.t.ppf(0.975, len(vals) - 1) * statistics.stdev(vals) / len(vals) ** 0.5,
        )
        return f"{mean:.2f} | [{mean - half:.2f}, {mean + half:.2f}]"

    plan, _, _, _ = finished
    rows = read_rows(plan.dir / "results.csv")
    text = (plan.dir / "summary.md").read_text()
    assert "Student's t" in text and "8 of 8 cells finished" in text
    label = "ik[static_samples=400,ik_epochs=60]--test-arm"
    mine = [r for r in rows if r["variant"] == label]
    # per case: circle-v1 under payload, across the two seeds
    vals = [float(r["e_mean_mm"]) for r in mine if r["scenario"] == "payload-25g" and r["trajectory"] == "circle-v1"]
    assert len(vals) == 2 and vals[0] != vals[1]
    assert f"| {label} | payload-25g | circle-v1 | 2 | {interval(vals)} | 0 |" in text
    # per variant and scenario: each seed's mean over the suite's cases, then across seeds
    per_seed = [
        statistics.mean(float(r["e_mean_mm"]) for r in mine if r["scenario"] == "nominal" and r["seed"] == seed)
        for seed in ("0", "1")
    ]
    assert f"| {label} | nominal | 2 | {interval(per_seed)} |" in text
    from harness.stats import mean_interval95

    assert mean_interval95([3.0]) == (3.0, None)


@pytest.mark.slow
def test_a_finished_sweep_runs_nothing_again(finished, monkeypatch):
    plan, _, _, cache = finished
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(cache))
    before = {c.id: os.stat(plan.dir / "cells" / c.id / "env.json").st_ino for c in plan.cells}
    journal = (plan.dir / "journal.jsonl").read_text()
    csv_before = (plan.dir / "results.csv").read_bytes()
    lines: list[str] = []
    outcome = sweep.run(plan, sweep.LocalExecutor(2), echo=lines.append)
    assert outcome.code == 0 and outcome.finished == 8
    assert "(8 finished)" in lines[0] and "running 0 trainings and 0 cells" in lines[0]
    assert {c.id: os.stat(plan.dir / "cells" / c.id / "env.json").st_ino for c in plan.cells} == before
    assert (plan.dir / "journal.jsonl").read_text() == journal
    assert (plan.dir / "results.csv").read_bytes() == csv_before


@pytest.mark.slow
def test_a_failed_training_is_recorded_with_its_error_and_retried_only_on_request(tmp_path, monkeypatch):
    blocked = tmp_path / "cache"
    blocked.write_text("not a folder")  # the cache cannot be written: every training fails
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(blocked))
    plan = sweep.make_plan(sweep.load_file(grid(tmp_path, seeds="[0]")), tmp_path / "s")
    out = sweep.run(plan, sweep.LocalExecutor(2), echo=quiet)
    ik = [c.id for c in plan.cells if c.variant.controller == "ik"]
    assert out.code == 1 and out.finished == 2 and sorted(out.failed) == sorted(ik)
    journal = [json.loads(x) for x in (plan.dir / "journal.jsonl").read_text().splitlines()]
    train = [r for r in journal if r["kind"] == "train"]
    assert len(train) == 1 and train[0]["status"] == "failed" and "Error" in train[0]["error"]
    assert all(r["ran"] is False and "its training failed" in r["error"] for r in journal if r["unit"] in ik)
    summary = (plan.dir / "summary.md").read_text()
    assert "## Cells not finished" in summary and all(c in summary for c in ik)

    blocked.unlink()  # the storage is back; without --retry-failed nothing runs
    lines: list[str] = []
    again = sweep.run(plan, sweep.LocalExecutor(2), echo=lines.append)
    assert again.code == 1 and again.finished == 2 and any("not retried" in line for line in lines)
    assert len((plan.dir / "journal.jsonl").read_text().splitlines()) == len(journal)

    retried = sweep.run(plan, sweep.LocalExecutor(2), retry_failed=True, echo=quiet)
    assert retried.code == 0 and retried.finished == 4
    assert len(read_rows(plan.dir / "results.csv")) == 4 * 2


@pytest.mark.slow
def test_cases_that_fail_are_results_and_make_exit_code_1(tmp_path):
    spec = sweep.load_file(sweep_file(tmp_path, 'controllers = ["test-nan"]\nrobots = ["test-arm"]'))
    plan = sweep.make_plan(spec, tmp_path / "s")
    out = sweep.run(plan, sweep.LocalExecutor(1), echo=quiet)
    assert out.code == 1 and out.finished == 1 and not out.failed
    rows = read_rows(plan.dir / "results.csv")
    assert [r["status"] for r in rows] == ["failed", "failed"] and "NaN" in rows[0]["error"]
    assert "## Failed cases" in (plan.dir / "summary.md").read_text()


def test_a_second_driver_on_the_same_sweep_is_refused(tmp_path):
    plan = sweep.make_plan(sweep.load_file(grid(tmp_path, seeds="[0]")), tmp_path / "s")
    plan.dir.mkdir()
    with sweep._file_lock(plan.dir / ".lock") as mine:
        assert mine
        with pytest.raises(UserError, match="another harness sweep is running"):
            sweep.run(plan, sweep.LocalExecutor(1), echo=quiet)


# --------------------------------------------------------------------------- the command line


@pytest.mark.slow
def test_the_cli_runs_a_sweep_from_flags_and_continues_it(tmp_path):
    suite_path = tmp_path / "quick.toml"
    suite_path.write_text(SUITE)
    args = [
        "sweep",
        "--controller",
        "test-inverse",
        "--robot",
        "test-arm",
        "--suite",
        str(suite_path),
        "--seeds",
        "0-2",
        "--workers",
        "2",
        "--out",
        str(tmp_path / "s"),
    ]
    out = sh(*args)
    assert out.returncode == 0, out.stderr
    assert "| test-inverse--test-arm | nominal | 3 |" in out.stdout and "3 of 3 cells finished" in out.stdout
    again = sh(*args)
    assert again.returncode == 0 and "(3 finished)" in again.stdout
    resumed = sh("sweep", str(tmp_path / "s"), "--dry-run")
    assert resumed.returncode == 0 and resumed.stdout.count("[finished]") == 3
    other = sh("sweep", "--controller", "test-inverse", "--robot", "test-arm", "--out", str(tmp_path / "s"))
    assert other.returncode == 2 and "holds another sweep" in other.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--controller", "nope", "--robot", "test-arm"], "unknown controller"),
        (["--controller", "test-inverse", "ik", "--robot", "test-arm", "--set", "k=1"], "say which controller"),
        (["--controller", "ik", "--robot", "test-arm", "--set", "trpo.steps=1"], "not among"),
        (["--controller", "test-inverse", "--robot", "test-arm", "--seeds", "x"], "non-negative integer"),
        (["--controller", "test-inverse", "--robot", "test-arm", "--workers", "0"], "--workers"),
        (["--controller", "test-inverse", "--robot", "test-arm", "--address", "auto"], "--executor ray"),
        (["--robot", "test-arm"], "--controller and --robot"),
        (["missing.toml"], "does not exist"),
    ],
)
@pytest.mark.slow
def test_bad_input_on_the_command_line_is_one_line_exit_2(tmp_path, args, needle):
    out = sh("sweep", *args, "--out", str(tmp_path / "s"))
    assert out.returncode == 2 and needle in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


@pytest.mark.slow
def test_report_and_compare_accept_a_sweep_directory(finished, tmp_path):
    plan, _, _, _ = finished
    base = Path(shutil.copytree(plan.dir, tmp_path / "base"))
    new = Path(shutil.copytree(plan.dir, tmp_path / "new"))
    # one variant's case got worse in the new sweep, the same case of the other variant did not;
    # 4x: with 2 seeds a side and 9 rows tested (alpha / 9 each) a single case of ik, whose
    # trainings spread it by about 12 %, is flagged from about 3.5x (the gate prints its floor)
    rows = read_rows(new / "results.csv")
    for r in rows:
        if r["controller"] == "ik" and r["trajectory"] == "circle-v1" and r["scenario"] == "nominal":
            r["e_mean_mm"] = str(float(r["e_mean_mm"]) * 4)  # every seed of the case
    with open(new / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    from harness import compare

    text, comps = compare.compare_markdown(base, new)
    cases = [c for c in comps if not c.suite]  # and the suite row, the seeds' shared effect
    worse = [c for c in cases if c.worse]
    seeds = len({r["seed"] for r in rows})
    assert len(cases) == 16 // seeds and len(worse) == 1  # a case's seeds are its samples
    assert worse[0].name.startswith("ik[static_samples=400,ik_epochs=60]--test-arm: circle-v1")
    out = sh("compare", str(base), str(new), "--fail-on-regression")
    assert out.returncode == 1 and "test-inverse--test-arm: circle-v1 (nominal, seed" in out.stdout
    page = report.write_report([base], progress=False).read_text()
    assert "sweep of 2 variants" in page and page.count("<details open>") == 16
    assert page.count('<td class="l">ik[static_samples=400,ik_epochs=60]--test-arm</td>') == 8


# --------------------------------------------------------------------------- kills and Ctrl-C


def _cells_done(d: Path) -> set[str]:
    cells = d / "cells"
    return {p.name for p in cells.iterdir() if not p.name.startswith(".")} if cells.is_dir() else set()


def _start(tmp_path: Path, train: bool) -> tuple[subprocess.Popen, Path, list[str], int]:
    """A sweep driver in a subprocess, its directory, its command and its number of cells
    (8): with ``train`` two trainings first, else a controller that trains nothing.

    The kills below come once a cell has finished, when the trainings are done: a
    training killed in its first seconds leaves an empty dataset file that the pipeline
    cannot resume from (``datasets.collect(resume=True)``: "not an MCAP file")."""
    spec = grid(tmp_path, '"0-1"', 150) if train else grid(tmp_path, '"0-3"', controllers='"test-inverse"')
    d = tmp_path / "s"
    args = [*HARNESS, "sweep", str(spec), "--workers", "2", "--out", str(d)]
    env = cli_env(HARNESS_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, preexec_fn=sigint_default
    )
    return p, d, args, 8


def _journal(d: Path) -> list[dict]:
    path = d / "journal.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.is_file() else []


def _wait_for(cond, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.05)


def _workers(pid: int) -> list[int]:
    try:
        kids = [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []
    return [k for k in kids if "resource_tracker" not in Path(f"/proc/{k}/cmdline").read_text()]


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"  # a zombie runs nothing
    except OSError:
        return True


def _finish_and_check(d: Path, args: list[str], finished_before: dict[str, int], n_cells: int, cache: Path) -> None:
    out = subprocess.run(args, capture_output=True, text=True, env=cli_env(HARNESS_CACHE_DIR=str(cache)), timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    # no finished cell ran again: its run directory is the very one written before the kill
    assert {c: os.stat(d / "cells" / c / "env.json").st_ino for c in finished_before} == finished_before
    keys = [(r["cell"], r["trajectory"]) for r in read_rows(d / "results.csv")]
    assert len(keys) == len(set(keys)) == n_cells * 2  # nothing lost, nothing twice
    per_cell = [r["unit"] for r in _journal(d) if r["kind"] == "cell" and r["status"] == "done"]
    assert len(per_cell) == len(set(per_cell))


needs_proc = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds worker processes in /proc")


@needs_proc
@pytest.mark.parametrize(
    "sig, code, word",
    [(signal.SIGKILL, -signal.SIGKILL, ""), (signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
)
@pytest.mark.slow
def test_a_driver_stopped_mid_sweep_continues_without_running_a_finished_cell_again(tmp_path, sig, code, word):
    train = sig == signal.SIGKILL  # one with trained artifacts to find again in the cache
    p, d, args, n_cells = _start(tmp_path, train)
    _wait_for(lambda: len(_cells_done(d)) >= 1 or p.poll() is not None)
    workers = _workers(p.pid)
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    if word:  # Ctrl-C 130, SIGTERM 143, as every command: one line saying so, no traceback
        assert err.strip().splitlines() == [
            f"harness: {word}; the {len(_cells_done(d))} finished cells are in {d}; the same command continues"
        ], err
    assert workers
    _wait_for(lambda: all(_gone(w) for w in workers), timeout=10)  # the driver's workers went with it
    finished_before = {c: os.stat(d / "cells" / c / "env.json").st_ino for c in _cells_done(d)}
    assert 1 <= len(finished_before) < n_cells
    _finish_and_check(d, args, finished_before, n_cells, tmp_path / "cache")
    assert len(Cache(tmp_path / "cache").entries()) == (2 if train else 0)


@pytest.mark.slow
@needs_proc
def test_a_killed_worker_is_replaced_and_no_cell_runs_twice(tmp_path):
    p, d, args, n_cells = _start(tmp_path, train=True)
    _wait_for(lambda: len(_cells_done(d)) >= 1 or p.poll() is not None)
    finished_before = {c: os.stat(d / "cells" / c / "env.json").st_ino for c in _cells_done(d)}
    workers = _workers(p.pid)
    assert workers, "no worker to kill"
    os.kill(workers[0], signal.SIGKILL)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, out + err
    assert "a worker process died" in out
    _finish_and_check(d, args, finished_before, n_cells, tmp_path / "cache")


@pytest.mark.slow
def test_a_pool_that_breaks_between_two_submissions_is_rebuilt(tmp_path, monkeypatch):
    """A worker can die after the driver's wait and before its next submit: the submit
    raises, that unit has not started, and the sweep goes on in a new pool (this race once
    ended the killed-worker test above with a traceback)."""
    import concurrent.futures
    from concurrent.futures.process import BrokenProcessPool

    pools: list[concurrent.futures.ProcessPoolExecutor] = []

    class BreaksAtItsThirdSubmit(concurrent.futures.ProcessPoolExecutor):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            pools.append(self)
            self.submitted = 0

        def submit(self, *args, **kwargs):
            self.submitted += 1
            if self is pools[0] and self.submitted == 3:
                raise BrokenProcessPool("a worker died")
            return super().submit(*args, **kwargs)

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", BreaksAtItsThirdSubmit)
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    plan = sweep.make_plan(sweep.load_file(grid(tmp_path, seeds="[0]")), tmp_path / "s")
    lines: list[str] = []
    out = sweep.run(plan, sweep.LocalExecutor(2), echo=lines.append)
    assert out.code == 0 and out.finished == out.total == 4
    assert len(pools) == 2 and any("a worker process died" in line for line in lines)
    units = [json.loads(x)["unit"] for x in (plan.dir / "journal.jsonl").read_text().splitlines()]
    assert len(units) == len(set(units)) == 5  # one training and four cells, each once


# --------------------------------------------------------------------------- Ray


def test_the_ray_executor_without_ray_is_one_clear_error(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(UserError, match=r"pip install .*harness\[ray\]"):
        sweep.RayExecutor(2)


@pytest.mark.slow
def test_a_local_ray_cluster_gives_the_same_results_csv_as_local_workers(finished, tmp_path, monkeypatch):
    # pytest -ra (the project's default) prints the reason with the skip
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install -c constraints.txt -e '.[ray]')")
    plan, _, _, _ = finished
    # a fresh cache: the trainings run in Ray's workers too
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        ray_plan = sweep.make_plan(sweep.load_file(plan.dir / "sweep.toml"), tmp_path / "ray")
        lines: list[str] = []
        outcome = sweep.run(ray_plan, sweep.RayExecutor(2), echo=lines.append)
    finally:
        ray.shutdown()
    assert outcome.code == 0 and outcome.finished == 8, lines
    assert sum(line.startswith("[") for line in lines) == 2 + 8
    assert (tmp_path / "ray" / "results.csv").read_bytes() == (plan.dir / "results.csv").read_bytes()
    assert len(Cache().entries()) == 2
