"""Bad inputs to ``harness sweep`` found by fault injection: Ray addresses that do not
answer, signals to a Ray driver, and sweep directories whose files were cut short or
changed. Each ends in one line and the documented exit code, with nothing made or lost.

The Ray cases that need a running Ray (a connection that hangs, a local cluster) run the
command in a subprocess; the others call ``harness.cli.main`` in this process.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import cli_env, sigint_default
from test_bad_inputs import one_line_exit_2

from harness import sweep
from harness.cli import main

QUICK = """
[suite]
name = "quick"
seeds = [0]
lead_in_s = 0.5

[[cases]]
trajectory = "circle-v1"
params = { laps = 1, points_per_lap = 30 }
"""


def grid(tmp_path: Path, seeds: str = "[0, 1]") -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(
        f'[sweep]\ncontrollers = ["test-inverse"]\nrobots = ["test-arm"]\nscenarios = ["nominal"]\nseeds = {seeds}\n'
        + QUICK
    )
    return path


def ray_findable(monkeypatch, *, client: bool | None = None) -> None:
    """Let the Ray executor find Ray (and Ray's client, or not, where ``client`` is given)
    without importing either: the refusals below come before Ray is imported."""
    real = importlib.util.find_spec

    def find_spec(name, *args):
        if name == "ray":
            return real(name, *args) or importlib.machinery.ModuleSpec("ray", None)
        if name == "grpc" and client is not None:
            return importlib.machinery.ModuleSpec("grpc", None) if client else None
        return real(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


# --------------------------------------------------------------------------- Ray addresses


def test_an_address_where_nothing_listens_is_one_line_and_makes_nothing(capsys, tmp_path, monkeypatch):
    """Ray retried 127.0.0.1:1 for 11 minutes, deaf to Ctrl-C and SIGTERM."""
    ray_findable(monkeypatch)
    out = tmp_path / "s"
    argv = ["sweep", grid(tmp_path), "--executor", "ray", "--address", "127.0.0.1:1", "--out", out]
    one_line_exit_2(capsys, argv, "--address 127.0.0.1:1: nothing answers at 127.0.0.1:1")
    assert not out.exists()


def test_a_ray_client_address_without_the_client_is_refused_before_anything_is_made(capsys, tmp_path, monkeypatch):
    ray_findable(monkeypatch, client=False)
    out = tmp_path / "s"
    argv = ["sweep", grid(tmp_path), "--executor", "ray", "--address", "ray://head:10001", "--out", out]
    line = one_line_exit_2(capsys, argv, "needs Ray's client, which is not installed")
    assert re.search(r"pip install -c constraints.txt 'ray\[client\]==[0-9][^']*'$", line), line
    assert not out.exists()


@pytest.mark.parametrize(
    "address, needle",
    [
        ("127.0.0.1:x", "the port must be an integer in 1..65535, got 'x'"),
        ("127.0.0.1:70000", "the port must be an integer in 1..65535"),
        (":6379", "give the host before the port"),
        (" ", "--address must name a Ray cluster"),
    ],
)
def test_a_malformed_address_is_refused_before_planning(capsys, tmp_path, monkeypatch, address, needle):
    ray_findable(monkeypatch)
    out = tmp_path / "s"
    one_line_exit_2(capsys, ["sweep", grid(tmp_path), "--executor", "ray", "--address", address, "--out", out], needle)
    assert not out.exists()


class SilentPort:
    """A TCP port on every interface that accepts connections and never answers: what a
    Ray address looks like when something else listens there, or the head hangs. (Ray
    connects to this machine's address, not to 127.0.0.1, so it listens on all of them.)"""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.held: list[socket.socket] = []

    def wait_for(self, n: int, proc: subprocess.Popen, timeout: float = 120) -> None:
        """Until ``n`` connections came (the driver's probe, then Ray's own) or ``proc`` ended."""
        t0 = time.monotonic()
        while len(self.held) < n and proc.poll() is None:
            assert time.monotonic() - t0 < timeout, "the driver never connected"
            try:
                self.held.append(self.sock.accept()[0])
            except TimeoutError:
                pass

    def close(self) -> None:
        for s in [*self.held, self.sock]:
            s.close()


# Runs the CLI with a shorter bound on joining a cluster than the 60 s a user gets (set in the
# module that reads it: ``harness.sweep`` re-exports the constant, a copy).
_WITH_TIMEOUT = "import sys; from harness import cli; from harness.sweep import executors; "
_WITH_TIMEOUT += "executors.RAY_CONNECT_TIMEOUT_S = float(sys.argv[1]); "
_WITH_TIMEOUT += "sys.exit(cli.main(sys.argv[2:]))"


def _hanging_sweep(tmp_path: Path, connect_timeout_s: float) -> tuple[subprocess.Popen, SilentPort, Path]:
    pytest.importorskip("ray", reason="ray is not installed (pip install -c constraints.txt -e '.[ray]')")
    port = SilentPort()
    out = tmp_path / "s"
    args = ["sweep", str(grid(tmp_path)), "--executor", "ray", "--address", f"127.0.0.1:{port.port}", "--out", str(out)]
    # token authentication (Ray >= 2.5x) would refuse at once, before the connection that hangs
    env = cli_env(HARNESS_CACHE_DIR=str(tmp_path / "cache"), RAY_AUTH_MODE="disabled")
    proc = subprocess.Popen(
        [sys.executable, "-c", _WITH_TIMEOUT, str(connect_timeout_s), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=sigint_default,
    )
    return proc, port, out


def _harness_lines(err: str) -> list[str]:
    """The lines the harness wrote (Ray's native code may print its own warnings about the
    connection it retries; those are not the harness's)."""
    return [line for line in err.splitlines() if line.startswith("harness:")]


@pytest.mark.slow
def test_joining_a_cluster_that_does_not_answer_is_bounded(tmp_path):
    proc, port, out = _hanging_sweep(tmp_path, connect_timeout_s=5)
    try:
        _, err = proc.communicate(timeout=180)
    finally:
        port.close()
    assert proc.returncode == 2, err
    assert "Traceback" not in err and len(_harness_lines(err)) == 1, err
    assert "the Ray cluster did not answer within 5 s" in _harness_lines(err)[0]
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_a_signal_stops_a_driver_that_waits_for_a_cluster(tmp_path, sig, code, word):
    proc, port, out = _hanging_sweep(tmp_path, connect_timeout_s=3600)  # only the signal can end it
    try:
        port.wait_for(2, proc)  # the probe, then Ray's connection: the driver is inside ray.init
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(1)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        port.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    assert "Traceback" not in err, err
    assert _harness_lines(err) == [f"harness: {word}; nothing was lost that had been written"], err
    assert not out.exists()


# --------------------------------------------------------------------------- SIGTERM to a Ray driver


def _finished_cells(d: Path) -> dict[str, int]:
    """Finished cells by the inode of their env.json (a cell in progress is a ``.part``)."""
    cells = d / "cells"
    return {p.name: (p / "env.json").stat().st_ino for p in cells.iterdir() if not p.name.startswith(".")}


@pytest.mark.slow
def test_sigterm_to_a_ray_driver_is_one_line_exit_143_and_leaves_no_half_cell(tmp_path):
    """It exited 1 with Ray's crash dump: Ray's handlers had replaced the driver's."""
    pytest.importorskip("ray", reason="ray is not installed (pip install -c constraints.txt -e '.[ray]')")
    # Ray's core worker can abort on its own while the driver shuts down ("You have likely
    # discovered a bug in Ray", a check in its task manager): that run proves nothing about
    # the harness, so it is tried once more; any other failure fails at once.
    for attempt in (1, 2):
        try:
            _sigterm_a_ray_sweep(tmp_path / f"try{attempt}")
            return
        except AssertionError as exc:
            if attempt == 2 or "discovered a bug in Ray" not in str(exc):
                raise


def _sigterm_a_ray_sweep(tmp_path: Path) -> None:
    tmp_path.mkdir()
    spec, d = grid(tmp_path, seeds='"0-7"'), tmp_path / "s"
    env = cli_env(HARNESS_CACHE_DIR=str(tmp_path / "cache"))
    args = [sys.executable, "-m", "harness.cli", "sweep", str(spec), "--out", str(d)]
    proc = subprocess.Popen(
        [*args, "--executor", "ray", "--workers", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=sigint_default,
    )
    t0 = time.monotonic()
    while not ((d / "cells").is_dir() and _finished_cells(d)) and proc.poll() is None:
        assert time.monotonic() - t0 < 400, "no cell finished"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "SIGTERM received" not in err, err
    finished = _finished_cells(d)
    assert 1 <= len(finished) < 8
    assert err.strip().splitlines()[-1] == (
        f"harness: terminated; the {len(finished)} finished cells are in {d}; the same command continues"
    )
    # every directory that looks like a cell is a whole one; what a killed task left is a .part
    assert all((p / "results.csv").is_file() for p in (d / "cells").iterdir() if not p.name.startswith("."))
    listed = subprocess.run([*args, "--dry-run"], capture_output=True, text=True, env=env, timeout=120)
    assert listed.stdout.count("[finished]") == len(finished)
    # the same sweep continues (here on local workers) without running a finished cell again
    again = subprocess.run([*args, "--workers", "2", "--quiet"], capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert {c: ino for c, ino in _finished_cells(d).items() if c in finished} == finished
    assert len(_finished_cells(d)) == 8 and not any(p.name.endswith(".part") for p in (d / "cells").iterdir())


# --------------------------------------------------------------------------- the sweep directory's files


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory) -> Path:
    """A finished two-cell sweep directory (tests copy it before they change it)."""
    mp = pytest.MonkeyPatch()
    tmp = tmp_path_factory.mktemp("sweepdir")
    mp.setenv("HARNESS_PLUGINS", "harness_testplugin")
    mp.setenv("HARNESS_CACHE_DIR", str(tmp / "cache"))
    from harness import plugins

    plugins.reset_registry()
    try:
        plan = sweep.make_plan(sweep.load_file(grid(tmp)), tmp / "s")
        assert sweep.run(plan, sweep.LocalExecutor(1), echo=lambda _line: None).code == 0
        return plan.dir
    finally:
        mp.undo()
        plugins.reset_registry()


CELL = "cells/test-inverse--test-arm--nominal--s0"


def _lines(rel: str, edit):
    def apply(d: Path) -> None:
        path = d / rel
        path.write_text(edit(path.read_text()))

    return apply


def _write(rel: str, data: str | bytes):
    def apply(d: Path) -> None:
        path = d / rel
        path.write_bytes(data if isinstance(data, bytes) else data.encode())

    return apply


def _json_rows(edit):
    def apply(d: Path) -> None:
        path = d / CELL / "results.json"
        rows = json.loads(path.read_text())
        edit(rows[0])
        path.write_text(json.dumps(rows))

    return apply


def _journal_line(record: dict) -> str:
    return json.dumps({"unit": "test-inverse--test-arm--nominal--s0", "kind": "cell", "status": "failed", **record})


TAMPERED = {
    # sweep.toml: a copy cut short at a line still parses (the suite's lead-in falls back to
    # its default), so the file carries a digest of itself
    "sweep.toml without a line": (
        _lines("sweep.toml", lambda t: t.replace("lead_in_s = 0.5\n", "")),
        "sweep.toml: the file does not match the sha256 on its first line",
    ),
    "sweep.toml cut in half": (
        _lines("sweep.toml", lambda t: t[: len(t) // 2]),
        "sweep.toml: the file does not match the sha256",
    ),
    "sweep.toml with another seed": (
        _lines("sweep.toml", lambda t: t.replace("    1,\n]", "    2,\n]", 1)),
        "sweep.toml: the file does not match the sha256",
    ),
    # journal.jsonl: each record's fields, by name and expected type
    "journal line not JSON": (_write("journal.jsonl", "garbage\n"), "journal.jsonl line 1: not a JSON record"),
    "journal line not UTF-8": (_write("journal.jsonl", b"\xff\xfe\n"), "journal.jsonl line 1: not a JSON record"),
    "journal record a list": (_write("journal.jsonl", "[1, 2]\n"), "line 1: a record must be a JSON object, got list"),
    "journal unit a number": (
        _write("journal.jsonl", _journal_line({"unit": 5}) + "\n"),
        "line 1: field 'unit' must be a non-empty string, got 5",
    ),
    "journal status a list": (
        _write("journal.jsonl", _journal_line({"status": ["failed"]}) + "\n"),
        """line 1: field 'status' must be "done" or "failed", got ["failed"]""",
    ),
    "journal kind missing": (
        _write("journal.jsonl", json.dumps({"unit": "x", "status": "done"}) + "\n"),
        """field 'kind' must be "train" or "cell", got null""",
    ),
    "journal ran a string": (
        _write("journal.jsonl", _journal_line({"ran": "yes"}) + "\n"),
        "field 'ran' must be true or false",
    ),
    "journal error an object": (
        _write("journal.jsonl", _journal_line({"error": {"a": 1}}) + "\n"),
        "field 'error' must be a string",
    ),
    "journal.jsonl a folder": (
        lambda d: ((d / "journal.jsonl").unlink(), (d / "journal.jsonl").mkdir()),
        "journal.jsonl is not a file",
    ),
    # a finished cell's results.csv: fields checked, and the cell's cases
    "cell results.csv header only": (
        _lines(f"{CELL}/results.csv", lambda t: t.splitlines()[0] + "\n"),
        "results.csv: field 'trajectory' must name each case of the suite once (circle-v1), got no rows",
    ),
    "cell results.csv cut in a row": (
        _lines(f"{CELL}/results.csv", lambda t: t[: len(t) - len(t.splitlines()[1]) // 2]),
        "results.csv line 2: malformed row",
    ),
    "cell results.csv seed not a number": (
        _lines(f"{CELL}/results.csv", lambda t: t.replace(",nominal,0,", ",nominal,abc,")),
        "results.csv line 2: seed must be an integer",
    ),
    "cell results.csv another scenario": (
        _lines(f"{CELL}/results.csv", lambda t: t.replace(",nominal,0,", ",payload-25g,0,")),
        "results.csv line 2: field 'scenario' must be 'nominal' (the cell's), got 'payload-25g'",
    ),
    "cell results.csv another seed": (
        _lines(f"{CELL}/results.csv", lambda t: t.replace(",nominal,0,", ",nominal,7,")),
        "results.csv line 2: field 'seed' must be 0 (the cell's), got 7",
    ),
    "cell results.csv binary": (_write(f"{CELL}/results.csv", b"\xff\xfe\x00"), "results.csv: not a text CSV file"),
    # and its results.json, which the summary reads
    "cell results.json a number in the list": (_write(f"{CELL}/results.json", "[1]"), "case 1: must be a JSON object"),
    "cell results.json an object": (_write(f"{CELL}/results.json", "{}"), "must be a JSON array of case objects"),
    "cell results.json cut short": (
        _lines(f"{CELL}/results.json", lambda t: t[: len(t) // 2]),
        "results.json: not a JSON file",
    ),
    "cell results.json missing": (lambda d: (d / CELL / "results.json").unlink(), "results.json is missing"),
    "cell results.json no trajectory": (
        _json_rows(lambda r: r.pop("trajectory")),
        "case 1: field 'trajectory' must be a string, got null",
    ),
    "cell results.json seed a string": (
        _json_rows(lambda r: r.update(seed="0")),
        """case 1: field 'seed' must be an integer in 0..4294967295, got "0\"""",
    ),
    "cell results.json seed a boolean": (_json_rows(lambda r: r.update(seed=False)), "field 'seed' must be an integer"),
    "cell results.json error NaN": (
        _json_rows(lambda r: r.update(e_mean_mm=math.nan)),
        "case 1: field 'e_mean_mm' must be a number >= 0 (mm) or null, got NaN",
    ),
    "cell results.json error a string": (_json_rows(lambda r: r.update(e_mean_mm="2.5")), "field 'e_mean_mm'"),
    "cell results.json error too large": (_json_rows(lambda r: r.update(e_mean_mm=10**400)), "field 'e_mean_mm'"),
    "cell results.json nested too deep": (
        _write(f"{CELL}/results.json", "[" * 100_000 + "]" * 100_000),
        "results.json: not a JSON file (RecursionError",
    ),
    "journal line nested too deep": (
        _write("journal.jsonl", "[" * 100_000 + "]" * 100_000 + "\n"),
        "journal.jsonl line 1: not a JSON record",
    ),
    "cell results.json log a number": (_json_rows(lambda r: r.update(log=5)), "case 1: field 'log' must be a string"),
    "cell results.json another case": (
        _json_rows(lambda r: r.update(trajectory="star-v1")),
        "results.json: its cases (trajectory, scenario, seed) are not those of the results.csv beside it",
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("what", list(TAMPERED))
def test_a_tampered_sweep_directory_is_one_line_naming_the_file_and_field(finished_sweep, tmp_path, capsys, what):
    tamper, needle = TAMPERED[what]
    d = Path(shutil.copytree(finished_sweep, tmp_path / "s"))
    tamper(d)
    gathered = (d / "results.csv").read_bytes()
    line = one_line_exit_2(capsys, ["sweep", d, "--quiet"], needle)
    if what.startswith("cell"):  # the way out is named: that cell runs again without its directory
        assert line.endswith(f"delete {d / CELL} and the same command runs that cell again"), line
    assert (d / "results.csv").read_bytes() == gathered  # refused before anything was rewritten


@pytest.mark.slow
def test_a_journal_line_torn_by_a_kill_is_passed_over_and_mended(finished_sweep, tmp_path):
    """A driver killed while appending leaves a last line without its newline: that is no
    error, and the next record does not run into it."""
    d = Path(shutil.copytree(finished_sweep, tmp_path / "s"))
    shutil.rmtree(d / "cells" / "test-inverse--test-arm--nominal--s1")  # one cell to run again
    with open(d / "journal.jsonl", "a") as f:
        f.write('{"unit": "test-inverse--test-arm--nomi')
    assert main(["sweep", str(d), "--quiet"]) == 0
    lines = (d / "journal.jsonl").read_text().splitlines()
    assert [json.loads(x)["unit"][-2:] for x in lines] == ["s0", "s1", "s1"]  # the torn line cut off, one added


def test_a_sweep_directory_written_before_the_digest_line_still_continues(finished_sweep, tmp_path):
    d = Path(shutil.copytree(finished_sweep, tmp_path / "s"))
    text = (d / "sweep.toml").read_text()
    assert text.startswith(sweep.DIGEST_PREFIX)
    (d / "sweep.toml").write_text(text.split("\n", 1)[1])  # as an earlier version wrote it
    assert main(["sweep", str(d), "--quiet"]) == 0
    assert os.path.getsize(d / "results.csv") > 0


def test_a_sweep_seed_has_the_bound_every_other_seed_has():
    from harness.errors import UserError
    from harness.spec import MAX_SEED
    from harness.sweep import parse_seeds

    assert parse_seeds([MAX_SEED]) == (MAX_SEED,)
    with pytest.raises(UserError, match=f"above the largest seed, {MAX_SEED}"):
        parse_seeds([f"{MAX_SEED}-{MAX_SEED + 1}"])
