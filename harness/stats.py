"""The gate's statistics, on the log scale.

A tracking error is positive and its spread over seeds grows with its size (a training
seed scales a controller's errors rather than shifting them), so the gate works with
the logarithms of the per-seed errors: a mean there is a geometric mean, an interval is
a ratio band that never goes below zero, and a change is a ratio.

Each seed of a run is a training, and a training seed moves every case of the suite
together. So the seed spread is estimated on the *seed means* (the mean log error of a
seed over the compared cases) and pooled over both runs; a case's own spread, pooled the
same way over the cases, judges single cases. With one seed a side neither spread exists
and the gate falls back to a fixed rule (``harness.compare``).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

_FLOOR_MM = 1e-9  # an error of exactly zero (a perfect, deterministic case) as a tiny positive one

DEFAULT_TOLERANCE = 0.10
"""The relative change below which the gate and the report call a ratio no change (like
asv compare's factor 1.1): ``harness compare``, ``harness check``, ``harness report`` and
the pytest plugin's ``--harness-tolerance`` all default to it."""


def logs(values: Sequence[float]) -> list[float]:
    """The natural logarithms of positive errors."""
    return [math.log(max(v, _FLOOR_MM)) for v in values]


def geometric_mean(values: Sequence[float]) -> float:
    """The geometric mean of positive values (nan for none)."""
    return math.exp(statistics.fmean(logs(values))) if values else math.nan


def t_quantile(q: float, df: float) -> float:
    """Student's t quantile (scipy, imported here only)."""
    from scipy import stats

    return float(stats.t.ppf(q, df))


def mean_interval95(values: Sequence[float]) -> tuple[float, float | None]:
    """The arithmetic mean and the half-width of its 95 % confidence interval, Student's t
    with n - 1 degrees of freedom: ``t(0.975, n-1) * s / sqrt(n)``, ``s`` the sample
    standard deviation; None for a single value (a sweep's ``summary.md``)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    s = math.sqrt(sum((x - mean) ** 2 for x in values) / (n - 1))
    return mean, t_quantile(0.975, n - 1) * s / math.sqrt(n)


def log_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float] | None:
    """The ``level`` interval of the geometric mean (Student's t on the logs), or None
    under two values. Both ends are positive."""
    if len(values) < 2:
        return None
    x = logs(values)
    half = t_quantile(0.5 + level / 2, len(x) - 1) * statistics.stdev(x) / math.sqrt(len(x))
    m = statistics.fmean(x)
    return math.exp(m - half), math.exp(m + half)


@dataclass(frozen=True)
class Spread:
    """A pooled standard deviation of log errors and its degrees of freedom."""

    sd: float
    df: int

    @property
    def known(self) -> bool:
        return self.df >= 1


def pooled(groups: Sequence[Sequence[float]]) -> Spread:
    """The pooled within-group standard deviation of the logs of ``groups``' values (each
    group one run's seeds of one quantity): sum of squares over degrees of freedom."""
    ss, df = 0.0, 0
    for g in groups:
        if len(g) >= 2:
            x = logs(g)
            m = statistics.fmean(x)
            ss += sum((v - m) ** 2 for v in x)
            df += len(x) - 1
    return Spread(math.sqrt(ss / df) if df else math.nan, df)


def p_worse(log_ratio: float, se: float, df: int, side: str = "greater") -> float:
    """One-sided p-value of a log ratio against no change (``side`` "greater": worse)."""
    if se == 0:
        return 0.0 if (log_ratio > 0 if side == "greater" else log_ratio < 0) else 1.0
    from scipy import stats

    t = log_ratio / se
    return float(stats.t.sf(t, df) if side == "greater" else stats.t.cdf(t, df))


def detectable(se: float, df: int, alpha: float, threshold: float, power: float = 0.8) -> float:
    """The smallest ratio the test flags with probability ``power``: it must clear the
    tolerance (``threshold``, a ratio) and the significance bound at ``alpha``."""
    if not df:
        return threshold
    bound = max(math.log(threshold), t_quantile(1 - alpha, df) * se)  # what an observed log ratio must clear
    return math.exp(bound + t_quantile(power, df) * se)
