"""The subset of OptiTrack's NatNet protocol (version 3.0, UDP unicast) that the rig serves.

The simulated rig's tracker speaks the protocol of a real motion-capture system, so that
the ``motioncapture`` package's own network client (``mocap_type=optitrack``) can read it
and a test covers the real path, C++ parser included. The harness's ``loopback`` tracker
reads the same packets without that package.

What is implemented (little-endian throughout, positions in metres):

- command port: ``NAT_CONNECT`` (0) -> ``NAT_SERVERINFO`` (1): application name (256
  bytes), application version (4), NatNet version (4: 3.0.0.0), high-resolution clock
  frequency (u64, ticks per second), data port (u16), multicast flag (u8, always 0),
  multicast group (4 bytes); ``NAT_REQUEST_MODELDEF`` (4) -> ``NAT_MODELDEF`` (5): one
  rigid-body description (type 1, name, id, parent id, offset, no markers) per body;
  ``NAT_KEEPALIVE`` (10) is accepted and ignored;
- data: ``NAT_FRAMEOFDATA`` (7) per frame: frame number, no marker sets, no unlabelled
  markers, the rigid bodies (id, x y z, qx qy qz qw, mean error, params bit 0 = tracked),
  no skeletons, labelled markers, force plates or devices, timecode, timestamp (f64 s)
  and the three high-resolution stamps (camera mid-exposure, data received, transmit;
  the rig writes ``time.monotonic_ns()``, with clock frequency 1e9).

Each message starts with ``u16 message id, u16 payload bytes``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10
NATNET_VERSION = (3, 0, 0, 0)
CLOCK_HZ = 1_000_000_000  # the stamps are nanoseconds of the rig's monotonic clock
MAX_PACKET = 65503
_HEADER = struct.Struct("<HH")
_BODY = struct.Struct("<i3f4ffh")  # id, x y z, qx qy qz qw, mean marker error, params


def message(msg_id: int, payload: bytes = b"") -> bytes:
    """A NatNet message: header and payload."""
    return _HEADER.pack(msg_id, len(payload)) + payload


def split(packet: bytes) -> tuple[int, bytes]:
    """(message id, payload) of a packet; ValueError when it is too short or truncated."""
    if len(packet) < _HEADER.size:
        raise ValueError("NatNet packet shorter than its header")
    msg_id, n = _HEADER.unpack_from(packet)
    payload = packet[_HEADER.size : _HEADER.size + n]
    if len(payload) != n:
        raise ValueError("truncated NatNet packet")
    return msg_id, payload


@dataclass(frozen=True)
class ServerInfo:
    """The fields of ``NAT_SERVERINFO`` a client uses."""

    name: str
    natnet_version: tuple[int, int, int, int]
    clock_hz: int
    data_port: int
    multicast: bool = False


def pack_server_info(data_port: int, name: str = "harness-rig") -> bytes:
    """``NAT_SERVERINFO`` for a unicast server whose frames go to ``data_port``."""
    payload = (
        name.encode("ascii")[:255].ljust(256, b"\0")
        + bytes((1, 0, 0, 0))
        + bytes(NATNET_VERSION)
        + struct.pack("<QHB", CLOCK_HZ, data_port, 0)
        + bytes(4)
    )
    return message(NAT_SERVERINFO, payload)


def unpack_server_info(payload: bytes) -> ServerInfo:
    """Inverse of ``pack_server_info``."""
    if len(payload) < 256 + 8 + 11:
        raise ValueError("NAT_SERVERINFO too short")
    name = payload[:256].split(b"\0", 1)[0].decode("ascii", "replace")
    version = tuple(payload[260:264])
    clock_hz, data_port, multicast = struct.unpack_from("<QHB", payload, 264)
    return ServerInfo(name, version, clock_hz, data_port, bool(multicast))  # type: ignore[arg-type]


def pack_modeldef(bodies: Sequence[tuple[int, str]]) -> bytes:
    """``NAT_MODELDEF``: one rigid-body description per (id, name)."""
    out = struct.pack("<i", len(bodies))
    for body_id, name in bodies:
        out += struct.pack("<i", 1) + name.encode("ascii") + b"\0"
        out += struct.pack("<ii3fi", body_id, -1, 0.0, 0.0, 0.0, 0)  # parent, offset, no markers
    return message(NAT_MODELDEF, out)


def unpack_modeldef(payload: bytes) -> dict[int, str]:
    """Rigid-body names by id from a NatNet 3.0 ``NAT_MODELDEF`` (other descriptions refused)."""
    (n,) = struct.unpack_from("<i", payload, 0)
    pos, names = 4, {}
    for _ in range(n):
        (kind,) = struct.unpack_from("<i", payload, pos)
        pos += 4
        if kind != 1:
            raise ValueError(f"model description of type {kind}: only rigid bodies (1) are read")
        end = payload.index(b"\0", pos)
        name = payload[pos:end].decode("ascii", "replace")
        body_id, _, _, _, _, n_markers = struct.unpack_from("<ii3fi", payload, end + 1)
        pos = end + 1 + 24 + n_markers * 16  # marker positions (12) and active labels (4)
        names[body_id] = name
    return names


@dataclass(frozen=True)
class BodyPose:
    """One rigid body in one frame: position (m) and orientation (x, y, z, w)."""

    body_id: int
    position: tuple[float, float, float]
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    tracked: bool = True


def pack_frame(frame_number: int, bodies: Sequence[BodyPose], stamp_ns: int, transmit_ns: int) -> bytes:
    """``NAT_FRAMEOFDATA`` (NatNet 3.0): the bodies, captured at ``stamp_ns``, sent at ``transmit_ns``."""
    out = struct.pack("<iii", frame_number, 0, 0)  # frame, no marker sets, no unlabelled markers
    out += struct.pack("<i", len(bodies))
    for b in bodies:
        out += _BODY.pack(b.body_id, *b.position, *b.rotation, 0.0, 1 if b.tracked else 0)
    out += struct.pack("<iiii", 0, 0, 0, 0)  # skeletons, labelled markers, force plates, devices
    out += struct.pack("<IId", 0, 0, stamp_ns / CLOCK_HZ)  # timecode, sub-timecode, timestamp (s)
    out += struct.pack("<QQQ", stamp_ns, stamp_ns, transmit_ns)
    out += struct.pack("<hi", 0, 0)  # frame params, end of data
    return message(NAT_FRAMEOFDATA, out)


@dataclass(frozen=True)
class FrameData:
    """What a client reads from ``NAT_FRAMEOFDATA``."""

    frame_number: int
    bodies: tuple[BodyPose, ...]
    stamp_ns: int
    transmit_ns: int


def unpack_frame(payload: bytes) -> FrameData:
    """Inverse of ``pack_frame`` for NatNet 3.0 frames without markers, skeletons or devices."""
    frame_number, n_sets, n_other = struct.unpack_from("<iii", payload, 0)
    if n_sets or n_other:
        raise ValueError("frames with marker sets or unlabelled markers are not read")
    (n,) = struct.unpack_from("<i", payload, 12)
    pos, bodies = 16, []
    for _ in range(n):
        body_id, x, y, z, qx, qy, qz, qw, _err, params = _BODY.unpack_from(payload, pos)
        pos += _BODY.size
        bodies.append(BodyPose(body_id, (x, y, z), (qx, qy, qz, qw), bool(params & 1)))
    n_skel, n_labelled, n_plates, n_devices = struct.unpack_from("<iiii", payload, pos)
    if n_skel or n_labelled or n_plates or n_devices:
        raise ValueError("frames with skeletons, markers, force plates or devices are not read")
    pos += 16 + 16  # the counts, then timecode, sub-timecode and the timestamp
    stamp_ns, _, transmit_ns = struct.unpack_from("<QQQ", payload, pos)
    return FrameData(frame_number, tuple(bodies), stamp_ns, transmit_ns)
