"""Test setup: the core's test plugin, a private cache, a fresh registry per test."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest
import torch

TESTS = Path(__file__).parent
sys.path.insert(0, str(TESTS))
# Small networks and batch-1 robots: one thread is fastest and keeps two test workers apart.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _isolated(monkeypatch, tmp_path):
    from harness import plugins

    monkeypatch.setenv("HARNESS_PLUGINS", "harness_testplugin")
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("HARNESS_DISABLED_PLUGINS", raising=False)
    monkeypatch.delenv("HARNESS_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    plugins.reset_registry()
    yield
    plugins.reset_registry()


def sigint_default() -> None:
    """``preexec_fn`` for a child that a test interrupts with SIGINT: a test run in the
    background inherits SIGINT ignored, and Python then never turns it into
    KeyboardInterrupt; the child gets the default, as from a terminal."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def cli_env(**extra: str) -> dict[str, str]:
    """Environment for running the ``harness`` command in a subprocess with the test plugin."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["HARNESS_PLUGINS"] = "harness_testplugin"
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def isup():
    """A noise-free I-Support twin, shared by a test module."""
    from harness_plugins.robots.twins import ISupport

    return ISupport(noise_mm=0.0)


@pytest.fixture(scope="module")
def am():
    """A noise-free AM-I-Support twin, shared by a test module."""
    from harness_plugins.robots.twins import AMISupport

    return AMISupport(noise_mm=0.0)


@pytest.fixture(scope="session")
def base_run(tmp_path_factory) -> Path:
    """One standard-suite run of the test arm, no figures, shared (tests copy it before
    they change or write into it)."""
    from harness import plugins, runner, suite
    from harness.runner import RunRequest

    mp = pytest.MonkeyPatch()
    tmp = tmp_path_factory.mktemp("base")
    mp.setenv("HARNESS_PLUGINS", "harness_testplugin")
    mp.setenv("HARNESS_CACHE_DIR", str(tmp / "cache"))
    plugins.reset_registry()
    try:
        req = RunRequest(suite=suite.load("standard"), controller="test-inverse", robot="test-arm")
        return runner.run(req, tmp / "run", progress=False)[0]
    finally:
        mp.undo()
        plugins.reset_registry()
