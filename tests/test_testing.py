import pytest
import torch

from harness import UserError
from harness.cli import main
from harness.testing import ConformanceError, check_controller, check_robot, check_trajectory, robot_findings
from harness_testplugin import InverseController, LagArm, NanController, arm_spec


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


class _BreaksAtStep50(LagArm):
    def _reset(self, seed, scenario, batch_size):
        self._t = 0
        return super()._reset(seed, scenario, batch_size)

    def _step(self, actuation):
        self._t += 1
        out = super()._step(actuation)
        return out * float("nan") if self._t > 50 else out


class _PayloadBreaks(LagArm):
    def _step(self, actuation):
        out = super()._step(actuation)
        return out[:, :, :2] if self._sag else out


@pytest.mark.parametrize(
    "robot,needle",
    [
        (_WrongShape(), "shape"),
        (_Random(), "same seed"),
        (_Wanders(), "workspace"),
        (_AcceptsNan(), "with NaN"),
        (_BreaksAtStep50(), "step 50 returned NaN"),
        (_PayloadBreaks(), "declared scenarios: raised ValueError: robot test-arm returned an observation of shape"),
    ],
)
def test_the_kit_catches_broken_robots(robot, needle):
    # the base class itself refuses the wrong shape with a ValueError before the kit can
    errors = (ConformanceError, ValueError) if isinstance(robot, _WrongShape) else ConformanceError
    with pytest.raises(errors, match=needle):
        check_robot(robot)


def test_the_kit_catches_a_nan_controller():
    with pytest.raises(ConformanceError, match="NaN"):
        check_controller(NanController(), LagArm().spec)


def test_every_finding_is_listed_not_only_the_first():
    found = robot_findings(_AcceptsNan(), capabilities=("static_inverse",))
    assert len(found) == 1 and "with NaN" in found[0]
    assert len(robot_findings(_Wanders())) >= 1


def test_a_trajectory_outside_the_workspace_is_a_finding():
    check_trajectory("circle-v1", arm_spec())
    with pytest.raises(ConformanceError, match="leaves the workspace"):
        check_trajectory("circle-v1", arm_spec(), {"size": 0.5})


def test_plugins_check_prints_one_line_per_finding_and_exits_1(capsys):
    assert main(["plugins", "check", "test-arm", "test-inverse", "circle-v1", "--robot", "test-arm"]) == 0
    assert capsys.readouterr().out.splitlines() == ["test-arm: ok", "test-inverse: ok", "circle-v1: ok"]
    assert main(["plugins", "check", "test-nan", "test-boom", "--robot", "test-arm"]) == 1
    assert capsys.readouterr().out.splitlines() == [
        "controller test-nan: act returned NaN or inf at step 5",
        "controller test-boom: seeded: raised RuntimeError: boom",
    ]
    assert main(["plugins", "check", "ik", "--robot", "test-arm"]) == 1
    assert "not trained for test-arm: pass --train" in capsys.readouterr().out


def test_without_a_robot_a_check_plays_on_the_robot_tagged_default(capsys, monkeypatch):
    from harness import plugins
    from harness.testing import default_robot

    assert default_robot() == "i-support"  # the first-party record carries the tag
    assert main(["plugins", "check", "circle-v1"]) == 0
    assert capsys.readouterr().out.splitlines() == ["circle-v1: ok"]
    robots = plugins.registry().records("robot")
    untagged = {n: r for n, r in robots.items() if "default" not in r.capabilities}
    monkeypatch.setitem(plugins.registry()._records, "robot", untagged)
    with pytest.raises(UserError, match="no installed robot is tagged 'default': name the robot to check on"):
        default_robot()
    assert main(["plugins", "check", "circle-v1"]) == 2
    assert "--robot" in capsys.readouterr().err
