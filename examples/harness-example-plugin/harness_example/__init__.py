"""Hook implementations of the example plugin. Keep this module light: no torch here,
so that ``harness plugins`` stays fast; the classes live in ``harness_example.arm``."""

from harness import ControllerRecord, RobotRecord, hookimpl


@hookimpl
def harness_robots():
    """The example robot."""
    return [
        RobotRecord(
            name="example-point-arm",
            factory="harness_example.arm:PointArm",
            description="a damped point mass pulled by three springs (example plugin)",
            version="0.1.0",
        )
    ]


@hookimpl
def harness_controllers():
    """The example controller."""
    return [
        ControllerRecord(
            name="example-proportional",
            factory="harness_example.arm:Proportional",
            description="feedback on the tip error (example plugin)",
            version="0.1.0",
        )
    ]
