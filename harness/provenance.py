"""Provenance: what produced a result or an artifact, in one place.

``versions()`` is what changes what a training produces (it keys the artifact cache and is
stamped in every dataset and model artifact); ``controller_versions(name)`` adds the
controller record's version; ``environment()`` is a run directory's ``env.json`` (versions,
git commit, platform, the plugins loaded and those that failed to import).
"""

from __future__ import annotations

import datetime as _dt
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

from harness import plugins


def versions() -> dict[str, str]:
    """Versions that change what a training run produces."""
    from harness import __version__

    out = {"harness": __version__, "python": platform.python_version()}
    try:
        import torch

        out["torch"] = torch.__version__
    except ImportError:  # pragma: no cover
        pass
    return out


def controller_versions(name: str) -> dict[str, str]:
    """``versions()`` and the controller record's version: a controller whose training
    changed (its defaults, its pipeline) bumps its record's version and its artifacts are
    retrained. Version "1" adds nothing, so the artifacts of earlier releases stay valid."""
    out = versions()
    record = plugins.get_controller(name)
    if record.version != "1":
        out["controller"] = record.version
    return out


def environment() -> dict[str, Any]:
    """``env.json``: versions, git commit, platform."""
    from importlib import metadata as md

    from harness import __version__

    def ver(dist: str) -> str | None:
        try:
            return md.version(dist)
        except md.PackageNotFoundError:
            return None

    commit = None
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=False
        )
        commit = out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "harness": __version__,
        "git_commit": commit,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "packages": {d: ver(d) for d in ("torch", "torchrl", "tensordict", "gymnasium", "numpy", "mcap")},
        "plugins": [
            {"name": p.name, "distribution": p.distribution, "version": p.version} for p in plugins.registry().loaded
        ],
        # installed plugins skipped because they failed to import: a run on another machine may have had them
        "broken_plugins": [
            {"name": b.name, "distribution": b.distribution, "version": b.version, "error": b.error}
            for b in plugins.registry().broken
        ],
        "command": sys.argv,
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
