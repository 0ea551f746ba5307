"""The command line as a user meets it: a subprocess, exit codes, one-line errors."""

import json
import subprocess
import sys

import pytest
from conftest import cli_env

HARNESS = [sys.executable, "-m", "harness.cli"]


def sh(*args, env=None, cwd=None):
    return subprocess.run([*HARNESS, *args], capture_output=True, text=True, env=env or cli_env(), cwd=cwd, timeout=300)


def test_version():
    out = sh("--version")
    assert out.returncode == 0 and out.stdout.startswith("harness ")


def test_plugins_json_lists_builtins_without_importing_torch():
    code = (
        "import json, sys; from harness.cli import main; main(['plugins', '--json']); "
        "assert 'torch' not in sys.modules, 'listing imported torch'"
    )
    env = cli_env(HARNESS_PLUGINS="")  # the installed plugins only (the test plugin imports torch)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    keys = {"name", "kind", "version", "distribution", "description", "capabilities", "settings", "contract"}
    keys |= {"harness_contract"}
    extra = {"scenario": {"help", "example", "pattern"}, "metric": {"columns"}}  # contract 1.9's kinds
    assert all(set(r) == keys | extra.get(r["kind"], set()) for r in rows)
    assert {r["kind"] for r in rows} >= {"robot", "controller", "scenario", "metric", "executor"}
    names = {(r["kind"], r["name"]) for r in rows}
    assert ("trajectory", "circle-v1") in names and ("suite", "standard") in names
    assert ("robot", "test-arm") not in names
    assert {r["distribution"] for r in rows if r["name"] == "circle-v1"} == {"soft-robot-harness"}


def test_suites_lists_standard():
    out = sh("suites")
    assert out.returncode == 0
    assert "standard:" in out.stdout and "circle-v1" in out.stdout


@pytest.mark.slow
def test_run_suite_prints_the_table_and_exits_0(tmp_path):
    out = sh(
        "run", "suite", "standard", "--controller", "test-inverse", "--robot", "test-arm", "--out", str(tmp_path / "r")
    )
    assert out.returncode == 0, out.stderr
    assert "euclid [mm]" in out.stdout and "circle-v1" in out.stdout
    assert "\x1b[" not in out.stderr and "\r" not in out.stderr  # no terminal codes in a pipe
    assert (tmp_path / "r" / "results.csv").is_file()


@pytest.mark.slow
def test_rerun_reproduces_the_numbers(tmp_path):
    sh(
        "run",
        "suite",
        "--controller",
        "test-inverse",
        "--robot",
        "test-arm",
        "--robot-set",
        "noise_mm=0.3",
        "--seed",
        "2",
        "--out",
        str(tmp_path / "a"),
    )
    out = sh("rerun", str(tmp_path / "a"), "--out", str(tmp_path / "b"))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "a" / "results.csv").read_text().replace("/a/", "") == (
        tmp_path / "b" / "results.csv"
    ).read_text()


@pytest.mark.slow
def test_run_trajectory_from_csv(tmp_path):
    f = tmp_path / "line.csv"
    f.write_text("\n".join(f"{0.0005 * i},0,-0.21" for i in range(30)))
    out = sh(
        "run", "trajectory", str(f), "--controller", "test-inverse", "--robot", "test-arm", "--out", str(tmp_path / "r")
    )
    assert out.returncode == 0, out.stderr
    assert "line" in out.stdout


@pytest.mark.slow
def test_a_failing_case_exits_1_and_keeps_results(tmp_path):
    out = sh("run", "suite", "--controller", "test-nan", "--robot", "test-arm", "--out", str(tmp_path / "r"))
    assert out.returncode == 1
    assert "NaN" in out.stderr
    assert len((tmp_path / "r" / "results.csv").read_text().splitlines()) == 4


def _one_line_error(out, needle):
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "Traceback" not in out.stderr
    assert needle in lines[0]


@pytest.mark.slow
def test_unknown_robot_is_one_line_exit_2():
    _one_line_error(
        sh("run", "suite", "--controller", "test-inverse", "--robot", "no-such-arm"), "unknown robot 'no-such-arm'"
    )


def test_unknown_controller_is_one_line_exit_2():
    _one_line_error(sh("run", "suite", "--controller", "nope", "--robot", "test-arm"), "unknown controller 'nope'")


@pytest.mark.slow
def test_malformed_suite_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[suite\nname = 1\n")
    _one_line_error(
        sh("run", "suite", str(bad), "--controller", "test-inverse", "--robot", "test-arm"), "malformed TOML"
    )


@pytest.mark.slow
def test_trajectory_outside_workspace_is_one_line_exit_2():
    out = sh(
        "run", "trajectory", "circle-v1", "--param", "size=0.5", "--controller", "test-inverse", "--robot", "test-arm"
    )
    _one_line_error(out, "leaves the workspace of test-arm")


@pytest.mark.parametrize(
    "args,needle",
    [
        (
            ["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--scenario", "moon-gravity"],
            "unknown scenario 'moon-gravity'",
        ),
        (
            ["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--set", "speed=3"],
            "has no setting 'speed'",
        ),
        (["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--set", "novalue"], "key=value"),
        (["run", "suite", "nosuch", "--controller", "test-inverse", "--robot", "test-arm"], "unknown suite 'nosuch'"),
        (["run", "suite", "--robot", "test-arm"], "--controller"),
        (["rerun", "/nonexistent/config.toml"], "does not exist"),
        (["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--seed", "-1"], "0..4294967295"),
        (
            [
                "run",
                "trajectory",
                "circle-v1",
                "--param",
                "size=abc",
                "--controller",
                "test-inverse",
                "--robot",
                "test-arm",
            ],
            "parameter size must be a number",
        ),
        (["models", "sweep", "fm-lstm", "id-lstm", "--data", "x.mcap"], "separately"),
        (["models", "sweep", "fm-lstm", "--data", "x.mcap", "--delta", "0.2"], "babbled already"),
        (["models", "sweep", "fm-lstm", "--robot", "test-arm", "--delta", "0"], "--delta"),
    ],
)
@pytest.mark.slow
def test_other_bad_inputs_are_one_line_exit_2(args, needle):
    _one_line_error(sh(*args), needle)


@pytest.mark.slow
def test_cache_list_and_clear(tmp_path):
    env = cli_env(HARNESS_CACHE_DIR=str(tmp_path / "c"))
    (tmp_path / "c" / "controller-x-0123456789abcdef").mkdir(parents=True)
    (tmp_path / "c" / "controller-x-0123456789abcdef" / "meta.json").write_text('{"name": "x", "seed": 0}')
    out = sh("cache", "list", env=env)
    assert out.returncode == 0 and "controller-x-0123456789abcdef" in out.stdout
    out = sh("cache", "clear", env=env)
    assert "removed 1" in out.stdout
    assert "(empty)" in sh("cache", "list", env=env).stdout


@pytest.mark.slow
def test_a_run_never_overwrites_an_earlier_one(tmp_path):
    args = ["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--out", str(tmp_path / "r")]
    assert sh(*args).returncode == 0
    before = (tmp_path / "r" / "results.csv").read_text()
    _one_line_error(sh(*args), "already holds a run")
    assert (tmp_path / "r" / "results.csv").read_text() == before
