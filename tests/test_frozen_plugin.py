"""A plugin written to contract 1.0 and never changed (tests/frozen_plugin), installed as a
third party installs it: every release must still check, test and run it.

The package is copied and installed with pip into a temporary folder (no network, no
build isolation), and every command runs in a subprocess with that folder on PYTHONPATH,
so its entry point is discovered the way an installed distribution's is.
"""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

import harness

FROZEN = Path(__file__).resolve().parent / "frozen_plugin"

# The older forms the frozen plugin uses, each with the words its warning carries.
RESET = "takes no n_lead_in keyword"
BY_METHODS = "does not subclass harness.TrainableController"
FIT_CONFIG = "fit(robot_factory, config, *, seed, workdir) takes the controller's settings as config"
MODEL_CONFIG = "Model.fit(dataset, config, progress) takes the model's settings as config"
NO_META = "the model sets no meta in fit"


@dataclass(frozen=True)
class Installed:
    src: Path
    site: Path
    root: Path

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(self.site)  # the frozen plugin as installed, not the core's test plugin
        env["HARNESS_PLUGINS"] = ""
        env["HARNESS_CACHE_DIR"] = str(self.root / "cache")
        for var in ("HARNESS_DISABLED_PLUGINS", "HARNESS_DISABLE_PLUGIN_AUTOLOAD", "PYTHONWARNINGS"):
            env.pop(var, None)
        return env

    def harness(self, *args: str) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-m", "harness.cli", *args]
        return subprocess.run(cmd, capture_output=True, text=True, env=self.env(), cwd=self.root, timeout=300)


@pytest.fixture(scope="session")
def frozen(tmp_path_factory) -> Installed:
    """The frozen plugin, copied (so nothing is built inside the repository) and installed."""
    root = tmp_path_factory.mktemp("frozen")
    src = root / "src"
    shutil.copytree(FROZEN, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
    out = subprocess.run([*pip, "--target", str(root / "site"), str(src)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return Installed(src, root / "site", root)


@pytest.mark.slow
def test_it_is_listed_with_the_contract_it_is_taken_to_be_written_for(frozen):
    out = frozen.harness("plugins")
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].endswith(f"plugin contract {harness.CONTRACT_VERSION}")
    assert "frozen-arm" in out.stdout and "[harness-frozen-plugin]" in out.stdout
    shown = frozen.harness("plugins", "show", "frozen-learned")
    assert f"contract: written for >=1.0,<2 (not declared); this harness has {harness.CONTRACT_VERSION}" in shown.stdout


@pytest.mark.slow
def test_plugins_check_passes_on_each_of_its_plugins_with_one_warning_per_older_form(frozen):
    data = frozen.root / "static.mcap"
    out = frozen.harness("collect", "static", "--robot", "frozen-arm", "--samples", "60", "--out", str(data), "--quiet")
    assert out.returncode == 0, out.stderr
    names = ["frozen-arm", "frozen-open", "frozen-feedback", "frozen-learned", "frozen-linear-ik"]
    names += ["frozen-line-v1", "frozen-small"]
    out = frozen.harness("plugins", "check", *names, "--robot", "frozen-arm", "--train", "--data", str(data))
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.splitlines() == [f"{n}: ok" for n in names]
    warnings = [line for line in out.stderr.splitlines() if "PluginDeprecationWarning" in line]
    assert all("plugin 'frozen' (" in w for w in warnings), warnings
    # three controllers reset without n_lead_in: the plugin is told once
    for words in (RESET, BY_METHODS, FIT_CONFIG, MODEL_CONFIG, NO_META):
        assert sum(words in w for w in warnings) == 1, (words, warnings)
    assert len(warnings) == 5, warnings


@pytest.mark.slow
def test_its_own_tests_pass_with_the_pytest_plugin(frozen):
    ini = frozen.src / "pyproject.toml"
    cmd = [sys.executable, "-m", "pytest", "-c", str(ini), "--rootdir", str(frozen.src), "-p", "no:cacheprovider"]
    cmd.append(str(frozen.src / "tests"))
    out = subprocess.run(cmd, capture_output=True, text=True, env=frozen.env(), cwd=frozen.root, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "5 passed" in out.stdout
    # pytest lists the deprecations in its summary: the kit's direct instance and the record's
    assert "PluginDeprecationWarning: controller OpenLoop (harness_frozen.controllers)" in out.stdout
    assert "PluginDeprecationWarning: plugin 'frozen' (controller 'frozen-learned'" in out.stdout
    assert out.stdout.count(RESET) == 1, out.stdout


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["frozen-open", "frozen-feedback", "frozen-learned"])
def test_run_suite_with_each_of_its_controllers(frozen, controller):
    run_dir = frozen.root / f"run-{controller}"
    out = frozen.harness(
        "run", "suite", "frozen-small", "--controller", controller, "--robot", "frozen-arm", "--out", str(run_dir),
        "--quiet", "--no-plots",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    with open(run_dir / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["trajectory"], r["status"]) for r in rows] == [("circle-v1", "ok"), ("frozen-line-v1", "ok")]
    assert all(float(r["e_mean_mm"]) < 3.0 for r in rows), rows
    warnings = [line for line in out.stderr.splitlines() if "PluginDeprecationWarning" in line]
    assert sum(RESET in w for w in warnings) == 1, warnings
    assert f"plugin 'frozen' (controller '{controller}'" in warnings[0]
    trained = controller == "frozen-learned"
    assert (sum(BY_METHODS in w for w in warnings), sum(FIT_CONFIG in w for w in warnings)) == (trained, trained)
