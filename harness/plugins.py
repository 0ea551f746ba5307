"""The plugin manager: entry-point discovery, listing, disabling, lookup.

Plugins (first-party ones included) are found through the entry-point group
``harness``. Environment switches, as pytest has them:

- ``HARNESS_DISABLE_PLUGIN_AUTOLOAD=1``: load only the entry points of the ``harness``
  distribution itself (the built-ins), none from other distributions;
- ``HARNESS_DISABLED_PLUGINS=a,b``: skip the entry points named ``a`` and ``b`` (not the
  core's own, ``core``: the harness does not work without it);
- ``HARNESS_PLUGINS=pkg.mod,other.mod``: also register these importable modules (handy
  for a plugin under development that is not installed).

An installed entry point whose module does not import (a syntax error, a missing
dependency: a broken or half-upgraded distribution) is skipped with one warning line
naming it and the fix, so that it does not stop commands that never needed it; a name it
would have provided is unknown, and the unknown-name error says which plugin failed. A
plugin that imports but breaks the contract (a misspelt hook, a wrong record, another
contract version, a name registered twice) is refused, one line, exit 2.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from importlib import metadata
from typing import Any, cast

import pluggy

from harness import hookspecs
from harness.errors import HardwareError, PluginError, UserError
from harness.hookspecs import (
    CONTRACT_VERSION,
    UNDECLARED_CONTRACT,
    ControllerRecord,
    ExecutorRecord,
    MetricRecord,
    ModelRecord,
    Record,
    RobotRecord,
    ScenarioFamilyRecord,
    SuiteRecord,
    TrajectoryRecord,
)

GROUP = "harness"
SELF_DIST = "soft-robot-harness"  # the distribution name (the import name is harness)

KINDS: dict[str, tuple[str, type[Record]]] = {
    "robot": ("harness_robots", RobotRecord),
    "controller": ("harness_controllers", ControllerRecord),
    "model": ("harness_models", ModelRecord),
    "trajectory": ("harness_trajectories", TrajectoryRecord),
    "suite": ("harness_suites", SuiteRecord),
    "scenario": ("harness_scenario_families", ScenarioFamilyRecord),  # contract 1.9
    "metric": ("harness_metrics", MetricRecord),  # contract 1.9
    "executor": ("harness_sweep_executors", ExecutorRecord),  # contract 1.9
}


# What a plugin may call the things it registers: lowercase-hyphen ids.
_ID = re.compile(r"^[a-z0-9][a-z0-9.-]*$")


@dataclass(frozen=True)
class LoadedPlugin:
    """One registered plugin module and where it came from."""

    name: str
    distribution: str
    version: str


@dataclass(frozen=True)
class BrokenPlugin:
    """An installed entry point whose module could not be imported, so it was skipped."""

    name: str
    distribution: str
    version: str
    target: str
    """The entry point's value, ``package.module`` or ``package.module:attr``."""
    error: str
    """The exception, as ``Type: message`` on one line."""

    def message(self) -> str:
        """One line: which plugin, why, and the two ways out."""
        module = self.target.partition(":")[0].strip()
        where = f"distribution {self.distribution or '?'}" + (f" {self.version}" if self.version else "")
        return (
            f"plugin {self.name!r} ({where}) failed to load ({self.error}); fix or reinstall it "
            f"(python -c 'import {module}' shows where it fails, 'harness doctor' the reinstall command), "
            f"or skip it with HARNESS_DISABLED_PLUGINS={self.name}"
        )


def one_line(exc: BaseException) -> str:
    """``Type: message`` of an exception, its lines joined, for a one-line error."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class Registry:
    """Everything the loaded plugins provide, by kind and name; ``broken`` lists the
    installed entry points that were skipped because their module did not import."""

    def __init__(
        self, pm: pluggy.PluginManager, sources: dict[int, LoadedPlugin], broken: list[BrokenPlugin] | None = None
    ):
        self.pm = pm
        self.loaded = list(sources.values())
        self.broken = list(broken or [])
        self._records: dict[str, dict[str, Record]] = {}
        for kind, (hook_name, record_type) in KINDS.items():
            by_name: dict[str, Record] = {}
            for impl in getattr(pm.hook, hook_name).get_hookimpls():
                source = sources.get(id(impl.plugin), LoadedPlugin(impl.plugin_name, "", ""))
                for rec in _records_of(impl, source, hook_name, record_type):
                    if rec.name in by_name:
                        raise PluginError(_collision(kind, by_name[rec.name], rec))
                    by_name[rec.name] = rec
            self._records[kind] = dict(sorted(by_name.items()))

    def records(self, kind: str) -> dict[str, Record]:
        """All records of one kind, by name."""
        return self._records[kind]

    def get(self, kind: str, name: str) -> Record:
        """One record; an unknown name is a ``PluginError`` listing the known ones (and the
        plugins that failed to load, which may have been the one providing it)."""
        recs = self._records[kind]
        if name not in recs:
            known = ", ".join(recs) or "none installed"
            plural = "trajectories" if kind == "trajectory" else f"{kind}s"
            raise PluginError(
                f"unknown {kind} {name!r}; known {plural}: {known} (see 'harness plugins'){self.broken_note()}"
            )
        return recs[name]

    def broken_note(self) -> str:
        """``""``, or the sentence an unknown-name error ends with when some plugin failed to
        load: the name may be one of its own."""
        if not self.broken:
            return ""
        which = " or ".join(f"plugin {b.name!r} (distribution {b.distribution or '?'}: {b.error})" for b in self.broken)
        return f"; it may come from {which}, which failed to load: fix or reinstall it (see 'harness doctor')"

    def all_records(self) -> list[Record]:
        """Every record of every kind, kind by kind."""
        return [r for kind in KINDS for r in self._records[kind].values()]


def _records_of(impl: pluggy.HookImpl, source: LoadedPlugin, hook_name: str, record_type: type[Record]) -> list[Record]:
    """What one plugin's hook returned, checked, each record stamped with where it came from."""
    try:
        recs = impl.function() or []
    except Exception as exc:
        raise PluginError(f"plugin {source.name!r}: its {hook_name} hook raised {type(exc).__name__}: {exc}") from None
    if not isinstance(recs, (list, tuple)):
        raise PluginError(f"plugin {source.name!r}: {hook_name} must return a list of {record_type.__name__}")
    out = []
    for rec in recs:
        if isinstance(rec, record_type) and not (isinstance(rec.name, str) and _ID.match(rec.name)):
            raise PluginError(
                f"plugin {source.name!r}: {rec.kind} name {rec.name!r} is not a lowercase-hyphen id "
                "(letters a-z, digits, '-' and '.', e.g. my-arm or line-v1)"
            )
        if not isinstance(rec, record_type):
            want = record_type.__name__
            raise PluginError(f"plugin {source.name!r} returned {type(rec).__name__} from {hook_name}; expected {want}")
        _check_contract(rec, source)
        out.append(replace(rec, distribution=source.distribution or rec.distribution, plugin=source.name))
    return out


# One comparison of a contract range: an operator, then MAJOR, MAJOR.MINOR or MAJOR.*.
_CLAUSE = re.compile(r"^(>=|<=|==|!=|~=|>|<)\s*(\d+)(?:\.(\d+|\*))?$")


def contract_allows(text: str, version: str = CONTRACT_VERSION) -> bool:
    """Whether contract ``version`` is inside the range ``text`` (``">=1.3,<2"``, see
    ``Record.contract``); a range that does not parse is a ``ValueError`` saying why."""
    major, minor = (int(x) for x in version.split("."))
    clauses = [c.strip() for c in text.split(",")]
    if not all(clauses):
        raise ValueError("an empty comparison")
    ok = True
    for clause in clauses:
        m = _CLAUSE.match(clause)
        if m is None:
            raise ValueError(f"{clause!r} is not an operator (>=, >, <=, <, ==, !=, ~=) and a MAJOR.MINOR version")
        op, want_major, want_minor = m.group(1), int(m.group(2)), m.group(3)
        if want_minor == "*":
            if op not in ("==", "!="):
                raise ValueError(f"{clause!r}: only == and != take a wildcard")
            same = major == want_major
            ok = ok and (same if op == "==" else not same)
            continue
        if op == "~=" and want_minor is None:
            raise ValueError(f"{clause!r}: ~= needs MAJOR.MINOR")
        have, want = (major, minor), (want_major, int(want_minor or 0))
        holds = {
            ">=": have >= want,
            ">": have > want,
            "<=": have <= want,
            "<": have < want,
            "==": have == want,
            "!=": have != want,
            "~=": have >= want and major == want_major,
        }[op]
        ok = ok and holds
    return ok


def _check_contract(rec: Record, source: LoadedPlugin) -> None:
    """Refuse a record written for a contract range this harness is outside of."""
    declared = rec.contract
    where = f"plugin {source.name!r} (distribution {source.distribution or '?'}): {rec.kind} {rec.name!r}"
    if not isinstance(declared, str):
        raise PluginError(f"{where}: contract must be a string such as '>=1.3,<2', not {type(declared).__name__}")
    try:
        ok = contract_allows(declared or UNDECLARED_CONTRACT)
    except ValueError as exc:
        raise PluginError(f"{where}: contract {declared!r} is not a range ({exc}); write e.g. '>=1.3,<2'") from None
    if not ok:
        raise PluginError(
            f"{where} is written for harness contract {declared or UNDECLARED_CONTRACT}, and this harness has "
            f"contract {CONTRACT_VERSION}; install a release of it written for {CONTRACT_VERSION}, or skip it "
            f"with HARNESS_DISABLED_PLUGINS={source.name}"
        )


def _collision(kind: str, first: Record, second: Record) -> str:
    """The message for two plugins registering one name, with the switch that settles it."""

    def who(r: Record) -> str:
        return f"plugin {r.plugin!r} (distribution {r.distribution or '?'})"

    return (
        f"{kind} {second.name!r} is registered twice: by {who(first)} and by {who(second)}; uninstall one, or "
        f"skip one with HARNESS_DISABLED_PLUGINS={second.plugin} (or ={first.plugin})"
    )


def _check_hooks(pm: pluggy.PluginManager, plugin: object, name: str) -> None:
    """Refuse a plugin whose hooks would be silently ignored: a misspelt hook name
    (pluggy's own validation) or a ``harness_*`` function without ``@harness.hookimpl``."""
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        known = ", ".join(sorted(n for n in dir(hookspecs) if n.startswith("harness_")))
        where = getattr(plugin, "__name__", plugin)
        raise PluginError(f"plugin {name!r} ({where}): {' '.join(str(exc).split())}; known hooks: {known}") from None
    for attr in dir(plugin):
        fn = getattr(plugin, attr, None)
        if attr.startswith("harness_") and callable(fn) and not hasattr(fn, f"{hookspecs.PROJECT}_impl"):
            raise PluginError(
                f"plugin {name!r}: function {attr} in {getattr(plugin, '__name__', plugin)} is not marked "
                "@harness.hookimpl, so the harness would never call it"
            )


def _env_list(var: str) -> list[str]:
    return [x.strip() for x in os.environ.get(var, "").split(",") if x.strip()]


def _register(pm: pluggy.PluginManager, plugin: object, name: str) -> bool:
    """Register one plugin module, its hooks checked; a hook whose arguments the spec does
    not have is refused in one line (pluggy's own message spans several). A module that is
    registered already (named by two entry points, or installed and in ``HARNESS_PLUGINS``)
    is the same code: it counts once, and False says so."""
    if pm.is_registered(plugin):
        return False
    try:
        pm.register(plugin, name=name)
    except pluggy.PluginValidationError as exc:
        where = getattr(plugin, "__name__", plugin)
        raise PluginError(
            f"plugin {name!r} ({where}): {' '.join(str(exc).split())}; fix the hook's arguments "
            f"(see harness.hookspecs), or skip it with HARNESS_DISABLED_PLUGINS={name}"
        ) from None
    _check_hooks(pm, plugin, name)
    return True


_BUILDING = 0  # registry builds under way (a plugin module is being imported or asked for records)


def building() -> bool:
    """Whether a registry is being built now: what a plugin module runs as it is imported
    (a ``RobotSpec``, ``Scenario.parse``) must not ask for the registry then."""
    return _BUILDING > 0


def build_registry() -> Registry:
    """Discover plugins from entry points and the environment, and index their records.

    An installed entry point that does not import is skipped and listed in
    ``Registry.broken`` (``registry()`` warns about it); anything else wrong with a plugin
    is a ``PluginError``."""
    global _BUILDING
    _BUILDING += 1
    try:
        return _discover()
    finally:
        _BUILDING -= 1


def _discover() -> Registry:
    """The registry ``build_registry`` returns."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    sources: dict[int, LoadedPlugin] = {}
    broken: list[BrokenPlugin] = []
    disabled = set(_env_list("HARNESS_DISABLED_PLUGINS"))
    only_self = os.environ.get("HARNESS_DISABLE_PLUGIN_AUTOLOAD", "") not in ("", "0")

    for ep in metadata.entry_points(group=GROUP):
        dist = ep.dist.name if ep.dist is not None else ""
        version = ep.dist.version if ep.dist is not None else ""
        # The core's own plugin (harness.builtin: trajectories, scenario families, the
        # tracking-error metric, the executors) is part of the harness: it cannot be skipped.
        if (ep.name in disabled and ep.value != "harness.builtin") or (only_self and dist != SELF_DIST):
            continue
        if pm.has_plugin(ep.name):
            prev = next(s for s in sources.values() if s.name == ep.name)
            if prev.distribution == dist:  # the same distribution seen twice on sys.path
                continue
            raise PluginError(
                f"plugin name {ep.name!r} is used by distribution {prev.distribution} and by "
                f"distribution {dist}; uninstall one (pip uninstall {dist})"
            )
        try:
            plugin = ep.load()
        except (Exception, SystemExit) as exc:
            # An installed module that does not import is an accident of that installation;
            # it must not stop the commands that never needed it (they warn, and a name it
            # would have provided is unknown with the reason). SystemExit too: a module that
            # exits on import would otherwise end the command with no word at all.
            if not any(b.name == ep.name and b.distribution == dist for b in broken):
                broken.append(BrokenPlugin(ep.name, dist, version, ep.value, one_line(exc)))
            continue
        if _register(pm, plugin, ep.name):
            sources[id(plugin)] = LoadedPlugin(ep.name, dist, version)

    for modname in _env_list("HARNESS_PLUGINS"):
        if modname in disabled or pm.has_plugin(modname):
            continue
        try:
            plugin = importlib.import_module(modname)
        except (Exception, SystemExit) as exc:  # asked for by name: refused, not skipped
            raise PluginError(
                f"HARNESS_PLUGINS names {modname!r}, which cannot be imported ({one_line(exc)}); "
                f"fix it, or take it out of HARNESS_PLUGINS"
            ) from None
        if _register(pm, plugin, modname):
            sources[id(plugin)] = LoadedPlugin(modname, f"module {modname}", "")
    return Registry(pm, sources, broken)


_REGISTRY: Registry | None = None
_WARNED: set[tuple[str, str]] = set()


def registry() -> Registry:
    """The process-wide registry, built on first use; each plugin that failed to load is
    named once on stderr, with the fix."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = build_registry()
        for b in _REGISTRY.broken:
            if (b.name, b.distribution) not in _WARNED:
                _WARNED.add((b.name, b.distribution))
                print(f"harness: warning: {b.message()}", file=sys.stderr)
    return _REGISTRY


def reset_registry() -> None:
    """Forget the registry (after changing the environment, in tests), and which plugins
    were warned about an older form of the contract."""
    from harness.interfaces import forget_warnings

    global _REGISTRY
    _REGISTRY = None
    _WARNED.clear()
    forget_warnings()


def get_robot(name: str) -> RobotRecord:
    """The robot record called ``name``."""
    return cast(RobotRecord, registry().get("robot", name))  # KINDS: a "robot" record is a RobotRecord


def get_controller(name: str) -> ControllerRecord:
    """The controller record called ``name``."""
    return cast(ControllerRecord, registry().get("controller", name))  # as KINDS types it


def get_model(name: str) -> ModelRecord:
    """The model record called ``name``."""
    return cast(ModelRecord, registry().get("model", name))  # as KINDS types it


def describe(record: Record, parameters: bool = False) -> dict[str, Any]:
    """One record as ``{name, kind, version, distribution, description, capabilities,
    settings, contract, harness_contract}``: ``contract`` is the range it declares (None
    when it declares none), ``harness_contract`` the ``CONTRACT_VERSION`` it was loaded
    under; the settings rows come from its settings dataclass (no torch). A settings
    path that does not import is reported in ``error``, so one broken plugin never hides
    the others. With ``parameters``, a trajectory also lists its generator's parameters
    (name, type, default), which imports the generator's module. A scenario family adds
    ``help``, ``example`` and ``pattern`` (None for a parse function), a metric ``columns``."""
    out: dict[str, Any] = {
        "name": record.name,
        "kind": record.kind,
        "version": record.version,
        "distribution": record.distribution,
        "description": record.description,
        "capabilities": list(record.capabilities),
        "settings": None,
        "contract": record.contract or None,
        "harness_contract": CONTRACT_VERSION,
    }
    if isinstance(record, ScenarioFamilyRecord):
        out.update(help=record.help, example=record.example, pattern=record.pattern or None)
    if isinstance(record, MetricRecord):
        out["columns"] = list(record.columns)
    try:
        schema = _load(record, "settings", record.settings)
        out["settings"] = schema.describe() if schema is not None else None
        if parameters and record.kind == "trajectory":
            out["parameters"] = _parameters(_load(record, "factory", record.factory))
    except PluginError as exc:
        out["error"] = str(exc)
    return out


def _parameters(factory: Callable[..., object]) -> list[dict[str, object]]:
    """A generator's keyword-only parameters (but seed and sampler): name, type, default."""
    import inspect

    rows = []
    for name, p in inspect.signature(factory).parameters.items():
        if p.kind is p.KEYWORD_ONLY and name not in ("seed", "sampler"):
            tp = p.annotation if isinstance(p.annotation, str) else getattr(p.annotation, "__name__", str(p.annotation))
            default = None if p.default is inspect.Parameter.empty else p.default
            rows.append({"name": name, "type": tp, "default": default})
    return rows


def listing() -> list[dict[str, Any]]:
    """Every record, described (see ``describe``), kind by kind."""
    return [describe(r) for r in registry().all_records()]


def find(name: str) -> list[Record]:
    """Every record called ``name``, whatever its kind; none is a ``PluginError``."""
    reg = registry()
    hits = [reg.records(kind)[name] for kind in KINDS if name in reg.records(kind)]
    if not hits:
        known = ", ".join(sorted({r.name for r in reg.all_records()}))
        raise PluginError(f"no plugin called {name!r}; installed: {known}{reg.broken_note()}")
    return hits


def _load(record: Record, what: str, target: object) -> Any:
    """``record``'s factory or settings class, a one-line ``PluginError`` if it cannot be imported."""
    try:
        return record.load() if what == "factory" else record.load_settings()
    except (Exception, SystemExit) as exc:  # a syntax error in its module too, not only a wrong path
        form = "" if ":" in str(target) else ", written 'package.module:Attribute'"
        module = str(target).partition(":")[0]
        missing = getattr(exc, "name", None) if isinstance(exc, ModuleNotFoundError) else None
        if missing and not f"{module}.".startswith(f"{missing}."):
            fix = f"its module needs {missing}, which is not installed: install it, or reinstall its plugin"
        elif isinstance(exc, (ImportError, AttributeError)):
            fix = f"check the import path in its record{form}"
        else:  # the path is right, its module fails when imported
            fix = f"fix its module (python -c 'import {module}' shows where it fails), or reinstall its plugin"
        raise PluginError(
            f"{record.kind} {record.name!r} (plugin {record.plugin or '?'}): cannot load its {what} {target!r} "
            f"({one_line(exc)}); {fix}"
        ) from None


def check_config(record: Record, config: Mapping[str, object] | None, *, whole: bool = False) -> object:
    """Refuse what :func:`instantiate` would refuse of ``config`` by the record's settings
    class alone (an unknown setting, a wrong type, a value out of its bounds), without
    importing the factory: the command line checks this before torch or a robot loads.
    Checks across settings (a plugin's own ``__post_init__``) are left to ``instantiate``,
    which sees the robot's training defaults as well; with ``whole`` (settings that need no
    defaults from elsewhere: a robot's), the settings object is built, which runs them too,
    and returned. None for a record without a settings class."""
    import typing

    from harness.settings import coerce

    schema = _load(record, "settings", record.settings)
    if schema is None:
        return None
    config = dict(config or {})
    owner = f"{record.kind} {record.name}"
    if whole:
        return schema.from_config(config, owner=owner)
    names = schema.names()
    if set(config) - set(names):
        schema.from_config(config, owner=owner)  # raises, with the message instantiate gives
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key, value in config.items():
        try:
            coerce(key, value, hints[key], fields[key].metadata.get("bounds", {}))
        except UserError as exc:
            raise type(exc)(f"{owner} {exc}") from None
    return None


def instantiate(record: Record, config: Mapping[str, object] | None = None) -> Any:
    """Build a plugin from its record with the ``--set`` settings ``config``.

    A record that names a settings dataclass gets them validated there (unknown key,
    wrong type, value out of range: one ``SettingError`` naming the plugin and the
    setting) and its factory is called with the validated object. Otherwise the factory
    is called with ``config`` as keywords, unknown keys refused from its signature. A
    factory that cannot be imported or raises (anything but a ``UserError``), and a robot
    that lacks a capability its record declares, are each a one-line ``PluginError``. A
    controller or model written to an older form of the contract is adapted to the current
    one, with a ``PluginDeprecationWarning`` naming its plugin
    (``harness.interfaces.adapt_legacy``).
    """
    from harness.interfaces import adapt_legacy

    config = dict(config or {})
    factory = _load(record, "factory", record.factory)
    schema = _load(record, "settings", record.settings)
    if schema is not None:
        settings = schema.from_config(config, owner=f"{record.kind} {record.name}")
        args: tuple[object, ...] = (settings,)
        kwargs: dict[str, object] = {}
        config = settings.to_dict()
    else:
        _check_keywords(record, factory, config)
        args, kwargs = (), config
    try:
        obj = factory(*args, **kwargs)
    except (UserError, HardwareError):
        raise  # bad settings; a real arm's device refusing (its emergency stop active): not a plugin bug
    except Exception as exc:
        raise PluginError(
            f"{record.kind} {record.name!r} (plugin {record.plugin or '?'}): its factory raised "
            f"{type(exc).__name__}: {exc} (plugins refuse bad settings with harness.UserError)"
        ) from None
    if record.kind == "robot":
        check_capabilities(record, obj)
    return adapt_legacy(obj, record.kind, config, plugin=record.plugin or "?", label=f"{record.kind} {record.name!r}")


EXECUTOR_ADDRESS = "address"
"""The capability of an executor record whose factory also takes ``address=`` (``--address``)."""


def build_executor(record: Record, workers: int, address: str | None = None) -> Any:
    """A sweep executor from its record (contract 1.9): ``factory(workers=N)``, and
    ``address=`` too where the record has the capability ``"address"``. A factory that cannot
    be imported, cannot take those keywords or raises (but a ``UserError``: a bad
    ``--address``) is a one-line ``PluginError``; what it returns is the caller's to check
    (``harness.sweep.make_executor``, ``harness.testing.executor_findings``)."""
    import inspect

    where = f"executor {record.name!r} (plugin {record.plugin or '?'})"
    factory = _load(record, "factory", record.factory)
    config: dict[str, Any] = {"workers": workers}
    if EXECUTOR_ADDRESS in record.capabilities:
        config["address"] = address
    try:
        inspect.signature(factory).bind(**config)
    except TypeError:
        has = "it has" if EXECUTOR_ADDRESS in config else "without"
        raise PluginError(
            f"{where}: its factory must take {'= and '.join(config)}= ({has} the capability "
            f"{EXECUTOR_ADDRESS!r}), see harness.hookspecs.ExecutorRecord"
        ) from None
    except ValueError:  # no signature to read (a builtin): the call says
        pass
    try:
        return factory(**config)
    except UserError:
        raise
    except Exception as exc:
        raise PluginError(f"{where}: its factory raised {one_line(exc)}") from None


def check_capabilities(record: Record, robot: object) -> None:
    """Refuse a robot that lacks a method a capability of its record promises."""
    from harness.interfaces import ROBOT_CAPABILITIES

    for cap in record.capabilities:
        if cap not in ROBOT_CAPABILITIES:
            continue  # a free-form tag (learned, hardware, ...)
        contract, method = ROBOT_CAPABILITIES[cap]
        if not isinstance(robot, contract):
            raise PluginError(
                f"robot {record.name!r} declares capability {cap!r} but {type(robot).__name__} has no "
                f"{method}() (see harness.interfaces.{contract.__name__})"
            )


def _check_keywords(record: Record, factory: Callable[..., object], config: Mapping[str, object]) -> None:
    """Refuse settings a factory without a settings class cannot take (from its signature)."""
    import inspect

    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return
    if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return
    accepted = [n for n, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    unknown = sorted(set(config) - set(accepted))
    if unknown:
        raise PluginError(
            f"{record.kind} {record.name!r} has no setting {', '.join(map(repr, unknown))}; "
            f"it accepts: {', '.join(accepted) or 'none'}"
        )
