"""The plugin manager: entry-point discovery, listing, disabling, lookup.

Plugins (first-party ones included) are found through the entry-point group
``harness``. Environment switches, as pytest has them:

- ``HARNESS_DISABLE_PLUGIN_AUTOLOAD=1``: load only the entry points of the ``harness``
  distribution itself (the built-ins), none from other distributions;
- ``HARNESS_DISABLED_PLUGINS=a,b``: skip the entry points named ``a`` and ``b``;
- ``HARNESS_PLUGINS=pkg.mod,other.mod``: also register these importable modules (handy
  for a plugin under development that is not installed).
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, replace
from importlib import metadata
from typing import Any

import pluggy

from harness import hookspecs
from harness.errors import PluginError
from harness.hookspecs import (
    ControllerRecord,
    ModelRecord,
    Record,
    RobotRecord,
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
}


@dataclass(frozen=True)
class LoadedPlugin:
    """One registered plugin module and where it came from."""

    name: str
    distribution: str
    version: str


class Registry:
    """Everything the loaded plugins provide, by kind and name."""

    def __init__(self, pm: pluggy.PluginManager, sources: dict[int, LoadedPlugin]):
        self.pm = pm
        self.loaded = list(sources.values())
        self._records: dict[str, dict[str, Record]] = {}
        for kind, (hook_name, record_type) in KINDS.items():
            by_name: dict[str, Record] = {}
            hook = getattr(pm.hook, hook_name)
            for impl in hook.get_hookimpls():
                source = sources.get(id(impl.plugin), LoadedPlugin(impl.plugin_name, "", ""))
                for rec in impl.function() or []:
                    if not isinstance(rec, record_type):
                        raise PluginError(
                            f"plugin {source.name!r} returned {type(rec).__name__} from {hook_name}; "
                            f"expected {record_type.__name__}"
                        )
                    rec = replace(rec, distribution=source.distribution or rec.distribution)
                    if rec.name in by_name:
                        other = by_name[rec.name]
                        raise PluginError(
                            f"{kind} {rec.name!r} is registered twice: by distribution "
                            f"{other.distribution or '?'} and by distribution {rec.distribution or '?'}; "
                            "uninstall one or disable it with HARNESS_DISABLED_PLUGINS"
                        )
                    by_name[rec.name] = rec
            self._records[kind] = dict(sorted(by_name.items()))

    def records(self, kind: str) -> dict[str, Record]:
        """All records of one kind, by name."""
        return self._records[kind]

    def get(self, kind: str, name: str) -> Record:
        """One record; an unknown name is a ``PluginError`` listing the known ones."""
        recs = self._records[kind]
        if name not in recs:
            known = ", ".join(recs) or "none installed"
            raise PluginError(f"unknown {kind} {name!r}; known {kind}s: {known} (see 'harness plugins')")
        return recs[name]

    def all_records(self) -> list[Record]:
        """Every record of every kind, kind by kind."""
        return [r for kind in KINDS for r in self._records[kind].values()]


def _env_list(var: str) -> list[str]:
    return [x.strip() for x in os.environ.get(var, "").split(",") if x.strip()]


def build_registry() -> Registry:
    """Discover plugins from entry points and the environment, and index their records."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    sources: dict[int, LoadedPlugin] = {}
    disabled = set(_env_list("HARNESS_DISABLED_PLUGINS"))
    only_self = os.environ.get("HARNESS_DISABLE_PLUGIN_AUTOLOAD", "") not in ("", "0")

    for ep in metadata.entry_points(group=GROUP):
        dist = ep.dist.name if ep.dist is not None else ""
        version = ep.dist.version if ep.dist is not None else ""
        if ep.name in disabled or (only_self and dist != SELF_DIST):
            continue
        if pm.has_plugin(ep.name):
            prev = next(s for s in sources.values() if s.name == ep.name)
            if prev.distribution == dist:  # the same distribution seen twice on sys.path
                continue
            raise PluginError(
                f"plugin name {ep.name!r} is used by distribution {prev.distribution} and by "
                f"distribution {dist}; uninstall one or disable it with HARNESS_DISABLED_PLUGINS"
            )
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken third-party plugin must not hide the others' names
            raise PluginError(f"plugin {ep.name!r} from distribution {dist} failed to load: {exc}") from exc
        pm.register(plugin, name=ep.name)
        sources[id(plugin)] = LoadedPlugin(ep.name, dist, version)

    for modname in _env_list("HARNESS_PLUGINS"):
        if modname in disabled or pm.has_plugin(modname):
            continue
        try:
            plugin = importlib.import_module(modname)
        except ImportError as exc:
            raise PluginError(f"HARNESS_PLUGINS names {modname!r}, which cannot be imported: {exc}") from exc
        pm.register(plugin, name=modname)
        sources[id(plugin)] = LoadedPlugin(modname, f"module {modname}", "")
    return Registry(pm, sources)


_REGISTRY: Registry | None = None


def registry() -> Registry:
    """The process-wide registry, built on first use."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = build_registry()
    return _REGISTRY


def reset_registry() -> None:
    """Forget the registry (after changing the environment, in tests)."""
    global _REGISTRY
    _REGISTRY = None


def get_robot(name: str) -> RobotRecord:
    """The robot record called ``name``."""
    return registry().get("robot", name)  # type: ignore[return-value]


def get_controller(name: str) -> ControllerRecord:
    """The controller record called ``name``."""
    return registry().get("controller", name)  # type: ignore[return-value]


def get_model(name: str) -> ModelRecord:
    """The model record called ``name``."""
    return registry().get("model", name)  # type: ignore[return-value]


def describe(record: Record) -> dict[str, Any]:
    """One record as ``{name, kind, version, distribution, description, capabilities,
    settings}``; the settings rows come from its settings dataclass (no torch)."""
    schema = record.load_settings()
    return {
        "name": record.name,
        "kind": record.kind,
        "version": record.version,
        "distribution": record.distribution,
        "description": record.description,
        "capabilities": list(record.capabilities),
        "settings": schema.describe() if schema is not None else None,
    }


def listing() -> list[dict[str, Any]]:
    """Every record, described (see ``describe``), kind by kind."""
    return [describe(r) for r in registry().all_records()]


def find(name: str) -> list[Record]:
    """Every record called ``name``, whatever its kind; none is a ``PluginError``."""
    reg = registry()
    hits = [reg.records(kind)[name] for kind in KINDS if name in reg.records(kind)]
    if not hits:
        known = ", ".join(sorted({r.name for r in reg.all_records()}))
        raise PluginError(f"no plugin called {name!r}; installed: {known}")
    return hits


def instantiate(record: Record, config: dict[str, Any] | None = None) -> Any:
    """Build a plugin from its record with the ``--set`` settings ``config``.

    A record that names a settings dataclass gets them validated there (unknown key,
    wrong type, value out of range: one ``SettingError`` naming the plugin and the
    setting) and its factory is called with the validated object. Otherwise the factory
    is called with ``config`` as keywords, unknown keys refused from its signature.
    """
    import inspect

    config = dict(config or {})
    factory = record.load()
    schema = record.load_settings()
    if schema is not None:
        return factory(schema.from_config(config, owner=f"{record.kind} {record.name}"))
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        sig = None
    if sig is not None and not any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        accepted = [n for n, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        unknown = sorted(set(config) - set(accepted))
        if unknown:
            raise PluginError(
                f"{record.kind} {record.name!r} has no setting {', '.join(map(repr, unknown))}; "
                f"it accepts: {', '.join(accepted) or 'none'}"
            )
    return factory(**config)
