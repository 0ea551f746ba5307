"""Figures of a run directory: every PNG decodes, shows something, and shows the shape."""

from __future__ import annotations

import io
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_env

from harness import plots, runner, suite
from harness.errors import UserError
from harness.runner import RunRequest

CASES = ("001-circle-v1-nominal-s0", "002-infinity-v1-nominal-s0", "003-star-v1-nominal-s0")


def _run(out: Path, controller: str = "test-inverse") -> Path:
    run_dir, _ = runner.run(
        RunRequest(suite=suite.load("standard"), controller=controller, robot="test-arm"), out, progress=False
    )
    return run_dir


@pytest.fixture
def run_copy(base_run, tmp_path) -> Path:
    return Path(shutil.copytree(base_run, tmp_path / "run"))


@pytest.fixture(scope="module")
def plotted(base_run, tmp_path_factory) -> tuple[Path, list[Path]]:
    """A copy of the base run with its figures written, and the list write_run_plots returned."""
    run = Path(shutil.copytree(base_run, tmp_path_factory.mktemp("plotted") / "run"))
    return run, plots.write_run_plots(run, progress=False)


def _image(path: Path | bytes) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(io.BytesIO(path) if isinstance(path, bytes) else path)


def _assert_real_png(path: Path) -> np.ndarray:
    img = _image(path)
    assert img.ndim == 3 and img.shape[0] >= 200 and img.shape[1] >= 300, img.shape
    assert float(img[..., :3].std()) > 0.02, f"{path.name} is (almost) uniform"
    return img


def _colour_mask(img: np.ndarray, hex_rgb: str, tol: float = 0.12) -> np.ndarray:
    rgb = np.array([int(hex_rgb[i : i + 2], 16) / 255 for i in (1, 3, 5)])
    return np.all(np.abs(img[..., :3] - rgb) < tol, axis=-1)


@pytest.mark.slow
def test_write_run_plots_writes_every_figure(plotted):
    run_copy, written = plotted
    names = {p.name for p in written}
    expected = {f"{c}-{k}.png" for c in CASES for k in plots.CASE_KINDS} | {"suite-errors.png"}
    assert names == expected
    for p in written:
        assert p.parent == run_copy / "plots" and p.stat().st_size > 5000
        _assert_real_png(p)


@pytest.mark.slow
def test_the_plane_figure_shows_the_circle_round_and_the_star_pointed(plotted):
    run_copy, _ = plotted
    for case, min_fill in ((CASES[0], 0.5), (CASES[2], 0.3)):
        img = _image(run_copy / "plots" / f"{case}-plane.png")
        tip = _colour_mask(img, "#ff7f0e")
        ys, xs = np.nonzero(tip)
        assert len(xs) > 300, "the tip's path is not drawn"
        w, h = xs.max() - xs.min(), ys.max() - ys.min()
        # Equal axes: the drawn shape is about as wide as high, and fills much of the figure.
        assert 0.85 < w / h < 1.2 and w > min_fill * img.shape[1]
    circle = _colour_mask(_image(run_copy / "plots" / f"{CASES[0]}-plane.png"), "#ff7f0e")
    ys, xs = np.nonzero(circle)
    cy, cx = (ys.max() + ys.min()) / 2, (xs.max() + xs.min()) / 2
    r = np.hypot(ys - cy, xs - cx)
    assert r.std() / r.mean() < 0.1, "the circle's tip path is not a ring"


def test_the_actuation_figure_marks_the_bounds(plotted):
    run_copy, _ = plotted
    img = _image(run_copy / "plots" / f"{CASES[0]}-actuations.png")
    # Dashed black bound lines: rows with many dark pixels spread across the axes.
    dark = np.all(img[..., :3] < 0.15, axis=-1)
    assert (dark.sum(axis=1) > 0.3 * img.shape[1]).sum() >= 2


@pytest.mark.slow
def test_failed_cases_get_what_their_partial_log_holds_and_never_crash(tmp_path):
    boom = _run(tmp_path / "boom", "test-boom")  # the circle fails at step 0, the others run
    written = {p.name for p in plots.write_run_plots(boom, progress=False)}
    assert not any(n.startswith("001-") for n in written)  # nothing was logged for it
    assert {f"002-infinity-v1-nominal-s0-{k}.png" for k in plots.CASE_KINDS} <= written
    assert "suite-errors.png" in written
    nan = _run(tmp_path / "nan", "test-nan")  # every case fails at step 5, in the lead-in
    written = plots.plot_case(nan / "cases" / f"{CASES[0]}.mcap.part", tmp_path / "figs")
    assert len(written) == len(plots.CASE_KINDS)
    for p in written:
        _assert_real_png(p)


@pytest.mark.parametrize("helper", [False, True])
def test_a_damaged_log_is_skipped_with_a_warning(run_copy, capsys, monkeypatch, helper):
    monkeypatch.setattr(plots, "_fork_helps", lambda n: helper)
    log = run_copy / "cases" / f"{CASES[1]}.mcap"
    log.write_bytes(log.read_bytes()[:100])
    (run_copy / "cases" / f"{CASES[2]}.mcap").unlink()  # a missing log is skipped too (and saves time)
    written = {p.name for p in plots.write_run_plots(run_copy, progress=False)}
    assert not any(n.startswith("002-") for n in written) and f"{CASES[0]}-3d.png" in written
    err = capsys.readouterr().err
    assert err.count(f"no figures for {CASES[1]}.mcap") == 1, err  # once, though both processes read it


def test_read_case_log_splits_scored_steps_from_the_lead_in(base_run):
    log = plots.read_case_log(base_run / "cases" / f"{CASES[0]}.mcap")
    assert log.target.shape == log.tip.shape == (200, 3) and log.actuation.shape == (200, 3)
    assert len(log.lead_t) == 30 and log.lead_t[-1] < log.t[0]
    assert log.case["trajectory"] == "circle-v1" and log.spec["actuation_high"] == [100.0, 100.0, 100.0]


def _curve(path: Path) -> Path:
    steps = np.arange(1, 41) * 1000
    lines = ["step,loss,val_loss,mean_episode_error_mm,episode_reward"]
    for i, s in enumerate(steps):
        val = f"{2.0 / (i + 1):.4f}" if i % 4 == 0 else ""  # gaps: validated every 4th row
        lines.append(f"{s},{1.0 / (i + 1):.4f},{val},{20 * np.exp(-i / 10) + 3:.3f},{-400 + 5 * i}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_plot_learning_curve(tmp_path):
    png = plots.plot_learning_curve(_curve(tmp_path / "learning_curve.csv"), tmp_path / "lc.png")
    img = _assert_real_png(png)
    assert img.shape[0] > img.shape[1] * 0.8  # three panels stacked


@pytest.mark.parametrize(
    "text, match",
    [("", "step"), ("loss\n0.1\n", "step"), ("step\n1\n", "no value"), ("step,loss\nabc,1\n", "numeric")],
)
def test_a_bad_learning_curve_is_a_user_error(tmp_path, text, match):
    path = tmp_path / "learning_curve.csv"
    path.write_text(text)
    with pytest.raises(UserError, match=match):
        plots.plot_learning_curve(path, tmp_path / "lc.png")


def test_the_learning_curve_of_the_artifact_named_in_config_is_plotted(base_run, tmp_path):
    artifact = tmp_path / "artifact"
    artifact.mkdir()
    _curve(artifact / plots.LEARNING_CURVE_CSV)
    run = tmp_path / "run"  # just the config: no cases to draw, so only the curve
    run.mkdir()
    config = (base_run / "config.toml").read_text()
    (run / "config.toml").write_text(config.replace("[run]\n", f'[run]\nartifact = "{artifact}"\n', 1))
    assert plots.learning_curve_csv(run) == artifact / plots.LEARNING_CURVE_CSV
    assert plots.write_run_plots(run, progress=False) == [run / "plots" / plots.LEARNING_CURVE_PNG]


def test_plot_error_bars_overlays_runs_and_marks_failures(tmp_path):
    a = [{"trajectory": "circle-v1", "scenario": "nominal", "seed": 0, "e_mean_mm": 1.0, "e_std_mm": 0.2}]
    b = [
        {"trajectory": "circle-v1", "scenario": "nominal", "seed": 0, "e_mean_mm": None, "e_std_mm": None},
        {"trajectory": "star-v1", "scenario": "nominal", "seed": 0, "e_mean_mm": 2.0, "e_std_mm": 0.1},
    ]
    _assert_real_png(plots.plot_error_bars([("a", a), ("b", b)], tmp_path / "bars.png"))


@pytest.mark.slow
def test_harness_run_writes_the_plots_and_no_escape_codes_in_a_pipe(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "harness.cli", "run", "suite", "--controller", "test-inverse", "--robot", "test-arm"]
        + ["--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "\x1b" not in out.stderr + out.stdout and "\r" not in out.stderr + out.stdout
    pngs = sorted((tmp_path / "r" / "plots").glob("*.png"))
    assert len(pngs) == 13
    _assert_real_png(tmp_path / "r" / "plots" / f"{CASES[0]}-3d.png")


def _drawn(monkeypatch) -> list:
    """The figures the plots module saves, kept open to read their axes (labels, data)."""
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, out: figs.append(fig) or out)
    return figs


def test_actuations_are_drawn_in_kpa_when_the_spec_knows_the_pressure_per_unit(base_run, tmp_path, monkeypatch):
    import dataclasses

    path = base_run / "cases" / f"{CASES[0]}.mcap"
    before = path.read_bytes()
    log = plots.read_case_log(path)
    figs = _drawn(monkeypatch)
    plots.plot_case_actuations(log, tmp_path / "units.png")  # the test arm's spec gives no pressure
    pa = 1.5e5 / 255  # the I-Support's box: digits 0-255 for 0-1.5 bar
    kpa = dataclasses.replace(log, spec={**log.spec, "extra": {"units": "digits", "pa_per_unit": pa}})
    plots.plot_case_actuations(kpa, tmp_path / "kpa.png")
    (units,), (pressure,) = (f.axes for f in figs)
    assert units.get_ylabel() == "actuation [device units]" and pressure.get_ylabel() == "commanded pressure [kPa]"
    sent = np.concatenate([log.lead_actuation, log.actuation])[:, 0]
    np.testing.assert_allclose(units.lines[0].get_ydata(), sent)
    np.testing.assert_allclose(pressure.lines[0].get_ydata(), sent * pa / 1000)
    dashed = [line.get_ydata() for line in pressure.lines if line.get_linestyle() == "--"]
    bounds = sorted({float(y[0]) for y in dashed if len(y)})  # the legend's proxy line has no data
    np.testing.assert_allclose(bounds, [0.0, 100.0 * pa / 1000])
    named = dataclasses.replace(log, spec={**log.spec, "extra": {"units": "digits"}})
    plots.plot_case_actuations(named, tmp_path / "named.png")
    assert figs[-1].axes[0].get_ylabel() == "actuation [digits]"
    assert path.read_bytes() == before  # the log keeps the device units: only the figure changes


def test_the_learning_curve_is_titled_by_what_was_trained_not_its_cache_key(tmp_path, monkeypatch):
    import json

    entry = tmp_path / "controller-test-inverse-0123456789abcdef"
    entry.mkdir()
    csv_path = _curve(entry / plots.LEARNING_CURVE_CSV)
    spec = {"name": "test-arm", "training_defaults": {"test-inverse": {"steps": 500}}}
    meta = {"kind": "controller", "name": "test-inverse", "seed": 3, "robot_spec": spec, "config": {"steps": 500}}
    (entry / "meta.json").write_text(json.dumps(meta))
    figs = _drawn(monkeypatch)
    plots.plot_learning_curve(csv_path, tmp_path / "a.png")  # the robot's own defaults distinguish nothing
    meta["config"] = {"steps": 900, "lr": 0.1}
    (entry / "meta.json").write_text(json.dumps(meta))
    plots.plot_learning_curve(csv_path, tmp_path / "b.png")
    (entry / "meta.json").unlink()
    plots.plot_learning_curve(csv_path, tmp_path / "c.png")  # nothing says what trained it: the folder
    titles = [f._suptitle.get_text().replace("\n", " ") for f in figs]
    assert titles == [
        "learning curve: test-inverse on test-arm, seed 3",
        "learning curve: test-inverse on test-arm, seed 3 (lr=0.1, steps=900)",
        f"learning curve: {entry.name}",
    ]


def _figures(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run / "plots").glob("*.png"))}


def test_two_processes_draw_the_figures_one_process_draws(run_copy, tmp_path, monkeypatch):
    """Half of the cases' figures drawn by a forked helper: the same files, byte for byte."""
    other = Path(shutil.copytree(run_copy, tmp_path / "other"))
    monkeypatch.setattr(plots, "_fork_helps", lambda n: False)
    one = plots.write_run_plots(run_copy, progress=False)
    forked = []
    real_start = plots._PlotHelper.start

    def start(jobs, out):
        forked.append([(log.name, kind) for log, kind in jobs])
        return real_start(jobs, out)

    sent = []
    real_wait = plots._PlotHelper.wait

    def wait(self, warnings):
        sent.append(real_wait(self, warnings))
        return sent[-1]

    monkeypatch.setattr(plots, "_fork_helps", lambda n: True)
    monkeypatch.setattr(plots._PlotHelper, "start", staticmethod(start))
    monkeypatch.setattr(plots._PlotHelper, "wait", wait)
    two = plots.write_run_plots(other, progress=False)
    helper_drew = [f"{log.removesuffix('.mcap')}-{kind}.png" for log, kind in forked[0]]
    assert [p.name for p in sent[0]] == helper_drew  # the helper drew its half itself (no fallback)
    jobs = [(f"{c}.mcap", kind) for c in CASES for kind in plots.CASE_KINDS]
    assert forked == [jobs[0::2]]  # the helper drew every other figure of the three cases
    assert [p.name for p in one] == [p.name for p in two] and len(one) == 13  # in the same order
    assert _figures(run_copy) == _figures(other)


def test_a_helper_that_fails_leaves_its_cases_to_the_parent(run_copy, monkeypatch):
    import os

    parent = os.getpid()
    real = plots._draw

    def only_in_the_parent(jobs, out, warn):
        if os.getpid() != parent:
            raise SystemExit(3)  # the helper dies without a word
        return real(jobs, out, warn)

    monkeypatch.setattr(plots, "_fork_helps", lambda n: True)
    monkeypatch.setattr(plots, "_draw", only_in_the_parent)
    written = plots.write_run_plots(run_copy, progress=False)
    assert {f"{c}-{k}.png" for c in CASES for k in plots.CASE_KINDS} <= {p.name for p in written}
    assert all(p.is_file() for p in written)


def test_the_figures_are_drawn_in_one_process_where_a_second_would_not_help(monkeypatch):
    monkeypatch.delenv(plots.PLOT_PROCESSES_ENV, raising=False)
    import os
    import threading

    monkeypatch.setattr(os, "sched_getaffinity", lambda _: {0, 1})  # two cores, whatever this machine has
    monkeypatch.setattr(threading, "active_count", lambda: 1)  # whatever other tests left running
    assert plots._fork_helps(3) and not plots._fork_helps(1)
    monkeypatch.setenv(plots.PLOT_PROCESSES_ENV, "1")
    assert not plots._fork_helps(3)
    monkeypatch.delenv(plots.PLOT_PROCESSES_ENV)
    monkeypatch.setattr(threading, "active_count", lambda: 2)
    assert not plots._fork_helps(3)  # another thread: no fork
