"""Benchmark suites shipped with harness, registered through the ``harness_suites`` hook."""

from __future__ import annotations

from pathlib import Path

from harness import SuiteRecord, hookimpl

_HERE = Path(__file__).parent


@hookimpl
def harness_suites() -> list[SuiteRecord]:
    """The suites in this folder, one per TOML file."""
    import tomllib

    out = []
    for path in sorted(_HERE.glob("*.toml")):
        head = tomllib.loads(path.read_text()).get("suite", {})
        factory = f"{__name__}:{path.name}"  # a file inside this package, as a third party ships one
        out.append(SuiteRecord(name=path.stem, factory=factory, description=head.get("description", ""), version="1"))
    return out
