"""``harness doctor``: each check on a clean environment and on faked installed
distributions (``*.dist-info`` folders on a temporary sys.path entry)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest
from conftest import cli_env
from test_broken_plugin import SYNTAX_ERROR, fake_dist

from harness import doctor

REPO = Path(__file__).resolve().parents[1]


def _doctor(site: Path | None = None, *args: str, module: str = "harness.cli", **env: str):
    e = cli_env(**env)
    if site is not None:
        e["PYTHONPATH"] = os.pathsep.join([str(site), e["PYTHONPATH"]])
    command = ["doctor", *args] if module == "harness.cli" else list(args)
    return subprocess.run([sys.executable, "-m", module, *command], capture_output=True, text=True, env=e, timeout=300)


def _lines(out: str, status: str, check: str) -> list[tuple[str, str]]:
    """``(message, fix)`` of each finding of ``check`` with ``status`` in the text report."""
    rows = out.splitlines()
    found = []
    for i, line in enumerate(rows):
        if line.startswith(f"{status:<8}  {check}: "):
            fix = rows[i + 1].strip() if i + 1 < len(rows) and rows[i + 1].startswith(" ") else ""
            found.append((line.split(": ", 1)[1], fix.partition(": ")[2]))
    return found


def _reinstall() -> str:
    """The reinstall command of this environment's own harness, as the test sees its source."""
    return doctor._shell(doctor._own_source(doctor._own()).install(reinstall=True))


@pytest.mark.slow
def test_a_clean_environment_is_ok_and_doctor_imports_no_torch(tmp_path):
    out = _doctor()
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.splitlines()[-1] == "no problems" and out.stderr == ""
    for check in ("install", "impostor", "command", "requirement", "dependencies", "plugins", "registry", "cache"):
        assert _lines(out.stdout, "ok", check), (check, out.stdout)
    assert not [line for line in out.stdout.splitlines() if line.startswith("problem")]
    # the same checks without the command (for when it is gone), as JSON, and torch never imported
    # (the test plugin imports it, so it is left out here)
    probe = "import sys, harness.doctor as d; n = d.run(True); sys.exit(10 + n if 'torch' in sys.modules else n)"
    env = cli_env(HARNESS_PLUGINS="")
    own = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=300)
    assert own.returncode == 0, own.stdout + own.stderr
    rows = json.loads(own.stdout)
    assert {r["status"] for r in rows} <= {"ok", "note", "optional"}
    assert {"check", "status", "message", "fix"} == set(rows[0])
    assert _doctor(None, "--json", module="harness.doctor").returncode == 0


@pytest.mark.parametrize("old_name", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_an_impostor_is_found_and_the_fix_uninstalls_then_reinstalls(tmp_path, old_name):
    target = "harness.cli:main" if old_name else "harness_other.main:run"
    fake_dist(
        tmp_path,
        "harness",
        "9.9",
        entry_points=f"[console_scripts]\nharness = {target}\n",
        record=("harness/__init__.py", "harness/cli.py", "../../../bin/harness"),
    )
    out = _doctor(tmp_path)
    assert out.returncode == 1, out.stdout + out.stderr
    [(message, fix)] = _lines(out.stdout, "problem", "impostor")
    kind = "this project under its old name" if old_name else "the unrelated project of that name"
    assert f"distribution harness 9.9 ({kind})" in message
    if doctor._own_source(doctor._own()).kind == "editable":  # ours live in the checkout
        assert "its files under harness/ (harness/__init__.py, ...) can shadow the checkout's" in message
    else:
        assert "its files overlap ours (harness/__init__.py, ...), so uninstalling it deletes them too" in message
    assert "the uninstall also deletes the harness command" in message
    uninstall, _, reinstall = fix.partition(" && ")
    assert uninstall.endswith("-m pip uninstall -y harness")
    assert reinstall == _reinstall() and "install --force-reinstall --no-deps" in reinstall
    direct = json.loads(doctor._own().read_text("direct_url.json") or "{}")
    if direct.get("dir_info", {}).get("editable"):  # a checkout is known: its path and its constraints
        assert f"-c {REPO / 'constraints.txt'} -e {REPO}" in reinstall
    assert out.stdout.splitlines()[-1] == "1 problem(s)"


def test_a_plugin_requiring_harness_is_named_with_what_to_depend_on(tmp_path):
    fake_dist(tmp_path, "old-arm-plugin", "2.1", requires=("harness>=0.1", "numpy"))
    fake_dist(tmp_path, "fine-plugin", requires=("soft-robot-harness>=0.2", "harness-tools"))
    out = _doctor(tmp_path)
    assert out.returncode == 1, out.stdout + out.stderr
    [(message, fix)] = _lines(out.stdout, "problem", "requirement")
    assert message.startswith("distribution old-arm-plugin 2.1 requires 'harness', the unrelated project")
    assert "its requirement must be 'soft-robot-harness'" in message
    assert fix.endswith("-m pip install --force-reinstall --no-deps old-arm-plugin==2.1")


@pytest.mark.parametrize(
    "body, error, no_deps",
    [(SYNTAX_ERROR, "SyntaxError: invalid syntax", True), ("import not_installed_dep\n", "ModuleNotFoundError", False)],
)
@pytest.mark.slow
def test_a_broken_plugin_is_named_with_its_error_and_fix(tmp_path, body, error, no_deps):
    direct = {"url": (tmp_path / "src").as_uri(), "dir_info": {}}
    fake_dist(
        tmp_path, "broken-dist", modules={"broken_mod": body}, entry_points="[harness]\nbroken = broken_mod\n",
        direct_url=direct,
    )  # fmt: skip
    out = _doctor(tmp_path)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "Traceback" not in out.stdout + out.stderr
    [(message, fix)] = _lines(out.stdout, "problem", "plugin")
    assert message.startswith(f"plugin 'broken' (distribution broken-dist 1.0) failed to load: {error}")
    assert "HARNESS_DISABLED_PLUGINS=broken" in message and "python -c 'import broken_mod'" in message
    # a syntax error: its own files again; a missing requirement: an install that resolves them
    again = "install --force-reinstall --no-deps " if no_deps else "install "
    assert fix.endswith(f"-m pip {again}{tmp_path / 'src'}"), fix
    assert _lines(out.stdout, "ok", "registry"), out.stdout  # the others still build
    quiet = _doctor(tmp_path, HARNESS_DISABLED_PLUGINS="broken")
    assert quiet.returncode == 0 and "is skipped by HARNESS_DISABLED_PLUGINS" in quiet.stdout


def _own_fake(root: Path, *requires: str) -> metadata.Distribution:
    info = fake_dist(
        root,
        "soft-robot-harness",
        "0.2.0",
        requires=requires,
        direct_url={"url": REPO.as_uri(), "dir_info": {"editable": True}},
    )
    return metadata.PathDistribution(info)


def test_a_missing_extra_is_listed_with_its_install_command_and_is_no_problem(tmp_path, monkeypatch, capsys):
    own = _own_fake(tmp_path, "pluggy>=1.5", 'pytest>=8; extra == "test"', 'no-such-dist-xyz>=1; extra == "hardware"')
    assert doctor.extras_of(own) == {"hardware": ["no-such-dist-xyz"], "test": ["pytest"]}
    found = {f.check: f for f in doctor.check_extras(own)}
    assert found["extra test"].status == "ok" and found["extra test"].fix == ""
    missing = found["extra hardware"]
    assert missing.status == "optional"
    assert "no-such-dist-xyz missing" in missing.message and "motion capture" in missing.message
    assert missing.fix.endswith(f"-m pip install -c {REPO / 'constraints.txt'} -e '{REPO}[hardware]'")
    monkeypatch.setattr(doctor, "findings", lambda: doctor.check_extras(own))
    assert doctor.run() == 0
    out = capsys.readouterr().out
    assert "optional  extra hardware: not installed" in out and f"install: {missing.fix}" in out
    problem = doctor.Finding("x", doctor.PROBLEM, "broken")
    monkeypatch.setattr(doctor, "findings", lambda: [*doctor.check_extras(own), problem])
    assert doctor.run() == 1


def test_a_missing_requirement_is_a_problem(tmp_path):
    own = _own_fake(tmp_path, "pluggy>=1.5", "no-such-dist-xyz>=1")
    [found] = doctor.check_dependencies(own)
    assert found.status == "problem" and found.message == "required but not installed: no-such-dist-xyz"
    assert "-e" in found.fix.split() and "--no-deps" not in found.fix


@pytest.mark.parametrize(
    "direct, extras, want",
    [
        (None, (), ["soft-robot-harness==0.2.0"]),
        (
            {"url": "https://example.org/lab/harness.git", "vcs_info": {"vcs": "git", "commit_id": "abc123"}},
            ("ray",),
            ["soft-robot-harness[ray] @ git+https://example.org/lab/harness.git@abc123"],
        ),
        (
            {"url": "https://example.org/w/h.whl", "archive_info": {}},
            (),
            ["soft-robot-harness @ https://example.org/w/h.whl"],
        ),
        ({"url": "CHECKOUT", "dir_info": {}}, ("test",), ["CHECKOUT[test]"]),
    ],
)
def test_the_install_command_follows_where_it_was_installed_from(tmp_path, direct, extras, want):
    checkout = tmp_path / "checkout"
    checkout.mkdir()
    if direct is not None and direct["url"] == "CHECKOUT":
        direct = {**direct, "url": checkout.as_uri()}
        want = [w.replace("CHECKOUT", str(checkout)) for w in want]
    info = fake_dist(tmp_path / "site", "soft-robot-harness", "0.2.0", direct_url=direct)
    source = doctor.source_of(metadata.PathDistribution(info))
    assert source.requirement(extras) == want
    assert source.install(extras, reinstall=True)[-len(want) - 2 :] == ["--force-reinstall", "--no-deps", *want]
    (checkout / "constraints.txt").write_text("torch==2.13.0\n")
    if direct is not None and "dir_info" in direct:  # a known checkout adds its constraints
        assert source.requirement(extras)[:2] == ["-c", str(checkout / "constraints.txt")]


def test_the_command_is_checked_to_be_ours(tmp_path):
    script = tmp_path / "harness"
    [missing] = doctor.check_command(None, script)
    assert missing.status == "problem" and "is missing" in missing.message and "--force-reinstall" in missing.fix
    script.write_text("#!/usr/bin/python\nimport sys\nfrom harness_other.main import run\nsys.exit(run())\n")
    [other] = doctor.check_command(None, script)
    assert other.status == "problem" and "is not this harness's command" in other.message
    script.write_text("#!/usr/bin/python\nimport re\nimport sys\nfrom harness.cli import main\nsys.exit(main())\n")
    assert doctor.check_command(None, script)[0].status == "ok"


def _torch(root: Path, version: str, cuda: str | None) -> None:
    fake_dist(root, "torch", version, requires=("nvidia-fake-cu12==1.0", "filelock"))
    fake_dist(root, "nvidia-fake-cu12")
    (root / "torch").mkdir()
    (root / "torch" / "version.py").write_text(f"from typing import Optional\ncuda: Optional[str] = {cuda!r}\n")


def test_a_cuda_torch_without_a_gpu_is_a_note_with_the_cpu_pin(tmp_path, monkeypatch):
    _torch(tmp_path, "2.13.0", "12.4")
    monkeypatch.syspath_prepend(str(tmp_path))
    [found] = doctor.check_torch(gpu=lambda: False)
    assert found.status == "note" and "torch 2.13.0 is a CUDA 12.4 build" in found.message
    cpu, _, rest = found.fix.partition(" && ")
    assert cpu.endswith(f"-m pip install --force-reinstall --no-deps torch==2.13.0 --index-url {doctor.CPU_INDEX}")
    assert rest.endswith("-m pip uninstall -y nvidia-fake-cu12")
    [with_gpu] = doctor.check_torch(gpu=lambda: True)
    assert with_gpu.status == "ok" and "CUDA 12.4 build" in with_gpu.message


def test_a_cpu_torch_is_ok(tmp_path, monkeypatch):
    _torch(tmp_path, "2.13.0+cpu", None)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert doctor.check_torch(gpu=lambda: False) == [doctor.Finding("torch", "ok", "torch 2.13.0+cpu (CPU build)")]


def test_the_cache_is_checked_for_writability_and_foreign_files(tmp_path, monkeypatch):
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    [fresh] = doctor.check_cache()
    assert fresh.status == "ok" and "created on first training" in fresh.message
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / "thesis.pdf").write_text("not an entry")
    ok, note = doctor.check_cache()
    assert ok.status == "ok" and note.status == "note" and "'thesis.pdf'" in note.message
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "file" / "cache"))
    [bad] = doctor.check_cache()
    assert bad.status == "problem" and "cannot be written" in bad.message
    assert bad.fix.startswith("export HARNESS_CACHE_DIR=")


def test_doctor_is_listed_in_help():
    out = subprocess.run(
        [sys.executable, "-m", "harness.cli", "--help"], capture_output=True, text=True, env=cli_env(), timeout=300
    )
    assert out.returncode == 0 and "doctor" in out.stdout
