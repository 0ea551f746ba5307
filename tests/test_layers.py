"""The import contracts of pyproject.toml (``lint-imports``, run by CI): kept by the tree,
and broken, naming the contract, by a deliberate violation in a copy of it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")


def _lint(cwd: Path, pythonpath: Path | None = None) -> subprocess.CompletedProcess[str]:
    if LINT is None:
        pytest.fail("lint-imports is not installed (pip install -c constraints.txt -e '.[test]')")
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run([LINT, "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def _copy(tmp_path: Path) -> Path:
    """The harness and its first-party plugins, as importable packages, with the contracts."""
    src = tmp_path / "src"
    shutil.copytree(ROOT / "harness", src / "harness", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "plugins", src / "harness_plugins", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", src / "pyproject.toml")
    return src


def test_the_tree_keeps_every_import_contract():
    out = _lint(ROOT)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "Contracts: 3 kept, 0 broken." in out.stdout


@pytest.mark.parametrize(
    "module, line, contract",
    [
        # the contract layer reaching up into the engine
        ("harness/spec.py", "import harness.runner  # noqa\n", "Three layers"),
        # the engine naming a first-party plugin
        ("harness/metrics.py", "import harness_plugins.robots.twins  # noqa\n", "The core imports no plugin"),
        # the core reaching the hardware plugin other than through its deprecated re-export
        ("harness/live.py", "import harness_plugins.hardware.driver  # noqa\n", "The core imports no plugin"),
        # a first-party plugin using the command line's private parts
        ("harness_plugins/controllers/trpo.py", "import harness.cli  # noqa\n", "Plugins build on the contract"),
        # the commands' shared parts are for a plugin's command module, not for the rest of it
        ("harness_plugins/hardware/rig.py", "import harness.argtypes  # noqa\n", "Plugins build on the contract"),
    ],
)
def test_a_deliberate_violation_breaks_its_contract(tmp_path, module, line, contract):
    src = _copy(tmp_path)
    target = src / module
    text = target.read_text()
    # after the module's docstring and __future__ import, where an import is legal Python
    anchor = "from __future__ import annotations\n"
    assert anchor in text
    target.write_text(text.replace(anchor, anchor + line, 1))
    out = _lint(src, pythonpath=src)
    assert out.returncode == 1, out.stdout[-3000:] + out.stderr[-2000:]
    assert "Contracts: 2 kept, 1 broken." in out.stdout
    broken = out.stdout[out.stdout.index("Broken contracts") :]
    assert contract in broken and module.removesuffix(".py").replace("/", ".") in broken


def test_the_contract_layer_loads_no_torch():
    """A plugin's records, settings and errors are importable without torch (refusals of
    bad input come before it loads)."""
    mods = ["spec", "interfaces", "settings", "hookspecs", "plugins", "errors", "_atomic", "_arrays"]
    code = "import sys; " + "; ".join(f"import harness.{m}" for m in mods) + "; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "False"
