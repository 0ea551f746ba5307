"""The corpus of bad inputs a fault-injection pass found: each must end in one line and
exit 2 (never a traceback, never exit 1, never a silent acceptance), before any work.

Most cases call ``harness.cli.main`` in this process (fast); the ones about signals run
the command in a subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import cli_env, sigint_default
from test_report import _edit_csv

from harness.cli import main

ARM = ["--controller", "test-inverse", "--robot", "test-arm"]
IK_ARM = ["--controller", "ik", "--robot", "test-arm"]


def one_line_exit_2(capsys, argv: list[str], needle: str) -> str:
    """Run ``harness argv``: exit 2 and one stderr line holding ``needle``."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse refuses a bad option this way (one line, exit 2)
        code = exc.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("harness: error: "), err
    assert needle in lines[0], lines[0]
    return lines[0]


def suite_file(tmp_path: Path, params: str, name: str = "one", trajectory: str = "circle-v1") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(
        f'[suite]\nname = "{name}"\nlead_in_s = 0.5\n\n[[cases]]\ntrajectory = "{trajectory}"\nparams = {params}\n'
    )
    return p


# --------------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    "sets, needle",
    [
        (["static_samples=abc"], "static_samples must be an integer"),
        (["static_samples=nan"], "static_samples must be an integer"),
        (["static_samples=100.5"], "static_samples must be an integer"),
        (["ik_epochs=1979-05-27"], "ik_epochs must be an integer"),
        (["ik_epochs=-1"], "ik_epochs must be an integer >= 1"),
        (["chains=0"], "chains must be an integer (or empty) >= 1"),
        (["horizon=2"], "has no setting 'horizon'"),
    ],
)
def test_bad_controller_settings(capsys, tmp_path, sets, needle):
    args = [a for s in sets for a in ("--set", s)]
    one_line_exit_2(capsys, ["run", "suite", *IK_ARM, *args, "--out", tmp_path / "r", "--quiet"], needle)
    assert not (tmp_path / "r").exists()  # refused before the run directory was claimed


@pytest.mark.parametrize(
    "sets, needle",
    [
        (["horizon=abc"], "horizon must be an integer"),
        (["horizon={a=1}"], "horizon must be an integer"),
        (["lr=nan"], "lr must be a number > 0"),
        (["batch_size=0"], "batch_size must be an integer >= 1"),
        (["hidden=100000000"], "hidden must be an integer >= 1 and <= 4096"),
        (["scaler=robust"], "scaler must be one of standard, minmax"),
    ],
)
def test_bad_model_settings(capsys, tmp_path, sets, needle):
    data = tmp_path / "d.mcap"
    assert main(["collect", "dynamic", "--robot", "test-arm", "--samples", "200", "--out", str(data), "--quiet"]) == 0
    args = [a for s in sets for a in ("--set", s)]
    one_line_exit_2(capsys, ["fit", "fm-lstm", "--data", data, "--out", tmp_path / "m", *args, "--quiet"], needle)


@pytest.mark.parametrize(
    "value, needle",
    [("abc", "must be a number"), ("nan", "must be a number"), ("inf", "must be a number"), ("{a=1}", "a number")],
)
def test_bad_robot_settings_on_a_twin(capsys, tmp_path, value, needle):
    argv = ["run", "suite", "--controller", "static-inverse", "--robot", "i-support"]
    one_line_exit_2(capsys, [*argv, "--robot-set", f"noise_mm={value}", "--out", tmp_path / "r"], needle)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "flag, value",
    [("--settle", "nan"), ("--settle", "inf"), ("--settle", "-3"), ("--delta", "0"), ("--samples", "0")],
)
def test_bad_collect_numbers(capsys, tmp_path, flag, value):
    argv = ["collect", "static", "--robot", "test-arm", "--samples", "100", "--out", tmp_path / "s.mcap", flag, value]
    one_line_exit_2(capsys, argv, flag)
    assert not (tmp_path / "s.mcap").exists()


@pytest.mark.parametrize("seed", [str(2**64), str(2**32), "-1", "x"])
def test_seeds_out_of_range(capsys, seed):
    one_line_exit_2(capsys, ["run", "suite", *ARM, "--seed", seed], "seed must be an integer in 0..4294967295")
    calibrate = ["calibrate", "delta-m", "--robot", "test-arm", "--scenario", "payload-25g", "--seed", seed]
    one_line_exit_2(capsys, calibrate, "seed must be an integer in 0..4294967295")


# --------------------------------------------------------------------------- suites and trajectories


@pytest.mark.parametrize(
    "params, needle, trajectory",
    [
        ("{ n_knots = 0 }", "n_knots must be between 1 and 100", "random-spline-v1"),
        ("{ laps = true }", "parameter laps must be an integer", "circle-v1"),
        ("{ points_per_lap = 3.5 }", "parameter points_per_lap must be an integer", "circle-v1"),
        ("{ laps = 100000 }", "more than the 36000 of one case", "circle-v1"),
        ("{ laps = 10000000 }", "more than the 36000 of one case", "circle-v1"),
        ("{ n_points = 1000000 }", "more than the 36000 of one case", "random-spline-v1"),
        ("{ size = 0 }", "size must be positive", "star-v1"),
        ("{ size = nan }", "parameter size must be a number", "star-v1"),
    ],
)
def test_bad_trajectory_parameters_are_refused_before_allocating(capsys, tmp_path, params, needle, trajectory):
    path = suite_file(tmp_path, params, trajectory=trajectory)
    one_line_exit_2(capsys, ["run", "suite", path, *ARM, "--out", tmp_path / "r"], needle)
    assert not (tmp_path / "r").exists()


def test_a_huge_csv_is_refused_while_reading(capsys, tmp_path):
    f = tmp_path / "long.csv"
    f.write_text("\n".join("0.0,0.0,-0.21" for _ in range(40_000)))
    one_line_exit_2(capsys, ["run", "trajectory", f, *ARM, "--out", tmp_path / "r"], "more than the 36000")


def test_a_csv_error_names_the_place_not_the_contents(capsys, tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("0.0,0.0,-0.21\nhunter2-s3cr3t,0,0\n0.001,0,-0.21\n")
    line = one_line_exit_2(capsys, ["run", "trajectory", f, *ARM, "--out", tmp_path / "r"], "bad.csv:2: field 1")
    assert "s3cr3t" not in line


def test_a_csv_with_a_byte_order_mark_keeps_its_first_point(tmp_path):
    from harness.trajectories import from_csv
    from harness_testplugin import arm_spec

    f = tmp_path / "bom.csv"
    f.write_bytes(b"\xef\xbb\xbf0.001,0.002,-0.21\n0.003,0.004,-0.21\n")
    pts = from_csv(arm_spec(), path=str(f))
    assert pts.tolist() == [[0.001, 0.002, -0.21], [0.003, 0.004, -0.21]]


def test_a_suite_named_dot_dot_stays_under_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = suite_file(tmp_path, "{ laps = 1, points_per_lap = 30 }", name="..")
    assert main(["run", "suite", str(path), *ARM, "--quiet", "--no-plots"]) == 0
    made = [p for p in tmp_path.rglob("results.csv")]
    assert len(made) == 1 and made[0].resolve().is_relative_to((tmp_path / "runs").resolve())


def test_a_bar_in_a_case_name_keeps_the_summary_table(tmp_path):
    p = tmp_path / "bar.toml"
    p.write_text('[suite]\nname = "bar"\nlead_in_s = 0.5\n[[cases]]\nname = "a|b"\ntrajectory = "circle-v1"\n')
    assert main(["run", "suite", str(p), *ARM, "--out", str(tmp_path / "r"), "--quiet", "--no-plots"]) == 0
    row = next(line for line in (tmp_path / "r" / "summary.md").read_text().splitlines() if "a\\|b" in line)
    assert row.count(" | ") == 8  # nine cells, the bar escaped


@pytest.mark.parametrize("out", ["", " "])
def test_an_empty_out_is_refused(capsys, out):
    one_line_exit_2(capsys, ["run", "suite", *ARM, "--out", out], "expected a path")


# --------------------------------------------------------------------------- outputs checked before the work


def test_unwritable_or_file_outputs_are_refused_before_training(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    from harness.artifacts import Cache

    one_line_exit_2(capsys, ["run", "suite", *IK_ARM, "--out", blocker, "--quiet"], "is not a directory")
    one_line_exit_2(capsys, ["run", "suite", *IK_ARM, "--out", blocker / "sub", "--quiet"], "cannot write")
    assert Cache().entries() == [] and not (Cache().root / ".work").exists()  # nothing was trained
    argv = ["collect", "static", "--robot", "test-arm", "--samples", "50", "--quiet"]
    one_line_exit_2(capsys, [*argv, "--out", blocker / "s.mcap"], "cannot write")
    one_line_exit_2(capsys, ["report", "--out", tmp_path, str(tmp_path)], "is a folder")


def test_fit_refuses_to_overwrite_an_artifact_unless_forced(capsys, tmp_path):
    data = tmp_path / "d.mcap"
    assert main(["collect", "dynamic", "--robot", "test-arm", "--samples", "300", "--out", str(data), "--quiet"]) == 0
    other = tmp_path / "other"
    other.mkdir()
    (other / "meta.json").write_text("{}")
    fit = ["fit", "fm-ann", "--data", data, "--set", "epochs=2", "--quiet"]
    one_line_exit_2(capsys, [*fit, "--out", other], "already holds files")
    assert (other / "meta.json").read_text() == "{}"
    assert main([str(a) for a in [*fit, "--out", other, "--force"]]) == 0
    assert json.loads((other / "meta.json").read_text())["model"] == "fm-ann"


def test_fit_on_a_file_of_only_the_mcap_magic(capsys, tmp_path):
    f = tmp_path / "magic.mcap"
    f.write_bytes(b"\x89MCAP0\r\n")
    one_line_exit_2(capsys, ["fit", "fm-ann", "--data", f, "--out", tmp_path / "m"], "magic.mcap")


# --------------------------------------------------------------------------- rerun configs


def _config(tmp_path: Path) -> Path:
    run = tmp_path / "a"
    assert main(["run", "suite", *ARM, "--out", str(run), "--quiet", "--no-plots"]) == 0
    return run / "config.toml"


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda t: t.replace("train_on_hardware = false", 'train_on_hardware = "false"'), "train_on_hardware' must"),
        (lambda t: t.replace("train = true", 'train = "yes"'), "'train' must be true or false"),
        (
            lambda t: t.replace("seeds = [\n    0,\n]", "seeds = [-3]"),
            "key 'seeds' must be an array of integers >= 0 and <= 4294967295, got [-3]",
        ),
        (
            lambda t: t.replace("[run.controller_config]\n", 'controller_config = "x"\n'),
            "[run]: key 'controller_config' must be a table, got 'x'",
        ),
        (lambda t: t.replace("[run.robot_config]", '[run.robot_config]\nalpha = "abc"'), "setting alpha must be"),
    ],
)
def test_rerun_type_checks_config_toml(capsys, tmp_path, edit, needle):
    cfg = _config(tmp_path)
    text = cfg.read_text()
    changed = edit(text)
    assert changed != text, "the edit did not apply"
    cfg.write_text(changed)
    one_line_exit_2(capsys, ["rerun", cfg, "--out", tmp_path / "b"], needle)


def test_rerun_of_a_binary_config(capsys, tmp_path):
    cfg = tmp_path / "config.toml"
    cfg.write_bytes(b"\xff\xfe\x00binary")
    one_line_exit_2(capsys, ["rerun", cfg], "not a text file")


# --------------------------------------------------------------------------- artifacts


def _trained_ik(tmp_path: Path) -> Path:
    argv = ["train", *IK_ARM, "--set", "static_samples=200", "--set", "ik_epochs=5", "--quiet"]
    assert main(argv) == 0
    from harness.artifacts import Cache

    return Path(Cache().entries()[0]["path"])


@pytest.mark.parametrize("robot_spec", ["missing", "a string", {"name": "am-i-support"}])
def test_a_tampered_meta_json_is_refused_and_listed_as_damaged(capsys, tmp_path, robot_spec):
    art = _trained_ik(tmp_path)
    meta = json.loads((art / "meta.json").read_text())
    if robot_spec == "missing":
        del meta["robot_spec"]
    else:
        meta["robot_spec"] = robot_spec
    (art / "meta.json").write_text(json.dumps(meta))
    run = ["run", "suite", *IK_ARM, "--set", "static_samples=200", "--set", "ik_epochs=5", "--out", tmp_path / "r"]
    one_line_exit_2(capsys, run, "harness cache clear")
    assert main(["cache", "list"]) == 0
    assert "DAMAGED" in capsys.readouterr().out


def test_a_refusal_at_the_first_case_gives_the_run_directory_back(capsys, tmp_path):
    """An artifact for another robot is refused at the first case; the same --out then works."""
    from harness.artifacts import Cache

    art = _trained_ik(tmp_path)
    meta = json.loads((art / "ik" / "meta.json").read_text())
    meta["robot_spec"]["actuation_high"] = [150.0, 150.0, 150.0]  # another arm: one that went further
    (art / "ik" / "meta.json").write_text(json.dumps(meta))
    (art / "ik" / "SHA256SUMS").unlink()
    Cache().path(art.name).joinpath("SHA256SUMS").unlink()
    out = tmp_path / "r"
    one_line_exit_2(capsys, ["run", "suite", *IK_ARM, "--artifact", art, "--out", out, "--quiet"], "trained for robot")
    assert not out.exists()
    assert main(["run", "suite", *ARM, "--out", str(out), "--quiet", "--no-plots"]) == 0


# --------------------------------------------------------------------------- signals


def _spawn(args: list[str], tmp_path: Path) -> subprocess.Popen:
    env = cli_env(HARNESS_CACHE_DIR=str(tmp_path / "cache"))
    return subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=sigint_default,
    )


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_signals_during_training_are_one_line_and_keep_the_work(tmp_path, sig, code, word):
    proc = _spawn(["train", *IK_ARM, "--set", "static_samples=20000"], tmp_path)
    deadline = time.monotonic() + 60
    work = tmp_path / "cache" / ".work"
    while not (work.is_dir() and any(work.rglob("static.mcap"))) and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and f"harness: {word}; finished steps are kept" in err


# A Ctrl-C that lands while a module imports (here: while dataclasses builds a method with
# exec) once ended `python -m harness.cli` by SIGINT (-2) although the CLI had handled it.
_INTERRUPT_IN_EXEC = """
import sys
import harness.cli as cli

def interrupted(argv):
    exec("raise KeyboardInterrupt")

cli._dispatch = interrupted
sys.exit(cli.main(["plugins"]))
"""


def test_ctrl_c_during_an_import_still_exits_130(tmp_path):
    (tmp_path / "interrupted_cli.py").write_text(_INTERRUPT_IN_EXEC, encoding="utf-8")
    env = cli_env()
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env["PYTHONPATH"]])
    cmd = [sys.executable, "-m", "interrupted_cli"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip() == "harness: interrupted; nothing was lost that had been written"


def test_ctrl_c_in_the_first_second(tmp_path):
    proc = _spawn(["run", "suite", *ARM, "--out", str(tmp_path / "r")], tmp_path)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (0, 130), err  # 0 only if it had finished already
    assert "Traceback" not in err


@pytest.mark.slow
def test_same_out_reusable_after_an_interrupted_training(tmp_path):
    out = tmp_path / "r"
    proc = _spawn(["run", "suite", *IK_ARM, "--set", "static_samples=20000", "--out", str(out)], tmp_path)
    time.sleep(4)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert not (out / "results.csv").exists()  # no case had started: the directory was given back


# --------------------------------------------------------------------------- second pass: a user's files and folders


@pytest.mark.parametrize("controller", ["test-inverse", "ik"])
def test_a_folder_of_the_users_is_never_a_run_directory(capsys, tmp_path, controller):
    """A non-empty --out without a run is refused before anything, and the files stay as they were."""
    proj = tmp_path / "proj"
    proj.mkdir()
    mine = {name: f"mine: {name}\n" for name in ("config.toml", "summary.md", "env.json", "results.json", "notes.txt")}
    for name, text in mine.items():
        (proj / name).write_text(text)
    argv = ["run", "suite", "--controller", controller, "--robot", "test-arm", "--no-train", "--out", proj, "--quiet"]
    one_line_exit_2(capsys, argv, "is not empty and holds no run")
    assert {p.name: p.read_text() for p in proj.iterdir()} == mine


def test_check_into_the_current_directory_touches_nothing(capsys, tmp_path, base_run, monkeypatch):
    """``harness check --out ""`` is refused, and so is a non-empty current directory."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "summary.md").write_text("mine\n")
    check = ["check", base_run, *ARM, "--quiet"]
    one_line_exit_2(capsys, [*check, "--out", ""], "expected a path")
    one_line_exit_2(capsys, [*check, "--out", "."], "is not empty and holds no run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.md"]
    assert (tmp_path / "summary.md").read_text() == "mine\n"


def test_an_empty_existing_folder_is_a_run_directory_and_given_back(capsys, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    one_line_exit_2(capsys, ["run", "suite", *IK_ARM, "--no-train", "--out", out, "--quiet"], "--no-train")
    assert out.is_dir() and not any(out.iterdir())  # what the run wrote went; the user's folder stayed
    assert main(["run", "suite", *ARM, "--out", str(out), "--quiet", "--no-plots"]) == 0


def test_cache_clear_refuses_a_folder_that_is_not_a_cache(capsys, tmp_path, monkeypatch):
    home = tmp_path / "h"
    for rel, text in {"Documents/thesis/ch1.tex": "x", ".ssh/id_rsa": "k", "projects/a/b.py": "y"}.items():
        (home / rel).parent.mkdir(parents=True, exist_ok=True)
        (home / rel).write_text(text)
    before = sorted(str(p.relative_to(home)) for p in home.rglob("*"))
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(home))
    one_line_exit_2(capsys, ["cache", "clear"], "does not look like a harness cache")
    assert sorted(str(p.relative_to(home)) for p in home.rglob("*")) == before
    assert main(["cache", "list"]) == 0
    assert "no cache entries" in capsys.readouterr().out


def test_cache_clear_removes_its_own_entries_only(capsys, tmp_path):
    from harness.artifacts import CACHE_TAG, Cache

    _trained_ik(tmp_path)
    cache = Cache()
    assert (cache.root / CACHE_TAG).is_file() and len(cache.entries()) == 1
    (cache.root / ".work" / "leftover").mkdir(parents=True)
    assert main(["cache", "clear"]) == 0
    assert "removed 1 cached artifact(s)" in capsys.readouterr().out
    assert sorted(p.name for p in cache.root.iterdir()) == [".locks", CACHE_TAG]
    (cache.root / "mine.txt").write_text("x")  # a file of the user's, put in later, is never removed
    one_line_exit_2(capsys, ["cache", "clear"], "'mine.txt'")
    assert (cache.root / "mine.txt").read_text() == "x"


@pytest.mark.parametrize("text", ["[1, 2]", '"a string"', "[" * 100_000 + "]" * 100_000])
def test_a_meta_json_that_is_no_object(capsys, tmp_path, text):
    from harness.artifacts import Cache

    art = _trained_ik(tmp_path)
    (art / "meta.json").write_text(text)
    argv = ["run", "suite", *IK_ARM, "--artifact", art, "--out", tmp_path / "r", "--quiet"]
    one_line_exit_2(capsys, argv, "meta.json")
    assert main(["cache", "list"]) == 0
    assert "DAMAGED" in capsys.readouterr().out
    assert Cache().entries()[0]["damaged"]


# --------------------------------------------------------------------------- the gate: nothing compared


def _copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_the_gate_fails_when_nothing_is_compared(capsys, tmp_path, base_run):
    """A baseline killed during its first case (header only) proves nothing: exit 1, one verdict."""
    empty = _copy_run(base_run, tmp_path / "empty")
    header = (empty / "results.csv").read_text().splitlines()[0]
    (empty / "results.csv").write_text(header + "\n")
    for base, new, extra in [(empty, base_run, []), (empty, empty, []), (empty, base_run, ["--allow-missing"])]:
        assert main(["compare", str(base), str(new), *extra]) == 1
        out = capsys.readouterr().out
        assert "NOTHING COMPARED: no case is in both runs." in out and "No case got worse" not in out
    junit = tmp_path / "j.xml"
    assert main(["compare", str(empty), str(base_run), "--fail-on-regression", "--junit", str(junit)]) == 1
    assert 'failures="1"' in junit.read_text()
    one_line_exit_2(capsys, ["check", empty, *ARM, "--out", tmp_path / "new"], "holds no case")
    assert not (tmp_path / "new").exists()  # refused before the suite ran


def test_the_pytest_gate_fails_against_an_empty_baseline(tmp_path, base_run):
    from harness import compare

    empty = _copy_run(base_run, tmp_path / "empty")
    (empty / "results.csv").write_text((empty / "results.csv").read_text().splitlines()[0] + "\n")
    _, comps = compare.compare_markdown(empty, base_run)
    assert compare.regressed(comps) and compare.regressed(comps, allow_missing=True)


@pytest.mark.parametrize(
    "column, value, needle",
    [
        ("robot", "am-i-support", "different robots"),
        ("suite", "robustness", "different suites"),
    ],
)
def test_compare_refuses_runs_of_another_benchmark(capsys, tmp_path, base_run, column, value, needle):
    other = _copy_run(base_run, tmp_path / "other")
    _edit_csv(other, lambda row: row.update({column: value}))
    one_line_exit_2(capsys, ["compare", base_run, other], needle)
    assert main(["compare", str(base_run), str(other), "--allow-different"]) == 0


def test_compare_refuses_a_case_with_other_trajectory_parameters(capsys, tmp_path, base_run):
    other = _copy_run(base_run, tmp_path / "other")
    config = (other / "config.toml").read_text()
    assert "laps = 2" in config
    (other / "config.toml").write_text(config.replace("laps = 2", "laps = 1", 1))
    one_line_exit_2(capsys, ["compare", base_run, other], "is another trajectory")


def test_compare_warns_on_another_controllers_baseline(capsys, tmp_path, base_run):
    other = _copy_run(base_run, tmp_path / "other")
    text = (other / "results.csv").read_text().replace(",test-inverse,", ",test-other,")
    (other / "results.csv").write_text(text)
    assert main(["compare", str(base_run), str(other)]) == 0
    assert "warning: comparing controller test-other against test-inverse's baseline" in capsys.readouterr().err


@pytest.mark.parametrize(
    "column, value, needle",
    [
        ("seed", "1" + "0" * 26, "seed must be an integer in 0..4294967295"),
        ("seed", "-1", "seed must be an integer"),
        ("seed", "²", "seed must be an integer"),
        ("steps", "1e3", "steps must be an integer"),
        ("e_mean_mm", "-0.5", "e_mean_mm must be a number >= 0"),
        ("e_mean_mm", "abc", "e_mean_mm must be a number"),
    ],
)
def test_results_csv_fields_are_checked_at_the_boundary(capsys, tmp_path, base_run, column, value, needle):
    other = _copy_run(base_run, tmp_path / "other")
    _edit_csv(other, lambda row: row.update({column: value}) if row["trajectory"] == "circle-v1" else None)
    line = one_line_exit_2(capsys, ["compare", base_run, other], needle)
    assert "results.csv line 2" in line


def test_check_parses_its_options_before_running(capsys, tmp_path, base_run):
    for extra, needle in [(["--tolerance", "abc"], "--tolerance"), (["--alpha", "2"], "--alpha")]:
        one_line_exit_2(capsys, ["check", base_run, *ARM, "--out", tmp_path / "new", *extra], needle)
        assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------- seeds and scenarios named twice


def test_duplicate_seeds_or_scenarios_are_refused_before_any_work(capsys, tmp_path):
    argv = ["run", "suite", *ARM, "--seed", "1", "--seed", "1", "--out", tmp_path / "r"]
    one_line_exit_2(capsys, argv, "names 1 twice")
    argv = ["run", "suite", *ARM, "--scenario", "nominal", "--scenario", "nominal", "--out", tmp_path / "r"]
    one_line_exit_2(capsys, argv, "names 'nominal' twice")
    p = tmp_path / "twice.toml"
    p.write_text('[suite]\nname = "twice"\nseeds = [0, 0]\n[[cases]]\ntrajectory = "circle-v1"\n')
    one_line_exit_2(capsys, ["run", "suite", p, *ARM, "--out", tmp_path / "r"], "'seeds' names 0 twice")
    assert not (tmp_path / "r").exists()


# --------------------------------------------------------------------------- one key, one artifact


@pytest.mark.slow
def test_a_training_killed_while_babbling_resumes_to_the_uninterrupted_artifact(tmp_path, monkeypatch):
    """SIGKILL while the static babbling is on disk, the same command again: the artifact is
    the one an uninterrupted training gives, file by file (the partial babbling is not resumed)."""
    argv = ["train", *IK_ARM, "--set", "static_samples=6000", "--set", "ik_epochs=5", "--quiet"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *argv],
        env=cli_env(HARNESS_CACHE_DIR=str(killed)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        partial = list(killed.glob(".work/*/static.mcap"))
        if partial and partial[0].stat().st_size > 20_000:  # some chains' steps are on disk
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the training ended before it could be killed while babbling"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not list(killed.glob(".work/*/static.done"))  # killed mid-babbling
    for cache in (killed, tmp_path / "clean"):
        monkeypatch.setenv("HARNESS_CACHE_DIR", str(cache))
        assert main(argv) == 0
    sums = [sorted(c.glob("controller-*/SHA256SUMS")) for c in (killed, tmp_path / "clean")]
    assert len(sums[0]) == len(sums[1]) == 1
    assert sums[0][0].read_text() == sums[1][0].read_text()


# --------------------------------------------------------------------------- plugins check: bad input is no finding


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["plugins", "check", "standard", "--robot", "nope"], "unknown robot 'nope'"),
        (["plugins", "check", "ik", "--robot", "test-arm", "--set", "ik_epochs=abc"], "ik_epochs must be an integer"),
        (["plugins", "check", "test-arm", "--robot-set", "nope=1"], "nope"),
    ],
)
def test_plugins_check_refuses_bad_input_with_exit_2(capsys, argv, needle):
    one_line_exit_2(capsys, argv, needle)


def test_plugins_check_finds_a_suite_the_robot_cannot_play(capsys):
    assert main(["plugins", "check", "robustness", "--robot", "test-arm"]) == 1
    out = capsys.readouterr().out
    assert "not supported by test-arm" in out and "robustness: ok" not in out
