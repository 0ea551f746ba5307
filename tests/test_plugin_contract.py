"""Broken third-party plugins: each gets one line naming the plugin and the fix, never a traceback."""

from __future__ import annotations

import textwrap

import pytest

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
