"""Bad input on the commands that load torch and a robot is refused before either loads."""

import subprocess
import sys

import pytest
from conftest import cli_env

# Each: the arguments, and a piece of the one line that refuses them.
BAD = [
    (["run", "suite", "--controller", "nope", "--robot", "i-support"], "unknown controller 'nope'"),
    (["run", "suite", "--controller", "ik", "--robot", "nope"], "unknown robot 'nope'"),
    (["run", "suite", "--controller", "ik", "--robot", "i-support", "--set", "nope=1"], "has no setting 'nope'"),
    (
        ["run", "suite", "--controller", "ik", "--robot", "i-support", "--set", "chains=0"],
        "controller ik setting chains",
    ),
    (
        ["run", "suite", "--controller", "ik", "--robot", "i-support", "--robot-set", "noise_mm=x"],
        "robot i-support setting noise_mm",
    ),
    (["run", "suite", "nosuch", "--controller", "ik", "--robot", "i-support"], "unknown suite 'nosuch'"),
    (["run", "suite", "--controller", "ik", "--robot", "i-support", "--scenario", "wat"], "unknown scenario 'wat'"),
    (["run", "trajectory", "circle-v1", "--controller", "nope", "--robot", "i-support"], "unknown controller"),
    (["train", "--controller", "trpo", "--robot", "i-support", "--set", "steps=-1"], "controller trpo setting steps"),
    (["collect", "static", "--robot", "nope", "--samples", "10", "--out", "x.mcap"], "unknown robot 'nope'"),
    (
        ["run", "suite", "--controller", "trpo", "--robot", "i-support-hw", "--robot-set", "port=/dev/harness-none"],
        "serial port /dev/harness-none does not exist",
    ),
    (
        ["train", "--controller", "id", "--robot", "am-i-support-hw", "--robot-set", "port=/dev/harness-none"],
        "serial port /dev/harness-none does not exist",
    ),
    (["run", "suite", "missing.toml", "--controller", "ik", "--robot", "i-support"], "missing.toml"),
    (["sweep", "--controller", "nope", "--robot", "i-support"], "unknown controller 'nope'"),
    (["sweep", "--controller", "ik", "--robot", "i-support", "--set", "ik.nope=1"], "has no setting 'nope'"),
    (["sweep", "--controller", "ik", "--robot", "i-support", "--robot-set", "noise_mm=-1,0"], "setting noise_mm"),
    (
        ["sweep", "--controller", "ik", "--robot", "i-support-hw", "--robot-set", "port=/dev/harness-none"],
        "serial port /dev/harness-none does not exist",
    ),
    (["models", "sweep", "nope", "--robot", "i-support"], "unknown model 'nope'"),
    (["calibrate", "delta-m", "--robot", "nope", "--scenario", "payload-25g"], "unknown robot 'nope'"),
    (["calibrate", "delta-m", "--robot", "i-support", "--scenario", "wat"], "unknown scenario 'wat'"),
]


@pytest.mark.parametrize(("argv", "said"), BAD, ids=[" ".join(a[:4]) + f" [{i}]" for i, (a, _) in enumerate(BAD)])
def test_refused_in_one_line_before_torch_loads(argv, said, tmp_path):
    code = (
        "import sys; from harness.cli import main; rc = main(sys.argv[1:]); "
        "print('torch loaded' if 'torch' in sys.modules else 'no torch'); sys.exit(rc)"
    )
    env = cli_env(HARNESS_PLUGINS="")  # the installed plugins only (the test plugin imports torch)
    out = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120
    )
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harness: error: ") and said in lines[0], out.stderr
    assert out.stdout.strip() == "no torch"


def test_a_calibrate_action_of_a_plugin_is_not_checked_for_it():
    from harness.cli import _preflighted, build_parser

    parser = build_parser()
    # calibrate frame writes the frame file a lab file may already name: nothing to check yet
    frame = parser.parse_args(["calibrate", "frame", "--robot", "i-support-hw", "--out", "new-frame.toml"])
    delta = parser.parse_args(["calibrate", "delta-m", "--robot", "i-support", "--scenario", "payload-25g"])
    assert not _preflighted(frame) and _preflighted(delta)


PREFLIGHT_PLUGIN = """
from dataclasses import dataclass
from harness import RobotRecord, Settings, hookimpl, setting

@dataclass(frozen=True)
class Older(Settings):
    noise_mm: float = setting(0.1, "noise", ge=0, le=10)

    def preflight(self, robot):  # a method of that name with another meaning: not called
        raise RuntimeError("called")

@dataclass(frozen=True)
class Raises(Settings):
    noise_mm: float = setting(0.1, "noise", ge=0, le=10)

    def preflight(self):
        raise RuntimeError("the check itself broke")

@hookimpl
def harness_robots():
    twin = "harness_plugins.robots.twins:ISupportTwin"
    return [
        RobotRecord("older-arm", twin, "x", "1", settings=Older),
        RobotRecord("raising-arm", twin, "x", "1", settings=Raises),
    ]
"""


def test_a_preflight_that_takes_arguments_is_not_called_and_one_that_raises_is_one_plugin_error(tmp_path, monkeypatch):
    from harness import PluginError, argtypes, plugins

    (tmp_path / "preflight_plugin.py").write_text(PREFLIGHT_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("HARNESS_PLUGINS", "preflight_plugin")
    plugins.reset_registry()
    try:
        argtypes.check_plugins(robot="older-arm")
        with pytest.raises(
            PluginError, match="its settings' preflight\\(\\) raised RuntimeError: the check itself broke"
        ):
            argtypes.check_plugins(robot="raising-arm")
        argtypes.check_plugins(robot="raising-arm", machine=False)  # a remote executor: not this machine's
    finally:
        plugins.reset_registry()
