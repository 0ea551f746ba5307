"""Every shipped plugin's settings table, one setting at a time: at its bounds, just past
them, inside them at random, NaN, inf, -inf, a wrong type (string, list, table, bool,
date: what ``--set key=value`` can parse to) and huge values (1e308, 10^30, 10^400).

Building the plugin with that one setting must succeed or be refused with one line (a
``UserError``, not the ``PluginError`` that wraps a factory's crash); never any other
exception. A robot that builds also resets and steps once at batch 2 (one row at its
lower actuation bound, one at its upper) and must observe finite positions.

The values come from a generator with a fixed seed, so a failure repeats. Every value is
checked against the settings table; the robots' builds, which simulate (seconds each
for the AM-I-Support's stress test), are a fixed-seed sample of the accepted values. The
hardware arms are checked up to their settings (building one opens a serial port and a
tracker: tests/test_hardware_*.py drive them against fakes).
"""

from __future__ import annotations

import dataclasses
import datetime
import enum
import importlib
import math
import random
import types
import typing
from typing import Any

import pytest
import torch

from harness import UserError, datasets, modeling, plugins
from harness.errors import PluginError
from harness.runner import make_controller
from harness.settings import Settings

SEED = 34
FIRST_PARTY = "harness_plugins."
BUILDS = {"robot": 4, "robot-slow": 1}  # robots built per plugin (all values of the others are)
SLOW = ("am-i-support", "am-i-support-r1", "i-support-cr", "am-i-support-cr")  # a build runs a stress test of 3-10 s


def _shipped() -> list[tuple[str, str]]:
    plugins.reset_registry()
    try:
        reg = plugins.registry()
        return [
            (kind, name)
            for kind in ("robot", "controller", "model")
            for name, rec in reg.records(kind).items()
            if rec.factory.startswith(FIRST_PARTY)
        ]
    finally:
        plugins.reset_registry()


def _settings_of(record: Any) -> type[Settings]:
    """The settings class a record names (``module:Class``) or holds."""
    target = record.settings
    if isinstance(target, str):
        module, _, attr = target.partition(":")
        target = getattr(importlib.import_module(module), attr)
    assert isinstance(target, type) and issubclass(target, Settings), f"{record.name}: no settings table"
    return target


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    """``X | None`` -> (X, True); anything else -> (tp, False)."""
    args = typing.get_args(tp)
    if (isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union) and type(None) in args:
        return next(a for a in args if a is not type(None)), True
    return tp, False


def _past(bound: float, key: str, base: type) -> list[Any]:
    """Values just outside a bound (``gt``/``lt`` also the bound itself)."""
    outward = -1 if key in ("ge", "gt") else 1
    if base is int:
        out: list[Any] = [int(bound) + outward]
    else:
        out = [math.nextafter(bound, outward * math.inf), bound + outward * max(abs(bound) * 1e-6, 1e-9)]
    return out + ([bound] if key in ("gt", "lt") else [])


def _inside(bounds: dict[str, float], base: type, rng: random.Random) -> list[Any]:
    """Two random values inside the bounds (log-uniform across a wide range)."""
    lo = bounds.get("ge", bounds.get("gt", -1e6))
    hi = bounds.get("le", bounds.get("lt", 1e6))
    out = []
    for _ in range(2):
        if lo > 0 and hi / lo > 100:
            x = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        else:
            x = rng.uniform(lo, hi)
        x = min(max(x, lo), hi)
        out.append(min(max(round(x), math.ceil(lo)), math.floor(hi)) if base is int else x)
    return [x for x in out if not (x == bounds.get("gt") or x == bounds.get("lt"))]


def candidates(field: dataclasses.Field, tp: Any, rng: random.Random) -> list[Any]:
    """What one setting is tried with."""
    base, optional = _unwrap_optional(tp)
    out: list[Any] = [math.nan, math.inf, -math.inf, "abc", [1, 2], {"a": 1}, True, datetime.date(1979, 5, 27)]
    out += [1e308, -1e308, 10**30, -(10**30), 10**400, 0, -1]
    if base in (int, float):
        bounds = field.metadata.get("bounds", {})
        for key, bound in bounds.items():
            out += [bound, *_past(bound, key, base)]
        out += _inside(bounds, base, rng) + ([0.5, 1e-300] if base is float else [])
    elif base is bool:
        out += [False, 1, "true"]
    elif base is str:
        out += ["", "x", "payload-25g", "a\nb", "nul\x00", 3, 2.5]
    elif isinstance(base, type) and issubclass(base, enum.Enum):
        out += [m.value for m in base] + ["bogus", "", 3]
    if optional:
        out += [None, ""]
    return out


@pytest.fixture(scope="module")
def fm_dirs(tmp_path_factory):
    """A fitted fm-lstm and fm-ann of the test arm: what lstm-sim is built from."""
    from harness_plugins.models.nets import FMANN, FMLSTM
    from harness_testplugin import LagArm

    d = tmp_path_factory.mktemp("sim")
    ds = datasets.load(datasets.collect(LagArm(), "dynamic", 600, d / "d.mcap", progress=False))
    FMLSTM(horizon=1, epochs=2).fit(ds, progress=False).save(d / "fm-lstm")
    FMANN(horizon=1, epochs=2).fit(ds, progress=False).save(d / "fm-ann")
    return {"model": str(d / "fm-lstm"), "simple": str(d / "fm-ann")}


def _refused_in_one_line(exc: UserError) -> str | None:
    """What is wrong with a refusal (None: it is one clear line)."""
    text = str(exc)
    if "\n" in text or not text.strip():
        return f"not one line: {text!r}"
    if isinstance(exc, PluginError) and "its factory raised" in text:
        return f"the factory crashed: {text}"
    return None


def _exercise(robot: Any) -> None:
    """Reset at batch 2 and step once, one row at each actuation bound; positions finite."""
    obs = robot.reset(0, "nominal", 2)
    k = robot.spec.n_actuators
    low = torch.as_tensor(robot.spec.actuation_low, dtype=torch.float64).reshape(1, k)
    high = torch.as_tensor(robot.spec.actuation_high, dtype=torch.float64).reshape(1, k)
    nxt = robot.step(torch.cat([low, high]))
    for o in (obs, nxt):
        assert tuple(o.shape) == (2, robot.spec.n_points, 3) and bool(torch.isfinite(o).all()), o


@pytest.mark.parametrize("kind, name", _shipped())
def test_each_setting_builds_or_is_refused_in_one_line(kind, name, request):
    rng = random.Random(f"{SEED}:{kind}:{name}")
    record = plugins.registry().get(kind, name)
    schema = _settings_of(record)
    hints = typing.get_type_hints(schema)
    hardware = "hardware" in record.capabilities
    base = request.getfixturevalue("fm_dirs") if name == "lstm-sim" else {}
    problems: list[str] = []
    accepted: list[dict[str, Any]] = []
    tried = 0
    for field in dataclasses.fields(schema):
        for value in candidates(field, hints[field.name], rng):
            if hardware and field.name == "port" and isinstance(value, str) and value:
                continue  # a port name that might exist on this machine: never opened by a test
            tried += 1
            config = {**base, field.name: value}
            where = f"{kind} {name} {field.name}={value!r:.60}"
            try:
                schema.from_config(config, owner=f"{kind} {name}")
            except UserError as exc:
                if problem := _refused_in_one_line(exc):
                    problems.append(f"{where}: {problem}")
                continue
            except Exception as exc:  # noqa: BLE001 - what the test looks for
                problems.append(f"{where}: settings raised {type(exc).__name__}: {exc}")
                continue
            accepted.append(config)
    if not tried:  # no settings: it builds with none, and refuses any
        problems += _build(kind, name, {})
        with pytest.raises(UserError, match="has no setting 'x'"):
            schema.from_config({"x": 1}, owner=f"{kind} {name}")
    elif kind == "robot":
        if not hardware:
            budget = BUILDS["robot-slow" if name in SLOW else "robot"]
            for config in rng.sample(accepted, min(budget, len(accepted))):
                problems += _build(kind, name, config)
    else:
        for config in accepted:
            problems += _build(kind, name, config)
    assert not problems, "\n".join(problems)


def _build(kind: str, name: str, config: dict[str, Any]) -> list[str]:
    """Build one plugin with ``config`` (a robot also resets and steps); the problems found."""
    where = f"{kind} {name} {', '.join(f'{k}={v!r:.60}' for k, v in config.items())}"
    try:
        if kind == "controller":
            make_controller(name, config, None)
        elif kind == "model":
            modeling.make_model(name, config)
        else:
            robot = plugins.instantiate(plugins.get_robot(name), config)
            try:
                _exercise(robot)
            finally:
                robot.close()
    except UserError as exc:
        problem = _refused_in_one_line(exc)
        return [f"{where}: {problem}"] if problem else []
    except Exception as exc:  # noqa: BLE001 - what the test looks for
        return [f"{where}: {type(exc).__name__}: {exc}"]
    return []
