"""The core's own plugin: the benchmark trajectories, the scenario families, the
tracking-error metric and the sweep executors, registered like any third party's."""

from __future__ import annotations

from harness.hookspecs import ExecutorRecord, MetricRecord, ScenarioFamilyRecord, TrajectoryRecord, hookimpl
from harness.spec import builtin_scenario_families

_T = "harness.trajectories"


@hookimpl
def harness_trajectories() -> list[TrajectoryRecord]:
    """The built-in trajectory generators."""
    return [
        TrajectoryRecord("circle-v1", f"{_T}:circle", "circle at constant speed, in a plane below rest", "1"),
        TrajectoryRecord("infinity-v1", f"{_T}:infinity", "figure-eight (Gerono lemniscate) at constant speed", "1"),
        TrajectoryRecord("star-v1", f"{_T}:star", "five-pointed star outline at constant speed", "1"),
        TrajectoryRecord(
            "random-spline-v1", f"{_T}:random_spline", "rest + 5 random task-space points, cubic spline (Alg. 3)", "1"
        ),
        TrajectoryRecord("csv-v1", f"{_T}:from_csv", "N x 3 points in metres from a CSV file (param: path)", "1"),
    ]


@hookimpl
def harness_scenario_families() -> list[ScenarioFamilyRecord]:
    """The built-in scenario families (``harness.SCENARIO_FAMILIES``)."""
    return builtin_scenario_families()


# The built-in metric's columns (``harness.metrics.METRIC_COLUMNS``), here so that listing
# the plugins imports no numpy.
TRACKING_COLUMNS = (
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


@hookimpl
def harness_metrics() -> list[MetricRecord]:
    """The built-in metric: the tracking errors of every results.csv."""
    return [
        MetricRecord(
            "tracking-error",
            "harness.metrics:summarize",
            "per-axis and Euclidean error, mean and std (Eqs. 6.14, 6.15), max and RMSE, in mm",
            "1",
            columns=TRACKING_COLUMNS,
        )
    ]


_X = "harness.sweep.executors"  # a path, imported only when a sweep runs


@hookimpl
def harness_sweep_executors() -> list[ExecutorRecord]:
    """The built-in sweep executors (``harness sweep --executor NAME``)."""
    return [
        ExecutorRecord("local", f"{_X}:LocalExecutor", "worker processes on this machine (--workers)", "1"),
        ExecutorRecord(
            "ray",
            f"{_X}:RayExecutor",
            "Ray tasks: a local cluster of --workers CPUs, or the one at --address (needs harness[ray])",
            "1",
            ("address",),
        ),
    ]
