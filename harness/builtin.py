"""The core's own plugin: the benchmark trajectories, registered like any third party's."""

from __future__ import annotations

from harness.hookspecs import TrajectoryRecord, hookimpl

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
