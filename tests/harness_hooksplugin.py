"""Contract 1.9's three hooks as a third party writes them, for tests/test_extension_hooks.py.

Two scenario families (``wind-<mm>mm`` by a pattern, ``drift-<axis>-<mm>`` by a parse
function), a robot that plays them (``test-wind-arm``: ``test-arm`` whose goal every step
is pushed by the scenario's millimetres), a metric (``test-bias``: the signed mean tip
error per axis) and a sweep executor (``test-inline``: every unit in the driver's own
process, one after the other). Registered with
``HARNESS_PLUGINS=harness_testplugin,harness_hooksplugin``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar

import numpy as np
import torch

from harness import ExecutorRecord, MetricRecord, RobotRecord, ScenarioFamilyRecord, hookimpl
from harness_testplugin import LagArm, arm_spec

AXES = "xyz"
WIND_ARM_FAMILIES = ("nominal", "wind", "drift")


def parse_drift(text: str) -> dict[str, float] | None:
    """``drift-<axis>-<mm>`` (axis x, y or z): ``{"axis": 0, 1 or 2, "mm": mm}``; None for
    an id of another family."""
    parts = text.split("-")
    if len(parts) != 3 or parts[0] != "drift" or parts[1] not in AXES:
        return None
    try:
        mm = float(parts[2])
    except ValueError:
        return None
    return {"axis": float(AXES.index(parts[1])), "mm": mm}


class WindArm(LagArm):
    """``test-arm`` that also plays ``wind`` (its goal pushed ``mm`` along +x) and ``drift``
    (pushed ``mm`` along one axis); ``played`` lists the scenario ids it was reset with."""

    played: ClassVar[list[str]] = []

    def __init__(self, settings=None, **overrides) -> None:
        super().__init__(settings, **overrides)
        self.spec = replace(arm_spec(), name="test-wind-arm", scenarios=WIND_ARM_FAMILIES)

    def _reset(self, seed, scenario, batch_size):
        WindArm.played.append(scenario.name)
        self._push = torch.zeros(3, dtype=torch.float64)
        if scenario.family == "wind":
            self._push[0] = scenario.get("mm") * 1e-3
        elif scenario.family == "drift":
            self._push[int(scenario.get("axis"))] = scenario.get("mm") * 1e-3
        return super()._reset(seed, scenario, batch_size)

    def _step(self, actuation):
        goal = self._rest + (actuation.to(torch.float64) / 100.0) @ self._g.T + self._push
        self._tip = self._tip + self.alpha * (goal - self._tip)
        return self._obs()


BIAS_COLUMNS = ("ex_bias_mm", "ey_bias_mm", "ez_bias_mm")
BIAS_CALLS: list[tuple[tuple[int, ...], tuple[int, ...]]] = []  # the shapes each call got


def bias(target: np.ndarray, actual: np.ndarray) -> dict[str, float]:
    """The signed mean of ``actual - target`` per axis, in mm."""
    BIAS_CALLS.append((target.shape, actual.shape))
    mean = (actual - target).mean(axis=0) * 1000.0
    return dict(zip(BIAS_COLUMNS, map(float, mean), strict=True))


class InlineExecutor:
    """Every unit in this process, one at a time, in the order given (a plan lists a
    training before the cells that need it)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def describe(self) -> str:
        return "the test's inline executor"

    def start(self, env: dict[str, str]) -> None:
        self.env = dict(env)

    def stop(self) -> None:
        pass

    def run(self, units, echo):
        from harness.sweep import run_unit

        outcomes = {}
        for unit in units:
            outcomes[unit.id] = run_unit(unit, *(outcomes[d] for d in unit.deps))
            yield unit, outcomes[unit.id]


@hookimpl
def harness_scenario_families():
    return [
        ScenarioFamilyRecord(
            "wind",
            None,
            "a steady push along +x",
            "1",
            pattern=r"wind-(?P<mm>\d+(?:\.\d+)?)mm",
            help="wind-<mm>mm",
            example="wind-3mm",
            contract=">=1.9,<2",
        ),
        ScenarioFamilyRecord(
            "drift",
            "harness_hooksplugin:parse_drift",
            "a steady push along one axis",
            "1",
            help="drift-<axis>-<mm>",
            example="drift-z-1",
            contract=">=1.9,<2",
        ),
    ]


@hookimpl
def harness_robots():
    return [
        RobotRecord(
            "test-wind-arm",
            "harness_hooksplugin:WindArm",
            "test-arm under wind and drift",
            "1",
            ("static_inverse",),
            settings="harness_testplugin:LagArmSettings",
        )
    ]


@hookimpl
def harness_metrics():
    return [MetricRecord("test-bias", bias, "signed mean error per axis (mm)", "1", columns=BIAS_COLUMNS)]


@hookimpl
def harness_sweep_executors():
    return [ExecutorRecord("test-inline", "harness_hooksplugin:InlineExecutor", "units in the driver's process", "1")]
