import pytest
import torch

from harness.testing import ConformanceError, check_controller, check_robot
from harness_testplugin import InverseController, LagArm, NanController


def test_the_kit_passes_a_conforming_robot_and_controller():
    check_robot(LagArm(noise_mm=0.1))
    check_controller(InverseController(), LagArm().spec)


class _WrongShape(LagArm):
    def _step(self, actuation):
        return super()._step(actuation)[:, 0, :]


class _Random(LagArm):
    def _step(self, actuation):
        return super()._step(actuation) + torch.rand(1)[0] * 1e-3


class _Wanders(LagArm):
    def _step(self, actuation):
        return super()._step(actuation) + 1.0


class _AcceptsNan(LagArm):
    def step(self, actuation):
        a = torch.as_tensor(actuation)
        if tuple(a.shape) != (self.batch_size, 3):
            raise ValueError("wrong shape")
        return self._step(a)  # but lets NaN through


@pytest.mark.parametrize(
    "robot,needle",
    [(_WrongShape(), "shape"), (_Random(), "same seed"), (_Wanders(), "workspace"), (_AcceptsNan(), "with NaN")],
)
def test_the_kit_catches_broken_robots(robot, needle):
    # the base class itself refuses the wrong shape with a ValueError before the kit can
    errors = (ConformanceError, ValueError) if isinstance(robot, _WrongShape) else ConformanceError
    with pytest.raises(errors, match=needle):
        check_robot(robot)


def test_the_kit_catches_a_nan_controller():
    with pytest.raises(ConformanceError, match="NaN"):
        check_controller(NanController(), LagArm().spec)
