"""harness-frozen-plugin: a robot, three controllers, a model, a trajectory and a suite.

Frozen at harness plugin contract 1.0: never edit this file to follow a change of the
harness (README.md). Light on purpose: no torch here, so that listing plugins stays fast.
"""

from pathlib import Path

from harness import ControllerRecord, ModelRecord, RobotRecord, SuiteRecord, TrajectoryRecord, hookimpl


def _suite_file():
    return Path(__file__).parent / "suites" / "frozen-small.toml"


@hookimpl
def harness_robots():
    return [
        RobotRecord(
            "frozen-arm", "harness_frozen.arm:FrozenArm", "linear lag arm (frozen plugin)", "1", ("static_inverse",)
        )
    ]


@hookimpl
def harness_controllers():
    return [
        ControllerRecord("frozen-open", "harness_frozen.controllers:OpenLoop", "plans in reset (frozen plugin)", "1"),
        ControllerRecord(
            "frozen-feedback", "harness_frozen.controllers:Feedback", "integral feedback (frozen plugin)", "1"
        ),
        ControllerRecord(
            "frozen-learned", "harness_frozen.controllers:LearnedInverse", "learns its gain (frozen plugin)", "1"
        ),
    ]


@hookimpl
def harness_models():
    return [ModelRecord("frozen-linear-ik", "harness_frozen.model:LinearIK", "linear IK (frozen plugin)", "1")]


@hookimpl
def harness_trajectories():
    return [TrajectoryRecord("frozen-line-v1", "harness_frozen.trajectories:line", "back and forth (frozen)", "1")]


@hookimpl
def harness_suites():
    return [SuiteRecord("frozen-small", _suite_file, "a circle and a line (frozen plugin)", "1")]
