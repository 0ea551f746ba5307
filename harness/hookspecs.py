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
from typing import Any

import pluggy

PROJECT = "harness"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

CONTRACT_VERSION = "1.8"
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
        return _resolve(self.factory)

    def load_settings(self) -> type | None:
        """The settings dataclass, or None for a plugin that declares none."""
        return None if self.settings is None else _resolve(self.settings)


def _resolve(target: Any) -> Any:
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

    def path(self) -> Any:
        """The suite's TOML file (a ``pathlib.Path``)."""
        from importlib import resources
        from pathlib import Path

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


@hookspec
def harness_robots() -> list[RobotRecord]:
    """Return the robots this plugin provides."""


@hookspec
def harness_controllers() -> list[ControllerRecord]:
    """Return the controllers this plugin provides."""


@hookspec
def harness_models() -> list[ModelRecord]:
    """Return the learned-model kinds this plugin provides."""


@hookspec
def harness_trajectories() -> list[TrajectoryRecord]:
    """Return the trajectory generators this plugin provides."""


@hookspec
def harness_suites() -> list[SuiteRecord]:
    """Return the benchmark suites (TOML files) this plugin provides."""


@hookspec
def harness_case_finished(result: Any, run_dir: Any) -> None:
    """Called after each case of a run is on disk, with its ``CaseResult`` and the run
    directory (send it to an experiment tracker, a dashboard, ...)."""


@hookspec
def harness_run_finished(run_dir: Any, results: list[Any]) -> None:
    """Called once a run has finished every case, with its directory and results."""
