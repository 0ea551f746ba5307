"""The frozen plugin's own tests: the harness's conformance kit and its pytest plugin.

Frozen at harness plugin contract 1.0: never edit this file to follow a change of the
harness (README.md). The pytest plugin (harness_run, harness_suite_run) is used as it was
first documented; the kit (check_robot, check_controller) as contract 1.0 had it.
"""

import pytest
from harness_frozen.arm import FrozenArm
from harness_frozen.controllers import Feedback, OpenLoop

from harness.testing import check_controller, check_robot


def test_the_arm_conforms():
    check_robot(FrozenArm(noise_mm=0.2))


def test_the_open_and_closed_loop_controllers_conform():
    spec = FrozenArm().spec
    check_controller(OpenLoop(), spec)
    check_controller(Feedback(), spec)


def test_open_loop_tracks_the_suite(harness_run):
    run = harness_run("frozen-small", controller="frozen-open", robot="frozen-arm")
    run.assert_ok()
    run.assert_max_error(3.0)


def test_feedback_tracks_better_than_open_loop(harness_run):
    open_loop = harness_run("frozen-small", controller="frozen-open", robot="frozen-arm").errors_mm()
    feedback = harness_run("frozen-small", controller="frozen-feedback", robot="frozen-arm").errors_mm()
    assert all(feedback[case] < open_loop[case] for case in open_loop)


@pytest.mark.harness_suite("frozen-small", controller="frozen-learned", robot="frozen-arm")
def test_the_learned_controller_tracks(harness_suite_run):
    errors = harness_suite_run.errors_mm()
    assert set(errors) == {"circle-v1", "frozen-line-v1"}
    assert max(errors.values()) < 3.0
