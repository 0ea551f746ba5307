import pickle

import pytest
import torch

from harness import UserError
from harness.artifacts import Cache, cache_key, check_spec, load_tensors, save_tensors


def test_tensors_round_trip(tmp_path):
    save_tensors(tmp_path / "w.pt", {"a": torch.arange(4.0), "b": torch.eye(2)})
    got = load_tensors(tmp_path / "w.pt")
    assert torch.equal(got["a"], torch.arange(4.0)) and torch.equal(got["b"], torch.eye(2))


class _Evil:
    def __reduce__(self):
        return (print, ("code ran",))


def test_loading_never_unpickles_code(tmp_path):
    p = tmp_path / "evil.pt"
    with open(p, "wb") as f:
        pickle.dump({"a": _Evil()}, f, protocol=2)
    with pytest.raises(UserError, match="not a safe tensor file"):
        load_tensors(p)
    with pytest.raises(TypeError):
        save_tensors(tmp_path / "x.pt", {"a": [1, 2]})


def test_cache_key_depends_on_every_input():
    base = dict(kind="controller", name="ik", config={"a": 1}, spec={"name": "r"}, seed=0, versions={"h": "1"})
    k = cache_key(**base)
    assert k == cache_key(**base)
    for field, value in [("config", {"a": 2}), ("spec", {"name": "s"}), ("seed", 1), ("versions", {"h": "2"})]:
        assert cache_key(**{**base, field: value}) != k


def test_a_robots_training_defaults_are_part_of_the_artifact_key():
    """A robot that changes the defaults it gives a controller must not reuse what was trained
    with the old ones; the same settings given explicitly find the same artifact."""
    from dataclasses import replace

    from harness import plugins
    from harness.training import artifact_key

    spec = plugins.instantiate(plugins.get_robot("am-i-support"), {}).spec
    key = artifact_key("trpo", {}, spec, 0)
    trpo = spec.training_defaults["trpo"]
    changed = replace(spec, training_defaults={**spec.training_defaults, "trpo": {**trpo, "steps": 5}})
    assert artifact_key("trpo", {}, changed, 0) != key
    assert artifact_key("trpo", dict(trpo), spec, 0) == key
    assert artifact_key("trpo", {"steps": 5}, spec, 0) == artifact_key("trpo", {}, changed, 0) != key


def _meta(name="ok", seed=0):
    return dict(kind="controller", name=name, config={}, robot_spec={"name": "r"}, seed=seed, versions={"h": "1"})


def _key(meta):
    return cache_key(*(meta[k] for k in ("kind", "name", "config", "robot_spec", "seed", "versions")))


def test_entries_appear_only_when_committed(tmp_path):
    cache = Cache(tmp_path)
    meta = _meta()
    k1 = _key(meta)
    work = cache.workdir(k1)
    (work / "half").write_text("x")  # an interrupted build: not an entry, kept for resuming
    assert cache.get(k1) is None and cache.entries() == []
    assert cache.workdir(k1) == work and (work / "half").exists()
    path = cache.commit(k1, work, meta)
    assert cache.get(k1) == path and not work.exists()
    assert [(e["key"], e["damaged"]) for e in cache.entries()] == [(k1, None)]
    # replacing an entry keeps a complete one at every moment and leaves nothing behind
    again = cache.workdir(k1)
    (again / "new").write_text("y")
    cache.commit(k1, again, meta)
    assert (path / "new").exists() and not (path / "half").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".work", "CACHEDIR.TAG", k1]
    assert cache.clear() == 1 and cache.entries() == []


@pytest.mark.parametrize(
    "damage, fragment",
    [
        (lambda p: (p / "weights").write_text("other"), "weights does not match its hash"),
        (lambda p: (p / "weights").unlink(), "weights is missing"),
        (lambda p: (p / "extra").write_text("x"), "extra is not in SHA256SUMS"),
        (lambda p: (p / "meta.json").write_text('{"robot_spec": "x"}'), "meta.json does not match its hash"),
    ],
)
def test_a_damaged_entry_is_refused_with_the_fix(tmp_path, damage, fragment):
    cache = Cache(tmp_path)
    meta = _meta()
    key = _key(meta)
    work = cache.workdir(key)
    (work / "weights").write_text("w")
    damage(cache.commit(key, work, meta))
    with pytest.raises(UserError, match="harness cache clear") as info:
        cache.get(key)
    assert fragment in str(info.value)
    assert [e["damaged"] for e in cache.entries()] == [cache.check(key)]
    assert cache.remove(key) and cache.get(key) is None


def test_a_meta_json_that_describes_another_entry_is_refused(tmp_path):
    """Without a manifest (entries of older versions), meta.json must still reproduce the key."""
    import json

    cache = Cache(tmp_path)
    meta = _meta()
    key = _key(meta)
    path = cache.commit(key, cache.workdir(key), meta)
    (path / "SHA256SUMS").unlink()
    assert cache.get(key) == path
    edited = {**json.loads((path / "meta.json").read_text()), "robot_spec": {"name": "another-arm"}}
    (path / "meta.json").write_text(json.dumps(edited))
    with pytest.raises(UserError, match="does not describe this entry"):
        cache.get(key)


def test_the_build_lock_makes_a_second_process_wait(tmp_path):
    import subprocess
    import sys
    import time

    cache = Cache(tmp_path)
    code = (
        "import sys, time; from harness.artifacts import Cache; c = Cache(sys.argv[1]); msgs = [];\n"
        "with c.lock('k', on_wait=msgs.append): print(repr(time.time()), len(msgs))"
    )
    with cache.lock("k"):
        child = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
        time.sleep(1.0)
        assert child.poll() is None  # still waiting for the lock
        released = time.time()
    acquired, told = child.communicate(timeout=30)[0].split()
    assert float(acquired) >= released and told == "1"  # it got the lock only once it was given back


def test_artifacts_for_another_arm_are_refused_but_not_for_another_name():
    check_spec({"robot_spec": {"name": "a", "n": 3}}, {"name": "a", "n": 3})
    check_spec({"robot_spec": {"name": "a", "n": 3}}, {"name": "a-hw", "n": 3, "hardware": True, "extra": {"x": 1}})
    with pytest.raises(UserError, match="trained for robot a"):
        check_spec({"robot_spec": {"name": "a", "n": 3}}, {"name": "b", "n": 6})
    with pytest.raises(UserError, match="no robot_spec table"):
        check_spec({"robot_spec": "a"}, {"name": "a", "n": 3})


def test_wider_bounds_are_the_same_arm_narrower_ones_are_not():
    trained = {"name": "a", "actuation_low": [0, 0], "actuation_high": [100, 100]}
    trained |= {"workspace_low": [-1, -1, -1], "workspace_high": [1, 1, 0]}
    meta = {"robot_spec": trained}
    check_spec(meta, {**trained, "actuation_high": [150, 150], "workspace_high": [1.2, 1.2, 0]})
    with pytest.raises(UserError, match="differs from a in actuation_high, actuation_low"):
        check_spec(meta, {**trained, "actuation_high": [150, 90]})
    with pytest.raises(UserError, match="in workspace_high, workspace_low$|in workspace_high, workspace_low;"):
        check_spec(meta, {**trained, "workspace_low": [-0.5, -1, -1]})
    with pytest.raises(UserError, match="in actuation_high, actuation_low"):
        check_spec(meta, {**trained, "actuation_high": [150, 150, 150], "actuation_low": [0, 0, 0]})


def test_a_cache_on_a_file_system_without_locks_is_refused_in_one_line(tmp_path, monkeypatch):
    import errno
    import fcntl

    from harness import UserError
    from harness.artifacts import Cache

    def no_locks(f, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    cache = Cache(tmp_path / "cache")
    with pytest.raises(UserError, match="has no file locks"), cache.lock("some-key"):
        raise AssertionError("the build ran without its lock")
    # a sweep's lock is advisory: there it locks nothing and goes on
    from harness._atomic import file_lock

    with file_lock(tmp_path / "sweep.lock") as held:
        assert held
