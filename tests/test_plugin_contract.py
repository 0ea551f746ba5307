"""Broken third-party plugins: each gets one line naming the plugin and the fix, never a traceback."""

from __future__ import annotations

import textwrap

import pytest

import harness
from harness import PluginError, UserError, plugins
from harness.cli import main


def _plugin(monkeypatch, tmp_path, name: str, body: str) -> None:
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("HARNESS_PLUGINS", f"harness_testplugin,{name}")
    plugins.reset_registry()


HEAD = "from harness import RobotRecord, ControllerRecord, ModelRecord, hookimpl\n"


def test_a_misspelt_hook_names_its_module(monkeypatch, tmp_path):
    _plugin(monkeypatch, tmp_path, "typo_plugin", HEAD + "@hookimpl\ndef harness_robot():\n    return []\n")
    with pytest.raises(PluginError, match="plugin 'typo_plugin' .*harness_robot.*known hooks: .*harness_robots"):
        plugins.registry()


def test_a_forgotten_hookimpl_is_not_silently_ignored(monkeypatch, tmp_path):
    _plugin(monkeypatch, tmp_path, "bare_plugin", HEAD + "def harness_robots():\n    return []\n")
    with pytest.raises(PluginError, match="harness_robots in bare_plugin is not marked @harness.hookimpl"):
        plugins.registry()


def test_a_hook_that_raises_names_the_plugin(monkeypatch, tmp_path):
    body = HEAD + "@hookimpl\ndef harness_robots():\n    raise KeyError('oops')\n"
    _plugin(monkeypatch, tmp_path, "raising_hook", body)
    with pytest.raises(PluginError, match="plugin 'raising_hook': its harness_robots hook raised KeyError"):
        plugins.registry()


@pytest.mark.parametrize(
    "factory, needle",
    [
        ("'no_such_module.arm:Arm'", "cannot load its factory 'no_such_module.arm:Arm' (ModuleNotFoundError"),
        ("'harness_testplugin:NoSuchArm'", "cannot load its factory 'harness_testplugin:NoSuchArm' (AttributeError"),
        ("boom", "its factory raised ValueError: bad wiring (plugins refuse bad settings with harness.UserError)"),
    ],
)
def test_a_factory_typo_or_a_raising_factory_is_one_line_exit_2(monkeypatch, tmp_path, capsys, factory, needle):
    body = HEAD + textwrap.dedent(
        f"""
        def boom():
            raise ValueError("bad wiring")

        @hookimpl
        def harness_robots():
            return [RobotRecord("broken-arm", {factory}, "broken", "1")]
        """
    )
    name = f"broken_factory_{abs(hash(factory))}"  # a module of its own per case (imports are cached)
    _plugin(monkeypatch, tmp_path, name, body)
    code = main(["run", "suite", "--controller", "test-inverse", "--robot", "broken-arm"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"robot 'broken-arm' (plugin {name})" in err[0], err
    assert needle in err[0], err[0]


def test_a_declared_capability_the_class_lacks_is_refused_when_built(monkeypatch, tmp_path):
    body = HEAD + textwrap.dedent(
        """
        @hookimpl
        def harness_robots():
            return [RobotRecord("liar-arm", "harness_testplugin:LagArm", "x", "1", ("sample_reachable",))]
        """
    )
    _plugin(monkeypatch, tmp_path, "liar_plugin", body)
    with pytest.raises(PluginError, match="declares capability 'sample_reachable' but LagArm has no sample_reachable"):
        plugins.instantiate(plugins.get_robot("liar-arm"))


def test_a_collision_names_the_entry_points_to_disable(monkeypatch, tmp_path):
    body = HEAD + "@hookimpl\ndef harness_robots():\n    return [RobotRecord('test-arm', 'x:y', 'again', '1')]\n"
    _plugin(monkeypatch, tmp_path, "twin_plugin", body)
    with pytest.raises(PluginError) as info:
        plugins.registry()
    msg = str(info.value)
    assert "plugin 'harness_testplugin'" in msg and "plugin 'twin_plugin'" in msg
    assert "HARNESS_DISABLED_PLUGINS=twin_plugin" in msg


def test_a_model_with_the_documented_interface_only_gets_one_line_from_fit(monkeypatch, tmp_path, capsys):
    """A model that implements fit/predict/save/load but leaves ``meta`` empty."""
    body = HEAD + textwrap.dedent(
        """
        from harness import Model

        class Bare(Model):
            kind = "bare"

            def __init__(self):
                self.meta = {}

            def fit(self, dataset, progress=None):
                return self

            def predict(self, batch):
                return batch

            def save(self, directory):
                pass

        @hookimpl
        def harness_models():
            return [ModelRecord("bare-model", Bare, "a model with no test errors", "1")]
        """
    )
    _plugin(monkeypatch, tmp_path, "bare_model", body)
    data = tmp_path / "d.mcap"
    assert main(["collect", "dynamic", "--robot", "test-arm", "--samples", "100", "--out", str(data), "--quiet"]) == 0
    capsys.readouterr()
    code = main(["fit", "bare-model", "--data", str(data), "--out", str(tmp_path / "m"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "model 'bare-model': model.meta['test'] must be" in err[0], err
    assert not (tmp_path / "m").exists()


def test_a_controller_gets_the_lead_in_length(tmp_path):
    from harness import suite
    from harness.runner import RunRequest, run
    from harness_testplugin import InverseController

    seen = []

    class Recorder(InverseController):
        def reset(self, spec, trajectory, seed=0, *, n_lead_in=0):
            seen.append((len(trajectory), n_lead_in))
            super().reset(spec, trajectory, seed, n_lead_in=n_lead_in)

    from harness import ControllerRecord, hookimpl

    class Extra:
        @hookimpl
        def harness_controllers(self):
            return [ControllerRecord("recorder", Recorder, "records reset", "1")]

    plugins.registry().pm.register(Extra(), name="extra")
    plugins.registry().__init__(plugins.registry().pm, {})  # re-index with the extra plugin
    req = RunRequest(suite=suite.load("standard"), controller="recorder", robot="test-arm")
    run(req, tmp_path / "r", progress=False)
    assert seen == [(230, 30)] * 3  # 3 s of lead-in at 10 Hz before 2 laps of 100 points


def test_settings_errors_are_user_errors_naming_the_plugin():
    with pytest.raises(UserError, match="controller trpo setting max_kl must be a number > 0"):
        plugins.instantiate(plugins.get_controller("trpo"), {"max_kl": -1})


def test_result_hooks_see_every_case_and_a_failing_hook_loses_nothing(monkeypatch, tmp_path, capsys):
    body = HEAD + textwrap.dedent(
        """
        SEEN = []

        @hookimpl
        def harness_case_finished(result, run_dir):
            SEEN.append((result.trajectory, result.status, (run_dir / "results.csv").is_file()))

        @hookimpl
        def harness_run_finished(run_dir, results):
            SEEN.append(("done", len(results)))
            raise ConnectionError("tracker down")
        """
    )
    _plugin(monkeypatch, tmp_path, "tracker_plugin", body)
    code = main(["run", "suite", "--controller", "test-inverse", "--robot", "test-arm", "--out", str(tmp_path / "r"),
                 "--quiet", "--no-plots"])  # fmt: skip
    import tracker_plugin

    assert code == 0
    assert tracker_plugin.SEEN == [(t, "ok", True) for t in ("circle-v1", "infinity-v1", "star-v1")] + [("done", 3)]
    warning = "plugin 'tracker_plugin': harness_run_finished raised ConnectionError: tracker down"
    assert warning in capsys.readouterr().err


def test_a_record_name_must_be_an_id_and_a_broken_settings_path_does_not_hide_the_listing(monkeypatch, tmp_path):
    body = HEAD + "@hookimpl\ndef harness_robots():\n    return [RobotRecord('Bad_Name', 'x:y', 'bad', '1')]\n"
    _plugin(monkeypatch, tmp_path, "badname_plugin", body)
    with pytest.raises(PluginError, match="'Bad_Name' is not a lowercase-hyphen id"):
        plugins.registry()
    record = "RobotRecord('ok-arm', 'x:y', 'ok', '1', settings='no.such:Set')"
    body = HEAD + f"@hookimpl\ndef harness_robots():\n    return [{record}]\n"
    _plugin(monkeypatch, tmp_path, "badsettings_plugin", body)
    rows = {r["name"]: r for r in plugins.listing()}
    assert "cannot load its settings 'no.such:Set'" in rows["ok-arm"]["error"] and rows["test-arm"]["settings"]


def test_a_suite_whose_file_is_not_shipped_names_the_plugin_and_the_fix(monkeypatch, tmp_path, capsys):
    (tmp_path / "shipper").mkdir()
    (tmp_path / "shipper" / "__init__.py").write_text(
        HEAD.replace("RobotRecord", "SuiteRecord")
        + "@hookimpl\ndef harness_suites():\n    return [SuiteRecord('lost', 'shipper:suites/lost.toml', 'x', '1')]\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("HARNESS_PLUGINS", "harness_testplugin,shipper")
    plugins.reset_registry()
    assert main(["suites"]) == 0
    out = capsys.readouterr().out
    assert "lost: BROKEN: suite 'lost' (plugin shipper): 'suites/lost.toml' is not in package 'shipper'" in out
    assert "package-data" in out and "standard:" in out


# --------------------------------------------------------------------------- the versioned contract


@pytest.mark.parametrize(
    "text, inside",
    [(">=1.0,<2", True), (">=1.3, <2", True), ("~=1.5", True), ("==1.*", True), (">1", True), ("==1.5", True),
     (">=1.6", False), ("<1.5", False), ("~=1.6", False), ("!=1.*", False), (">=2", False)],
)  # fmt: skip
def test_a_contract_range_is_read_as_comparisons_of_major_minor(text, inside):
    assert plugins.contract_allows(text, "1.5") is inside


@pytest.mark.parametrize("text", [">>1", "1.2", "~=1", ">=1.*", ">=1,", "<2.0.1"])
def test_a_contract_range_that_does_not_parse_says_why(text):
    with pytest.raises(ValueError):
        plugins.contract_allows(text, "1.5")


def test_a_plugin_written_for_another_contract_is_refused_at_load_in_one_line(monkeypatch, tmp_path, capsys):
    import harness

    record = "RobotRecord('future-arm', 'harness_testplugin:LagArm', 'x', '1', contract='>=2.0,<3')"
    _plugin(monkeypatch, tmp_path, "future_plugin", HEAD + f"@hookimpl\ndef harness_robots():\n    return [{record}]\n")
    assert main(["plugins"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "plugin 'future_plugin'" in err[0]
    assert "robot 'future-arm' is written for harness contract >=2.0,<3" in err[0]
    assert f"this harness has contract {harness.CONTRACT_VERSION}" in err[0]
    assert "HARNESS_DISABLED_PLUGINS=future_plugin" in err[0]


def test_a_malformed_contract_range_is_refused_naming_the_record(monkeypatch, tmp_path):
    record = "ControllerRecord('odd-ctl', 'harness_testplugin:InverseController', 'x', '1', contract='1.x')"
    body = HEAD + f"@hookimpl\ndef harness_controllers():\n    return [{record}]\n"
    _plugin(monkeypatch, tmp_path, "odd_plugin", body)
    with pytest.raises(PluginError, match=r"controller 'odd-ctl': contract '1.x' is not a range .*'>=1.3,<2'"):
        plugins.registry()


def test_a_declared_range_that_holds_loads_and_is_listed(monkeypatch, tmp_path, capsys):
    # contract is keyword only: the fields plugins pass by position keep their places
    record = "RobotRecord('ranged-arm', 'harness_testplugin:LagArm', 'x', '1', ('static_inverse',), contract='~=1.5')"
    _plugin(monkeypatch, tmp_path, "ranged_plugin", HEAD + f"@hookimpl\ndef harness_robots():\n    return [{record}]\n")
    row = plugins.describe(plugins.get_robot("ranged-arm"))
    assert row["capabilities"] == ["static_inverse"] and row["settings"] is None
    assert (row["contract"], row["harness_contract"]) == ("~=1.5", harness.CONTRACT_VERSION)
    assert plugins.describe(plugins.get_robot("test-arm"))["contract"] is None
    assert main(["plugins", "show", "ranged-arm"]) == 0
    assert f"contract: written for ~=1.5; this harness has {harness.CONTRACT_VERSION}" in capsys.readouterr().out


def test_version_and_listing_name_the_contract(capsys):
    import json

    import harness

    with pytest.raises(SystemExit):
        main(["--version"])
    version = capsys.readouterr().out.strip()
    assert version == f"harness {harness.__version__} (plugin contract {harness.CONTRACT_VERSION})"
    assert main(["plugins"]) == 0
    assert (
        capsys.readouterr().out.splitlines()[0]
        == f"harness {harness.__version__}, plugin contract {harness.CONTRACT_VERSION}"
    )
    assert main(["plugins", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["harness_contract"] for r in rows} == {harness.CONTRACT_VERSION} and all("contract" in r for r in rows)


# --------------------------------------------------------------------------- older forms, adapted

OLD_CONTROLLERS = HEAD + textwrap.dedent(
    """
    from pathlib import Path

    import numpy as np
    import torch

    from harness import Controller
    from harness_testplugin import GAIN, REST

    SEEN = []


    class OldReset(Controller):
        # contract 1.0: no n_lead_in
        def reset(self, spec, trajectory, seed=0):
            SEEN.append(("reset", len(trajectory), seed))
            self._plan = np.clip(np.linalg.solve(GAIN, (trajectory - np.array(REST)).T).T * 100.0, 0, 100)
            self._t = 0

        def act(self, obs, target_next):
            self._t += 1
            return torch.as_tensor(self._plan[self._t - 1][None, :])


    class OldTrainable(OldReset):
        # contract 1.0: trainable by its methods, its settings passed to fit as config
        def __init__(self, gain=1.0):
            self.gain = gain

        def fit(self, robot_factory, config, *, seed, workdir):
            SEEN.append(("fit", dict(config), seed))
            robot_factory().close()
            (Path(workdir) / "weights.txt").write_text(str(config.get("gain", 1.0)))
            return {"trained": True}

        def load(self, artifact_dir):
            SEEN.append(("load", (Path(artifact_dir) / "weights.txt").read_text()))


    class ProgressTrainable(OldTrainable):
        # contract 1.1: the same, with progress
        def fit(self, robot_factory, config, *, seed, workdir, progress):
            SEEN.append(("progress", progress))
            return super().fit(robot_factory, config, seed=seed, workdir=workdir)


    @hookimpl
    def harness_controllers():
        return [
            ControllerRecord("old-reset", OldReset, "contract 1.0 reset", "1"),
            ControllerRecord("old-trainable", OldTrainable, "contract 1.0 training", "1"),
            ControllerRecord("progress-trainable", ProgressTrainable, "contract 1.1 training", "1"),
        ]
    """
)


def _deprecations(record) -> list[str]:
    from harness import PluginDeprecationWarning

    return [str(w.message) for w in record if issubclass(w.category, PluginDeprecationWarning)]


def test_a_controller_whose_reset_takes_no_lead_in_runs_with_one_warning_naming_its_plugin(monkeypatch, tmp_path):
    import warnings

    from harness import suite
    from harness.runner import RunRequest, run

    _plugin(monkeypatch, tmp_path, "old_ctl_a", OLD_CONTROLLERS)
    req = RunRequest(suite=suite.load("standard"), controller="old-reset", robot="test-arm")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, results = run(req, tmp_path / "r", progress=False)
        run(req, tmp_path / "r2", progress=False)  # built again: the plugin was told already
    assert [r.status for r in results] == ["ok"] * 3
    import old_ctl_a

    assert [s[:2] for s in old_ctl_a.SEEN] == [("reset", 230)] * 6  # called without n_lead_in
    told = _deprecations(caught)
    assert len(told) == 1, told
    assert told[0].startswith("plugin 'old_ctl_a' (controller 'old-reset', class OldReset): Controller.reset(")
    assert "n_lead_in" in told[0] and "contract 2.0" in told[0]


def test_the_kit_checks_an_old_reset_controller_made_in_a_plugins_own_tests(monkeypatch, tmp_path):
    from harness import PluginDeprecationWarning
    from harness.testing import check_controller
    from harness_testplugin import arm_spec

    _plugin(monkeypatch, tmp_path, "old_ctl_b", OLD_CONTROLLERS)
    import old_ctl_b

    with pytest.warns(PluginDeprecationWarning, match=r"controller OldReset \(old_ctl_b\): Controller.reset"):
        check_controller(old_ctl_b.OldReset(), arm_spec())
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginDeprecationWarning)  # once per plugin: no second warning
        check_controller(old_ctl_b.OldReset(), arm_spec())


@pytest.mark.parametrize("name, progress", [("old-trainable", None), ("progress-trainable", False)])
def test_an_old_trainable_controller_is_trained_with_its_settings_as_config(monkeypatch, tmp_path, name, progress):
    import warnings

    from harness import suite
    from harness.runner import RunRequest, run

    module = f"old_ctl_{name.replace('-', '_')}"
    _plugin(monkeypatch, tmp_path, module, OLD_CONTROLLERS)
    req = RunRequest(
        suite=suite.load("standard"), controller=name, robot="test-arm", controller_config={"gain": 2.0}, seeds=(4,)
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, results = run(req, tmp_path / "r", progress=False)
    assert [r.status for r in results] == ["ok"] * 3
    seen = __import__(module).SEEN
    assert ("fit", {"gain": 2.0}, 4) in seen and ("load", "2.0") in seen
    assert (("progress", False) in seen) == (progress is not None)
    told = _deprecations(caught)
    assert len(told) == 3, told  # reset, not a TrainableController, fit with config
    assert any("does not subclass harness.TrainableController" in t for t in told)
    assert any("takes the controller's settings as config" in t for t in told)


def test_a_controller_of_the_current_contract_gets_no_warning(tmp_path):
    import warnings

    from harness import suite
    from harness.runner import RunRequest, run

    req = RunRequest(suite=suite.load("standard"), controller="test-inverse", robot="test-arm")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run(req, tmp_path / "r", progress=False)
    assert _deprecations(caught) == []


OLD_MODELS = HEAD + textwrap.dedent(
    """
    import json
    from pathlib import Path

    from harness import Model

    SEEN = []


    class OldModel(Model):
        # contract 1.0: fit(dataset, config, progress), no meta
        kind = "ik"

        def __init__(self, ridge=0.0):
            self.ridge = ridge

        def fit(self, dataset, config, progress=None):
            SEEN.append((type(self).__name__, dict(config), progress, len(dataset)))
            return self

        def predict(self, batch):
            return batch

        def save(self, directory):
            Path(directory).mkdir(parents=True, exist_ok=True)
            (Path(directory) / "ridge.json").write_text(json.dumps(self.ridge))

        @classmethod
        def load(cls, directory):
            return cls(json.loads((Path(directory) / "ridge.json").read_text()))


    class OptionalConfig(OldModel):
        # contract 1.1: config optional
        def fit(self, dataset, config=None, progress=None):
            return super().fit(dataset, config or {"given": False}, progress)


    @hookimpl
    def harness_models():
        return [
            ModelRecord("old-model", OldModel, "contract 1.0", "1"),
            ModelRecord("optional-config-model", OptionalConfig, "contract 1.1", "1"),
        ]
    """
)


@pytest.fixture(scope="module")
def arm_data(tmp_path_factory):
    """A small dynamic dataset of the test arm."""
    from harness import datasets
    from harness_testplugin import LagArm

    out = tmp_path_factory.mktemp("data") / "d.mcap"
    datasets.collect(LagArm(), "dynamic", 100, out, progress=False)
    return out


@pytest.mark.parametrize("name", ["old-model", "optional-config-model"])
def test_an_old_model_is_fitted_with_its_settings_and_saved_without_meta(monkeypatch, tmp_path, capsys, name, arm_data):
    module = f"old_model_{name.replace('-', '_')}"
    _plugin(monkeypatch, tmp_path, module, OLD_MODELS)
    with pytest.warns(DeprecationWarning) as caught:
        code = main(["fit", name, "--data", str(arm_data), "--out", str(tmp_path / "m"), "--set=ridge=0.5", "--quiet"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "held-out test split" in out.out and (tmp_path / "m" / "ridge.json").read_text() == "0.5"
    klass = "OldModel" if name == "old-model" else "OptionalConfig"
    assert __import__(module).SEEN == [(klass, {"ridge": 0.5}, False, 100)]
    told = _deprecations(caught)
    assert len(told) == 2 and any("sets no meta" in t for t in told), told
    assert any("Model.fit(dataset, config, progress)" in t for t in told)
    assert main(["plugins", "check", name, "--data", str(arm_data)]) == 0
    assert capsys.readouterr().out.splitlines() == [f"{name}: ok"]


@pytest.mark.slow
def test_warnings_follow_python_s_own_switches(tmp_path):
    import os
    import subprocess
    import sys

    from conftest import cli_env

    (tmp_path / "old_ctl_cli.py").write_text(OLD_CONTROLLERS)
    env = cli_env(HARNESS_PLUGINS="harness_testplugin,old_ctl_cli", HARNESS_CACHE_DIR=str(tmp_path / "cache"))
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env["PYTHONPATH"]])
    env.pop("PYTHONWARNINGS", None)
    cmd = [sys.executable, "-m", "harness.cli", "plugins", "check", "old-reset", "--robot", "test-arm"]
    shown = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert shown.returncode == 0 and shown.stdout == "old-reset: ok\n", shown.stderr
    assert shown.stderr.count("PluginDeprecationWarning: plugin 'old_ctl_cli' (controller 'old-reset'") == 1
    quiet = subprocess.run(cmd, capture_output=True, text=True, env={**env, "PYTHONWARNINGS": "ignore"}, timeout=300)
    assert quiet.returncode == 0 and "PluginDeprecationWarning" not in quiet.stderr
