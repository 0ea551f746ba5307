"""MCAP read/write for run logs and datasets (JSON-encoded messages, JSON Schema channels).

Files open in Foxglove: run logs carry, next to the harness's own ``/step`` channel,
Foxglove's well-known ``foxglove.PoseInFrame`` messages for the target and the tip, and a
``foxglove.SceneUpdate`` drawing the target path, so its 3D panel shows both.

Writers flush each chunk as it fills, so a crash loses at most the chunk in progress;
with ``atomic=True`` the file is written as ``NAME.part`` and renamed when closed, so a
file under its final name is always complete.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from harness.errors import UserError

BASE_FRAME = "base"

_VEC3 = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}

# JSON Schemas of the Foxglove well-known types we publish (subset of their fields).
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate",
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": _TIME,
                        "frame_locked": {"type": "boolean"},
                        "lines": {
                            "type": "array",
                            "items": {
                                "type": "object",
                                "properties": {
                                    "type": {"type": "integer"},
                                    "pose": _POSE,
                                    "thickness": {"type": "number"},
                                    "scale_invariant": {"type": "boolean"},
                                    "points": {"type": "array", "items": _VEC3},
                                    "color": _COLOR,
                                },
                            },
                        },
                    },
                },
            },
        },
    },
}


def foxglove_time(t_ns: int) -> dict[str, int]:
    """A Foxglove ``Time`` from nanoseconds."""
    return {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}


def pose_in_frame(t_ns: int, xyz: Any, frame_id: str = BASE_FRAME) -> dict[str, Any]:
    """A ``foxglove.PoseInFrame`` message at position ``xyz`` (metres), identity orientation."""
    x, y, z = (float(v) for v in xyz)
    return {
        "timestamp": foxglove_time(t_ns),
        "frame_id": frame_id,
        "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
    }


def line_strip(t_ns: int, entity_id: str, points: Any, rgba: tuple[float, float, float, float]) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` holding one line strip through ``points`` (metres)."""
    r, g, b, a = rgba
    return {
        "deletions": [],
        "entities": [
            {
                "timestamp": foxglove_time(t_ns),
                "frame_id": BASE_FRAME,
                "id": entity_id,
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": True,
                "lines": [
                    {
                        "type": 0,
                        "pose": {
                            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                        },
                        "thickness": 2.0,
                        "scale_invariant": True,
                        "points": [{"x": float(p[0]), "y": float(p[1]), "z": float(p[2])} for p in points],
                        "color": {"r": r, "g": g, "b": b, "a": a},
                    }
                ],
            }
        ],
    }


class McapWriter:
    """An MCAP file of JSON messages, written incrementally.

    ``add_channel(topic, schema_name, schema)`` once per topic, then ``write(topic,
    log_time_ns, message)``; ``close()`` writes the summary (and renames the ``.part``
    file when ``atomic``). Also a context manager; on an exception the partial file is
    still finished so that what was written stays readable.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        atomic: bool = True,
        chunk_size: int = 256 * 1024,
        profile: str = "",
        metadata: dict[str, dict[str, str]] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.atomic = atomic
        self._tmp = self.path.with_name(self.path.name + ".part") if atomic else self.path
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream: IO[bytes] = open(self._tmp, "wb")
        from harness import __version__

        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=profile, library=f"harness {__version__}")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._closed = False
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def add_channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> None:
        """Declare a JSON channel with its JSON Schema."""
        sid = self._writer.register_schema(name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode())
        self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._seq[topic] = 0

    def add_foxglove_channel(self, topic: str, type_name: str) -> None:
        """Declare a channel of one of Foxglove's well-known types (``FOXGLOVE_SCHEMAS``)."""
        self.add_channel(topic, type_name, FOXGLOVE_SCHEMAS[type_name])

    def write(self, topic: str, log_time_ns: int, message: dict[str, Any]) -> None:
        """Append one message (serialised as JSON; floats round-trip exactly)."""
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=int(log_time_ns),
            publish_time=int(log_time_ns),
            sequence=seq,
            data=json.dumps(message, allow_nan=False).encode(),
        )

    def flush(self, sync: bool = True) -> None:
        """Write the chunk in progress to the file (costs compression; call at checkpoints).

        ``sync=False`` hands it to the operating system without waiting for the disk (a
        killed process loses nothing then, a power loss may): for loops that must keep
        time, which then fsync ``fileno()`` elsewhere."""
        self._writer.flush()
        self._stream.flush()
        if sync:
            os.fsync(self._stream.fileno())

    def fileno(self) -> int:
        """The open file's descriptor (for an fsync in another thread)."""
        return self._stream.fileno()

    def close(self) -> None:
        """Finish the file (summary, footer) and give it its final name."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        if self.atomic:
            os.replace(self._tmp, self.path)

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            # Leave the partial file under its .part name, finished so it can be read.
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._stream.close()


def _open_reader(stream: IO[bytes], path: Path, recover: bool) -> Any:
    from mcap.reader import NonSeekingReader, SeekingReader

    magic = stream.read(8)
    stream.seek(0)
    if magic != b"\x89MCAP0\r\n":
        raise UserError(f"{path} is not an MCAP file")
    return NonSeekingReader(stream) if recover else SeekingReader(stream)


def read_messages(
    path: str | Path, topics: list[str] | None = None, *, recover: bool = False
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """Yield ``(topic, log_time_ns, message)`` from a JSON MCAP file in log-time order.

    With ``recover=True`` the file is read front to back and a truncated tail (a crash
    while writing) ends the iteration instead of raising. A file that is not MCAP, or is
    damaged without ``recover``, is a ``UserError``.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} does not exist")
    from mcap.exceptions import McapError

    with open(path, "rb") as f:
        try:
            reader = _open_reader(f, path, recover)
        except (McapError, EOFError, ValueError, OSError) as exc:
            raise UserError(f"{path} is truncated or damaged ({exc})") from None
        try:
            for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=not recover):
                yield channel.topic, message.log_time, json.loads(message.data)
        except (McapError, EOFError, ValueError, AssertionError) as exc:
            if not recover:
                raise UserError(
                    f"{path} is truncated or damaged ({type(exc).__name__}: {exc}); "
                    "read it with recover=True to keep what it holds"
                ) from None
        except Exception as exc:  # zstd errors and friends from a torn last chunk
            if not recover:
                raise UserError(f"{path} is damaged ({type(exc).__name__}: {exc})") from None


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of a complete MCAP file, by name."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} does not exist")
    from mcap.exceptions import McapError

    with open(path, "rb") as f:
        try:
            reader = _open_reader(f, path, recover=False)
            return {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, EOFError, ValueError, OSError) as exc:
            raise UserError(f"{path} is truncated or damaged ({exc})") from None
