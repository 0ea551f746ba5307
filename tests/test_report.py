"""``harness report``, the results reader, and the Foxglove layout against a real log."""

from __future__ import annotations

import base64
import csv
import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import cli_env

from harness import report
from harness.errors import UserError

ROOT = Path(__file__).resolve().parent.parent
HARNESS = [sys.executable, "-m", "harness.cli"]


def sh(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*HARNESS, *args], capture_output=True, text=True, env=cli_env(), cwd=cwd, timeout=120)


@pytest.fixture(scope="module")
def plotted_run(base_run, tmp_path_factory) -> Path:
    """The base run with its figures written (a report then only embeds them: fast)."""
    from harness import plots

    run = Path(shutil.copytree(base_run, tmp_path_factory.mktemp("plotted") / "run"))
    plots.write_run_plots(run, progress=False)
    return run


def _edit_csv(run: Path, edit) -> None:
    """Rewrite ``run/results.csv`` row by row with ``edit(row)`` (what compare reads)."""
    path = run / "results.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    fields = list(rows[0])
    for row in rows:
        edit(row)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def _scaled(base: Path, dest: Path, factors: dict[str, float]) -> Path:
    new = Path(shutil.copytree(base, dest))

    def edit(row):
        f = factors.get(row["trajectory"], 1.0)
        row["e_mean_mm"] = repr(float(row["e_mean_mm"]) * f)

    _edit_csv(new, edit)
    return new


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda run: shutil.rmtree(run), "does not exist"),
        (lambda run: (run / "results.csv").unlink(), "no results.csv"),
        (lambda run: (run / "results.csv").write_text("suite,trajectory\nstandard,circle-v1\n"), "missing column"),
        (lambda run: _edit_csv(run, lambda r: r.update(e_mean_mm="abc")), "e_mean_mm must be a number"),
        (lambda run: _edit_csv(run, lambda r: r.update(trajectory="circle-v1")), "appears twice"),
        (lambda run: (run / "results.csv").write_bytes(b"\xff\xfe\x00bad"), "results.csv"),
    ],
)
def test_bad_input_is_one_clear_user_error(base_run, tmp_path, damage, match):
    bad = Path(shutil.copytree(base_run, tmp_path / "bad"))
    damage(bad)
    with pytest.raises(UserError, match=match):
        report.load_results(bad)


def test_bad_input_on_the_command_line_exits_2_with_one_line(base_run, tmp_path):
    for args in (["compare", str(base_run), str(tmp_path / "nope")], ["report", str(tmp_path)]):
        out = sh(*args)
        assert out.returncode == 2
        assert out.stderr.startswith("harness: error: ") and len(out.stderr.strip().splitlines()) == 1


# --------------------------------------------------------------------------- report


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)]


def _check_png(png: bytes) -> None:
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png))
    assert img.shape[0] >= 200 and img[..., :3].std() > 0.02


@pytest.mark.slow
def test_report_embeds_every_figure_the_table_config_and_env(base_run, tmp_path):
    run = Path(shutil.copytree(base_run, tmp_path / "run"))
    path = report.write_report([run], progress=False)
    assert path == run / "report.html"
    page = path.read_text()
    images = _images(page)
    assert len(images) == 3 * 4 + 1  # four per case and the suite's bars
    for png in images:
        _check_png(png)
    for name in ("circle-v1", "infinity-v1", "star-v1"):
        assert f'<td class="l">{name}</td>' in page
    assert "test-inverse" in page and "git_commit" in page and "[suite]" in page  # config.toml, env.json
    assert "<script" not in page and not re.search(r'(src|href)="https?:', page)  # nothing from the network
    assert not (run / "plots").exists(), "the report must not write into the run directory"


@pytest.mark.slow
def test_report_uses_the_figures_a_run_already_has(plotted_run, tmp_path):
    run = plotted_run
    marker = (run / "plots" / "suite-errors.png").read_bytes()
    page = report.write_report([run], tmp_path / "r.html", progress=False).read_text()
    assert base64.b64encode(marker).decode() in page


def test_report_escapes_every_text(plotted_run, tmp_path):
    run = Path(shutil.copytree(plotted_run, tmp_path / "run"))
    evil = "<script>alert(1)</script>"

    def edit(row):
        if row["trajectory"] == "star-v1":
            row.update(trajectory=evil, status="failed", error=f"{evil} & more", e_mean_mm="", e_std_mm="")

    _edit_csv(run, edit)
    (run / "config.toml").write_text((run / "config.toml").read_text() + f"# {evil}\n")
    page = report.write_report([run], progress=False).read_text()
    assert evil not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page


def test_report_of_several_runs_compares_them_side_by_side(plotted_run, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    base = plotted_run
    new = _scaled(plotted_run, tmp_path / "new", {"circle-v1": 2.0, "star-v1": 0.5})
    path = report.write_report([base, new], progress=False)
    assert path == Path("report.html")
    page = path.read_text()
    assert "<h2>Comparison</h2>" in page
    comparison = page.split("<h2>Comparison</h2>")[1].split("<section>")[0]
    assert '<td class="worse">2.00</td>' in comparison and '<td class="better">0.50</td>' in comparison
    assert len(_images(comparison)) == 1  # the overlaid error bars
    assert len(_images(page)) == 1 + 2 * (3 * 4 + 1)


def test_report_cli_writes_the_page_quietly_in_a_pipe(plotted_run, tmp_path):
    out = sh("report", str(plotted_run), "--out", str(tmp_path / "out" / "r.html"))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "out" / "r.html").is_file() and "r.html" in out.stdout
    assert "\x1b" not in out.stderr and "\r" not in out.stderr


@pytest.mark.parametrize(
    "where",
    [
        "default out, a folder named report.html in the run",  # the default RUN/report.html
        "default out of several runs, a folder named report.html here",  # the default ./report.html
        "--out in /proc",  # no file can be made there, by root either (the mode bits do not tell)
        "--out under a file",
    ],
)
def test_an_output_that_cannot_be_written_is_refused_before_any_figure_is_drawn(
    base_run, tmp_path, monkeypatch, capsys, where
):
    from test_bad_inputs import one_line_exit_2

    run = Path(shutil.copytree(base_run, tmp_path / "run"))
    monkeypatch.chdir(tmp_path)
    drawn: list[Path] = []
    monkeypatch.setattr(report, "_figures", lambda r, *a: drawn.append(r.path))  # the bulk of the work
    if where.startswith("default out of several"):
        Path("report.html").mkdir()
        argv, needle = ["report", run, base_run], "report.html is a folder"
    elif where.startswith("default out"):
        (run / "report.html").mkdir()
        argv, needle = ["report", run], "report.html is a folder"
    elif where.startswith("--out in /proc"):
        argv, needle = ["report", run, "--out", "/proc/harness-report.html"], "cannot write /proc/harness-report.html"
    else:
        (tmp_path / "file").write_text("x")
        argv, needle = ["report", run, "--out", tmp_path / "file" / "r.html"], "cannot write"
    one_line_exit_2(capsys, [*argv, "--quiet"], needle)
    assert drawn == []
    assert not list(tmp_path.rglob(".harness-report-*"))  # the write probe leaves nothing


# --------------------------------------------------------------------------- Foxglove


def _value_at(message: dict, path: str):
    """Resolve a Foxglove message path such as ``target[0]`` or ``error_mm``."""
    value = message
    for name, index in re.findall(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?", path):
        value = value[name]
        if index:
            value = value[int(index)]
    return value


def test_the_foxglove_layout_matches_what_a_run_log_holds(base_run):
    from mcap.reader import make_reader

    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    with open(base_run / "cases" / "001-circle-v1-nominal-s0.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes  # indexed: Foxglove can seek
        channels = {ch.topic: (ch, summary.schemas[ch.schema_id]) for ch in summary.channels.values()}
        first: dict[str, dict] = {}
        for _schema, channel, message in reader.iter_messages():
            first.setdefault(channel.topic, json.loads(message.data))
    for topic, (channel, schema) in channels.items():
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema", topic
    three_d = layout["configById"]["3D!harness"]
    assert three_d["followTf"] == "base"
    for topic in three_d["topics"]:
        if topic == "/mid_pose":  # only robots that track a mid-section log it
            continue
        _channel, schema = channels[topic]
        assert schema.name in ("foxglove.PoseInFrame", "foxglove.SceneUpdate"), topic
    assert first["/tip_pose"]["frame_id"] == "base" and first["/path"]["entities"][0]["frame_id"] == "base"
    for panel_id, panel in layout["configById"].items():
        for p in panel.get("paths", []):
            topic, _, field = p["value"].partition(".")
            assert topic in channels, f"{panel_id}: {topic} is not in the log"
            assert isinstance(_value_at(first[topic], field), float | int), p["value"]
    assert isinstance(layout["layout"], dict)


@pytest.mark.slow
def test_a_run_of_several_scenarios_reads_robustness_at_a_glance(tmp_path):
    from harness import runner
    from harness import suite as suites
    from harness.runner import RunRequest

    req = RunRequest(
        suite=suites.load("standard"), controller="test-inverse", robot="test-arm", scenarios=("nominal", "payload-25g")
    )
    run_dir, _ = runner.run(req, tmp_path / "r", progress=False)
    summary = (run_dir / "summary.md").read_text()
    assert "## Robustness" in summary
    from harness.results import load_results

    err = {(r["trajectory"], r["scenario"]): r["e_mean_mm"] for r in load_results(run_dir)}
    section = summary.split("## Robustness")[1]
    line = next(x for x in section.splitlines() if x.startswith("| circle-v1 |"))
    shown = float(line.strip("|").split("|")[2].split("×")[1].rstrip(") "))
    exact = err[("circle-v1", "payload-25g")] / err[("circle-v1", "nominal")]
    assert abs(shown - exact) <= 0.005 and exact > 1  # the test arm sags under a weight
    assert "| mean over shapes |" in summary
    page = report.write_report([run_dir], progress=False).read_text()
    assert "Robustness: mean error [mm] (ratio to nominal)" in page


# --------------------------------------------------------------------------- labels and numbers


def _runs_like_the_default_folders(plotted_run: Path, root: Path, *edits) -> list[Path]:
    """Copies of a run under ``runs/<suite>/<controller>--<robot>/<UTC time>/``, as ``harness run``
    names them without ``--out``, each changed by its edit of (results rows, config.toml text)."""
    out = []
    for i, edit in enumerate(edits):
        folder = root / "runs" / "standard" / "test-inverse--test-arm" / f"2025010{i}T1200Z"
        run = Path(shutil.copytree(plotted_run, folder))
        rows, config = edit
        if rows:
            _edit_csv(run, rows)
        if config:
            (run / "config.toml").write_text(config((run / "config.toml").read_text()))
        out.append(run)
    return out


def _overlay_labels(monkeypatch) -> list[list[str]]:
    from harness import plots

    seen: list[list[str]] = []
    draw = plots.plot_error_bars

    def record(runs, out_png, title=""):
        seen.append([label for label, _ in runs])
        return draw(runs, out_png, title=title)

    monkeypatch.setattr(plots, "plot_error_bars", record)
    return seen


def _headers(page: str) -> tuple[list[str], list[str], str]:
    comparison = page.split("<h2>Comparison</h2>")[1].split("<section>")[0]
    columns = [h.removesuffix(" [mm]") for h in re.findall(r"<th>([^<]*) \[mm\]</th>", comparison)]
    sections = re.findall(r"<section><h2>([^<]*?): ", page)
    base = re.search(r"ratio to the first run \(([^)]*)\)", comparison).group(1)
    return columns, sections, base


def test_several_runs_are_labelled_by_what_tells_them_apart(plotted_run, tmp_path, monkeypatch):
    overlay = _overlay_labels(monkeypatch)
    with_gain = lambda text: text.replace("[run.controller_config]\n", "[run.controller_config]\ngain = 0.98\n")  # noqa: E731
    other_robot = lambda row: row.update(robot="test-arm-b")  # noqa: E731
    runs = _runs_like_the_default_folders(plotted_run, tmp_path, (None, None), (None, with_gain), (other_robot, None))
    page = report.write_report(runs, tmp_path / "r.html", progress=False).read_text()
    expected = ["test-arm, gain=default", "test-arm, gain=0.98", "test-arm-b, gain=default"]
    columns, sections, base = _headers(page)
    assert columns == sections == expected and base == expected[0]
    assert overlay[-1] == expected  # the overlaid bars' legend
    assert "2025010" not in "".join(expected)

    # Seeds and controllers, and both: the controller on the robot
    other_seed = lambda row: row.update(seed="7", controller="test-nan")  # noqa: E731
    runs = _runs_like_the_default_folders(plotted_run, tmp_path / "b", (None, None), (other_seed, None))
    _, sections, _ = _headers(report.write_report(runs, tmp_path / "b.html", progress=False).read_text())
    assert sections == ["test-inverse, seed 0", "test-nan, seed 7"]


def test_runs_alike_in_everything_are_labelled_by_their_folders(plotted_run, tmp_path, monkeypatch):
    overlay = _overlay_labels(monkeypatch)
    runs = _runs_like_the_default_folders(plotted_run, tmp_path, (None, None), (None, None))
    columns, sections, base = _headers(report.write_report(runs, tmp_path / "r.html", progress=False).read_text())
    assert columns == sections == overlay[-1] == ["20250100T1200Z", "20250101T1200Z"] and base == columns[0]


def test_the_report_and_summary_md_write_errors_alike(plotted_run, tmp_path):
    """One format (two decimals, spaced) in the report's tables, its case lines and summary.md,
    for errors under and over a millimetre."""
    from harness.results import load_results

    small = Path(shutil.copytree(plotted_run, tmp_path / "small"))
    _edit_csv(small, lambda row: row.update(e_mean_mm="0.7571", e_std_mm="0.3012"))  # under a mm
    big = Path(shutil.copytree(plotted_run, tmp_path / "big"))
    _edit_csv(big, lambda row: row.update(e_mean_mm="6.6912", e_std_mm="0.6049"))
    page = report.write_report([small, big], tmp_path / "r.html", progress=False).read_text()
    comparison = page.split("<h2>Comparison</h2>")[1].split("<section>")[0]
    assert "<td>0.76 ± 0.30</td><td>6.69 ± 0.60</td>" in comparison
    assert "— 0.76 ± 0.30 mm</summary>" in page and "— 6.69 ± 0.60 mm</summary>" in page
    assert "±0" not in page and "0.757" not in page
    rows = {r["trajectory"]: r for r in load_results(plotted_run)}
    summary = (plotted_run / "summary.md").read_text()
    own = report.write_report([plotted_run], tmp_path / "own.html", progress=False).read_text()
    for name, r in rows.items():
        shown = f"{r['e_mean_mm']:.2f} ± {r['e_std_mm']:.2f}"
        assert f"| {shown} |" in next(line for line in summary.splitlines() if line.startswith(f"| {name} |"))
        assert f"<td>{shown}</td>" in own and f"— {shown} mm</summary>" in own
