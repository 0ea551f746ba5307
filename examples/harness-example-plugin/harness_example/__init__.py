"""Hook implementations of the example plugin. Keep this module light: no torch here,
so that ``harness plugins`` stays fast; the classes live in ``harness_example.arm``, the
metric in ``harness_example.metrics`` and the command in ``harness_example.commands``."""

from harness import ControllerRecord, MetricRecord, RobotRecord, ScenarioFamilyRecord, SuiteRecord, hookimpl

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


@hookimpl
def harness_scenario_families():
    """A scenario family (contract 1.9): ``gust-<millinewtons>mn``, a steady sideways push on
    the arm's mass, which the arm declares in its spec and reads in ``_reset``."""
    return [
        ScenarioFamilyRecord(
            "gust",
            description="a steady push of the given millinewtons along +x (example plugin)",
            version="0.2.0",
            pattern=r"gust-(?P<mn>\d+(?:\.\d+)?)mn",
            help="gust-<millinewtons>mn",
            example="gust-20mn",
            contract=">=1.9,<2",
        )
    ]


@hookimpl
def harness_metrics():
    """A metric (contract 1.9): one more column of results.csv, after the harness's own."""
    return [
        MetricRecord(
            "example-p95",
            "harness_example.metrics:p95",
            "95th percentile of the Euclidean error, in mm (example plugin)",
            "0.2.0",
            columns=("e_p95_mm",),
            contract=">=1.9,<2",
        )
    ]
