"""An installed plugin that is broken: the commands that do not need it still work (one
warning line naming it and the fix), a name it would have provided is unknown with the
reason, and no command ever ends in a traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import cli_env

from harness import PluginError, plugins
from harness.cli import main

HEAD = "from harness import RobotRecord, hookimpl\n"
SYNTAX_ERROR = "def harness_robots(:\n"


def fake_dist(
    root: Path,
    dist: str,
    version: str = "1.0",
    *,
    modules: dict[str, str] | None = None,
    entry_points: str = "",
    requires: tuple[str, ...] = (),
    record: tuple[str, ...] = (),
    direct_url: dict | None = None,
) -> Path:
    """An installed distribution on ``root`` (a folder put on sys.path): its modules and a
    ``*.dist-info`` with METADATA, INSTALLER and, as given, entry points, RECORD and
    ``direct_url.json``; this is all ``importlib.metadata`` reads."""
    root.mkdir(parents=True, exist_ok=True)
    for name, body in (modules or {}).items():
        (root / f"{name}.py").write_text(textwrap.dedent(body))
    info = root / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    meta = ["Metadata-Version: 2.1", f"Name: {dist}", f"Version: {version}"] + [f"Requires-Dist: {r}" for r in requires]
    (info / "METADATA").write_text("\n".join(meta) + "\n")
    (info / "INSTALLER").write_text("pip\n")
    if entry_points:
        (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    if record:
        (info / "RECORD").write_text("".join(f"{p},,\n" for p in record))
    if direct_url is not None:
        (info / "direct_url.json").write_text(json.dumps(direct_url))
    return info


def harness(args: list[str], site: Path, **env: str) -> subprocess.CompletedProcess:
    """``harness ARGS`` in a subprocess that finds the distributions installed on ``site``."""
    e = cli_env(**env)
    e["PYTHONPATH"] = os.pathsep.join([str(site), e["PYTHONPATH"]])
    return subprocess.run(
        [sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, env=e, timeout=300
    )


def _broken(site: Path, body: str = SYNTAX_ERROR) -> None:
    fake_dist(site, "broken-dist", modules={"broken_mod": body}, entry_points="[harness]\nbroken = broken_mod\n")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """A site folder holding a plugin distribution whose module has a syntax error."""
    root = tmp_path_factory.mktemp("site")
    _broken(root)
    return root


def _one_line_warning(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert "Traceback" not in stderr, stderr
    warnings = [line for line in lines if line.startswith("harness: warning: plugin 'broken'")]
    assert len(warnings) == 1, stderr
    return warnings[0]


def test_help_and_version_work_beside_a_broken_plugin(site):
    for args in (["--help"], ["--version"], ["run", "--help"]):
        out = harness(args, site)
        assert out.returncode == 0, out.stderr
        assert "Traceback" not in out.stderr and out.stdout


def test_listing_names_the_broken_plugin_once_and_lists_the_others(site):
    out = harness(["plugins"], site)
    assert out.returncode == 0, out.stderr
    warning = _one_line_warning(out.stderr)
    assert "(distribution broken-dist 1.0) failed to load (SyntaxError" in warning
    assert "broken_mod.py, line 1" in warning and "HARNESS_DISABLED_PLUGINS=broken" in warning
    assert "python -c 'import broken_mod'" in warning
    assert "test-arm" in out.stdout and "circle-v1" in out.stdout


def test_a_run_that_does_not_need_it_runs_and_warns(site, tmp_path):
    args = ["run", "trajectory", "circle-v1", "--controller", "test-inverse", "--robot", "test-arm"]
    out = harness([*args, "--no-plots", "--quiet", "--out", str(tmp_path / "run")], site)
    assert out.returncode == 0, out.stderr
    _one_line_warning(out.stderr)
    assert (tmp_path / "run" / "results.csv").is_file()


@pytest.mark.slow
def test_a_name_unknown_because_its_plugin_failed_says_so(site):
    out = harness(["run", "suite", "--controller", "test-inverse", "--robot", "broken-arm", "--no-train"], site)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    error = [line for line in out.stderr.splitlines() if line.startswith("harness: error:")]
    assert len(error) == 1, out.stderr
    assert "unknown robot 'broken-arm'" in error[0]
    assert "it may come from plugin 'broken' (distribution broken-dist: SyntaxError" in error[0]
    assert "failed to load" in error[0]
    shown = harness(["plugins", "show", "broken-arm"], site)
    assert shown.returncode == 2 and "no plugin called 'broken-arm'" in shown.stderr
    assert "plugin 'broken'" in shown.stderr.splitlines()[-1]


@pytest.mark.slow
def test_disabling_the_broken_plugin_silences_it(site):
    out = harness(["plugins"], site, HARNESS_DISABLED_PLUGINS="broken")
    assert out.returncode == 0 and out.stderr == ""


@pytest.mark.parametrize(
    "body, error",
    [
        ("import no_such_dependency_here\n", "ModuleNotFoundError: No module named 'no_such_dependency_here'"),
        # used to end every command with 3 and no word
        pytest.param("raise SystemExit(3)\n", "SystemExit: 3", marks=pytest.mark.slow),
        pytest.param("raise RuntimeError('no driver')\n", "RuntimeError: no driver", marks=pytest.mark.slow),
    ],
)
def test_any_failure_to_import_is_skipped_with_one_line(tmp_path, body, error):
    _broken(tmp_path, body)
    out = harness(["plugins"], tmp_path)
    assert out.returncode == 0, out.stderr
    assert error in _one_line_warning(out.stderr)
    assert "test-arm" in out.stdout


def test_in_process_the_registry_skips_it_and_warns_once(monkeypatch, tmp_path, capsys):
    _broken(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    plugins.reset_registry()
    reg = plugins.registry()
    assert [(b.name, b.distribution, b.target) for b in reg.broken] == [("broken", "broken-dist", "broken_mod")]
    assert reg.broken[0].error.startswith("SyntaxError: ")
    assert "test-arm" in reg.records("robot")
    plugins.registry()
    assert capsys.readouterr().err.count("harness: warning: plugin 'broken'") == 1
    with pytest.raises(PluginError, match="unknown robot 'broken-arm'.*plugin 'broken'.*failed to load"):
        plugins.get_robot("broken-arm")


# --------------------------------------------------------------------------- refused, in one line


def _module_plugin(monkeypatch, tmp_path, name: str, body: str) -> None:
    (tmp_path / f"{name}.py").write_text(body)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("HARNESS_PLUGINS", f"harness_testplugin,{name}")
    plugins.reset_registry()


def test_a_harness_plugins_module_with_a_syntax_error_is_one_line(monkeypatch, tmp_path, capsys):
    _module_plugin(monkeypatch, tmp_path, "syntax_plugin", SYNTAX_ERROR)
    assert main(["plugins"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "HARNESS_PLUGINS names 'syntax_plugin', which cannot be imported (SyntaxError" in err[0]


def test_a_hook_with_arguments_the_spec_lacks_is_one_line(monkeypatch, tmp_path, capsys):
    body = HEAD + "@hookimpl\ndef harness_robots(wrong):\n    return []\n"
    _module_plugin(monkeypatch, tmp_path, "args_plugin", body)
    assert main(["plugins"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "plugin 'args_plugin'" in err[0] and "{'wrong'}" in err[0]
    assert "HARNESS_DISABLED_PLUGINS=args_plugin" in err[0]


@pytest.mark.slow
def test_one_module_named_twice_counts_once(tmp_path):
    # pluggy refuses to register a module twice, with a traceback: two entry points naming
    # one module, or an installed module also listed in HARNESS_PLUGINS, are the same code
    body = (
        HEAD + "@hookimpl\ndef harness_robots():\n    return [RobotRecord('once-arm', 'harness_testplugin:LagArm')]\n"
    )
    points = "[harness]\na = twice_mod\nb = twice_mod\n"
    fake_dist(tmp_path, "twice-dist", modules={"twice_mod": body}, entry_points=points)
    for extra in ("", "twice_mod"):
        out = harness(["plugins"], tmp_path, HARNESS_PLUGINS=f"harness_testplugin,{extra}".rstrip(","))
        assert out.returncode == 0 and out.stderr == "", out.stderr
        assert out.stdout.count("once-arm") == 1


def test_a_syntax_error_in_a_settings_module_does_not_hide_the_listing(monkeypatch, tmp_path, capsys):
    (tmp_path / "bad_settings.py").write_text(SYNTAX_ERROR)
    record = "RobotRecord('odd-arm', 'harness_testplugin:LagArm', 'x', '1', settings='bad_settings:Settings')"
    _module_plugin(
        monkeypatch, tmp_path, "settings_plugin", HEAD + f"@hookimpl\ndef harness_robots():\n    return [{record}]\n"
    )
    assert main(["plugins", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert "cannot load its settings 'bad_settings:Settings' (SyntaxError" in rows["odd-arm"]["error"]
    assert "python -c 'import bad_settings'" in rows["odd-arm"]["error"] and rows["test-arm"]["settings"]
    assert main(["robots", "describe", "odd-arm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "robot 'odd-arm'" in err[0] and "SyntaxError" in err[0], err
