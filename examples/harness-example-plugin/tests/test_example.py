"""The example plugin's own tests: the conformance kit and a harness run (pytest plugin)."""

from harness.testing import check_controller, check_robot
from harness_example.arm import PointArm, Proportional


def test_the_arm_and_controller_conform():
    check_robot(PointArm(), capabilities=("sample_reachable",))
    check_controller(Proportional(), PointArm().spec)


def test_the_proportional_controller_tracks_the_small_circle(harness_run):
    run = harness_run("example-small", controller="example-proportional", robot="example-point-arm")
    run.assert_max_error(3.0)
    run.check_baseline()  # with pytest --harness-baseline DIR
