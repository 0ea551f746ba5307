"""Typed plugin settings: coercion, refusal with one line, description."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import pytest

from harness.settings import SettingError, Settings, markdown_table, setting


class Mode(StrEnum):
    FAST = "fast"
    EXACT = "exact"


@dataclass(frozen=True)
class Demo(Settings):
    noise_mm: float = setting(0.15, "tracker noise (mm)", ge=0)
    substeps: int = setting(5, "substeps per period", ge=1, le=1000)
    mode: Mode = setting(Mode.FAST, "integrator")
    verbose: bool = setting(False, "talk")
    label: str = setting("", "a name")
    cap: float | None = setting(None, "optional cap", gt=0)


def test_defaults_and_coercion():
    d = Demo.from_config({"noise_mm": 1, "mode": "exact", "cap": 2})
    assert d.noise_mm == 1.0 and isinstance(d.noise_mm, float)
    assert d.mode is Mode.EXACT and d.cap == 2.0
    assert Demo().substeps == 5 and Demo().cap is None
    assert d.to_dict()["mode"] == "exact"
    # empty, as `--set cap=` gives it, is an optional setting's None; a required one refuses it
    assert Demo.from_config({"cap": ""}).cap is None and Demo.from_config({"label": ""}).label == ""
    with pytest.raises(SettingError, match="noise_mm must be a number"):
        Demo.from_config({"noise_mm": ""})


@pytest.mark.parametrize(
    "config, fragment",
    [
        ({"noise_mm": "abc"}, "noise_mm must be a number >= 0, got 'abc'"),
        ({"noise_mm": float("nan")}, "noise_mm must be a number"),
        ({"noise_mm": float("inf")}, "noise_mm must be a number"),
        ({"noise_mm": -1}, ">= 0"),
        ({"noise_mm": {"a": 1}}, "noise_mm must be a number"),
        ({"noise_mm": True}, "noise_mm must be a number"),
        ({"substeps": 100.5}, "substeps must be an integer >= 1 and <= 1000"),
        ({"substeps": 2.0}, "substeps must be an integer"),
        ({"substeps": 0}, ">= 1"),
        ({"substeps": 10**9}, "<= 1000"),
        ({"mode": "slow"}, "mode must be one of fast, exact, got 'slow'"),
        ({"verbose": "false"}, "verbose must be true or false"),
        ({"label": 3}, "label must be a string"),
        ({"cap": 0}, "cap must be a number (or empty) > 0"),
        ({"nois_mm": 1}, "has no setting 'nois_mm'; its settings: noise_mm, substeps"),
    ],
)
def test_bad_values_are_one_line_errors_naming_the_owner(config, fragment):
    with pytest.raises(SettingError) as info:
        Demo.from_config(config, owner="robot demo")
    msg = str(info.value)
    assert msg.startswith("robot demo ") and fragment in msg and "\n" not in msg


def test_build_applies_overrides_to_given_settings():
    base = Demo(substeps=7)
    assert Demo.build(base, {"noise_mm": 0}) == Demo(substeps=7, noise_mm=0.0)
    assert Demo.build(None, {}) == Demo()
    assert Demo.build(base) is base
    with pytest.raises(SettingError):
        Demo.build(base, {"substeps": -1})


def test_describe_lists_type_default_help_and_allowed_values():
    rows = {r["name"]: r for r in Demo.describe()}
    assert rows["mode"] == {
        "name": "mode",
        "type": "choice",
        "default": "fast",
        "help": "integrator",
        "choices": ["fast", "exact"],
    }
    assert rows["substeps"]["range"] == ">= 1 and <= 1000" and rows["cap"]["type"] == "float?"
    table = markdown_table(Demo)
    assert "| `substeps` | int | `5` | >= 1 and <= 1000 | substeps per period |" in table
