import pytest

from harness import UserError
from harness.recording import McapWriter, read_messages, read_metadata


def _write(path, n, close=True):
    w = McapWriter(path, atomic=False, chunk_size=512, metadata={"info": {"robot": "x"}})
    w.add_channel("/a", "T", {"type": "object"})
    for i in range(n):
        w.write("/a", i * 1000, {"i": i, "v": 0.1 * i})
    if close:
        w.close()
    else:
        w._stream.flush()  # left unfinished on purpose
    return w


def test_round_trip_keeps_floats_exactly(tmp_path):
    p = tmp_path / "a.mcap"
    _write(p, 50)
    msgs = list(read_messages(p))
    assert [m["i"] for _, _, m in msgs] == list(range(50))
    assert msgs[7][2]["v"] == 0.1 * 7
    assert read_metadata(p) == {"info": {"robot": "x"}}


def test_atomic_writer_only_shows_finished_files(tmp_path):
    p = tmp_path / "b.mcap"
    w = McapWriter(p)
    w.add_channel("/a", "T", {"type": "object"})
    w.write("/a", 0, {"i": 0})
    assert not p.exists() and (tmp_path / "b.mcap.part").exists()
    w.close()
    assert p.exists() and not (tmp_path / "b.mcap.part").exists()


def test_a_truncated_file_is_a_clear_error_and_recoverable(tmp_path):
    p = tmp_path / "c.mcap"
    _write(p, 400)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="truncated or damaged"):
        list(read_messages(cut))
    got = [m["i"] for _, _, m in read_messages(cut, recover=True)]
    assert 0 < len(got) < 400 and got == list(range(len(got)))


def test_a_foreign_file_is_refused(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_text("hello, not mcap")
    with pytest.raises(UserError, match="not an MCAP file"):
        list(read_messages(p))
    with pytest.raises(UserError, match="does not exist"):
        list(read_messages(tmp_path / "missing.mcap"))
