"""Suite files (TOML) -> validated :class:`Suite` objects.

A suite file::

    [suite]
    name = "standard"
    description = "circle, infinity and star, two laps each"
    seeds = [0]                 # default seeds (``--seed`` overrides)
    scenarios = ["nominal"]     # default scenarios (``--scenario`` overrides)
    lead_in_s = 3.0             # unscored move from rest to the first point and hold

    [[cases]]
    trajectory = "circle-v1"    # a registered trajectory id (``harness plugins``)
    params = { laps = 2 }       # the generator's parameters
    # name = "circle"           # label in results (default: the trajectory id)
    # trajectory_seed = 7       # fixed seed for random trajectories (default: run seed)

Every key is checked: an unknown key, a wrong type, an unknown trajectory or a
malformed scenario is a ``UserError`` naming the file and the key.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.settings import SettingError, setting
from harness.spec import MAX_SEED, Scenario
from harness.tables import Table, required, table_setting


@dataclass(frozen=True)
class Case:
    """One trajectory of a suite (run once per seed and scenario)."""

    name: str
    trajectory: str
    params: dict[str, Any] = field(default_factory=dict)
    trajectory_seed: int | None = None


@dataclass(frozen=True)
class Suite:
    """A validated benchmark suite."""

    name: str
    cases: tuple[Case, ...]
    seeds: tuple[int, ...] = (0,)
    scenarios: tuple[str, ...] = ("nominal",)
    lead_in_s: float = 3.0
    description: str = ""
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The suite as the TOML structure it came from (for ``config.toml``)."""
        cases = []
        for c in self.cases:
            d: dict[str, Any] = {"name": c.name, "trajectory": c.trajectory, "params": dict(c.params)}
            if c.trajectory_seed is not None:
                d["trajectory_seed"] = c.trajectory_seed
            cases.append(d)
        return {
            "suite": {
                "name": self.name,
                "description": self.description,
                "seeds": list(self.seeds),
                "scenarios": list(self.scenarios),
                "lead_in_s": self.lead_in_s,
            },
            "cases": cases,
        }


@dataclass(frozen=True)
class SuiteTable(Table):
    """The ``[suite]`` table of a suite file."""

    name: str = required("the suite's name")
    description: str = setting("", "one line on what the suite measures")
    seeds: tuple[int, ...] = setting((0,), "the seeds each case runs with", ge=0, le=MAX_SEED)
    scenarios: tuple[str, ...] = setting(("nominal",), "the scenarios each case runs in")
    lead_in_s: float = setting(3.0, "seconds of lead-in before each case is scored", ge=0, le=60)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.name.strip():
            raise SettingError("key 'name' must not be empty")
        for key in ("seeds", "scenarios"):
            if not getattr(self, key):
                raise SettingError(f"key {key!r} must not be empty")
        for s in self.scenarios:
            Scenario.parse(s)
        check_distinct(self.seeds, "key 'seeds'")
        check_distinct(self.scenarios, "key 'scenarios'")


@dataclass(frozen=True)
class CaseTable(Table):
    """One ``[[cases]]`` entry of a suite file."""

    trajectory: str = required("the trajectory generator")
    name: str = setting("", "the case's name (empty: the trajectory's)")
    params: dict[str, object] = table_setting("the generator's parameters")
    trajectory_seed: int | None = setting(None, "the seed of a random trajectory (empty: the run's)", ge=0,
                                          le=MAX_SEED)  # fmt: skip


def check_distinct(values: Sequence[Any], what: str) -> None:
    """Refuse a list of seeds or scenarios that names one twice: results are keyed by
    (case, scenario, seed), so a repeat would write two rows that no reader accepts."""
    seen: set[Any] = set()
    for v in values:
        if v in seen:
            raise UserError(f"{what} names {v!r} twice; list each once")
        seen.add(v)


def from_dict(data: dict[str, Any], source: str = "<suite>", known_trajectories: set[str] | None = None) -> Suite:
    """Validate a parsed suite file."""
    for k in data:
        if k not in ("suite", "cases"):
            raise UserError(f"{source}: unknown top-level key {k!r}; expected [suite] and [[cases]]")
    head = data.get("suite")
    if not isinstance(head, dict):
        raise UserError(f"{source}: missing [suite] table")
    table = SuiteTable.read(head, f"{source} [suite]")

    raw_cases = data.get("cases")
    if not isinstance(raw_cases, list) or not raw_cases:
        raise UserError(f"{source}: a suite needs at least one [[cases]] entry")
    cases: list[Case] = []
    seen: set[str] = set()
    for i, c in enumerate(raw_cases, start=1):
        where = f"{source} case {i}"
        case = CaseTable.read(c, where)
        traj = case.trajectory
        if known_trajectories is not None and traj not in known_trajectories:
            raise UserError(
                f"{where}: unknown trajectory {traj!r}; known: {', '.join(sorted(known_trajectories))}" + _broken_note()
            )
        name = case.name if "name" in c else traj
        if not name.strip():
            raise UserError(f"{where}: key 'name' must not be empty")
        if name in seen:
            raise UserError(f"{where}: case name {name!r} is used twice; give each case a distinct 'name'")
        seen.add(name)
        cases.append(Case(name, traj, case.params, case.trajectory_seed))
    return Suite(
        name=table.name,
        cases=tuple(cases),
        seeds=table.seeds,
        scenarios=table.scenarios,
        lead_in_s=table.lead_in_s,
        description=table.description,
        source=source,
    )


def known_trajectories() -> set[str]:
    from harness import plugins

    return set(plugins.registry().records("trajectory"))


def load_file(path: str | Path) -> Suite:
    """Read and validate a suite TOML file."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"suite file {p} does not exist")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{p}: malformed TOML: {exc}") from None
    except UnicodeDecodeError:
        raise UserError(f"{p}: not a text file") from None
    return from_dict(data, str(p), known_trajectories())


def suite_files() -> dict[str, Path]:
    """The registered suites (``harness_suites`` hook): name -> TOML path."""
    from harness import plugins

    return {name: rec.path() for name, rec in plugins.registry().records("suite").items()}  # type: ignore[attr-defined]


def suite_listing() -> list[tuple[str, Suite | None, str]]:
    """Every registered suite: (name, the suite, "") or (name, None, what is broken)."""
    from harness import plugins

    out: list[tuple[str, Suite | None, str]] = []
    for name, rec in sorted(plugins.registry().records("suite").items()):
        try:
            out.append((name, load_file(rec.path()), ""))  # type: ignore[attr-defined]
        except UserError as exc:
            out.append((name, None, str(exc)))
    return out


def load(name_or_path: str | Path) -> Suite:
    """A registered suite by name, or a suite file by path."""
    text = str(name_or_path)
    files = suite_files()
    if text in files:
        return load_file(files[text])
    p = Path(text)
    if p.suffix == ".toml" or p.exists():
        return load_file(p)
    raise UserError(
        f"unknown suite {text!r}; known suites: {', '.join(sorted(files)) or 'none'} (or give a .toml path)"
        + _broken_note()
    )


def _broken_note() -> str:
    """What an unknown-name error adds when a plugin failed to load (the name may be its)."""
    from harness import plugins

    return plugins.registry().broken_note()
