"""Training on the arm, through the simulated rig, with tiny settings: ``ik`` and ``id`` babble
statically and (``id``) play their splines one episode each, resumably; ``trpo`` babbles and
trains in the simulator learned from the arm's data, which is a simulation, not hardware."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_env, sigint_default
from test_bad_inputs import one_line_exit_2

from harness import NOMINAL, datasets, plugins, runner, setting, training
from harness import trajectories as trajs
from harness.artifacts import Cache
from harness_plugins.controllers.openloop import IDController, IKController
from harness_plugins.controllers.settings import IDControllerSettings, IKControllerSettings
from harness_plugins.hardware.rig import Rig, RigOptions

HARNESS = [sys.executable, "-m", "harness.cli"]
# reset_settle_s: the rig's twin comes to rest in well under a second (the reset waits for it anyway).
ARM = {"reset_settle_s": 0.3, "overrun_ms": 60.0, "command_jitter_ms": 60.0}


# The smallest settings the controllers allow take minutes of the arm's time (100 static
# samples after 2 s each, 20 splines): these subclasses lower only those bounds and the
# settle, so that the pipeline itself is what runs. 60 samples: three of the IK split's
# blocks of 20, one each for training, validation and test.
@dataclass(frozen=True)
class TinyIKSettings(IKControllerSettings):
    static_samples: int = setting(60, "static babbling samples", ge=1, le=1000)


@dataclass(frozen=True)
class TinyIDSettings(IDControllerSettings):
    static_samples: int = setting(60, "static babbling samples", ge=1, le=1000)
    trajectories: int = setting(4, "splines played", ge=3, le=1000)
    test_trajectories: int = setting(1, "splines held out", ge=1, le=1000)


class TinyIK(IKController):
    Settings = TinyIKSettings
    settle_s = 0.3


class TinyID(IDController):
    Settings = TinyIDSettings
    settle_s = 0.3


@pytest.fixture
def rig():
    r = Rig(RigOptions()).start()
    yield r
    r.close()


def arm_factory(rig: Rig):
    config = {**rig.robot_settings(), **ARM}
    return lambda: plugins.instantiate(plugins.get_robot("i-support-hw"), config)


def _confirmed(asked: list[str]):
    def confirm(name: str) -> bool:
        asked.append(name)
        return True

    return confirm


def _run_case(rig: Rig, controller, tmp_path: Path) -> dict[str, float]:
    robot = arm_factory(rig)()
    try:
        traj = trajs.build("circle-v1", robot.spec, {"laps": 1, "points_per_lap": 12}, lead_in_s=0.3)
        return runner.run_case(robot, controller, traj, seed=0, scenario=NOMINAL, log_path=tmp_path / "c.mcap")[1]
    finally:
        robot.close()


@pytest.mark.slow
def test_babbling_does_not_wait_for_the_disk(rig, tmp_path, monkeypatch):
    """A flush's fsync took 0.1-0.5 s under load, and a babbling step came 1.1 s late: the
    box's 500 ms watchdog vented the arm mid-collection."""
    import os
    import time

    real = os.fsync

    def slow_disk(fd: int) -> None:
        time.sleep(0.8)
        real(fd)

    monkeypatch.setattr(os, "fsync", slow_disk)
    out = tmp_path / "dyn.mcap"
    datasets.collect(arm_factory(rig)(), "dynamic", 120, out, flush_every=50, progress=False)
    assert not rig.box.events("trip") and len(rig.box.events("set")) == 120
    assert len(datasets.load(out)) == 120


@pytest.mark.slow
def test_ik_trains_on_the_arm_with_its_confirmation(rig, tmp_path):
    factory = arm_factory(rig)
    spec = factory().spec
    controller, asked = TinyIK(ik_epochs=20), []
    with pytest.raises(Exception, match="ask for it explicitly with --train"):
        training.ensure(controller, "ik", {}, spec, factory, allow_hardware=False, progress=False)
    assert b"S " not in bytes(rig.box.received)  # refused before the arm moved
    art = training.ensure(controller, "ik", {}, spec, factory, allow_hardware=True, confirm=_confirmed(asked))
    assert asked == ["i-support-hw"]
    static = datasets.load(art / "static.mcap")
    assert static.spec.hardware and static.spec.name == "i-support-hw" and set(static.chain.tolist()) == {0}
    assert len(static) == 60 and len(rig.box.events("set")) == 60 * 3  # each reading after 3 held steps
    assert not rig.box.events("trip")
    metrics = _run_case(rig, controller, tmp_path)
    assert np.isfinite(metrics["e_mean_mm"])


@pytest.mark.slow
def test_id_trains_on_the_arm_one_spline_per_episode_and_resumes_where_it_stopped(rig, tmp_path):
    factory = arm_factory(rig)
    spec = factory().spec
    controller = TinyID(ik_epochs=20, id_epochs=5)
    built: list = []

    def interrupting():  # the spline playing (the second robot) is interrupted in its second spline
        robot = factory()
        built.append(robot)
        if len(built) == 2:
            step, calls = robot._step, []

            def counted(a):
                calls.append(1)
                if len(calls) == 70:
                    raise KeyboardInterrupt
                return step(a)

            robot._step = counted
        return robot

    with pytest.raises(KeyboardInterrupt):
        training.ensure(controller, "id", {}, spec, interrupting, allow_hardware=True, confirm=lambda _: True)
    key = training.artifact_key("id", {}, spec, 0)
    work = Cache().workdir(key)
    assert (work / "static.done").exists() and not (work / "trajectories.mcap").exists()
    kept = sorted(p.name for p in (work / "trajectories.mcap.played").iterdir())
    assert kept == ["00000.npz"]  # the first spline was kept; the interrupted one was not
    first_len = len(np.load(work / "trajectories.mcap.played" / "00000.npz")["actuation"])
    sets_before = len(rig.box.events("set"))

    art = training.ensure(controller, "id", {}, spec, factory, allow_hardware=True, confirm=lambda _: True)
    played = datasets.load(art / "trajectories.mcap")
    lengths = [int((played.chain == c).sum()) for c in range(4)]
    assert played.spec.hardware and sorted(set(played.chain.tolist())) == [0, 1, 2, 3]
    assert lengths[0] == first_len
    # only the three splines not yet played moved the arm again; no static babbling twice
    assert len(rig.box.events("set")) - sets_before == sum(lengths[1:])
    assert not (art / "trajectories.mcap.played").exists() and not rig.box.events("trip")
    assert np.isfinite(_run_case(rig, controller, tmp_path)["e_mean_mm"])


@pytest.mark.slow
def test_trpo_trains_on_the_arm_from_the_command_line(rig, tmp_path, capsys):
    sets = [a for k, v in {**rig.robot_settings(), **ARM}.items() for a in ("--robot-set", f"{k}={v}")]
    small = ["samples=150", "fm_epochs=2", "steps=128", "steps_per_batch=64", "n_envs=4"]
    argv = ["train", "--controller", "trpo", "--robot", "i-support-hw", *sets, *[f"--set={s}" for s in small]]
    one_line_exit_2(capsys, argv, "ask for it explicitly with --train")
    one_line_exit_2(capsys, [*argv, "--train"], "was not confirmed (pass --yes")  # no terminal to ask on
    assert b"S " not in bytes(rig.box.received)
    cache = tmp_path / "cache"
    out = subprocess.run(
        [*HARNESS, *argv, "--train", "--yes", "--quiet"],
        env=cli_env(HARNESS_CACHE_DIR=str(cache)),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert len(rig.box.events("set")) == 150 and not rig.box.events("trip")  # Alg. 2 at 10 Hz, one chain
    (entry,) = Cache(cache).entries()
    art = Path(entry["path"])
    assert entry["robot_spec"]["hardware"]  # the artifact is for the arm
    from harness_plugins.robots.lstm_sim import LSTMSimulator

    sim = LSTMSimulator(model=str(art / "fm-lstm"), simple=str(art / "fm-ann"))
    assert not sim.spec.hardware and sim.spec.extra["hardware_arm"] == "i-support-hw"  # a simulation of it
    assert tuple(sim.reset(batch_size=32).shape) == (32, 1, 3)
    controller = runner.make_controller("trpo", {})
    controller.load(art)
    assert np.isfinite(_run_case(rig, controller, tmp_path)["e_mean_mm"])  # and it drives the arm


@pytest.mark.slow
def test_sigterm_to_a_training_on_the_arm_vents_and_exits_143(rig, tmp_path):
    """The README's exit codes hold while a training babbles on the arm: SIGTERM is 143 (Ctrl-C 130)."""
    from test_hardware_cli import wait_for

    sets = [a for k, v in {**rig.robot_settings(), **ARM}.items() for a in ("--robot-set", f"{k}={v}")]
    small = ["samples=150", "fm_epochs=2", "steps=128", "steps_per_batch=64", "n_envs=4"]
    argv = ["train", "--controller", "trpo", "--robot", "i-support-hw", *sets, *[f"--set={s}" for s in small]]
    proc = subprocess.Popen(
        [*HARNESS, *argv, "--train", "--yes", "--quiet"],
        env=cli_env(HARNESS_CACHE_DIR=str(tmp_path / "cache")),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=sigint_default,
    )
    try:
        wait_for(lambda: len(rig.box.events("set")) > 30, what="the babbling to command the arm")
        n_events = len(rig.box.events())
        proc.send_signal(signal.SIGTERM)
        t_sig = time.monotonic()
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("harness: terminated; finished steps are kept in the cache") and "Traceback" not in err, err
    vent = next(e for e in rig.box.events()[n_events:] if e.kind == "vent")
    assert vent.t - t_sig < 0.2 and rig.box.logic.outputs == [0, 0, 0]
    assert not [e for e in rig.box.events("trip") if e.t >= t_sig]  # vented by the harness, not its watchdog
