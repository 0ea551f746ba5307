"""The real-arm package is the hardware plugin's (``harness_plugins.hardware``); its old paths
(``harness.hardware``, ``harness.hardware.NAME``, ``harness.hardware_cli``) stay importable
until 0.9.0, each warning once and giving the very same objects; the core imports nothing
else of the plugins."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import harness_plugins.hardware as hardware


def _python(code: str) -> str:
    """Run ``code`` in a fresh interpreter (first imports are what warn) and return its stdout."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


# Imports each old path twice, records every PluginDeprecationWarning, and compares the
# modules and one public name with the new path's.
_OLD_PATHS = """
import importlib, json, sys, warnings
import harness
old, new = sys.argv[1], sys.argv[2]
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    a = importlib.import_module(old)
    b = importlib.import_module(old)
moved = [str(w.message) for w in caught if issubclass(w.category, harness.PluginDeprecationWarning)]
n = importlib.import_module(new)
print(json.dumps({
    "moved": moved,
    "same": a is n and b is n and sys.modules[old] is n,
    "name": n.__name__,
    "spec": n.__spec__.name,
    "where": [w.filename for w in caught],
}))
"""


def _old(old: str, new: str) -> dict:
    return json.loads(_python(_OLD_PATHS.replace("sys.argv[1], sys.argv[2]", f"{old!r}, {new!r}")))


@pytest.mark.parametrize("name", [m for m in hardware.MODULES if m != "mocap_bridge"] + ["mocap_bridge"])
def test_each_old_module_path_warns_once_and_is_the_new_module(name):
    got = _old(f"harness.hardware.{name}", f"harness_plugins.hardware.{name}")
    assert got["same"], got
    # the package's own warning, then the module's: each once, although imported twice
    assert len(got["moved"]) == 2, got
    assert got["moved"][0].startswith(
        "harness.hardware is deprecated and goes in 0.9.0: import harness_plugins.hardware"
    )
    assert got["moved"][1].startswith(
        f"harness.hardware.{name} is deprecated and goes in 0.9.0: import harness_plugins.hardware.{name}"
    )
    assert got["name"] == got["spec"] == f"harness_plugins.hardware.{name}"  # the module keeps its own identity


def test_the_old_package_and_command_module_warn_once_and_are_the_new_ones():
    got = _old("harness.hardware", "harness_plugins.hardware")
    assert got["same"] and len(got["moved"]) == 1 and "import harness_plugins.hardware " in got["moved"][0], got
    got = _old("harness.hardware_cli", "harness_plugins.hardware.cli")
    assert got["same"] and len(got["moved"]) == 1, got
    assert got["moved"][0].startswith(
        "harness.hardware_cli is deprecated and goes in 0.9.0: import harness_plugins.hardware.cli"
    )


def test_a_warning_points_at_the_line_that_imports_the_old_path(tmp_path):
    user = tmp_path / "lab_script.py"
    user.write_text("from harness.hardware.rig import Rig  # noqa: F401\n")
    out = subprocess.run(
        [sys.executable, "-W", "always::DeprecationWarning", str(user)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stderr.count("PluginDeprecationWarning") == 2 and out.stderr.count(f"{user}:1:") == 2, out.stderr


def test_names_are_the_same_objects_under_both_paths(monkeypatch):
    code = """
import warnings
warnings.simplefilter("ignore")
import harness.hardware as old, harness_plugins.hardware as new
from harness.hardware.rig import RigOptions as OldOptions
from harness_plugins.hardware.rig import RigOptions
from harness.hardware.frames import FrameTransform as OldFrame
import harness.hardware_cli as old_cli, harness_plugins.hardware.cli as new_cli
names = [n for n in new.__all__ if getattr(old, n) is not getattr(new, n)]
print(names, old.HardwareRobot is new.HardwareRobot, OldOptions is RigOptions,
      isinstance(new.FrameTransform(), OldFrame), isinstance(OldFrame(), new.FrameTransform),
      old_cli.register is new_cli.register, old.natnet is new.natnet, sorted(set(new.__all__) - set(dir(old))))
"""
    assert _python(code).split() == ["[]", "True", "True", "True", "True", "True", "True", "[]"]


def test_a_patch_through_the_old_path_patches_the_new_module(recwarn):
    from harness_plugins.hardware import operator

    marker: list = []
    monkeypatch = pytest.MonkeyPatch()
    try:
        monkeypatch.setattr("harness.hardware.operator._warned", marker)
        assert operator._warned is marker
    finally:
        monkeypatch.undo()
    assert operator._warned is not marker


def test_the_new_paths_do_not_warn_and_the_core_imports_no_plugin():
    """Every module of the core but the two re-exports imports nothing of ``harness_plugins``
    (lint-imports proves it for static imports; this, for what runs at import)."""
    code = """
import importlib, sys, warnings
import harness
from pathlib import Path
# the core's modules by their files (walk_packages would import the shims to walk them)
root = Path(harness.__file__).parent
names = [".".join(("harness", *p.relative_to(root).with_suffix("").parts)) for p in root.rglob("*.py")]
names = [n.removesuffix(".__init__") for n in names]
names = [n for n in names if n != "harness.hardware_cli" and n.partition(".hardware")[1] == "" and n != "harness"]
for n in names:
    importlib.import_module(n)
core = sorted(m for m in sys.modules if m.startswith("harness_plugins"))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import harness_plugins.hardware as hw
    for m in hw.MODULES:
        importlib.import_module(f"harness_plugins.hardware.{m}")
moved = [str(w.message) for w in caught if issubclass(w.category, harness.PluginDeprecationWarning)]
print(len(names) > 20, core, moved)
"""
    assert _python(code).strip() == "True [] []"


def test_the_command_line_loads_the_plugins_command_module_and_nothing_heavy():
    code = """
import sys, warnings
warnings.simplefilter("error", DeprecationWarning)
from harness.cli import build_parser
parser = build_parser()
heavy = ["torch", "serial", "harness.hardware"]
heavy += [f"harness_plugins.hardware.{m}" for m in ("driver", "robot", "rig", "arms")]
heavy = [m for m in heavy if m in sys.modules]
actions = sorted(parser._subparsers._group_actions[0].choices["calibrate"]._subparsers._group_actions[0].choices)
print("harness_plugins.hardware.cli" in sys.modules, heavy, "frame" in actions)
"""
    assert _python(code).split() == ["True", "[]", "True"]


def test_python_dash_m_runs_a_module_under_its_old_path_as_under_its_new_one():
    # the bridge's main reads (type, options, bodies...): without them both paths fail alike
    runs = [
        subprocess.run([sys.executable, "-m", name, "--help"], capture_output=True, text=True, timeout=120)
        for name in ("harness.hardware.mocap_bridge", "harness_plugins.hardware.mocap_bridge")
    ]
    old, new = (r.stderr.strip().splitlines()[-1] for r in runs)
    assert old == new and old.startswith("IndexError"), (runs[0].stderr, runs[1].stderr)
    assert "get_code" not in runs[0].stderr
