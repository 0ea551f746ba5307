"""Result hooks are called as pluggy would call them, and one failing hook stops no other."""

from __future__ import annotations

import pytest

from harness import hookimpl, plugins
from harness.runner import notify


@pytest.fixture
def pm():
    plugins.reset_registry()
    yield plugins.registry().pm
    plugins.reset_registry()


def test_result_hooks_run_in_pluggys_order_with_wrappers_around_them(pm, capsys):
    calls: list[str] = []

    class First:
        @hookimpl(tryfirst=True)
        def harness_run_finished(self, run_dir):  # names only one of the two arguments
            calls.append(f"first {run_dir}")

    class Last:
        @hookimpl(trylast=True)
        def harness_run_finished(self, run_dir, results):
            calls.append(f"last {len(results)}")

    class Broken:
        @hookimpl
        def harness_run_finished(self, run_dir, results):
            calls.append("broken")
            raise RuntimeError("disk full")

    class Wrapper:
        @hookimpl(wrapper=True)
        def harness_run_finished(self, run_dir, results):
            calls.append("wrap in")
            out = yield
            calls.append(f"wrap out {out}")
            return out

    class OldWrapper:
        @hookimpl(hookwrapper=True)
        def harness_run_finished(self):
            calls.append("old in")
            outcome = yield
            calls.append(f"old out {outcome.get_result()}")

    for p in (Last(), First(), Broken(), Wrapper(), OldWrapper()):
        pm.register(p)
    notify("harness_run_finished", run_dir="R", results=[1, 2])
    assert calls == ["old in", "wrap in", "first R", "broken", "last 2", "wrap out []", "old out []"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "harness_run_finished raised RuntimeError: disk full" in err[0]
