"""Contract 1.9's hooks from a plugin's side: a scenario family (by a pattern and by a parse
function), a metric and a sweep executor, registered through ``HARNESS_PLUGINS``
(``harness_hooksplugin``), and what the harness does with a plugin that gets them wrong."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import cli_env
from harness_hooksplugin import BIAS_CALLS, BIAS_COLUMNS, WindArm
from test_sweep import SUITE

from harness import SCENARIO_FAMILIES, PluginError, Scenario, UserError, metrics, plugins, runner, suite, sweep
from harness.cli import main
from harness.metrics import METRIC_COLUMNS
from harness.results import ID_COLUMNS, load_results
from harness.runner import RunRequest
from harness.spec import RobotSpec, scenario_families
from harness.testing import (
    ConformanceError,
    check_robot,
    executor_findings,
    metric_findings,
    scenario_family_findings,
)

HARNESS = [sys.executable, "-m", "harness.cli"]
PLUGINS = "harness_testplugin,harness_hooksplugin"
QUICK = SUITE  # test_sweep's: one lap of 30 points after 0.5 s of lead-in, a case a fraction of a second


@pytest.fixture(autouse=True)
def _hooks(monkeypatch):
    monkeypatch.setenv("HARNESS_PLUGINS", PLUGINS)
    plugins.reset_registry()


@pytest.fixture
def quick(tmp_path) -> Path:
    path = tmp_path / "quick.toml"
    path.write_text(QUICK)
    return path


def _plugin(tmp_path: Path, monkeypatch, name: str, body: str) -> None:
    """A plugin module ``name`` in ``tmp_path``, loaded beside the two test plugins."""
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)  # another test's module of that name
    monkeypatch.setenv("HARNESS_PLUGINS", f"{PLUGINS},{name}")
    plugins.reset_registry()


def sh(*args: str, pythonpath: Path | None = None, plugin: str = "") -> subprocess.CompletedProcess:
    env = cli_env(HARNESS_PLUGINS=PLUGINS + (f",{plugin}" if plugin else ""))
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), env["PYTHONPATH"]])
    return subprocess.run([*HARNESS, *args], capture_output=True, text=True, env=env, timeout=300)


def assert_one_error(code: int, err: str, needle: str) -> None:
    """Bad input: exit 2 and one ``harness: error:`` line holding ``needle``, no traceback."""
    assert code == 2, err
    assert err.strip().splitlines() == [err.strip()], err
    assert err.startswith("harness: error: ") and needle in err, err


def assert_one_error_line(out: subprocess.CompletedProcess, needle: str) -> None:
    """``assert_one_error`` of a command run in a subprocess."""
    assert_one_error(out.returncode, out.stderr, needle)


def cli(capsys, *args: str) -> tuple[int, str, str]:
    """The command in this process (a subprocess costs seconds): exit code, stdout, stderr."""
    capsys.readouterr()
    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def run_quick(quick: Path, out: Path, robot: str = "test-wind-arm", scenarios=("nominal",)):
    req = RunRequest(suite=suite.load(str(quick)), controller="test-inverse", robot=robot, scenarios=tuple(scenarios))
    return runner.run(req, out, progress=False, echo=lambda _line: None)


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- scenario families


def test_a_plugins_families_parse_by_pattern_and_by_parse_function():
    wind = Scenario.parse("wind-2.5mm")
    assert (wind.family, wind.params) == ("wind", (("mm", 2.5),))
    drift = Scenario.parse("drift-y-2")
    assert drift.family == "drift" and (drift.get("axis"), drift.get("mm")) == (1.0, 2.0)
    assert Scenario.parse("payload-25g").family == "payload"  # the built-in grammar is unchanged
    families = scenario_families()  # the order messages list them in: the built-ins, then by name
    assert list(families) == [*SCENARIO_FAMILIES, "drift", "wind"]
    assert families["wind"].plugin == "harness_hooksplugin" and families["nominal"].plugin == "core"


@pytest.mark.parametrize("text", ["wind-3", "wind-xmm", "drift-w-2", "drift-y"])
def test_an_unknown_id_lists_the_plugins_forms_with_the_built_in_ones(text):
    with pytest.raises(UserError, match=f"unknown scenario '{text}'") as err:
        Scenario.parse(text)
    message = str(err.value)
    assert "wind-<mm>mm" in message and "drift-<axis>-<mm>" in message and "payload-<grams>g" in message
    assert "\n" not in message


def test_a_robot_declaring_the_families_plays_them(quick, tmp_path):
    WindArm.played.clear()
    _, results = run_quick(quick, tmp_path / "run", scenarios=("nominal", "wind-3mm", "drift-y-2"))
    assert all(r.ok for r in results), [r.error for r in results]
    # each case reset the robot with its own parsed scenario, in plan order
    assert WindArm.played == ["nominal", "wind-3mm", "drift-y-2"] * 2
    by = {(r.trajectory, r.scenario): r.metrics for r in results}
    for traj in ("circle-v1", "star-v1"):
        base, wind, drift = (by[traj, s] for s in ("nominal", "wind-3mm", "drift-y-2"))
        # The arm is linear: a push adds itself to the error along its axis only. What is
        # left of its transient after the 5 lead-in steps (alpha 0.6: 0.4**5 of 3 mm spread
        # over 30 steps) is under 0.01 mm.
        assert wind["ex_bias_mm"] - base["ex_bias_mm"] == pytest.approx(3.0, abs=0.01)
        assert (wind["ey_bias_mm"], wind["ez_bias_mm"]) == (base["ey_bias_mm"], base["ez_bias_mm"])
        assert drift["ey_bias_mm"] - base["ey_bias_mm"] == pytest.approx(2.0, abs=0.01)
        assert drift["ex_bias_mm"] == base["ex_bias_mm"]


def test_a_robot_that_does_not_declare_a_family_is_refused_before_the_run(quick, tmp_path):
    with pytest.raises(UserError, match="robot test-arm does not support scenario wind-3mm"):
        run_quick(quick, tmp_path / "run", robot="test-arm", scenarios=("wind-3mm",))
    assert not (tmp_path / "run").exists()


def test_the_command_line_plays_a_plugins_scenario_and_refuses_a_malformed_one(quick, tmp_path):
    out = sh("run", "suite", str(quick), "--controller", "test-inverse", "--robot", "test-wind-arm",
             "--scenario", "drift-x-1.5", "--out", str(tmp_path / "run"), "--no-plots", "--quiet")  # fmt: skip
    assert out.returncode == 0, out.stderr
    rows = read_rows(tmp_path / "run" / "results.csv")
    assert [(r["scenario"], r["status"]) for r in rows] == [("drift-x-1.5", "ok")] * 2
    bad = sh("run", "suite", str(quick), "--controller", "test-inverse", "--robot", "test-wind-arm",
             "--scenario", "wind-1.5", "--out", str(tmp_path / "bad"))  # fmt: skip
    assert_one_error_line(bad, "unknown scenario 'wind-1.5'; expected one of: nominal, ")
    assert "wind-<mm>mm" in bad.stderr and not (tmp_path / "bad").exists()


_TWO_GRAMMARS = """
from harness import ScenarioFamilyRecord, hookimpl

@hookimpl
def harness_scenario_families():
    return [
        ScenarioFamilyRecord("low", None, "", "1", pattern=r"z-(?P<a>[12])", help="z-<1|2>", example="z-1"),
        ScenarioFamilyRecord("high", None, "", "1", pattern=r"z-(?P<b>[23])", help="z-<2|3>", example="z-3"),
    ]
"""


def test_an_id_two_grammars_match_is_one_plugin_error_naming_both(tmp_path, monkeypatch):
    _plugin(tmp_path, monkeypatch, "twogrammars", _TWO_GRAMMARS)
    assert Scenario.parse("z-1").family == "low" and Scenario.parse("z-3").family == "high"
    with pytest.raises(PluginError) as err:
        Scenario.parse("z-2")
    message = str(err.value)
    assert "\n" not in message and message.startswith("scenario 'z-2' matches the grammars of ")
    assert "scenario family 'high' (plugin twogrammars" in message and "scenario family 'low'" in message
    assert "HARNESS_DISABLED_PLUGINS=twogrammars" in message


def test_a_family_whose_example_a_built_in_grammar_matches_is_refused_on_the_command_line(
    quick, tmp_path, monkeypatch, capsys
):
    _plugin(tmp_path, monkeypatch, "clash", """
        from harness import ScenarioFamilyRecord, hookimpl

        @hookimpl
        def harness_scenario_families():
            return [ScenarioFamilyRecord("weight", None, "", "1", pattern=r"payload-(?P<g>\\d+)g",
                                         help="payload-<g>g", example="payload-5g")]
    """)  # fmt: skip
    code, _, err = cli(capsys, "run", "suite", str(quick), "--controller", "test-inverse", "--robot", "test-arm",
                       "--out", str(tmp_path / "run"))  # fmt: skip
    assert_one_error(code, err, "' matches the grammars of scenario family 'payload' (plugin core")
    assert "scenario family 'weight' (plugin clash" in err and "HARNESS_DISABLED_PLUGINS=clash" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("record", "text", "needle"),
    [
        # a named group is a number: one that matched a word is the plugin's bug, not a traceback
        ("pattern=r'mood-(?P<k>\\w+)', help='mood-<k>', example='mood-5'", "mood-happy",
         "its pattern's group 'k' matched 'happy', which is not a number"),
        ("'fam:parse_raises', help='f-<n>', example='f-1'", "nominal", "its parse function raised ZeroDivisionError"),
        ("'fam:parse_text', help='f-<n>', example='f-1'", "f-1", "must return {name: number} or None, not"),
        ("pattern=r'f-(?P<n>\\d)', help='f-<n>', example='f-x'", "nominal", "its example 'f-x' does not match"),
        ("'fam:nothing_here', help='f-<n>', example='f-1'", "nominal", "cannot load its factory 'fam:nothing_here'"),
    ],
)  # fmt: skip
def test_a_broken_grammar_is_one_plugin_error(tmp_path, monkeypatch, record, text, needle):
    _plugin(tmp_path, monkeypatch, "fam", f"""
        from harness import ScenarioFamilyRecord, hookimpl

        def parse_raises(text):
            return 1 / 0

        def parse_text(text):
            return {{"n": "one"}} if text.startswith("f-") else None

        @hookimpl
        def harness_scenario_families():
            return [ScenarioFamilyRecord("fam", {record})]
    """)  # fmt: skip
    with pytest.raises(PluginError) as err:
        Scenario.parse(text)
    message = str(err.value)
    assert needle in message and "'fam' (plugin fam" in message and "\n" not in message


@pytest.mark.parametrize(
    ("record", "needle"),
    [
        ("'fam:p', pattern=r'f-\\d', help='f-<n>', example='f-1'", "give either a pattern or a parse function"),
        ("pattern=r'f-(', help='f-<n>', example='f-1'", "is not a regex"),
        ("pattern=r'f-\\d', example='f-1'", "help must be a non-empty string"),
    ],
)
def test_a_malformed_family_record_is_refused_when_the_plugins_load(tmp_path, monkeypatch, record, needle):
    _plugin(tmp_path, monkeypatch, "fam", f"""
        from harness import ScenarioFamilyRecord, hookimpl

        @hookimpl
        def harness_scenario_families():
            return [ScenarioFamilyRecord("fam", {record})]
    """)  # fmt: skip
    with pytest.raises(PluginError, match="plugin 'fam': its harness_scenario_families hook raised ValueError") as err:
        plugins.registry()
    assert needle in str(err.value)


def test_a_spec_may_declare_a_registered_family_only():
    spec = RobotSpec("s", 1, (0.0,), (1.0,), scenarios=("nominal", "wind"))
    assert spec.supports(Scenario.parse("wind-1mm")) and not spec.supports(Scenario.parse("payload-1g"))
    with pytest.raises(ValueError, match="unknown scenario family 'gale'; known: nominal, payload, .*wind"):
        RobotSpec("s", 1, (0.0,), (1.0,), scenarios=("nominal", "gale"))


# --------------------------------------------------------------------------- metrics


def test_a_metrics_columns_follow_the_built_in_ones_and_are_read_back(quick, tmp_path):
    BIAS_CALLS.clear()
    run_dir, results = run_quick(quick, tmp_path / "run", scenarios=("nominal", "wind-3mm"))
    assert metrics.columns() == METRIC_COLUMNS + BIAS_COLUMNS
    with open(run_dir / "results.csv", newline="") as f:
        header = next(csv.reader(f))
    assert tuple(header) == ID_COLUMNS + METRIC_COLUMNS + BIAS_COLUMNS
    rows = json.loads((run_dir / "results.json").read_text())
    assert list(rows[0])[: len(header)] == header and list(rows[0])[len(header)] == "log"
    # called once per case, with the scored steps only (no lead-in), (N, 3) each
    assert BIAS_CALLS == [((30, 3), (30, 3))] * 4 and [r.steps for r in results] == [30] * 4
    back = load_results(run_dir)
    for row, js, r in zip(back, rows, results, strict=True):
        for col in BIAS_COLUMNS:
            assert row[col] == js[col] == r.metrics[col] and isinstance(row[col], float)
    # signed, unlike the built-in errors (which load_results refuses below 0): negative in one case here
    bias = {(row["trajectory"], row["scenario"]): row["ex_bias_mm"] for row in back}
    assert bias["star-v1", "nominal"] < 0 < bias["circle-v1", "nominal"] and bias["circle-v1", "wind-3mm"] > 2.9


def test_compare_reads_a_plugins_columns_and_refuses_a_malformed_one(quick, tmp_path, capsys):
    base, _ = run_quick(quick, tmp_path / "base")
    code, out, err = cli(capsys, "compare", str(base), str(base))
    assert code == 0 and "No case got worse." in out, err
    bad = Path(shutil.copytree(base, tmp_path / "bad"))
    rows = read_rows(base / "results.csv")
    rows[1]["ey_bias_mm"] = "lots"
    with open(bad / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    code, _, err = cli(capsys, "compare", str(base), str(bad))
    assert_one_error(code, err, "results.csv line 3: ey_bias_mm must be a number, got 'lots'")


_FLAKY_METRIC = """
import math
from harness import MetricRecord, hookimpl

CALLS = []

def flaky(target, actual):
    CALLS.append(len(target))
    if len(CALLS) == 1:
        raise RuntimeError("no reference\\nfor this case")
    return {"flaky_mm": math.nan if len(CALLS) == 2 else 1.5, "other_mm": 2.0}

@hookimpl
def harness_metrics():
    return [MetricRecord("flaky", flaky, "", "1", columns=("flaky_mm", "other_mm"))]
"""


def test_a_metric_that_raises_or_gives_nan_fails_its_case_and_the_run_goes_on(quick, tmp_path, monkeypatch):
    _plugin(tmp_path, monkeypatch, "flakymetric", _FLAKY_METRIC)
    run_dir, results = run_quick(quick, tmp_path / "run", scenarios=("nominal", "wind-3mm"))
    assert [r.status for r in results] == ["failed", "failed", "ok", "ok"]
    first, second = results[0].error, results[1].error
    assert first == "metric 'flaky' (plugin flakymetric) raised RuntimeError: no reference for this case"
    assert second == "metric 'flaky' (plugin flakymetric) gave column 'flaky_mm' nan, not a finite number"
    rows = json.loads((run_dir / "results.json").read_text())
    for row in rows[:2]:  # the built-in columns and the other plugin's stay; the failed metric's are empty
        assert all(isinstance(row[c], float) for c in (*METRIC_COLUMNS, *BIAS_COLUMNS))
        assert (row["flaky_mm"], row["other_mm"]) == (None, None)
    assert (rows[2]["flaky_mm"], rows[2]["other_mm"]) == (1.5, 2.0)
    csv_rows = read_rows(run_dir / "results.csv")
    assert [r["status"] for r in csv_rows] == ["failed", "failed", "ok", "ok"] and csv_rows[0]["flaky_mm"] == ""
    assert csv_rows[0]["e_mean_mm"] != "" and float(csv_rows[0]["e_mean_mm"]) == results[0].metrics["e_mean_mm"]


@pytest.mark.parametrize(
    ("columns", "needle", "finding"),
    [
        ("('e_mean_mm',)", "column 'e_mean_mm' is written by metric 'tracking-error' (plugin core) and by metric "
                           "'mine' (plugin mine); uninstall one, or skip one with HARNESS_DISABLED_PLUGINS=mine",
         "another metric writes column 'e_mean_mm' (metric 'tracking-error', plugin core)"),
        ("('ex_bias_mm',)", "column 'ex_bias_mm' is written by metric 'mine' (plugin mine) and by metric "
                            "'test-bias' (plugin harness_hooksplugin); uninstall one, or skip one with "
                            "HARNESS_DISABLED_PLUGINS=mine or HARNESS_DISABLED_PLUGINS=harness_hooksplugin",
         "another metric writes column 'ex_bias_mm' (metric 'test-bias', plugin harness_hooksplugin)"),
        ("('steps',)", "metric 'mine' (plugin mine): column 'steps' is one of results.csv's own; rename it",
         "column 'steps' is one of results.csv's own; rename it"),
    ],
)  # fmt: skip
def test_a_column_another_metric_or_results_csv_has_is_refused(tmp_path, monkeypatch, columns, needle, finding):
    _plugin(tmp_path, monkeypatch, "mine", f"""
        from harness import MetricRecord, hookimpl

        @hookimpl
        def harness_metrics():
            return [MetricRecord("mine", "mine:nothing", "", "1", columns={columns})]
    """)  # fmt: skip
    with pytest.raises(PluginError) as err:
        metrics.columns()
    assert str(err.value) == needle
    # the conformance kit says the same of the metric, beside its factory that does not load
    found = metric_findings("mine")
    assert len(found) == 2 and found[0] == finding
    assert found[1].startswith("measures: raised PluginError: metric 'mine' (plugin mine): cannot load its factory")


def test_a_column_clash_stops_a_run_and_a_sweep_before_they_start(quick, tmp_path, monkeypatch, capsys):
    _plugin(tmp_path, monkeypatch, "clashing", """
        from harness import MetricRecord, hookimpl

        @hookimpl
        def harness_metrics():
            return [MetricRecord("max", "clashing:f", "", "1", columns=("e_max_mm",))]
    """)  # fmt: skip
    head = ["--controller", "test-inverse", "--robot", "test-arm"]
    for args in (["run", "suite", str(quick), *head], ["sweep", *head, "--suite", str(quick)]):
        code, _, err = cli(capsys, *args, "--out", str(tmp_path / "out"))
        assert_one_error(code, err, "column 'e_max_mm' is written by metric 'tracking-error'")
        assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("columns", "needle"),
    [("()", "columns must be a non-empty tuple"), ("('Bias',)", "got ('Bias',)"), ("('a', 'a')", "name one column")],
)
def test_a_malformed_metric_record_is_refused_when_the_plugins_load(tmp_path, monkeypatch, columns, needle):
    _plugin(tmp_path, monkeypatch, "badmetric", f"""
        from harness import MetricRecord, hookimpl

        @hookimpl
        def harness_metrics():
            return [MetricRecord("bad", "badmetric:f", "", "1", columns={columns})]
    """)  # fmt: skip
    with pytest.raises(PluginError, match="plugin 'badmetric': its harness_metrics hook raised ValueError") as err:
        plugins.registry()
    assert needle in str(err.value)


# --------------------------------------------------------------------------- sweep executors


def test_the_executor_named_on_the_command_line_runs_the_units(quick, tmp_path):
    out = sh("sweep", "--controller", "test-inverse", "--robot", "test-wind-arm", "--suite", str(quick),
             "--scenario", "nominal", "wind-3mm", "--executor", "test-inline",
             "--out", str(tmp_path / "s"))  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "running 0 trainings and 2 cells on the test's inline executor" in out.stdout
    assert "2 of 2 cells finished" in out.stdout
    rows = read_rows(tmp_path / "s" / "results.csv")
    assert sorted((r["scenario"], r["trajectory"]) for r in rows) == [
        ("nominal", "circle-v1"),
        ("nominal", "star-v1"),
        ("wind-3mm", "circle-v1"),
        ("wind-3mm", "star-v1"),
    ]
    assert all(r["status"] == "ok" for r in rows)
    # the sweep's table keeps the plugin metric's columns, measured in each cell
    assert all(float(r["ex_bias_mm"]) > 2.9 for r in rows if r["scenario"] == "wind-3mm")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--executor", "test-inline", "--address", "auto"], "--address is for --executor ray"),
        (["--executor", "nope"], "unknown executor 'nope'; known executors: local, ray, test-inline"),
    ],
)
def test_a_bad_executor_choice_is_one_line_exit_2(tmp_path, capsys, args, needle):
    code, _, err = cli(capsys, "sweep", "--controller", "test-inverse", "--robot", "test-arm", *args,
                       "--out", str(tmp_path / "s"))  # fmt: skip
    assert_one_error(code, err, needle)
    assert not (tmp_path / "s").exists()


_BAD_EXECUTORS = """
from harness import ExecutorRecord, hookimpl

class Fine:
    def __init__(self, workers):
        self.workers = workers
    def describe(self):
        return "fine"
    def start(self, env):
        pass
    def stop(self):
        pass
    def run(self, units, echo):
        yield from ()

class RunBreaks(Fine):
    def run(self, units, echo):
        yield from ()
        raise OSError("the queue\\nwent away")

class YieldsJunk(Fine):
    def run(self, units, echo):
        yield "done"

def no_workers():
    return Fine(1)

def not_an_executor(workers):
    return object()

def factory_raises(workers):
    raise KeyError("cluster")

@hookimpl
def harness_sweep_executors():
    return [
        ExecutorRecord("run-breaks", RunBreaks, "", "1"),
        ExecutorRecord("yields-junk", YieldsJunk, "", "1"),
        ExecutorRecord("no-workers", no_workers, "", "1"),
        ExecutorRecord("not-an-executor", not_an_executor, "", "1"),
        ExecutorRecord("factory-raises", factory_raises, "", "1"),
        ExecutorRecord("takes-address", Fine, "", "1", ("address",)),
    ]
"""


@pytest.mark.parametrize(
    ("name", "needle"),
    [
        ("no-workers", "its factory must take workers= (without the capability 'address')"),
        ("takes-address", "its factory must take workers= and address= (it has the capability 'address')"),
        ("not-an-executor", "its factory returned object, which lacks describe(), start(env), stop() or run"),
        ("factory-raises", "its factory raised KeyError: 'cluster'"),
    ],
)
def test_an_executor_that_cannot_be_built_is_one_plugin_error(tmp_path, monkeypatch, name, needle):
    _plugin(tmp_path, monkeypatch, "badexec", _BAD_EXECUTORS)
    with pytest.raises(PluginError) as err:
        sweep.make_executor(sweep.executor_record(name), 1)
    assert str(err.value).startswith(f"executor {name!r} (plugin badexec): ") and needle in str(err.value)


@pytest.mark.parametrize(
    ("name", "needle"),
    [
        ("run-breaks", "executor 'run-breaks' (plugin badexec): run(units, echo) raised OSError: the queue went away"),
        ("yields-junk", "executor 'yields-junk' (plugin badexec): run(units, echo) yielded str; it yields (unit, "),
    ],
)
def test_an_executor_that_breaks_while_it_runs_is_one_line_exit_2(quick, tmp_path, name, needle):
    (tmp_path / "badexec.py").write_text(_BAD_EXECUTORS)  # a process of its own: no traceback reaches stderr
    out = sh("sweep", "--controller", "test-inverse", "--robot", "test-arm", "--suite", str(quick),
             "--executor", name, "--out", str(tmp_path / "s"), pythonpath=tmp_path, plugin="badexec")  # fmt: skip
    assert_one_error_line(out, needle)


def test_a_malformed_executor_record_is_refused_when_the_plugins_load(tmp_path, monkeypatch):
    _plugin(tmp_path, monkeypatch, "setexec", """
        from harness import ExecutorRecord, hookimpl

        @hookimpl
        def harness_sweep_executors():
            return [ExecutorRecord("x", "setexec:X", "", "1", settings="setexec:S")]
    """)  # fmt: skip
    with pytest.raises(PluginError, match="its harness_sweep_executors hook raised ValueError: executor 'x': an "):
        plugins.registry()


# --------------------------------------------------------------------------- listing and the kit


def test_plugins_json_shows_the_new_records(capsys):
    assert main(["plugins", "--json"]) == 0
    rows = {(r["kind"], r["name"]): r for r in json.loads(capsys.readouterr().out)}
    wind, drift = rows["scenario", "wind"], rows["scenario", "drift"]
    assert wind["pattern"] == r"wind-(?P<mm>\d+(?:\.\d+)?)mm"
    assert (wind["help"], wind["example"]) == ("wind-<mm>mm", "wind-3mm")
    assert (drift["pattern"], drift["help"], drift["example"]) == (None, "drift-<axis>-<mm>", "drift-z-1")
    assert wind["distribution"] == "module harness_hooksplugin" and wind["contract"] == ">=1.9,<2"
    assert rows["metric", "test-bias"]["columns"] == list(BIAS_COLUMNS)
    assert rows["metric", "tracking-error"]["columns"] == list(METRIC_COLUMNS)
    assert rows["executor", "test-inline"]["description"] == "units in the driver's process"
    assert rows["executor", "ray"]["capabilities"] == ["address"] and rows["executor", "local"]["capabilities"] == []
    assert rows["scenario", "payload"]["example"] == "payload-25g"


def test_the_kit_plays_each_declared_familys_example():
    WindArm.played.clear()
    check_robot(WindArm(), capabilities=("static_inverse",))
    # the examples of the registry's records: a built-in one and both of the plugin's
    assert {"nominal", "wind-3mm", "drift-z-1"} <= set(WindArm.played)


class _WindBreaks(WindArm):
    def _step(self, actuation):
        out = super()._step(actuation)
        return out * float("nan") if self._push[0] else out


def test_the_kit_finds_a_robot_that_breaks_under_a_plugins_family():
    with pytest.raises(ConformanceError, match=r"declared scenarios: step 0 returned NaN or inf .* under scenario "
                                               r"wind-3mm \(family wind\)$"):  # fmt: skip
        check_robot(_WindBreaks())
    assert scenario_family_findings("wind", _WindBreaks(), steps=20) == [
        "test-wind-arm under scenario wind-3mm: step 0 returned NaN or inf for an actuation inside the bounds"
    ]


def test_plugins_check_covers_families_metrics_and_executors(capsys, tmp_path, monkeypatch):
    names = ["wind", "drift", "test-bias", "test-inline", "local", "tracking-error", "test-wind-arm"]
    assert main(["plugins", "check", *names, "--robot", "test-wind-arm"]) == 0
    assert capsys.readouterr().out.splitlines() == [f"{n}: ok" for n in names]
    assert main(["plugins", "check", "wind", "--robot", "test-arm"]) == 1
    assert capsys.readouterr().out.splitlines() == [
        "scenario wind: robot test-arm does not declare it (spec.scenarios: nominal, payload, sensor-noise)"
    ]
    _plugin(tmp_path, monkeypatch, "flakymetric", _FLAKY_METRIC)
    assert metric_findings("flaky") == ["measures: raised RuntimeError: no reference for this case"]
    assert main(["plugins", "check", "flaky"]) == 1
    assert capsys.readouterr().out.splitlines() == ["metric flaky: gave column 'flaky_mm' nan, not a finite number"]


def test_the_kit_checks_an_executor_without_starting_it(tmp_path, monkeypatch):
    _plugin(tmp_path, monkeypatch, "badexec", _BAD_EXECUTORS)
    assert executor_findings("run-breaks") == []  # built, never run
    assert executor_findings("takes-address") == [
        "its factory must take workers= and address= (it has the capability 'address'), see "
        "harness.hookspecs.ExecutorRecord"
    ]
    assert executor_findings("not-an-executor") == ["object has no describe(), start(), stop(), run()"]
    assert executor_findings("factory-raises") == ["its factory raised KeyError: 'cluster'"]


def test_a_family_an_older_plugin_added_to_scenario_families_still_parses_with_a_warning():
    code = """
import warnings
import harness
harness.SCENARIO_FAMILIES["gusty"] = (r"gusty-(?P<n>[0-9]+)", ("n",))  # what a 1.8 plugin could do
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    got = harness.Scenario.parse("gusty-3")
    nominal = harness.Scenario.parse("nominal")
moved = [str(w.message) for w in caught if issubclass(w.category, harness.PluginDeprecationWarning)]
print(got.family, dict(got.params)["n"], nominal.family, len(moved), "harness_scenario_families" in moved[0])
"""
    env = cli_env(HARNESS_PLUGINS="")  # the installed plugins only
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["gusty", "3.0", "nominal", "1", "True"]
