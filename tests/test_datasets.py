from dataclasses import replace

import numpy as np
import pytest
import torch

import harness
from harness import UserError, datasets
from harness_testplugin import GAIN, REST, LagArm


def test_dynamic_babbling_follows_alg_2_and_aligns_tau_t_with_x_t(tmp_path):
    out = datasets.collect(LagArm(alpha=0.6), "dynamic", 600, tmp_path / "d.mcap", seed=1, chains=3, progress=False)
    ds = datasets.load(out)
    assert len(ds) == 600 and ds.meta["algorithm"] == "dynamic" and ds.meta["params"]["n_chains"] == 3
    assert ds.meta["params"]["delta"] == 0.1
    assert ds.actuation.min() >= 0 and ds.actuation.max() <= 100
    for sl in ds.chains():
        a, x = ds.actuation[sl], ds.tip[sl]
        assert np.abs(np.diff(a, axis=0)).max() <= 10.0 + 1e-9  # |delta tau| <= 10 % of the range
        np.testing.assert_allclose(x[0], REST)  # x_0 is read before tau_0 acts
        # tau_t applied at x_t leads to x_{t+1}: the test arm's own law, exactly
        goal = np.asarray(REST) + (a[:-1] / 100.0) @ GAIN.T
        np.testing.assert_allclose(x[1:], x[:-1] + 0.6 * (goal - x[:-1]), atol=1e-12)


def test_dynamic_babbling_defaults_to_the_step_the_robot_declares(tmp_path):
    """A robot that declares a babbling step (the realistic twins: §6.1's 20 %) babbles
    dynamically at that step unless told otherwise; static babbling keeps 10 %."""
    arm = LagArm(alpha=0.6)
    arm.spec = replace(arm.spec, babbling_delta=0.3)
    out = datasets.collect(arm, "dynamic", 300, tmp_path / "d.mcap", seed=1, chains=1, progress=False)
    ds = datasets.load(out)
    assert ds.meta["params"]["delta"] == 0.3
    steps = np.abs(np.diff(ds.actuation, axis=0))
    assert steps.max() <= 30.0 + 1e-9 and steps.max() > 20.0  # U(-30, 30): some step beyond 20 % of the range
    assert datasets.default_delta(arm.spec, "static") == datasets.DEFAULT_DELTA == 0.1
    given = datasets.collect(arm, "dynamic", 30, tmp_path / "g.mcap", seed=1, chains=1, delta=0.05, progress=False)
    assert datasets.load(given).meta["params"]["delta"] == 0.05


def test_the_step_declared_the_contract_1_9_way_is_still_read_with_a_warning():
    """Before contract 1.10 the step was the ``delta`` of ``training_defaults["trpo"]``."""
    spec = replace(LagArm(alpha=0.6).spec, name="old-arm", training_defaults={"trpo": {"delta": 0.25}})
    datasets._warned_legacy.discard("old-arm")  # it warns once a process: here, once a test
    assert "babbling_delta" not in spec.to_dict()  # none: the spec reads as before contract 1.10
    assert replace(spec, babbling_delta=0.05).to_dict()["babbling_delta"] == 0.05
    with pytest.warns(harness.PluginDeprecationWarning, match="babbling_delta"):
        assert datasets.default_delta(spec, "dynamic") == 0.25
    assert datasets.default_delta(replace(spec, babbling_delta=0.05), "dynamic") == 0.05  # the new field wins
    assert datasets.default_delta(replace(spec, training_defaults={}), "dynamic") == datasets.DEFAULT_DELTA
    with pytest.raises(ValueError, match="babbling_delta must be in"):
        replace(spec, babbling_delta=0.0)


def test_static_babbling_follows_alg_1(tmp_path):
    out = datasets.collect(LagArm(alpha=0.6), "static", 1000, tmp_path / "s.mcap", seed=0, chains=2, progress=False)
    ds = datasets.load(out)
    for sl in ds.chains():
        a = ds.actuation[sl]
        steps = np.abs(np.diff(a, axis=0)).max(axis=1)
        repositions = np.flatnonzero(steps > 10.0 + 1e-9) + 1
        assert set(repositions) <= {200, 400}  # only the repositioning every 200 actuations jumps
        near_low = np.flatnonzero((a[:-2] < 10.0).any(axis=1))
        for t in near_low:
            i = int(np.argmax(a[t] < 10.0))
            if t + 1 not in (200, 400) and t + 2 not in (200, 400):
                assert a[t + 1, i] >= a[t, i] and a[t + 2, i] >= a[t + 1, i]  # bounce away from the limit
    # the reading comes after the settle pause: it is the equilibrium under tau_t
    goal = np.asarray(REST) + (ds.actuation / 100.0) @ GAIN.T
    assert np.abs(ds.tip - goal).max() < 1e-3
    ex = ds.expanded()
    assert len(ex) == 2 * len(ds) - 2


class DiesAfter(LagArm):
    """A test arm whose operator presses Ctrl-C after ``steps`` steps."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.left = steps

    def _step(self, actuation):
        self.left -= 1
        if self.left < 0:
            raise KeyboardInterrupt
        return super()._step(actuation)


def test_an_interrupted_collection_keeps_its_samples_and_resumes(tmp_path):
    path = tmp_path / "d.mcap"
    with pytest.raises(KeyboardInterrupt):
        datasets.collect(DiesAfter(120), "dynamic", 1000, path, chains=2, flush_every=10, progress=False)
    partial = datasets.load(path)
    # steps 0..120 were written (tau_120 with the x_120 it was sent at) when step 121 died
    assert len(partial) == 2 * 121
    with pytest.raises(UserError, match="--resume"):
        datasets.collect(LagArm(), "dynamic", 1000, path, chains=2, progress=False)
    datasets.collect(LagArm(), "dynamic", 1000, path, chains=2, resume=True, progress=False)
    full = datasets.load(path)
    assert len(full) == 1000
    np.testing.assert_array_equal(full.actuation[:121], partial.actuation[:121])
    # the restart is recorded as new chains: 2 before the interruption, 2 after
    assert [sl.stop - sl.start for sl in full.chains()] == [121, 121, 379, 379]
    for sl in full.chains():
        assert np.abs(np.diff(full.actuation[sl], axis=0)).max() <= 10.0 + 1e-9  # Alg. 2 steps within a chain
        np.testing.assert_allclose(full.tip[sl][0], REST)  # every chain starts at rest
        assert full.actuation[sl][0].max() <= 10.0 + 1e-9  # from zero actuation


def test_an_interrupted_resume_keeps_old_and_new_samples(tmp_path):
    path = tmp_path / "d.mcap"
    with pytest.raises(KeyboardInterrupt):
        datasets.collect(DiesAfter(50), "dynamic", 1000, path, chains=2, flush_every=10, progress=False)
    first = len(datasets.load(path))
    with pytest.raises(KeyboardInterrupt):
        datasets.collect(DiesAfter(50), "dynamic", 1000, path, chains=2, resume=True, flush_every=10, progress=False)
    second = datasets.load(path)
    assert len(second) > first  # what the resumed run collected before dying is on disk too
    datasets.collect(LagArm(), "dynamic", 1000, path, chains=2, resume=True, progress=False)
    assert len(datasets.load(path)) == 1000


def test_a_truncated_file_is_recovered_and_a_foreign_one_refused(tmp_path):
    path = datasets.collect(LagArm(noise_mm=0.1), "dynamic", 4000, tmp_path / "d.mcap", chains=2, progress=False)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(UserError, match="truncated or damaged"):
        datasets.load(cut)
    got = datasets.load(cut, recover=True)
    assert 0 < len(got) < 4000
    foreign = tmp_path / "f.mcap"
    foreign.write_bytes(b"not a dataset at all")
    with pytest.raises(UserError, match="not an MCAP file"):
        datasets.load(foreign)


def test_a_hardware_robot_gets_one_chain(tmp_path):
    class Hw(LagArm):
        def __init__(self):
            super().__init__()
            from dataclasses import replace

            self.spec = replace(self.spec, hardware=True)

    with pytest.raises(UserError, match="one chain"):
        datasets.collect(Hw(), "dynamic", 10, tmp_path / "h.mcap", chains=4, progress=False)
    ds = datasets.load(datasets.collect(Hw(), "dynamic", 10, tmp_path / "h.mcap", progress=False))
    assert ds.meta["params"]["n_chains"] == 1


def test_the_same_seed_gives_the_same_dataset(tmp_path):
    a = datasets.load(
        datasets.collect(LagArm(noise_mm=0.2), "dynamic", 200, tmp_path / "a.mcap", seed=5, progress=False)
    )
    b = datasets.load(
        datasets.collect(LagArm(noise_mm=0.2), "dynamic", 200, tmp_path / "b.mcap", seed=5, progress=False)
    )
    assert a.sha256() == b.sha256()
    assert torch.equal(torch.as_tensor(a.tip), torch.as_tensor(b.tip))


@pytest.mark.parametrize("content", [b"", b"\x89MCAP0\r\n", b"\x89MCAP0\r\n\x01\x02"])
def test_a_collection_killed_before_its_first_sample_resumes_from_scratch(tmp_path, content):
    path = tmp_path / "d.mcap"
    path.write_bytes(content)
    datasets.collect(LagArm(), "dynamic", 100, path, chains=2, resume=True, progress=False)
    assert len(datasets.load(path)) == 100
    other = tmp_path / "notes.mcap"
    other.write_text("my own notes")  # not a collection: never overwritten
    with pytest.raises(UserError):
        datasets.collect(LagArm(), "dynamic", 100, other, chains=2, resume=True, progress=False)
    assert other.read_text() == "my own notes"


def test_a_ctrl_c_while_a_flush_starts_its_sync_still_finishes_the_file(tmp_path, monkeypatch):
    """A KeyboardInterrupt inside the sync thread's start() left an unstarted thread that the
    close then tried to join: a RuntimeError instead of exit 130 (seen once under load)."""
    import threading

    spec = LagArm().spec
    writer = datasets._DatasetWriter(tmp_path / "d.mcap", spec, {"format": datasets.FORMAT}, [0], 100_000_000)
    writer.step(0, np.zeros((1, spec.n_actuators)), np.zeros((1, spec.n_points, 3)), 0.0)

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(threading.Thread, "start", interrupted)
    with pytest.raises(KeyboardInterrupt):
        writer.flush()
    monkeypatch.undo()
    writer.close()  # no thread to join, and the file is finished
    assert (tmp_path / "d.mcap").stat().st_size > 0
