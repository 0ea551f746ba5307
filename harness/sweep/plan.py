"""The plan of a sweep: each training once (by the cache key a run uses) and each cell,
as the units a worker runs (``Unit``), and the typed outcome a unit comes to (``UnitOutcome``), which goes
from the worker through the executor to the driver (and, as one line, into the journal)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.sweep.grid import Cell, SweepSpec, _config_text

CELLS = "cells"
LOGS = "logs"

ENV_PASSED = ("HARNESS_PLUGINS", "HARNESS_DISABLED_PLUGINS", "HARNESS_DISABLE_PLUGIN_AUTOLOAD", "PYTHONPATH")


@dataclass(frozen=True)
class Unit:
    """One piece of work for a worker: a training (``id`` = its cache key) or a cell."""

    kind: str  # "train" or "cell"
    id: str
    label: str
    request: Any  # harness.runner.RunRequest
    sweep_dir: str
    deps: tuple[str, ...] = ()
    plots: bool = False
    env: tuple[tuple[str, str], ...] = ()

    @property
    def run_dir(self) -> Path:
        """A cell's run directory (finished cells only)."""
        return Path(self.sweep_dir) / CELLS / self.id


class Status(StrEnum):
    """Whether a unit did its work (the ``status`` of its journal line)."""

    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class UnitOutcome:
    """What one training or cell came to: what ``run_unit`` returns in a worker, what an
    executor yields with its unit, and what the driver prints and journals (``to_record``).

    A finished training carries its ``artifact``; a finished cell its ``cases``,
    ``failed_cases`` and ``e_mean_mm``, or a ``note`` when another process had finished it
    already; a failed unit its ``error``."""

    status: Status
    ran: bool = True
    """False when the unit never started because its training had failed (it runs once that
    training is there, without ``--retry-failed``)."""
    seconds: float | None = None
    """Wall time of the work in its worker; None when it did not run or its worker died."""
    cpu_s: float | None = None
    """CPU time of the worker's process on it (with ``seconds``)."""
    error: str | None = None
    """Why it failed, in one line (a traceback goes to the unit's log)."""
    artifact: str | None = None
    """A finished training's artifact folder (None when nothing needed training)."""
    cases: int | None = None
    """A finished cell's cases, ..."""
    failed_cases: int | None = None
    """... how many of them failed (NaN, a robot that refused), ..."""
    e_mean_mm: float | None = None
    """... and the mean of the Euclidean error of those that did not, in mm (None if none)."""
    note: str | None = None
    """Said of a cell instead of its numbers (``"already finished"``)."""

    @property
    def done(self) -> bool:
        """Whether the unit did its work."""
        return self.status is Status.DONE

    def to_record(self, kind: str) -> dict[str, Any]:
        """The fields of the unit's line in ``journal.jsonl`` after ``unit``, ``kind`` and
        ``utc`` (``kind``: the unit's, ``"train"`` or ``"cell"``), in the order and with the
        keys the journal has always had, so that an older sweep directory reads the same."""
        rec: dict[str, Any] = {"status": self.status.value, "ran": self.ran}
        if self.seconds is not None:
            rec["seconds"] = self.seconds
            rec["cpu_s"] = self.cpu_s
        if not self.done:
            rec["error"] = self.error
        elif kind == "train":
            rec["artifact"] = self.artifact
        elif self.note is not None:
            rec["note"] = self.note
        else:
            rec.update(cases=self.cases, failed_cases=self.failed_cases, e_mean_mm=self.e_mean_mm)
        return rec

    @classmethod
    def from_record(cls, rec: Mapping[str, Any]) -> UnitOutcome:
        """The outcome a journal line records (or a dict of those fields, what an executor
        written before there was a typed outcome yields); a field of another type reads as
        absent, and any status but ``"done"`` as failed."""

        def number(key: str) -> Any:
            v = rec.get(key)
            return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None

        def text(key: str) -> str | None:
            v = rec.get(key)
            return v if isinstance(v, str) else None

        ran = rec.get("ran", True)
        return cls(
            status=Status.DONE if rec.get("status") == Status.DONE.value else Status.FAILED,
            ran=ran if isinstance(ran, bool) else True,
            seconds=number("seconds"),
            cpu_s=number("cpu_s"),
            error=text("error"),
            artifact=text("artifact"),
            cases=number("cases"),
            failed_cases=number("failed_cases"),
            e_mean_mm=number("e_mean_mm"),
            note=text("note"),
        )


def as_outcome(result: UnitOutcome | Mapping[str, Any]) -> UnitOutcome:
    """``result`` as a ``UnitOutcome`` (a dict of journal fields is read with ``from_record``)."""
    return result if isinstance(result, UnitOutcome) else UnitOutcome.from_record(result)


@dataclass
class Plan:
    """What a sweep runs: each training once (by cache key), then the cells."""

    spec: SweepSpec
    dir: Path
    cells: list[Cell]
    cell_units: dict[str, Unit]  # cell id -> unit (deps: the training it needs, if any)
    trainings: dict[str, Unit]  # cache key -> unit
    training_of: dict[str, str | None]  # cell id -> cache key

    def cached(self) -> set[str]:
        """Training keys whose artifact is in the cache now."""
        from harness.artifacts import Cache

        cache = Cache()
        return {k for k in self.trainings if cache.get(k) is not None}


def _worker_env() -> tuple[tuple[str, str], ...]:
    """What a worker on another node needs to see the same plugins and the same cache."""
    from harness.artifacts import cache_root

    env = {k: os.environ[k] for k in ENV_PASSED if k in os.environ}
    env["HARNESS_CACHE_DIR"] = str(cache_root().expanduser().resolve())
    return tuple(sorted(env.items()))


def make_plan(spec: SweepSpec, sweep_dir: Path, *, train: bool = True, plots: bool = False) -> Plan:
    """Check every variant (plugins, settings, scenarios) and list the trainings and cells.

    Bad input (an unknown plugin or setting, a scenario a robot does not support) is a
    ``UserError`` here, before anything runs."""
    from harness import runner
    from harness.runner import RunRequest
    from harness.spec import Scenario

    sweep_dir = sweep_dir.resolve()
    env = _worker_env()
    specs: dict[str, Any] = {}
    cells = spec.cells()
    cell_units: dict[str, Unit] = {}
    trainings: dict[str, Unit] = {}
    training_of: dict[str, str | None] = {}
    keys: dict[tuple[str, int], str | None] = {}
    for cell in cells:
        v = cell.variant
        robot_key = v.robot + _config_text(v.robot_config)
        if robot_key not in specs:
            robot, _ = runner.make_robot(v.robot, dict(v.robot_config))
            try:
                specs[robot_key] = robot.spec
            finally:
                robot.close()
        rspec = specs[robot_key]
        if not rspec.supports(Scenario.parse(cell.scenario)):
            raise UserError(
                f"robot {v.robot} does not support scenario {cell.scenario}; it supports: {', '.join(rspec.scenarios)}"
            )
        request = RunRequest(
            suite=spec.suite,
            controller=v.controller,
            robot=v.robot,
            controller_config=dict(v.controller_config),
            robot_config=dict(v.robot_config),
            seeds=(cell.seed,),
            scenarios=(cell.scenario,),
            train=train,
        )
        if (v.label, cell.seed) not in keys:  # the scenario is not part of a training's key
            keys[(v.label, cell.seed)] = runner.training_key(request)
        key = keys[(v.label, cell.seed)]
        training_of[cell.id] = key
        if key is not None and key not in trainings:
            trainings[key] = Unit("train", key, f"train {v.label} seed {cell.seed}", request, str(sweep_dir), env=env)
        cell_units[cell.id] = Unit(
            "cell", cell.id, cell.id, request, str(sweep_dir), (key,) if key else (), plots=plots, env=env
        )
    if len(cell_units) != len(cells):
        raise UserError("two cells of the sweep map to the same directory name; rename a setting value")
    return Plan(spec, sweep_dir, cells, cell_units, trainings, training_of)
