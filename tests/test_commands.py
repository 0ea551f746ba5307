"""Commands a distribution adds to ``harness`` (entry-point group ``harness.commands``),
as the harness's own ``rig`` is added, and what happens when one is broken."""

from __future__ import annotations

import argparse
from importlib import metadata
from types import SimpleNamespace

import pytest
from test_broken_plugin import fake_dist, harness

from harness import cli

HELLO = """
    from harness import UserError, argtypes


    def _hello(args):
        if args.name == "nobody":
            raise UserError("say who to greet")
        print(f"hello {args.name}, seed {args.seed}")
        return 3 if args.fail else 0


    def register(sub):
        p = sub.add_parser("hello", help="greet someone")
        p.add_argument("--name", required=True)
        p.add_argument("--seed", type=argtypes.seed, default=0)
        p.add_argument("--fail", action="store_true")
        return {"hello": _hello}
"""


def _site(tmp_path, modules, entry_points):
    site = tmp_path / "site"
    fake_dist(site, "hello-dist", modules=modules, entry_points=entry_points)
    return site


@pytest.mark.slow
def test_a_distribution_adds_a_command_without_touching_the_core(tmp_path):
    site = _site(tmp_path, {"hello_cmd": HELLO}, "[harness.commands]\nhello = hello_cmd:register\n")
    out = harness(["hello", "--name", "arm", "--seed", "7"], site)
    assert (out.returncode, out.stdout, out.stderr) == (0, "hello arm, seed 7\n", "")
    assert harness(["hello", "--name", "arm", "--fail"], site).returncode == 3  # its own exit code
    bad = harness(["hello", "--name", "nobody"], site)
    assert (bad.returncode, bad.stderr) == (2, "harness: error: say who to greet\n")  # one line, as the core's
    seed = harness(["hello", "--name", "arm", "--seed", "-1"], site)
    assert seed.returncode == 2 and "seed must be an integer" in seed.stderr and "Traceback" not in seed.stderr
    listed = harness(["--help"], site)
    assert "hello" in listed.stdout and "greet someone" in listed.stdout


@pytest.mark.slow
def test_a_command_that_does_not_import_is_skipped_with_one_line_and_the_rest_works(tmp_path):
    site = _site(
        tmp_path, {"hello_cmd": "import no_such_module_here\n"}, "[harness.commands]\nhello = hello_cmd:register\n"
    )
    out = harness(["suites"], site)
    assert out.returncode == 0 and "standard" in out.stdout
    warning = out.stderr.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith("harness: warning: command entry point 'hello'")
    assert "ModuleNotFoundError" in warning[0] and "HARNESS_DISABLED_PLUGINS=hello" in warning[0]
    gone = harness(["hello", "--name", "x"], site)
    assert gone.returncode == 2 and "invalid choice: 'hello'" in gone.stderr
    quiet = harness(["suites"], site, HARNESS_DISABLED_PLUGINS="hello")
    assert quiet.returncode == 0 and quiet.stderr == ""


@pytest.mark.slow
def test_a_command_that_takes_a_harness_command_is_skipped_and_the_core_keeps_it(tmp_path):
    body = (
        HELLO
        + """

    def register_run(sub):
        sub.add_parser("greet", help="a first command, then one the harness has")
        sub.add_parser("run", help="not the harness's run")
        return {"greet": _hello, "run": _hello}
"""
    )
    site = _site(tmp_path, {"hello_cmd": body}, "[harness.commands]\nrunner = hello_cmd:register_run\n")
    out = harness(["--help"], site)
    assert out.returncode == 0 and "greet" not in out.stdout  # what it added before the clash went again
    assert "'runner'" in out.stderr and "conflicting subparser: run, which the harness has already" in out.stderr
    run = harness(["run", "suite", "--controller", "test-inverse", "--robot", "nope"], site)
    assert run.returncode == 2 and "unknown robot 'nope'" in run.stderr  # the core's run, not the plugin's


def test_the_harness_adds_its_own_rig_command_the_same_way():
    eps = {ep.name: ep for ep in metadata.entry_points(group="harness.commands")}
    assert eps["rig"].value == "harness_plugins.hardware.cli:register"  # the hardware plugin's commands
    assert eps["rig"].dist is not None and eps["rig"].dist.name == "soft-robot-harness"


def test_a_register_that_claims_a_command_it_did_not_add_is_skipped(monkeypatch, capsys):
    def sneaky(sub):
        sub.add_parser("greet")
        return {"greet": print, "run": print}  # would replace the harness's own run

    def fine(sub):
        sub.add_parser("wave")
        return {"wave": print}

    eps = [
        SimpleNamespace(name=n, value=f"x:{n}", dist=SimpleNamespace(name="x-dist"), load=lambda f=f: f)
        for n, f in (("sneaky", sneaky), ("fine", fine))
    ]
    monkeypatch.setattr(metadata, "entry_points", lambda group: eps if group == cli.COMMANDS_GROUP else [])
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("run")
    assert cli._plugin_commands(sub) == {"wave": print}
    assert set(sub.choices) == {"run", "wave"}
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "'sneaky'" in err[0] and "commands it did not add: run" in err[0]


def test_an_added_command_runs_with_its_exit_code_and_the_harness_errors(monkeypatch, capsys):
    import textwrap

    ns: dict = {}
    exec(textwrap.dedent(HELLO), ns)  # the module a distribution would install
    ep = SimpleNamespace(name="hello", value="hello_cmd:register", dist=None, load=lambda: ns["register"])
    monkeypatch.setattr(metadata, "entry_points", lambda group: [ep] if group == cli.COMMANDS_GROUP else [])
    assert cli.main(["hello", "--name", "arm", "--seed", "7"]) == 0
    assert capsys.readouterr().out == "hello arm, seed 7\n"
    assert cli.main(["hello", "--name", "arm", "--fail"]) == 3
    assert cli.main(["hello", "--name", "nobody"]) == 2
    assert capsys.readouterr().err == "harness: error: say who to greet\n"
