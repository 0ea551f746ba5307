"""What the thesis's two real arms are, apart from their settings: one record per arm.

The one place the first-party arms' names and their boxes' full scale are written: the
robots (``arms``), their settings' defaults (``settings``), the simulated rig (``rig``),
the dry run and ``harness calibrate frame`` read them from here. A robot's spec still
carries ``extra["twin"]`` and ``extra["full_scale_bar"]`` (results.json and old artifacts
hold them); this package's own code reads the typed fields. Imports nothing heavy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class ArmFacts:
    """One real arm of the thesis: its robot, its twin and its pressure box."""

    robot: str
    """The hardware robot's name (``--robot``), e.g. ``i-support-hw``."""
    twin: str
    """The simulated twin whose spec the arm takes, the model ``harness calibrate frame`` fits
    against and what ``harness rig --robot`` simulates, e.g. ``i-support``."""
    title: str
    """The arm's name in prose, e.g. ``I-Support``."""
    full_scale_bar: float
    """The box's pressure at digit 255 (bar): the default of the ``full_scale_bar`` setting
    and of ``harness rig --full-scale-bar``."""


# Box full scale (bar at digit 255): the I-Support's regulators hold 0-1.5 bar (§2.1); the
# AM-I-Support's modules work over 0-4 bar (§2.2).
I_SUPPORT = ArmFacts(robot="i-support-hw", twin="i-support", title="I-Support", full_scale_bar=1.5)
AM_I_SUPPORT = ArmFacts(robot="am-i-support-hw", twin="am-i-support", title="AM-I-Support", full_scale_bar=4.0)
ARMS: tuple[ArmFacts, ...] = (I_SUPPORT, AM_I_SUPPORT)
"""Every first-party arm."""


def for_twin(twin: str) -> ArmFacts | None:
    """The first-party arm whose twin is ``twin``, or None (a third party's twin)."""
    return next((a for a in ARMS if a.twin == twin), None)


def pa_per_unit(spec: Any) -> float | None:
    """Pascals per device unit of a twin's spec (its ``extra["pa_per_unit"]``, which the twins
    write), or None where the spec does not say."""
    value = spec.extra.get("pa_per_unit")
    return None if value is None else float(value)
