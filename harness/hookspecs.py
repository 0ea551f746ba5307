"""pluggy hook specifications: what a harness plugin can provide.

A plugin is a module (or object) named by an entry point in group ``harness``; it
implements any of these hooks with ``@harness.hookimpl``. The ``harness_<kind>s`` hooks
return lists of records, never instances, so that listing plugins imports nothing heavy;
``harness_case_finished`` and ``harness_run_finished`` tell integrations about results.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pluggy

PROJECT = "harness"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

CONTRACT_VERSION = "1.10"
"""The plugin contract this harness implements, ``MAJOR.MINOR``: a minor release only adds
to it (and keeps every older form working, with a ``PluginDeprecationWarning``); only a
major release may remove a form that was deprecated (docs/plugins.md, Stability)."""

UNDECLARED_CONTRACT = ">=1.0,<2"
"""The range a record that declares none is taken to be written for: records had no
``contract`` field before contract 1.5, and every plugin of that time was written for 1.x."""


@dataclass(frozen=True)
class Record:
    """A named, versioned factory that a plugin contributes.

    ``factory`` is a callable or an import path ``"package.module:attribute"``; the
    string form is preferred because it is imported only when the thing is used.
    ``capabilities`` are free-form tags (``"static_inverse"``, ``"hardware"``, ...).
    ``settings`` is the plugin's :class:`harness.settings.Settings` dataclass (or its
    import path, preferably in a module that imports nothing heavy): the harness then
    validates ``--set`` against it and calls ``factory(settings)`` with the validated
    object; without one, the factory is called with the settings as keyword arguments.
    ``contract`` (keyword only) is the range of contract versions the record was written
    for, as comparisons joined by commas (``">=1.3,<2"``; ``>=``, ``>``, ``<=``, ``<``,
    ``==``, ``!=`` and ``~=`` on ``MAJOR`` or ``MAJOR.MINOR``; ``==1.*`` too): a harness
    whose ``CONTRACT_VERSION`` is outside it refuses the plugin when it loads. Empty means
    ``UNDECLARED_CONTRACT``.
    """

    name: str
    factory: Callable[..., Any] | str
    description: str = ""
    version: str = "0"
    capabilities: tuple[str, ...] = ()
    settings: type | str | None = None
    # Filled in by the plugin manager: which installed distribution and which plugin
    # (entry-point name) provided it.
    distribution: str = field(default="", compare=False)
    plugin: str = field(default="", compare=False)
    # Keyword only, so the positions of the fields above (which plugins pass positionally:
    # RobotRecord("arm", Arm, "...", "1", ("static_inverse",))) never move.
    contract: str = field(default="", kw_only=True)

    kind = "record"

    def load(self) -> Callable[..., Any]:
        """The factory itself, importing its module if it was given as a path."""
        factory: Callable[..., Any] = _resolve(self.factory)
        return factory

    def load_settings(self) -> type | None:
        """The settings dataclass, or None for a plugin that declares none."""
        return None if self.settings is None else _resolve(self.settings)


def _resolve(target: object) -> Any:
    """An object, or the object an import path ``"package.module:attribute"`` names."""
    if not isinstance(target, str):
        return target
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class RobotRecord(Record):
    """A robot: ``factory(**config) -> harness.Robot``."""

    kind = "robot"


@dataclass(frozen=True)
class ControllerRecord(Record):
    """A controller: ``factory(**config) -> harness.Controller``."""

    kind = "controller"


@dataclass(frozen=True)
class ModelRecord(Record):
    """A learned model: ``factory(**config) -> harness.Model``."""

    kind = "model"


@dataclass(frozen=True)
class TrajectoryRecord(Record):
    """A trajectory generator: ``factory(spec, *, seed, **params) -> (N, 3) array``."""

    kind = "trajectory"


@dataclass(frozen=True)
class SuiteRecord(Record):
    """A suite: ``factory`` names its TOML file as ``"package:file.toml"`` (a file shipped
    inside an importable package, the form to use in a distribution), a filesystem path,
    or a callable returning a path."""

    kind = "suite"

    def path(self) -> Path:
        """The suite's TOML file (a ``pathlib.Path``)."""
        from importlib import resources

        from harness.errors import PluginError

        target = self.factory() if callable(self.factory) else self.factory
        text = str(target)
        package, sep, resource = text.partition(":")
        where = f"suite {self.name!r} (plugin {self.plugin or '?'})"
        path = Path(text)
        if sep and package.replace(".", "").replace("_", "").isalnum() and not path.exists():
            try:
                path = Path(str(resources.files(package).joinpath(resource)))
            except ModuleNotFoundError:
                raise PluginError(f"{where} names package {package!r}, which cannot be imported") from None
            if not path.is_file():
                raise PluginError(
                    f"{where}: {resource!r} is not in package {package!r}; ship it as package data "
                    "([tool.setuptools.package-data] in pyproject.toml)"
                )
        if not path.is_file():
            raise PluginError(f"{where}: its file {text!r} does not exist")
        return path


@dataclass(frozen=True)
class ScenarioFamilyRecord(Record):
    """A scenario family (contract 1.9): ids such as ``wind-3`` that a robot declares in
    ``spec.scenarios`` (by the family's name, ``wind``) and a suite or ``--scenario`` names.

    The grammar is ``pattern`` (keyword only), a regular expression an id must match in
    full, with one named group per numeric parameter (``r"wind-(?P<mps>\\d+(?:\\.\\d+)?)"``:
    ``scenario.get("mps")``; a group that matches text which is no number is a one-line
    ``PluginError``, one that takes no part is left out); or, without a pattern, ``factory``,
    a function ``parse(text) -> {parameter: float}`` for an id of the family and ``None``
    for any other, the built-in ones included (a callable or its import path). ``help`` is
    the id's form as the unknown-scenario error lists it (``wind-<mps>``), ``example`` one id
    of the family (``wind-3``): it must parse as this family and no other, and the
    conformance kit plays it on every robot that declares the family
    (``harness.testing.check_robot``, ``harness plugins check``). An id that two families'
    grammars both match is refused.
    """

    # Record's factory may be None here alone: a family given by its pattern has no parse function.
    factory: Callable[..., Any] | str | None = None  # type: ignore[assignment]
    pattern: str = field(default="", kw_only=True)
    help: str = field(default="", kw_only=True)
    example: str = field(default="", kw_only=True)

    kind = "scenario"

    def __post_init__(self) -> None:
        import re

        if bool(self.pattern) == (self.factory is not None):
            raise ValueError(f"scenario family {self.name!r}: give either a pattern or a parse function (factory)")
        if self.pattern:
            try:
                re.compile(self.pattern)
            except (re.error, TypeError) as exc:
                raise ValueError(
                    f"scenario family {self.name!r}: pattern {self.pattern!r} is not a regex ({exc})"
                ) from None
        for attr in ("help", "example"):
            if not isinstance(getattr(self, attr), str) or not getattr(self, attr):
                raise ValueError(f"scenario family {self.name!r}: {attr} must be a non-empty string")

    @property
    def parameters(self) -> tuple[str, ...]:
        """The names of the pattern's parameters, in order (empty for a parse function)."""
        import re

        if not self.pattern:
            return ()
        groups = re.compile(self.pattern).groupindex
        return tuple(sorted(groups, key=groups.__getitem__))


@dataclass(frozen=True)
class MetricRecord(Record):
    """A metric (contract 1.9): the ``columns`` (keyword only) it adds to ``results.csv``,
    after the built-in ones, and ``factory(target, actual) -> {column: float}``, called once
    per case that ran to its end with the scored steps only (no lead-in): ``target`` the
    targets and ``actual`` the tip positions the robot reported, each an ``(N, 3)`` numpy
    float64 array in metres (copies: changing them changes nothing else). Return every
    column, each a finite number (errors in mm, named ``*_mm``); an exception, a missing
    column or NaN fails that case with the reason, and the run goes on.
    """

    columns: tuple[str, ...] = field(default=(), kw_only=True)

    kind = "metric"

    def __post_init__(self) -> None:
        import re

        cols = self.columns
        ok = isinstance(cols, (tuple, list)) and len(cols) > 0
        if not ok or not all(isinstance(c, str) and re.fullmatch(r"[a-z][a-z0-9_]*", c) for c in cols):
            raise ValueError(
                f"metric {self.name!r}: columns must be a non-empty tuple of lowercase names "
                f"(a-z, digits, '_', e.g. 'ex_bias_mm'), got {cols!r}"
            )
        if len(set(cols)) != len(cols):
            raise ValueError(f"metric {self.name!r}: columns {cols!r} name one column twice")
        object.__setattr__(self, "columns", tuple(cols))


@dataclass(frozen=True)
class ExecutorRecord(Record):
    """A sweep executor (contract 1.9), chosen with ``harness sweep --executor NAME``:
    ``factory(workers=N) -> harness.sweep.Executor``, where ``N`` is ``--workers`` (default:
    the cores); a record with the capability ``"address"`` also gets ``address=`` (the text
    of ``--address``, or None), and ``--address`` is refused for any other. An executor has
    no settings of its own (those two keywords are all it gets): a record that names a
    settings class is refused."""

    kind = "executor"

    def __post_init__(self) -> None:
        if self.settings is not None:
            raise ValueError(
                f"executor {self.name!r}: an executor takes no settings class; its factory gets workers= "
                "(and address=, with the capability 'address')"
            )


@hookspec
def harness_robots() -> list[RobotRecord]:
    """Return the robots this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_controllers() -> list[ControllerRecord]:
    """Return the controllers this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_models() -> list[ModelRecord]:
    """Return the learned-model kinds this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_trajectories() -> list[TrajectoryRecord]:
    """Return the trajectory generators this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_suites() -> list[SuiteRecord]:
    """Return the benchmark suites (TOML files) this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_scenario_families() -> list[ScenarioFamilyRecord]:
    """Return the scenario families (grammars of scenario ids) this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_metrics() -> list[MetricRecord]:
    """Return the metrics (columns of results.csv) this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_sweep_executors() -> list[ExecutorRecord]:
    """Return the sweep executors (where ``harness sweep`` runs its units) this plugin provides."""
    raise NotImplementedError  # a specification: pluggy calls the implementations, never this


@hookspec
def harness_case_finished(result: Any, run_dir: Path) -> None:
    """Called after each case of a run is on disk, with its ``CaseResult`` and the run
    directory (send it to an experiment tracker, a dashboard, ...)."""


@hookspec
def harness_run_finished(run_dir: Path, results: list[Any]) -> None:
    """Called once a run has finished every case, with its directory and results."""
