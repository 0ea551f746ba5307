"""Tracking-error metrics, thesis Eqs. 6.14 and 6.15, plus max and RMSE.

Inputs are ``(N, 3)`` arrays in metres; outputs are in millimetres. Standard deviations
are population ones (1/N), as the equations write them.
"""

from __future__ import annotations

import numpy as np

from harness.spec import MM_PER_M

METRIC_COLUMNS = (
    "ex_mean_mm",
    "ex_std_mm",
    "ey_mean_mm",
    "ey_std_mm",
    "ez_mean_mm",
    "ez_std_mm",
    "e_mean_mm",
    "e_std_mm",
    "e_max_mm",
    "e_rmse_mm",
)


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
