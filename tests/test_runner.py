import csv

import numpy as np
import pytest

from harness import metrics, suite
from harness.recording import read_messages, read_metadata
from harness.results import COLUMNS, load_results
from harness.runner import RunRequest, run


def _run(tmp_path, controller="test-inverse", **kw):
    req = RunRequest(suite=suite.load("standard"), controller=controller, robot="test-arm", **kw)
    return run(req, tmp_path / "run", progress=False)


def test_standard_suite_writes_the_run_directory_contract(tmp_path):
    run_dir, results = _run(tmp_path)
    assert [r.status for r in results] == ["ok"] * 3
    for name in ("results.csv", "results.json", "summary.md", "config.toml", "env.json"):
        assert (run_dir / name).is_file(), name
    with open(run_dir / "results.csv") as f:
        header = next(csv.reader(f))
    assert tuple(header) == COLUMNS
    rows = load_results(run_dir)
    assert [r["trajectory"] for r in rows] == ["circle-v1", "infinity-v1", "star-v1"]
    assert all(r["steps"] == 200 for r in rows)
    assert len(list((run_dir / "cases").glob("*.mcap"))) == 3


def test_results_are_recomputed_from_the_mcap_step_messages(tmp_path):
    run_dir, _ = _run(tmp_path)
    for row in load_results(run_dir):
        log = next((run_dir / "cases").glob(f"*-{row['trajectory']}-*.mcap"))
        steps = [m for topic, _, m in read_messages(log, ["/step"])]
        assert len(steps) == row["steps"]
        target = np.array([m["target"] for m in steps])
        tip = np.array([m["tip"] for m in steps])
        e = np.linalg.norm(target - tip, axis=1) * 1000
        np.testing.assert_allclose([m["error_mm"] for m in steps], e, rtol=0, atol=1e-9)
        absx = np.abs(target - tip) * 1000
        assert abs(row["ex_mean_mm"] - absx[:, 0].mean()) < 1e-6
        assert abs(row["ez_std_mm"] - absx[:, 2].std()) < 1e-6
        assert abs(row["e_mean_mm"] - e.mean()) < 1e-6
        assert abs(row["e_std_mm"] - e.std()) < 1e-6
        assert abs(row["e_max_mm"] - e.max()) < 1e-6
        assert abs(row["e_rmse_mm"] - np.sqrt((e**2).mean())) < 1e-6
        meta = read_metadata(log)
        assert meta["case"]["trajectory"] == row["trajectory"]


def test_logs_carry_foxglove_poses_for_target_and_tip(tmp_path):
    run_dir, _ = _run(tmp_path)
    log = sorted((run_dir / "cases").glob("*.mcap"))[0]
    topics = {}
    for topic, _, msg in read_messages(log):
        topics.setdefault(topic, msg)
    assert {"/step", "/lead_in", "/target_pose", "/tip_pose", "/path"} <= set(topics)
    pose = topics["/tip_pose"]
    assert pose["frame_id"] == "base"
    assert set(pose["pose"]["position"]) == {"x", "y", "z"}


def test_a_nan_controller_fails_every_case_and_sends_nothing(tmp_path):
    run_dir, results = _run(tmp_path, controller="test-nan")
    assert [r.status for r in results] == ["failed"] * 3
    assert "NaN" in results[0].error and "step 5" in results[0].error
    rows = load_results(run_dir)
    assert rows[0]["status"] == "failed" and rows[0]["e_mean_mm"] is None
    # the partial log keeps the steps before the failure, none with a NaN actuation
    part = run_dir / results[0].log
    assert part.name.endswith(".mcap.part")
    msgs = [m for _, _, m in read_messages(part, recover=True) if "actuation" in m]
    assert len(msgs) == 5
    assert all(np.isfinite(m["actuation"]).all() for m in msgs)


def test_an_exception_fails_only_its_case(tmp_path):
    _, results = _run(tmp_path, controller="test-boom")
    status = {r.trajectory: r.status for r in results}
    assert status == {"circle-v1": "failed", "infinity-v1": "ok", "star-v1": "ok"}
    assert "RuntimeError: boom" in results[0].error


def test_actuations_are_clipped_to_the_bounds(tmp_path):
    run_dir, results = _run(tmp_path, controller="test-huge")
    assert all(r.ok for r in results)
    log = sorted((run_dir / "cases").glob("*.mcap"))[0]
    acts = np.array([m["actuation"] for _, _, m in read_messages(log, ["/step"])])
    assert acts.min() == 0.0 and acts.max() == 100.0
    np.testing.assert_array_equal(acts[:, 0], 100.0)


def test_same_seed_same_numbers_and_scenarios_change_them(tmp_path):
    a = load_results(_run(tmp_path / "a", robot_config={"noise_mm": 0.2})[0] / "results.csv")
    b = load_results(_run(tmp_path / "b", robot_config={"noise_mm": 0.2})[0] / "results.csv")
    assert [r["e_mean_mm"] for r in a] == [r["e_mean_mm"] for r in b]
    c = load_results(_run(tmp_path / "c", robot_config={"noise_mm": 0.2}, seeds=(1,))[0] / "results.csv")
    assert [r["e_mean_mm"] for r in a] != [r["e_mean_mm"] for r in c]
    d = load_results(_run(tmp_path / "d", scenarios=("payload-25g",))[0] / "results.csv")
    assert d[0]["scenario"] == "payload-25g"
    assert d[0]["ez_mean_mm"] > 1.0  # the payload sags the tip away from the plane


def test_unsupported_scenario_is_refused_before_running(tmp_path):
    from harness import UserError

    with pytest.raises(UserError, match="does not support scenario stiffness-80"):
        _run(tmp_path, scenarios=("stiffness-80",))
    assert not (tmp_path / "run").exists()


def test_metrics_match_the_metrics_module(tmp_path):
    run_dir, results = _run(tmp_path)
    log = sorted((run_dir / "cases").glob("*.mcap"))[0]
    steps = [m for _, _, m in read_messages(log, ["/step"])]
    s = metrics.summarize(np.array([m["target"] for m in steps]), np.array([m["tip"] for m in steps]))
    assert s == pytest.approx(results[0].metrics, abs=1e-12)


def test_the_printed_table_summary_md_and_progress_lines_write_errors_alike():
    from harness.results import CaseResult, format_mm, markdown_summary, text_table
    from harness.runner import _progress_line

    metrics = {"e_mean_mm": 0.7571, "e_std_mm": 0.3012, "ex_mean_mm": 6.6912, "ex_std_mm": 0.6049, "e_max_mm": 1.2}
    ok = CaseResult("standard", "circle-v1", "nominal", 0, "c", "r", metrics=metrics)
    failed = CaseResult("standard", "star-v1", "nominal", 0, "c", "r", status="failed", error="boom")
    table, summary = text_table([ok, failed]), markdown_summary([ok, failed])
    for text in (table, summary):
        assert "0.76 ± 0.30" in text and "6.69 ± 0.60" in text and "0.757" not in text
    assert "| star-v1 | nominal | 0 | failed | - | - | - | - | - |" in summary
    assert _progress_line(ok, 1.0) == "circle-v1 / nominal / seed 0: 0.76 ± 0.30 mm (1.0 s)"
    assert format_mm(float("nan"), 1.0) == "-" and format_mm(2.0, None) == "2.00 mm"
