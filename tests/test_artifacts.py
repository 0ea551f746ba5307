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


def test_entries_appear_only_when_committed(tmp_path):
    cache = Cache(tmp_path)
    work = cache.workdir("k1")
    (work / "half").write_text("x")  # an interrupted build: not an entry, kept for resuming
    assert cache.get("k1") is None and cache.entries() == []
    assert cache.workdir("k1") == work and (work / "half").exists()
    path = cache.commit("k1", work, {"name": "ok"})
    assert cache.get("k1") == path and not work.exists()
    assert [e["key"] for e in cache.entries()] == ["k1"]
    # replacing an entry keeps a complete one at every moment and leaves nothing behind
    again = cache.workdir("k1")
    (again / "new").write_text("y")
    cache.commit("k1", again, {"name": "ok2"})
    assert (path / "new").exists() and not (path / "half").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".work", "k1"]
    assert cache.clear() == 1 and cache.entries() == []


def test_artifacts_for_another_robot_are_refused():
    check_spec({"robot_spec": {"name": "a", "n": 3}}, {"name": "a", "n": 3})
    with pytest.raises(UserError, match="trained for robot a"):
        check_spec({"robot_spec": {"name": "a", "n": 3}}, {"name": "b", "n": 6})
