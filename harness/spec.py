"""Robot specifications, scenarios and units.

Everything in the core is SI (metres, seconds); millimetres appear only in reports.
This module imports no heavy dependency, so listing plugins stays cheap.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any

from harness.errors import PluginError, UserError
from harness.hookspecs import ScenarioFamilyRecord

if TYPE_CHECKING:  # pragma: no cover
    from harness.plugins import Registry

MM_PER_M = 1000.0
MAX_SEED = 2**32 - 1
"""Seeds are integers in ``0..MAX_SEED`` (what every generator the harness seeds accepts)."""
MAX_CASE_SECONDS = 3600.0
"""The longest case (lead-in and trajectory) the harness plays: an hour at the control rate."""


@dataclass(frozen=True)
class RobotSpec:
    """What a controller and the harness may know about a robot, without touching it.

    Attributes:
        name: lowercase-hyphen id of the robot (``i-support``).
        n_actuators: k, the width of every actuation row ``(B, k)``.
        actuation_low, actuation_high: bounds per actuator, in device units. The
            harness clips every controller output to them before the robot sees it.
        tracked_points: names of the points an observation holds, in order; the first
            is always the tip, the only point the metrics score (thesis §6.3).
        control_rate_hz: the rate of ``step`` (10 Hz in the thesis).
        workspace_low, workspace_high: a box in metres, base frame, that holds every
            reachable tip position; trajectories outside it are refused.
        rest_position: the tip at zero actuation, in metres.
        trajectory_size: characteristic size of the benchmark shapes in metres (circle
            radius; the infinity is twice as wide, the star's outer radius equals it).
        trajectory_depth: how far below the rest position the shapes are drawn (m).
        scenarios: the scenario families the robot supports: the built-in ones
            (``SCENARIO_FAMILIES``) and those plugins register (``scenario_families()``).
        hardware: True for a real arm; training on it needs an explicit opt-in.
        training_defaults: settings a controller should use on this robot unless the user
            sets them, by controller name (``{"trpo": {"steps": 3000000}}``): what depends
            on the arm is declared by the arm, never guessed from its other fields.
        extra: free-form facts for tools and plugins (units, pressures per unit, ...).
        babbling_delta: the step of the robot's dynamic babbling (Alg. 2's delta, a fraction
            of the actuation range), for a collection that is not told one (``harness
            collect dynamic``, ``harness models sweep``, a controller that babbles), so that
            they babble as the arm's own pipeline does; None: the harness's default, 0.1
            (:func:`harness.datasets.default_delta`). Contract 1.10; before it, the ``delta``
            of ``training_defaults["trpo"]`` said this, and still does, with a warning.
    """

    name: str
    n_actuators: int
    actuation_low: tuple[float, ...]
    actuation_high: tuple[float, ...]
    tracked_points: tuple[str, ...] = ("tip",)
    control_rate_hz: float = 10.0
    workspace_low: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    workspace_high: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rest_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    trajectory_size: float = 0.05
    trajectory_depth: float = 0.02
    scenarios: tuple[str, ...] = ("nominal",)
    hardware: bool = False
    training_defaults: dict[str, dict[str, Any]] = field(default_factory=dict, compare=False, hash=False)
    extra: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)
    babbling_delta: float | None = field(default=None, compare=False, hash=False)

    def __post_init__(self) -> None:
        if self.n_actuators < 1:
            raise ValueError("n_actuators must be at least 1")
        if len(self.actuation_low) != self.n_actuators or len(self.actuation_high) != self.n_actuators:
            raise ValueError("actuation bounds must have n_actuators entries each")
        if any(lo >= hi for lo, hi in zip(self.actuation_low, self.actuation_high, strict=True)):
            raise ValueError("every actuation_low must be below its actuation_high")
        if not self.tracked_points or self.tracked_points[0] != "tip":
            raise ValueError("tracked_points must start with 'tip'")
        if self.control_rate_hz <= 0:
            raise ValueError("control_rate_hz must be positive")
        if self.babbling_delta is not None and not 0 < self.babbling_delta <= 1:  # NaN fails too
            raise ValueError(f"babbling_delta must be in (0, 1], got {self.babbling_delta!r}")
        _check_families(self.scenarios)

    @property
    def n_points(self) -> int:
        """How many 3D points an observation holds."""
        return len(self.tracked_points)

    @property
    def dt(self) -> float:
        """Seconds between two control steps."""
        return 1.0 / self.control_rate_hz

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dict (tuples become lists). ``babbling_delta`` is left out when None,
        so that the spec of a robot without one reads as it did before contract 1.10 (and a
        harness of then reads it)."""
        d = asdict(self)
        if d["babbling_delta"] is None:
            del d["babbling_delta"]
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: object) -> RobotSpec:
        """Inverse of ``to_dict``; a dict that is no robot spec (read from a damaged or
        foreign file) is a ``UserError``."""
        if not isinstance(d, dict):
            raise UserError(f"a robot spec must be a table, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise UserError(f"a robot spec has no field {', '.join(map(repr, unknown))}")
        kw: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        try:
            return cls(**kw)
        except (TypeError, ValueError) as exc:
            raise UserError(f"not a valid robot spec: {exc}") from None

    def supports(self, scenario: Scenario) -> bool:
        """Whether this robot can play ``scenario``."""
        return scenario.family in self.scenarios


# Scenario grammar shared by every robot and suite, so `payload-25g` means the same
# thing everywhere. Each family maps to a regex and the names of its parameters.
# Two families are disturbances that arrive during a case, as an arm's own wear would:
# ``payload-<g>g-at-<s>s`` hangs the weight s seconds after reset, and
# ``chamber-leak-<i>-<pct>`` makes chamber i's force loss grow linearly from 0 to pct %
# (over a duration the robot declares: a robot does not know how long the case is).
# These are the built-in families, registered by the core's own plugin (harness.builtin)
# like any plugin's (``harness_scenario_families``); everything parses through the registry.
SCENARIO_FAMILIES: dict[str, tuple[str, tuple[str, ...]]] = {
    "nominal": (r"nominal", ()),
    "payload": (r"payload-(?P<grams>\d+(?:\.\d+)?)g", ("grams",)),
    "payload-at": (
        r"payload-(?P<grams>\d+(?:\.\d+)?)g-at-(?P<seconds>\d+(?:\.\d+)?)s",
        ("grams", "seconds"),
    ),
    "chamber-loss": (r"chamber-loss-(?P<chamber>\d+)-(?P<percent>\d+(?:\.\d+)?)", ("chamber", "percent")),
    "chamber-leak": (r"chamber-leak-(?P<chamber>\d+)-(?P<percent>\d+(?:\.\d+)?)", ("chamber", "percent")),
    "stiffness": (r"stiffness-(?P<percent>\d+(?:\.\d+)?)", ("percent",)),
    "sensor-noise": (r"sensor-noise-(?P<mm>\d+(?:\.\d+)?)", ("mm",)),
    "frame-shift": (r"frame-shift-(?P<mm>-?\d+(?:\.\d+)?)", ("mm",)),
}

# Each built-in family's form in messages, its example (what the conformance kit plays)
# and its description in `harness plugins`.
_BUILTIN_TEXT: dict[str, tuple[str, str, str]] = {
    "nominal": ("nominal", "nominal", "no disturbance"),
    "payload": ("payload-<grams>g", "payload-25g", "a weight hung at the tip before the case"),
    "payload-at": ("payload-<grams>g-at-<seconds>s", "payload-25g-at-1s", "a weight hung during the case"),
    "chamber-loss": ("chamber-loss-<chamber>-<percent>", "chamber-loss-1-30", "one chamber loses force"),
    "chamber-leak": ("chamber-leak-<chamber>-<percent>", "chamber-leak-1-30", "one chamber's loss grows in the case"),
    "stiffness": ("stiffness-<percent>", "stiffness-80", "the material's stiffness scaled"),
    "sensor-noise": ("sensor-noise-<mm>", "sensor-noise-0.5", "tracker noise, std per axis"),
    "frame-shift": ("frame-shift-<mm>", "frame-shift-10", "the tracker's frame shifted"),
}

SCENARIO_HELP = ", ".join(form for form, _, _ in _BUILTIN_TEXT.values())
"""The built-in families' forms; ``scenario_help()`` lists the registered ones, plugins' too."""


LEGACY_FAMILIES: set[str] = set()
"""Families a plugin of contract 1.8 or earlier added to ``SCENARIO_FAMILIES`` itself (the
only way then): registered as the built-ins are, with a ``PluginDeprecationWarning``; they
have no example, so the conformance kit does not play them."""


def builtin_scenario_families() -> list[ScenarioFamilyRecord]:
    """The records of the built-in families (what ``harness.builtin`` registers), and of any
    entry a plugin added to ``SCENARIO_FAMILIES`` (adapted, with a warning)."""
    out = []
    for name, (pattern, _) in SCENARIO_FAMILIES.items():
        if name in _BUILTIN_TEXT:
            form, example, description = _BUILTIN_TEXT[name]
        else:
            if name not in LEGACY_FAMILIES:
                import warnings

                from harness.interfaces import PluginDeprecationWarning

                LEGACY_FAMILIES.add(name)
                warnings.warn(
                    f"scenario family {name!r} was added to harness.SCENARIO_FAMILIES; register a "
                    "harness.ScenarioFamilyRecord through the harness_scenario_families hook instead (contract 1.9)",
                    PluginDeprecationWarning,
                    stacklevel=2,
                )
            form, example, description = f"{name} ({pattern})", name, f"added to SCENARIO_FAMILIES: {pattern}"
        out.append(ScenarioFamilyRecord(name, None, description, "1", pattern=pattern, help=form, example=example))
    return out


@dataclass(frozen=True)
class _Family:
    """One family's grammar, compiled: a pattern, or a plugin's parse function."""

    record: ScenarioFamilyRecord
    pattern: re.Pattern[str] | None
    parse: Callable[[str], object] | None

    def where(self) -> str:
        r = self.record
        return f"scenario family {r.name!r} (plugin {r.plugin or '?'}, distribution {r.distribution or '?'})"

    def _numbers(self, m: re.Match[str]) -> tuple[tuple[str, float], ...]:
        """The parameters a pattern's match holds: each named group that took part, as a
        number; a group that matched text which is no number is a one-line ``PluginError``."""
        out = []
        for name in self.record.parameters:
            value = m.group(name)
            if value is None:  # an optional group that did not take part
                continue
            try:
                out.append((name, float(value)))
            except ValueError:
                raise PluginError(
                    f"{self.where()}: its pattern's group {name!r} matched {value[:40]!r}, which is not a number "
                    "(a named group is a numeric parameter; write the rest of the id as (?:...))"
                ) from None
        return tuple(out)

    def match(self, text: str) -> tuple[tuple[str, float], ...] | None:
        """The id's parameters if it is of this family; a parse function's failure is a
        one-line ``PluginError``."""
        if self.pattern is not None:
            m = self.pattern.fullmatch(text)
            return None if m is None else self._numbers(m)
        try:
            found = self.parse(text)  # type: ignore[misc]  # parse is set whenever pattern is None (_compile)
        except Exception as exc:
            raise PluginError(f"{self.where()}: its parse function raised {type(exc).__name__}: {exc}") from None
        if found is None:
            return None
        if not isinstance(found, dict) or not all(
            isinstance(k, str) and isinstance(v, int | float) and not isinstance(v, bool) for k, v in found.items()
        ):
            raise PluginError(f"{self.where()}: its parse function must return {{name: number}} or None, not {found!r}")
        return tuple((k, float(v)) for k, v in found.items())


_TABLE: tuple[Registry, dict[str, _Family]] | None = None  # (the registry it was made from, the families)
_BUILTIN_TABLE: dict[str, _Family] = {}


def _compile(records: list[ScenarioFamilyRecord]) -> dict[str, _Family]:
    """The families in the order messages list them (the built-ins as ``SCENARIO_FAMILIES``
    has them, then the others by name), each example checked against every grammar."""
    from harness import plugins

    order = list(SCENARIO_FAMILIES)
    records = sorted(records, key=lambda r: (0, order.index(r.name)) if r.name in order else (1, 0, r.name))
    table: dict[str, _Family] = {}
    for r in records:
        parse = None
        if not r.pattern:
            parse = plugins._load(r, "factory", r.factory)
            if not callable(parse):
                raise PluginError(f"scenario family {r.name!r} (plugin {r.plugin or '?'}): its factory is not callable")
        table[r.name] = _Family(r, re.compile(r.pattern) if r.pattern else None, parse)
    for fam in table.values():
        if fam.record.name in LEGACY_FAMILIES:
            continue  # no example to check (LEGACY_FAMILIES)
        hits = [f for f in table.values() if f.match(fam.record.example) is not None]
        if not any(f is fam for f in hits):
            raise PluginError(f"{fam.where()}: its example {fam.record.example!r} does not match its own grammar")
        if len(hits) > 1:
            raise PluginError(_ambiguous(fam.record.example, hits))
    return table


def _ambiguous(text: str, hits: list[_Family]) -> str:
    who = " and ".join(f.where() for f in hits)
    skip = " or ".join(f"HARNESS_DISABLED_PLUGINS={f.record.plugin}" for f in hits if f.record.plugin != "core")
    return (
        f"scenario {text!r} matches the grammars of {who}: an id must name one family; uninstall one, "
        f"or skip one with {skip or 'HARNESS_DISABLED_PLUGINS'}"
    )


def _families() -> dict[str, _Family]:
    """Every registered scenario family; the built-in ones alone while the registry is
    being built (a plugin module that builds a spec or parses an id as it is imported)."""
    global _TABLE
    from harness import plugins

    if plugins.building():
        if not _BUILTIN_TABLE:
            _BUILTIN_TABLE.update(_compile(builtin_scenario_families()))
        return _BUILTIN_TABLE
    reg = plugins.registry()
    if _TABLE is None or _TABLE[0] is not reg:
        records = [r for r in reg.records("scenario").values() if isinstance(r, ScenarioFamilyRecord)]
        _TABLE = (reg, _compile(records))
    return _TABLE[1]


def scenario_families() -> dict[str, ScenarioFamilyRecord]:
    """Every scenario family the registry holds (the built-in ones and the plugins'), by
    name, in the order messages list them; a grammar that cannot be loaded, an example of
    no family or of two is a ``PluginError``."""
    return {name: fam.record for name, fam in _families().items()}


def scenario_help() -> str:
    """The form of every registered family's ids, as the unknown-scenario error lists them."""
    return ", ".join(fam.record.help for fam in _families().values())


def _check_families(names: tuple[str, ...]) -> None:
    """Refuse a spec that declares a family nobody registers. The built-in ones are known
    without a registry; a plugin's name is checked against the registry, and accepted while
    the registry is being built (it is checked again when a run parses its scenarios)."""
    unknown = [s for s in names if s not in SCENARIO_FAMILIES]
    if not unknown:
        return
    from harness import plugins

    if plugins.building():
        return
    known = scenario_families()
    for s in unknown:
        if s not in known:
            raise ValueError(f"unknown scenario family {s!r}; known: {', '.join(known)}")


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario id such as ``payload-25g`` (family ``payload``, grams 25)."""

    name: str
    family: str
    params: tuple[tuple[str, float], ...] = ()

    def get(self, key: str) -> float:
        """One numeric parameter of the scenario."""
        return dict(self.params)[key]

    @classmethod
    def parse(cls, text: str) -> Scenario:
        """Parse a scenario id by the registered families' grammars; a malformed one is a
        ``UserError`` listing the grammar, one that two families match a ``PluginError``."""
        families = _families()
        hits = []
        for family in families.values():
            params = family.match(text)
            if params is not None and all(math.isfinite(v) for _, v in params):
                hits.append((family, params))
        if len(hits) > 1:
            raise PluginError(_ambiguous(text, [f for f, _ in hits]))
        if not hits:
            help_text = ", ".join(f.record.help for f in families.values())
            raise UserError(f"unknown scenario {text!r}; expected one of: {help_text}")
        family, params = hits[0]
        return cls(name=text, family=family.record.name, params=params)


NOMINAL = Scenario("nominal", "nominal")
