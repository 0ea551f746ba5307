"""Hook implementations of the example plugin. Keep this module light: no torch here,
so that ``harness plugins`` stays fast; the classes live in ``harness_example.arm``."""

from harness import ControllerRecord, RobotRecord, SuiteRecord, hookimpl

_S = "harness_example.settings"


@hookimpl
def harness_robots():
    """The example robot."""
    return [
        RobotRecord(
            name="example-point-arm",
            factory="harness_example.arm:PointArm",
            description="a damped point mass pulled by three springs (example plugin)",
            version="0.2.0",
            capabilities=("sample_reachable",),
            settings=f"{_S}:PointArmSettings",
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
            version="0.2.0",
            settings=f"{_S}:ProportionalSettings",
        )
    ]


@hookimpl
def harness_suites():
    """A suite shipped inside the package (see package-data in pyproject.toml)."""
    return [SuiteRecord("example-small", "harness_example:suites/example-small.toml", "one small circle", "1")]
