"""The subset of OptiTrack's NatNet protocol that the rig serves: versions 3.0, 4.0 and 4.1,
unicast or multicast.

The simulated rig's tracker speaks the protocol of a real motion-capture system, so that
the ``motioncapture`` package's own network client (``mocap_type=optitrack``) can read it
and a test covers the real path, C++ parser included. The harness's ``loopback`` tracker
reads the same packets without that package.

What is implemented (little-endian throughout, positions in metres; each message starts
with ``u16 message id, u16 payload bytes``):

- command port: ``NAT_CONNECT`` (0; a payload, if any, is ignored) ->
  ``NAT_SERVERINFO`` (1): application name (256 bytes), application version (4), NatNet
  version (4: 3.0.0.0, 4.0.0.0 or 4.1.0.0), high-resolution clock frequency (u64, ticks
  per second), data port (u16), multicast flag (u8) and multicast group (4 bytes, 0.0.0.0
  for unicast); ``NAT_REQUEST_MODELDEF`` (4) -> ``NAT_MODELDEF`` (5): one rigid-body
  description per body (type 1, from 4.1 its size in bytes, then name, id, parent id,
  offset, no markers); ``NAT_KEEPALIVE`` (10) is accepted (the rig's unicast subscribes
  the socket it came from);
- data: ``NAT_FRAMEOFDATA`` (7) per frame: frame number; marker sets, unlabelled markers,
  rigid bodies (id, x y z, qx qy qz qw, mean error, params bit 0 = tracked), skeletons,
  from 4.1 assets, labelled markers, force plates and devices, each section a count and,
  from 4.1, its size in bytes (the rig sends rigid bodies only: the other counts are 0);
  timecode, timestamp (f64 s) and the three high-resolution stamps (camera mid-exposure,
  data received, transmit: the rig writes ``time.monotonic_ns()``, clock frequency 1e9);
  from 4.1 the precision timestamp (u32 seconds, u32 fraction, 0 here); frame params and
  an end-of-data tag. 4.0 frames are laid out as 3.0 ones (4.0 adds marker names to the
  model definition, and the rig's bodies have no markers).

Verified against the ``motioncapture`` package 1.1 (its OptiTrack client, compiled C++).
How: its strings name the options it takes (``hostname``, ``port_command``,
``interface_ip``) and a function ``UnpackDataSize`` (the 4.1 section sizes); then it was run
against this module's packets: the rig's tests (``tests/test_hardware_natnet.py``) connect it
to the rig in each version, unicast and multicast, and compare the positions it returns with
those sent, and to recording servers (plain UDP sockets) that log what it sends; a few
variants were tried once by hand (marked below). What it does:

- it sends ``NAT_CONNECT`` and ``NAT_REQUEST_MODELDEF`` (4 bytes each, no payload) from
  one ephemeral socket to ``port_command`` (default 1510, by hand), then nothing: no
  keep-alive in 2.5 s of frames (in 4 s, by hand);
- it takes the NatNet version from the server info and parses frames and model
  definitions by it: 3.0, 4.0 and 4.1 read right; 3.0-layout frames under a 4.1 server
  info are misread (a count of a billion bodies: ``std::bad_alloc``), and so, by hand,
  are 4.1 frames under 3.0 and a 4.1 model definition without description sizes (the
  process crashes); by hand, 4.2 and 5.0 server infos with the 4.1 layout read right;
- it binds its data socket to ``0.0.0.0:<data port of the server info>`` (``ss``, by hand); when the
  server info's multicast flag is set it joins the group named there on
  ``interface_ip`` (default 0.0.0.0: the interface the kernel routes the group to, so a
  rig multicasting on loopback is heard only with ``interface_ip=127.0.0.1``); when the
  flag is clear it takes the unicast datagrams sent to that port;
- ``hostname`` must be a numeric IPv4 address (``localhost``: ``Invalid argument``);
- it returns only the bodies whose params say tracked, at the streamed position plus the
  model definition's offset.
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Sequence
from dataclasses import dataclass

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10
VERSIONS = ((3, 0), (4, 0), (4, 1))  # (major, minor) the rig can serve and the loopback tracker reads
NATNET_VERSION = (3, 0, 0, 0)  # the rig's default
MULTICAST_GROUP = "239.255.42.99"  # Motive's default multicast group and ports
COMMAND_PORT = 1510
DATA_PORT = 1511
CLOCK_HZ = 1_000_000_000  # the stamps are nanoseconds of the rig's monotonic clock
MAX_PACKET = 65503
_HEADER = struct.Struct("<HH")
_BODY = struct.Struct("<i3f4ffh")  # id, x y z, qx qy qz qw, mean marker error, params


def parse_version(text: str) -> tuple[int, int]:
    """``"4.1"`` -> ``(4, 1)``; ValueError (one line) for a version the rig does not serve."""
    try:
        major, minor = (int(p) for p in text.strip().split("."))
    except ValueError:
        major = minor = -1
    if (major, minor) not in VERSIONS:
        known = ", ".join(f"{a}.{b}" for a, b in VERSIONS)
        raise ValueError(f"NatNet version {text!r} is not served; use {known}")
    return major, minor


def _sized(version: Sequence[int]) -> bool:
    """True where each frame section (and model description) carries its size: NatNet 4.1 and later."""
    return (version[0], version[1]) >= (4, 1)


def check_multicast_group(group: str) -> str:
    """``group`` if it is an IPv4 multicast address (224.0.0.0/4) in dotted form; ValueError otherwise."""
    try:
        packed = socket.inet_pton(socket.AF_INET, group)
    except (OSError, TypeError):
        raise ValueError(f"multicast group {group!r} is not an IPv4 address") from None
    if not 224 <= packed[0] <= 239:
        raise ValueError(f"{group} is not a multicast address (224.0.0.0 to 239.255.255.255)")
    return group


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
    multicast_group: str = "0.0.0.0"


def pack_server_info(
    data_port: int,
    name: str = "harness-rig",
    version: Sequence[int] = NATNET_VERSION,
    multicast_group: str | None = None,
) -> bytes:
    """``NAT_SERVERINFO``: frames go to ``data_port``, at ``multicast_group`` when given (else unicast)."""
    group = socket.inet_aton(check_multicast_group(multicast_group)) if multicast_group else bytes(4)
    payload = (
        name.encode("ascii")[:255].ljust(256, b"\0")
        + bytes((1, 0, 0, 0))
        + bytes((*version, 0, 0, 0, 0)[:4])
        + struct.pack("<QHB", CLOCK_HZ, data_port, 1 if multicast_group else 0)
        + group
    )
    return message(NAT_SERVERINFO, payload)


def unpack_server_info(payload: bytes) -> ServerInfo:
    """Inverse of ``pack_server_info``."""
    if len(payload) < 256 + 8 + 11 + 4:
        raise ValueError("NAT_SERVERINFO too short")
    name = payload[:256].split(b"\0", 1)[0].decode("ascii", "replace")
    version = tuple(payload[260:264])
    clock_hz, data_port, multicast = struct.unpack_from("<QHB", payload, 264)
    group = socket.inet_ntoa(payload[275:279])
    return ServerInfo(name, version, clock_hz, data_port, bool(multicast), group)  # type: ignore[arg-type]


def pack_modeldef(bodies: Sequence[tuple[int, str]], version: Sequence[int] = NATNET_VERSION) -> bytes:
    """``NAT_MODELDEF``: one rigid-body description per (id, name), laid out for ``version``."""
    out = struct.pack("<i", len(bodies))
    for body_id, name in bodies:
        description = name.encode("ascii") + b"\0"
        description += struct.pack("<ii3fi", body_id, -1, 0.0, 0.0, 0.0, 0)  # parent, offset, no markers
        size = struct.pack("<i", len(description)) if _sized(version) else b""
        out += struct.pack("<i", 1) + size + description
    return message(NAT_MODELDEF, out)


def unpack_modeldef(payload: bytes, version: Sequence[int] = NATNET_VERSION) -> dict[int, str]:
    """Rigid-body names by id from a ``NAT_MODELDEF`` of ``version`` (other descriptions refused)."""
    (n,) = struct.unpack_from("<i", payload, 0)
    pos, names = 4, {}
    for _ in range(n):
        (kind,) = struct.unpack_from("<i", payload, pos)
        pos += 4 + (4 if _sized(version) else 0)  # the type, then from 4.1 the description's size
        if kind != 1:
            raise ValueError(f"model description of type {kind}: only rigid bodies (1) are read")
        end = payload.index(b"\0", pos)
        name = payload[pos:end].decode("ascii", "replace")
        body_id, _, _, _, _, n_markers = struct.unpack_from("<ii3fi", payload, end + 1)
        pos = end + 1 + 24 + n_markers * 16  # marker positions (12) and active labels (4)
        if version[0] >= 4:  # marker names
            for _ in range(n_markers):
                pos = payload.index(b"\0", pos) + 1
        names[body_id] = name
    return names


@dataclass(frozen=True)
class BodyPose:
    """One rigid body in one frame: position (m) and orientation (x, y, z, w)."""

    body_id: int
    position: tuple[float, float, float]
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    tracked: bool = True


def pack_frame(
    frame_number: int,
    bodies: Sequence[BodyPose],
    stamp_ns: int,
    transmit_ns: int,
    version: Sequence[int] = NATNET_VERSION,
) -> bytes:
    """``NAT_FRAMEOFDATA`` of ``version``: the bodies, captured at ``stamp_ns``, sent at ``transmit_ns``."""
    sized = _sized(version)

    def section(count: int, data: bytes = b"") -> bytes:
        return struct.pack("<i", count) + (struct.pack("<i", len(data)) if sized else b"") + data

    out = struct.pack("<i", frame_number)
    out += section(0) + section(0)  # no marker sets, no unlabelled markers
    out += section(
        len(bodies),
        b"".join(_BODY.pack(b.body_id, *b.position, *b.rotation, 0.0, 1 if b.tracked else 0) for b in bodies),
    )
    out += section(0)  # skeletons
    if sized:
        out += section(0)  # assets
    out += section(0) + section(0) + section(0)  # labelled markers, force plates, devices
    out += struct.pack("<IId", 0, 0, stamp_ns / CLOCK_HZ)  # timecode, sub-timecode, timestamp (s)
    out += struct.pack("<QQQ", stamp_ns, stamp_ns, transmit_ns)
    if sized:
        out += struct.pack("<II", 0, 0)  # precision timestamp: seconds, fraction
    out += struct.pack("<hi", 0, 0)  # frame params, end of data
    return message(NAT_FRAMEOFDATA, out)


@dataclass(frozen=True)
class FrameData:
    """What a client reads from ``NAT_FRAMEOFDATA``."""

    frame_number: int
    bodies: tuple[BodyPose, ...]
    stamp_ns: int
    transmit_ns: int


def unpack_frame(payload: bytes, version: Sequence[int] = NATNET_VERSION) -> FrameData:
    """Inverse of ``pack_frame`` for frames of ``version`` without markers, skeletons, assets or devices."""
    sized = _sized(version)
    pos = 4

    def count() -> int:
        nonlocal pos
        (n,) = struct.unpack_from("<i", payload, pos)
        pos += 8 if sized else 4  # the count, then from 4.1 the section's size
        return n

    (frame_number,) = struct.unpack_from("<i", payload, 0)
    if count() or count():
        raise ValueError("frames with marker sets or unlabelled markers are not read")
    bodies = []
    for _ in range(count()):
        body_id, x, y, z, qx, qy, qz, qw, _err, params = _BODY.unpack_from(payload, pos)
        pos += _BODY.size
        bodies.append(BodyPose(body_id, (x, y, z), (qx, qy, qz, qw), bool(params & 1)))
    sections = 5 if sized else 4  # skeletons, (assets,) labelled markers, force plates, devices
    if any(count() for _ in range(sections)):
        raise ValueError("frames with skeletons, assets, markers, force plates or devices are not read")
    pos += 16  # timecode, sub-timecode and the timestamp
    stamp_ns, _, transmit_ns = struct.unpack_from("<QQQ", payload, pos)
    return FrameData(frame_number, tuple(bodies), stamp_ns, transmit_ns)
