"""Robot specifications, scenarios and units.

Everything in the core is SI (metres, seconds); millimetres appear only in reports.
This module imports no heavy dependency, so listing plugins stays cheap.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from harness.errors import UserError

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
        scenarios: the scenario families the robot supports (see ``SCENARIO_FAMILIES``).
        hardware: True for a real arm; training on it needs an explicit opt-in.
        training_defaults: settings a controller should use on this robot unless the user
            sets them, by controller name (``{"trpo": {"steps": 3000000}}``): what depends
            on the arm is declared by the arm, never guessed from its other fields. The
            ``delta`` of ``"trpo"`` is also the step of the robot's dynamic babbling
            (:func:`harness.datasets.default_delta`).
        extra: free-form facts for tools and plugins (units, pressures per unit, ...).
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
        for s in self.scenarios:
            if s not in SCENARIO_FAMILIES:
                raise ValueError(f"unknown scenario family {s!r}; known: {', '.join(SCENARIO_FAMILIES)}")

    @property
    def n_points(self) -> int:
        """How many 3D points an observation holds."""
        return len(self.tracked_points)

    @property
    def dt(self) -> float:
        """Seconds between two control steps."""
        return 1.0 / self.control_rate_hz

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples become lists)."""
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RobotSpec:
        """Inverse of ``to_dict``; a dict that is no robot spec (read from a damaged or
        foreign file) is a ``UserError``."""
        if not isinstance(d, dict):
            raise UserError(f"a robot spec must be a table, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise UserError(f"a robot spec has no field {', '.join(map(repr, unknown))}")
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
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

SCENARIO_HELP = (
    "nominal, payload-<grams>g, payload-<grams>g-at-<seconds>s, chamber-loss-<chamber>-<percent>, "
    "chamber-leak-<chamber>-<percent>, stiffness-<percent>, sensor-noise-<mm>, frame-shift-<mm>"
)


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
        """Parse a scenario id; a malformed one is a ``UserError`` listing the grammar."""
        for family, (pattern, names) in SCENARIO_FAMILIES.items():
            m = re.fullmatch(pattern, text)
            if m:
                params = tuple((n, float(m.group(n))) for n in names)
                if any(not math.isfinite(v) for _, v in params):
                    break
                return cls(name=text, family=family, params=params)
        raise UserError(f"unknown scenario {text!r}; expected one of: {SCENARIO_HELP}")


NOMINAL = Scenario("nominal", "nominal")
