"""The example plugin's own tests: the conformance kit, a harness run (pytest plugin), and
what the plugin adds beside its robot and controller: the scenario family ``gust``, the
metric ``example-p95`` and the command ``harness example-settle``."""

import numpy as np
import pytest
import torch

from harness.cli import main
from harness.testing import check_controller, check_metric, check_robot, check_scenario_family
from harness_example.arm import REST, PointArm, Proportional
from harness_example.metrics import p95


def test_the_arm_and_controller_conform():
    check_robot(PointArm(), capabilities=("sample_reachable",))  # plays gust-20mn too: the arm declares it
    check_controller(Proportional(), PointArm().spec)
    check_scenario_family("gust", PointArm())
    check_metric("example-p95")


def test_the_proportional_controller_tracks_the_small_circle(harness_run):
    run = harness_run("example-small", controller="example-proportional", robot="example-point-arm")
    run.assert_max_error(3.0)
    run.check_baseline()  # with pytest --harness-baseline DIR


def test_a_gust_pushes_the_mass_f_over_k_off_its_goal():
    arm = PointArm()  # k = 8 N/m, c = 0.8 N s/m, m = 0.1 kg
    zero = torch.zeros(1, 3, dtype=torch.float64)
    for scenario, push_m in (("nominal", 0.0), ("gust-20mn", 0.020 / 8.0)):
        arm.reset(seed=0, scenario=scenario)
        for _ in range(100):  # 10 s: the transient decays as exp(-c t / 2m) = exp(-40)
            tip = arm.step(zero)[0, 0].numpy()
        assert tip - np.asarray(REST) == pytest.approx([push_m, 0.0, 0.0], abs=1e-9)
    arm.close()


def test_the_p95_metric_is_the_95th_percentile_in_mm():
    target = np.zeros((101, 3))
    actual = np.zeros((101, 3))
    actual[:, 1] = np.arange(101) * 1e-3  # errors 0, 1, ..., 100 mm
    assert p95(target, actual) == {"e_p95_mm": pytest.approx(95.0)}


def test_a_run_has_the_metrics_column_and_plays_the_gust(harness_run):
    arm, scenarios = "example-point-arm", ["nominal", "gust-20mn"]
    run = harness_run("example-small", controller="example-proportional", robot=arm, scenarios=scenarios)
    run.assert_ok()
    rows = {row["scenario"]: row for row in run.rows}
    assert list(run.rows[0]).index("e_p95_mm") > list(run.rows[0]).index("e_rmse_mm")  # after the harness's own
    for row in rows.values():
        assert 0.0 < row["e_p95_mm"] <= row["e_max_mm"]
    # the feedback (gain 0.5) takes back a third of the push: (20 mN / 8 N/m) / 1.5 = 1.7 mm stays
    assert rows["gust-20mn"]["e_p95_mm"] > rows["nominal"]["e_p95_mm"] + 1.0


def test_the_settle_command_prints_where_the_arm_comes_to_rest(capsys):
    assert main(["example-settle", "--gust-mn", "40", "--robot-set", "stiffness=16", "--seconds", "5"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("gust-40mn on example-point-arm: the tip ends 2.50 mm off rest along x (F/k = 2.50 mm)")
    assert main(["example-settle", "--robot-set", "stiff=1"]) == 2  # bad input: one line, exit 2
    assert capsys.readouterr().err.splitlines() == [
        "harness: error: robot example-point-arm has no setting 'stiff'; its settings: stiffness, damping, mass "
        "(see 'harness plugins show')"
    ]
