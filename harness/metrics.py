"""Tracking-error metrics, thesis Eqs. 6.14 and 6.15, plus max and RMSE.

Inputs are ``(N, 3)`` arrays in metres; outputs are in millimetres. Standard deviations
are population ones (1/N), as the equations write them.

Every column of ``results.csv`` comes from a registered metric (``harness_metrics``): these
built-in ones (the core's own plugin registers ``summarize`` as ``tracking-error``), then
the plugins' columns. ``measure`` computes them all for one case.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from harness.builtin import TRACKING_COLUMNS
from harness.errors import PluginError
from harness.hookspecs import MetricRecord
from harness.spec import MM_PER_M

METRIC_COLUMNS = TRACKING_COLUMNS  # the columns the built-in metric declares (harness.builtin)


def _check(target: np.ndarray, actual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(target, dtype=np.float64)
    a = np.asarray(actual, dtype=np.float64)
    if t.shape != a.shape or t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
        raise ValueError(f"target and actual must both be (N, 3) with N > 0; got {t.shape} and {a.shape}")
    return t, a


def axis_errors(target: np.ndarray, actual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6.14 per axis: mean and population std of ``|x_tar - x_ee|``, in mm, shape (3,)."""
    t, a = _check(target, actual)
    abs_err = np.abs(t - a) * MM_PER_M
    return abs_err.mean(axis=0), abs_err.std(axis=0)


def euclidean_errors(target: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """``||x_tar - x_ee||_2`` per step, in mm, shape (N,)."""
    t, a = _check(target, actual)
    return np.linalg.norm(t - a, axis=1) * MM_PER_M


def euclidean(target: np.ndarray, actual: np.ndarray) -> tuple[float, float]:
    """Eq. 6.15: mean and population std of the Euclidean error, in mm."""
    e = euclidean_errors(target, actual)
    return float(e.mean()), float(e.std())


def max_error(target: np.ndarray, actual: np.ndarray) -> float:
    """Largest Euclidean error, in mm."""
    return float(euclidean_errors(target, actual).max())


def rmse(target: np.ndarray, actual: np.ndarray) -> float:
    """Root mean square of the Euclidean error, in mm."""
    e = euclidean_errors(target, actual)
    return float(np.sqrt(np.mean(e**2)))


def summarize(target: np.ndarray, actual: np.ndarray) -> dict[str, float]:
    """All metric columns of ``results.csv`` for one case."""
    mean, std = axis_errors(target, actual)
    e_mean, e_std = euclidean(target, actual)
    return {
        "ex_mean_mm": float(mean[0]),
        "ex_std_mm": float(std[0]),
        "ey_mean_mm": float(mean[1]),
        "ey_std_mm": float(std[1]),
        "ez_mean_mm": float(mean[2]),
        "ez_std_mm": float(std[2]),
        "e_mean_mm": e_mean,
        "e_std_mm": e_std,
        "e_max_mm": max_error(target, actual),
        "e_rmse_mm": rmse(target, actual),
    }


# --------------------------------------------------------------------------- registered metrics

# Names a metric's column may not take: the other columns of results.csv and results.json,
# and a sweep's.
_RESERVED = ("suite", "trajectory", "scenario", "seed", "controller", "robot", "steps", "status", "error")
_RESERVED += ("log", "timing", "cell", "variant")

_LOADED: tuple[Any, list[tuple[MetricRecord, Callable[..., Any]]]] | None = None


class MetricError(Exception):
    """A metric failed for one case (it raised, or returned a column missing, unknown or not
    finite); ``measured`` holds the columns the other metrics gave."""

    def __init__(self, message: str, measured: dict[str, float]) -> None:
        super().__init__(message)
        self.measured = measured


def _where(record: MetricRecord) -> str:
    return f"metric {record.name!r} (plugin {record.plugin or '?'})"


def records() -> list[MetricRecord]:
    """Every registered metric in column order: the harness's own first, then by name; two
    that write one column, or a column of results.csv's own, are a ``PluginError``."""
    from harness import plugins

    found = sorted(
        plugins.registry().records("metric").values(),
        key=lambda r: (r.distribution != plugins.SELF_DIST, r.name),
    )
    owner: dict[str, MetricRecord] = {}
    for rec in found:
        for col in rec.columns:  # type: ignore[attr-defined]
            if col in _RESERVED:
                raise PluginError(f"{_where(rec)}: column {col!r} is one of results.csv's own; rename it")
            if col in owner:
                both = (owner[col], rec)
                skip = " or ".join(
                    f"HARNESS_DISABLED_PLUGINS={r.plugin}" for r in both if r.distribution != plugins.SELF_DIST
                )
                raise PluginError(
                    f"column {col!r} is written by {_where(owner[col])} and by {_where(rec)}; uninstall one, "
                    f"or skip one with {skip}"
                )
            owner[col] = rec
    return found  # type: ignore[return-value]


def columns() -> tuple[str, ...]:
    """Every metric column of ``results.csv``, in order (``METRIC_COLUMNS`` and the plugins')."""
    return tuple(c for rec in records() for c in rec.columns)


def load() -> list[tuple[MetricRecord, Callable[..., Any]]]:
    """Every registered metric with its function (imported once per registry); one that cannot
    be imported is a ``PluginError``, so a run stops before its first case."""
    global _LOADED
    from harness import plugins

    reg = plugins.registry()
    if _LOADED is None or _LOADED[0] is not reg:
        loaded = []
        for rec in records():
            fn = plugins._load(rec, "factory", rec.factory)
            if not callable(fn):
                raise PluginError(f"{_where(rec)}: its factory {rec.factory!r} is not a function")
            loaded.append((rec, fn))
        _LOADED = (reg, loaded)
    return _LOADED[1]


def _values(record: MetricRecord, got: Any) -> tuple[dict[str, float], str | None]:
    """The declared columns of what a metric returned, and what is wrong with it (or None)."""
    if not isinstance(got, dict):
        return {}, f"{_where(record)} returned {type(got).__name__}, not {{column: number}}"
    out: dict[str, float] = {}
    unknown = [k for k in got if k not in record.columns]
    if unknown:
        return {}, f"{_where(record)} returned column {', '.join(map(repr, unknown))}, which it does not declare"
    for col in record.columns:
        v = got.get(col)
        number = isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)
        if not number or not math.isfinite(float(v)):  # type: ignore[arg-type]
            if v is None:
                why = "no value"
            elif number:
                why = f"{float(v)!r}, not a finite number"  # type: ignore[arg-type]
            else:
                why = f"a {type(v).__name__}, not a number"
            return out, f"{_where(record)} gave column {col!r} {why}"
        out[col] = float(v)  # type: ignore[arg-type]
    return out, None


def measure(target: np.ndarray, actual: np.ndarray) -> dict[str, float]:
    """Every registered metric's columns for one case (scored targets and tips, ``(N, 3)``
    in metres), in column order. A metric that raises or returns a column missing or not
    finite is a ``MetricError`` naming it, holding what the others measured (none of the
    failed metric's own columns)."""
    from harness import plugins

    t, a = _check(target, actual)
    out: dict[str, float] = {}
    problems = []
    for rec, fn in load():
        try:
            got = fn(t.copy(), a.copy())
        except Exception as exc:
            problems.append(f"{_where(rec)} raised {plugins.one_line(exc)}")
            continue
        values, problem = _values(rec, got)
        if problem is not None:  # all of a metric's columns or none: a failed one leaves its own empty
            problems.append(problem)
            continue
        out.update(values)
    if problems:
        raise MetricError("; ".join(problems), out)
    return out
