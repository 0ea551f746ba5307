"""Plugin discovery through entry points, as a third party's package would be found."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import cli_env

from harness import PluginError, plugins

REPO = Path(__file__).resolve().parents[1]


def _fake_dist(root: Path, dist: str, module: str, robot: str) -> None:
    """An installed distribution on disk: a module plus its .dist-info with an entry point."""
    (root / module).mkdir(parents=True)
    (root / module / "__init__.py").write_text(
        "from harness import RobotRecord, hookimpl\n"
        "@hookimpl\n"
        f"def harness_robots():\n    return [RobotRecord({robot!r}, 'harness_testplugin:LagArm', 'fake', '9')]\n"
    )
    info = root / f"{dist.replace('-', '_')}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[harness]\n{module} = {module}\n")


def _harness(args, pythonpath, **env):
    e = cli_env(**env)
    e["PYTHONPATH"] = os.pathsep.join([str(pythonpath), e["PYTHONPATH"]])
    return subprocess.run(
        [sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, env=e, timeout=300
    )


@pytest.mark.slow
def test_an_installed_third_party_plugin_shows_up_and_runs_standard(tmp_path):
    target = tmp_path / "site"
    pip = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(target),
            str(REPO / "examples" / "harness-example-plugin"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert pip.returncode == 0, pip.stderr
    listing = _harness(["plugins"], target)
    assert "example-point-arm" in listing.stdout and "[harness-example-plugin]" in listing.stdout
    out = _harness(
        [
            "run",
            "suite",
            "standard",
            "--controller",
            "example-proportional",
            "--robot",
            "example-point-arm",
            "--out",
            str(tmp_path / "run"),
        ],
        target,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.count(" ok ") == 3
    check = _harness(
        ["plugins", "check", "example-point-arm", "example-proportional", "--robot", "example-point-arm"], target
    )
    assert check.returncode == 0 and check.stdout.splitlines() == ["example-point-arm: ok", "example-proportional: ok"]
    assert "example-small" in _harness(["suites"], target).stdout  # a suite shipped inside the package
    # the plugin's own tests, with the harness's pytest plugin (harness_run)
    env = cli_env(HARNESS_PLUGINS="", HARNESS_CACHE_DIR=str(tmp_path / "cache"))
    env["PYTHONPATH"] = str(target)
    own = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            str(REPO / "examples" / "harness-example-plugin" / "tests"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=tmp_path,
    )
    assert own.returncode == 0, own.stdout + own.stderr
    # the conformance test passes; the run's check_baseline() has no --harness-baseline and says so as a skip
    assert "5 passed, 1 skipped" in own.stdout
    # disabling it by entry-point name, or all third-party autoloading, hides it again
    assert "example-point-arm" not in _harness(["plugins"], target, HARNESS_DISABLED_PLUGINS="example").stdout
    hidden = _harness(["plugins"], target, HARNESS_DISABLE_PLUGIN_AUTOLOAD="1")
    assert "example-point-arm" not in hidden.stdout and "circle-v1" in hidden.stdout


@pytest.mark.slow
def test_duplicate_names_are_an_error_naming_both_distributions(tmp_path):
    _fake_dist(tmp_path, "pkg-alpha", "alpha_plugin", "dup-arm")
    _fake_dist(tmp_path, "pkg-beta", "beta_plugin", "dup-arm")
    out = _harness(["plugins"], tmp_path)
    assert out.returncode == 2
    assert "robot 'dup-arm' is registered twice" in out.stderr
    assert "pkg-alpha" in out.stderr and "pkg-beta" in out.stderr
    ok = _harness(["plugins"], tmp_path, HARNESS_DISABLED_PLUGINS="beta_plugin")
    assert ok.returncode == 0 and "dup-arm" in ok.stdout and "[pkg-alpha]" in ok.stdout


def test_records_must_have_the_right_type(monkeypatch, tmp_path):
    mod = tmp_path / "wrongtype_plugin.py"
    mod.write_text(
        "from harness import ControllerRecord, hookimpl\n"
        "@hookimpl\ndef harness_robots():\n    return [ControllerRecord('x', 'a:b')]\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("HARNESS_PLUGINS", "wrongtype_plugin")
    plugins.reset_registry()
    with pytest.raises(PluginError, match="expected RobotRecord"):
        plugins.registry()


def test_unknown_names_list_the_known_ones():
    with pytest.raises(PluginError, match="known robots: .*test-arm"):
        plugins.get_robot("nope")


def test_instantiate_refuses_unknown_settings():
    from harness import UserError

    with pytest.raises(UserError, match="robot test-arm has no setting 'wings'; its settings: alpha, noise_mm"):
        plugins.instantiate(plugins.get_robot("test-arm"), {"wings": 2})
    robot = plugins.instantiate(plugins.get_robot("test-arm"), {"alpha": 0.5})
    assert robot.alpha == 0.5
    # a plugin without a settings class: its factory's signature says what it takes
    with pytest.raises(PluginError, match="has no setting 'gain'; it accepts: none"):
        plugins.instantiate(plugins.get_controller("test-inverse"), {"gain": 2})


def test_first_party_plugins_do_not_sit_in_a_generic_top_level_package():
    import importlib.util

    assert importlib.util.find_spec("harness_plugins") is not None
    eps = {
        ep.name: ep.value
        for ep in __import__("importlib.metadata").metadata.entry_points(group="harness")
        if ep.dist is not None and ep.dist.name == "soft-robot-harness"
    }
    assert eps and all(v.startswith(("harness.", "harness_plugins")) for v in eps.values())
