"""The docs that are generated from the code are up to date."""

import subprocess
import sys
from pathlib import Path

from conftest import cli_env

ROOT = Path(__file__).resolve().parents[1]


def test_the_settings_page_matches_the_settings_dataclasses():
    env = cli_env(HARNESS_PLUGINS="")  # the shipped plugins only
    script = ROOT / "docs" / "generate_settings.py"
    out = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
