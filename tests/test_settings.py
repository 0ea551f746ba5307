"""Typed plugin settings: coercion, refusal with one line, description."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import pytest

from harness import MAX_SEED
from harness.settings import (
    SettingError,
    Settings,
    derived_seed,
    markdown_table,
    setting,
)
from harness.tables import Table, required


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
        # integers beyond any float: refused, not an OverflowError from converting them
        ({"noise_mm": 10**400}, "noise_mm must be a number >= 0, got 1000000000"),
        ({"substeps": 10**400}, "substeps must be an integer >= 1 and <= 1000, got 1000000000"),
        ({"cap": -(10**400)}, "cap must be a number (or empty) > 0"),
        ({"substeps": 10**5000}, "got an integer of 16610 bits"),  # beyond what Python writes out
        ({"label": "a\nb"}, "label must be a string without control characters, got 'a\\nb'"),
        ({"label": "x\x00"}, "label must be a string without control characters"),
        ({"substeps": "y" * 500}, "got 'yyyyyyy"),
    ],
)
def test_bad_values_are_one_line_errors_naming_the_owner(config, fragment):
    with pytest.raises(SettingError) as info:
        Demo.from_config(config, owner="robot demo")
    msg = str(info.value)
    assert msg.startswith("robot demo ") and fragment in msg and "\n" not in msg
    assert len(msg) < 200  # a long value is cut short in the message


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


def test_bounds_compare_exactly_at_their_edges():
    assert Demo.from_config({"substeps": 1000}).substeps == 1000
    with pytest.raises(SettingError, match="<= 1000"):
        Demo.from_config({"substeps": 1001})
    assert Demo.from_config({"cap": 5e-324}).cap == 5e-324  # the smallest float above 0
    with pytest.raises(SettingError, match="> 0"):
        Demo.from_config({"cap": 0.0})


def test_derived_seeds_keep_their_value_in_range_and_are_hashed_into_it_beyond():
    # in range: the value itself, so artifacts trained from everyday seeds keep their numbers
    assert [derived_seed(v) for v in (0, 5, 1_020_007, MAX_SEED)] == [0, 5, 1_020_007, MAX_SEED]
    assert derived_seed(1_020_007, low=1_000_000) == 1_020_007
    beyond = [MAX_SEED + 1, 2 * MAX_SEED, 1_000_000 + MAX_SEED * 10_000 + 3, 10**40]
    mapped = [derived_seed(v) for v in beyond]
    assert all(0 <= m <= MAX_SEED for m in mapped) and len(set(mapped)) == len(beyond)
    assert mapped == [derived_seed(v) for v in beyond]  # the same on every call (and machine)
    assert all(1_000_000 <= derived_seed(v, low=1_000_000) <= MAX_SEED for v in beyond)
    # below the range's low end (a formula that went under it) is mapped into it too
    assert 1_000_000 <= derived_seed(3, low=1_000_000) <= MAX_SEED
    with pytest.raises(ValueError):
        derived_seed(1, low=MAX_SEED + 1)


@dataclass(frozen=True)
class Shaped(Settings):
    gains: tuple[float, ...] = setting((1.0, 2.0), "a gain per axis", gt=0)
    labels: tuple[str, ...] | None = setting(None, "optional labels")
    extra: dict[str, object] = field(default_factory=dict, metadata={"help": "free-form values"})


@dataclass(frozen=True)
class Needs(Settings):
    port: str = field(metadata={"help": "the serial port"})  # no default: required
    rate: int = setting(10, "Hz", ge=1)


def test_arrays_are_checked_item_by_item_and_kept_as_tuples():
    s = Shaped.from_config({"gains": [3, 0.5], "labels": ["a"], "extra": {"k": [1]}})
    assert s.gains == (3.0, 0.5) and all(isinstance(g, float) for g in s.gains)
    assert s.labels == ("a",) and s.extra == {"k": [1]}
    assert Shaped().extra == {} and Shaped().extra is not Shaped().extra  # no shared default
    for config, fragment in [
        ({"gains": 3}, "gains must be an array of numbers > 0, got 3"),
        ({"gains": [1, 0]}, "gains must be an array of numbers > 0, got [1, 0]"),
        ({"gains": [1, "x"]}, "got [1, 'x']"),
        ({"labels": [1]}, "labels must be an array of strings (or empty)"),
        ({"extra": [1]}, "extra must be a table, got [1]"),
    ]:
        with pytest.raises(SettingError) as err:
            Shaped.from_config(config, owner="robot arm")
        assert str(err.value).startswith("robot arm setting ") and fragment in str(err.value), str(err.value)


def test_a_required_setting_left_out_is_named():
    assert Needs.from_config({"port": "/dev/ttyUSB0"}).rate == 10
    with pytest.raises(SettingError, match="^robot arm missing required setting 'port'$"):
        Needs.from_config({"rate": 5}, owner="robot arm")
    # what a plugin's constructor does (Settings.build): the overrides must bring it
    assert Needs.build(None, {"port": "/dev/ttyUSB0"}).port == "/dev/ttyUSB0"
    with pytest.raises(SettingError, match="missing required setting 'port'"):
        Needs.build(None, {"rate": 5})
    with pytest.raises(SettingError, match="setting labels must be an array of strings .*: item 2 must be a string"):
        Shaped.from_config({"labels": ["a", 1]})
    rows = {r["name"]: r for r in Needs.describe()}
    assert rows["port"]["required"] is True and "required" not in rows["rate"]
    assert "| `port` | str | (required) |" in markdown_table(Needs)
    assert {r["name"]: r["type"] for r in Shaped.describe()} == {
        "gains": "list[float]",
        "labels": "list[str]?",
        "extra": "table",
    }


def test_a_file_table_speaks_of_keys_and_names_the_file():
    @dataclass(frozen=True)
    class Head(Table):
        name: str = required("a name")
        seeds: tuple[int, ...] = setting((0,), "seeds", ge=0, le=MAX_SEED)

    assert Head.read({"name": "x", "seeds": [1, 2]}, "f.toml [head]").seeds == (1, 2)
    for table, message in [
        ({"name": "x", "colour": 1}, "f.toml [head]: unknown key 'colour'; allowed keys: name, seeds"),
        ({"seeds": [1]}, "f.toml [head]: missing required key 'name'"),
        (
            {"name": "x", "seeds": [True]},
            f"f.toml [head]: key 'seeds' must be an array of integers >= 0 and <= {MAX_SEED}, got [True]: "
            f"item 1 must be an integer >= 0 and <= {MAX_SEED}, got True",
        ),
        ([1], "f.toml [head]: must be a table"),
    ]:
        with pytest.raises(SettingError) as err:
            Head.read(table, "f.toml [head]")
        assert str(err.value) == message
