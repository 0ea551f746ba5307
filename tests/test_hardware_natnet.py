"""The rig's NatNet as labs meet Motive: versions 3.0, 4.0 and 4.1, unicast and multicast, the
command port's connect and keep-alive; read by the loopback tracker and by the
``motioncapture`` package's own OptiTrack client (compiled C++), positions checked against
what the rig streams. Multicast runs on the loopback interface (127.0.0.1)."""

from __future__ import annotations

import importlib.util
import select
import socket
import struct
import threading
import time

import numpy as np
import pytest
import torch
from test_bad_inputs import one_line_exit_2

from harness import UserError, plugins
from harness.cli import main
from harness_plugins.hardware import LoopbackTracker, MotionCaptureTracker, natnet
from harness_plugins.hardware.rig import FakeTracker, Rig, RigOptions, _free_udp_port

HAS_MOTIONCAPTURE = importlib.util.find_spec("motioncapture") is not None
GROUP = natnet.MULTICAST_GROUP
# Two bodies at positions a float32 holds exactly: what a client reads must be these, bit for bit.
POINTS = np.array([[0.125, 0.25, -0.5], [1.5, -2.25, 3.0]])
MODES = [(v, g) for v in natnet.VERSIONS for g in (None, GROUP)]
MODE_IDS = [f"{a}.{b}-{'multicast' if g else 'unicast'}" for (a, b), g in MODES]


def serve(version: tuple[int, int], group: str | None, **kw) -> FakeTracker:
    """The rig's tracker streaming POINTS; multicast at a free data port (no clash with another test)."""
    data_port = _free_udp_port() if group else 0
    return FakeTracker(
        ("tip", "mid"), lambda t: POINTS, natnet_version=version, multicast_group=group, data_port=data_port, **kw
    ).start()


# --------------------------------------------------------------------------- the packets


def test_each_version_round_trips_and_4_1_adds_the_section_sizes():
    bodies = [natnet.BodyPose(1, (0.1, 0.2, 0.3)), natnet.BodyPose(7, (1.0, 2.0, 3.0), tracked=False)]
    for version in natnet.VERSIONS:
        v4 = (*version, 0, 0)
        for group in (None, GROUP):
            sid, payload = natnet.split(natnet.pack_server_info(1511, version=v4, multicast_group=group))
            info = natnet.unpack_server_info(payload)
            assert sid == natnet.NAT_SERVERINFO and info.natnet_version == v4 and info.data_port == 1511
            assert (info.multicast, info.multicast_group) == ((True, GROUP) if group else (False, "0.0.0.0"))
            # Where the client reads them: the version at bytes 260-263, the flag at 274, the group at 275.
            assert payload[260:264] == bytes(v4) and payload[274] == (1 if group else 0)
            assert payload[275:279] == (socket.inet_aton(GROUP) if group else bytes(4))
        md = natnet.pack_modeldef([(1, "tip"), (7, "mid")], version=v4)
        assert natnet.unpack_modeldef(natnet.split(md)[1], v4) == {1: "tip", 7: "mid"}
        frame = natnet.unpack_frame(natnet.split(natnet.pack_frame(42, bodies, 123456789, 123999999, v4))[1], v4)
        assert frame.frame_number == 42 and frame.stamp_ns == 123456789 and frame.transmit_ns == 123999999
        assert frame.bodies[0].position == pytest.approx((0.1, 0.2, 0.3)) and not frame.bodies[1].tracked
    v30, v40, v41 = ((*v, 0, 0) for v in natnet.VERSIONS)
    f30, f40, f41 = (natnet.pack_frame(3, bodies, 5, 6, v) for v in (v30, v40, v41))
    assert f40 == f30  # 4.0 frames are 3.0 frames (4.0 adds marker names to descriptions only)
    # 4.1: a size after each of the 7 counts, the assets section (count and size) and the precision timestamp.
    assert len(f41) - len(f30) == 7 * 4 + 8 + 8
    payload = natnet.split(f41)[1]
    assert struct.unpack_from("<ii", payload, 4 + 8 + 8) == (2, 2 * 38)  # the rigid bodies: count, bytes
    md30, md41 = (natnet.split(natnet.pack_modeldef([(1, "tip")], version=v))[1] for v in (v30, v41))
    assert struct.unpack_from("<iii", md41) == (1, 1, len(md30) - 8)  # one description: type, then its size
    with pytest.raises(ValueError):  # a 3.0 reading of a 4.1 frame is refused, not misread silently
        natnet.unpack_frame(payload, v30)


@pytest.mark.parametrize("text", ["4.2", "3", "5.0", "x.y", ""])
def test_a_version_the_rig_does_not_serve_is_refused(text):
    with pytest.raises(ValueError, match="use 3.0, 4.0, 4.1"):
        natnet.parse_version(text)
    with pytest.raises(UserError, match="serves NatNet 3.0, 4.0, 4.1"):
        FakeTracker(("tip",), lambda t: POINTS[:1], natnet_version=(4, 2))


@pytest.mark.parametrize("group", ["10.0.0.1", "240.0.0.1", "239.1", "name", "::1"])
def test_a_multicast_group_must_be_one(group):
    with pytest.raises(ValueError):
        natnet.check_multicast_group(group)
    with pytest.raises(UserError):
        FakeTracker(("tip",), lambda t: POINTS[:1], multicast_group=group)


# --------------------------------------------------------------------------- the loopback tracker


@pytest.mark.parametrize("version, group", MODES, ids=MODE_IDS)
def test_the_loopback_tracker_follows_the_server_info(version, group):
    fake = serve(version, group, latency_s=0.01)
    try:
        tr = LoopbackTracker(*fake.address, ("tip", "mid"))
        try:
            assert tr.server.natnet_version == (*version, 0, 0) and tr.server.multicast == (group is not None)
            first = tr.wait_for_frame(1.0)
            assert first is not None
            time.sleep(0.15)
            f = tr.latest()
            assert f.seq > first.seq
            assert f.bodies["tip"].tolist() == POINTS[0].tolist() and f.bodies["mid"].tolist() == POINTS[1].tolist()
            assert 0.009 < f.received - f.captured < 0.5  # the stamp is read in this layout too
            if group:  # the frames came through the group: the rig subscribed nobody
                assert fake.subscribers == [] and tr.interface == "127.0.0.1"
                assert tr.server.multicast_group == GROUP and tr.server.data_port == fake.data_port
            else:
                assert tr.interface is None and fake.subscribers
        finally:
            tr.close()
    finally:
        fake.close()


def test_the_rigs_command_port_in_unicast_and_multicast():
    """A client sending connect (with a payload), model definition and keep-alive from one
    socket: in unicast its keep-alive subscribes that socket; in multicast it subscribes nothing, the
    group gets every frame, and the command port answers all the same."""
    for group in (None, GROUP):
        fake = serve((4, 1), group)
        member = None
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(1.0)
        try:
            s.sendto(natnet.message(natnet.NAT_CONNECT, b"NatNetLib\0" + bytes((4, 1, 0, 0))), fake.address)
            info = natnet.unpack_server_info(natnet.split(s.recv(natnet.MAX_PACKET))[1])
            assert (info.multicast, info.multicast_group) == ((True, GROUP) if group else (False, "0.0.0.0"))
            if group:
                member = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                member.bind((GROUP, info.data_port))
                mreq = socket.inet_aton(GROUP) + socket.inet_aton("127.0.0.1")
                member.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
                member.settimeout(1.0)
            s.sendto(natnet.message(natnet.NAT_REQUEST_MODELDEF), fake.address)
            msg_id, payload = natnet.split(s.recv(natnet.MAX_PACKET))
            assert msg_id == natnet.NAT_MODELDEF and natnet.unpack_modeldef(payload, (4, 1)) == {1: "tip", 2: "mid"}
            s.sendto(natnet.message(natnet.NAT_KEEPALIVE), fake.address)
            if group is None:
                msg_id, payload = natnet.split(s.recv(natnet.MAX_PACKET))
                assert msg_id == natnet.NAT_FRAMEOFDATA
                assert s.getsockname()[1] in [p for _, p in fake.subscribers]
            else:
                msg_id, payload = natnet.split(member.recv(natnet.MAX_PACKET))
                assert msg_id == natnet.NAT_FRAMEOFDATA
                assert select.select([s], [], [], 0.3)[0] == []  # nothing unicast to the keep-alive's socket
                assert fake.subscribers == []
            frame = natnet.unpack_frame(payload, (4, 1))
            assert [b.position for b in frame.bodies] == [tuple(p) for p in POINTS.tolist()]
        finally:
            s.close()
            if member is not None:
                member.close()
            fake.close()


# --------------------------------------------------------------------------- the motioncapture package


def mocap(fake: FakeTracker, options: dict[str, str] | None = None, timeout_s: float = 5.0) -> MotionCaptureTracker:
    opts = {"port_command": str(fake.address[1]), **(options or {})}
    return MotionCaptureTracker("optitrack", fake.address[0], ("tip", "mid"), opts, connect_timeout_s=timeout_s)


@pytest.mark.parametrize("version, group", MODES, ids=MODE_IDS)
def test_the_motioncapture_client_reads_each_version_unicast_and_multicast(version, group):
    """Multicast needs ``interface_ip``: the client joins the group on that address."""
    fake = serve(version, group)
    options = {"interface_ip": "127.0.0.1"} if group else {}
    try:
        if not HAS_MOTIONCAPTURE:
            with pytest.raises(UserError, match="pip install"):
                mocap(fake, options)
            return
        tr = mocap(fake, options)
        try:
            first = tr.wait_for_frame(3.0)
            assert first is not None
            time.sleep(0.15)
            f = tr.latest()
            assert f.seq > first.seq  # frames keep coming (the client sends no keep-alive: none is needed)
            assert f.bodies["tip"] == pytest.approx(POINTS[0], abs=1e-7)
            assert f.bodies["mid"] == pytest.approx(POINTS[1], abs=1e-7)
            if group:
                assert fake.subscribers == []
        finally:
            tr.close()
    finally:
        fake.close()


def _route_source(group: str) -> str | None:
    """The local address the kernel sends to ``group`` from (None: no route)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((group, 9))
        return str(probe.getsockname()[0])
    except OSError:
        return None
    finally:
        probe.close()


def test_without_interface_ip_the_client_joins_the_group_where_the_kernel_routes_it():
    """``interface_ip`` defaults to 0.0.0.0: the client joins on the interface the group is
    routed to; the rig multicasts on loopback, so the client hears it only where that route
    is loopback (here it is the default route, unless the machine has no other interface)."""
    fake = serve((4, 1), GROUP)
    try:
        if not HAS_MOTIONCAPTURE:
            with pytest.raises(UserError, match="pip install"):
                mocap(fake)
            return
        source = _route_source(GROUP)
        if source == "127.0.0.1":
            tr = mocap(fake, timeout_s=1.0)
            try:
                assert tr.wait_for_frame(1.0).bodies["tip"] == pytest.approx(POINTS[0], abs=1e-7)
            finally:
                tr.close()
        else:
            said = "sent no frame within 1 s" if source else "cannot connect"
            with pytest.raises(UserError, match=said):
                mocap(fake, timeout_s=1.0)
    finally:
        fake.close()


class Recorder:
    """A NatNet 4.1 server on a plain socket that records every datagram its command port gets
    and sends its frames only to 127.0.0.1 at the data port its server info names. ``offset``:
    the tip's model description says so; ``untracked``: the body ids its frames mark untracked."""

    def __init__(
        self,
        frame_version: tuple[int, int, int, int] = (4, 1, 0, 0),
        offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
        untracked: tuple[int, ...] = (),
        info_version: tuple[int, int, int, int] = (4, 1, 0, 0),
    ) -> None:
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind(("127.0.0.1", 0))
        self.port = self.cmd.getsockname()[1]
        self.data_port = _free_udp_port()
        self.frame_version = frame_version
        self.modeldef = bytearray(natnet.pack_modeldef([(1, "tip"), (2, "mid")], version=(4, 1, 0, 0)))
        # header, count, type, size, b"tip\0", id, parent id: then the tip's offset
        struct.pack_into("<3f", self.modeldef, 4 + 4 + 4 + 4 + 4 + 4 + 4, *offset)
        self.untracked = untracked
        self.info_version = info_version
        self.got: list[tuple[tuple[str, int], int, bytes]] = []
        self.connected_at: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        n = 0
        bodies = [
            natnet.BodyPose(i, tuple(p), tracked=i not in self.untracked) for i, p in enumerate(POINTS.tolist(), 1)
        ]
        while not self._stop.is_set():
            if select.select([self.cmd], [], [], 0.01)[0]:
                packet, addr = self.cmd.recvfrom(natnet.MAX_PACKET)
                msg_id, payload = natnet.split(packet)
                self.got.append((addr, msg_id, payload))
                if msg_id == natnet.NAT_CONNECT:
                    self.cmd.sendto(natnet.pack_server_info(self.data_port, version=self.info_version), addr)
                    self.connected_at = time.monotonic()
                elif msg_id == natnet.NAT_REQUEST_MODELDEF:
                    self.cmd.sendto(bytes(self.modeldef), addr)
            n += 1
            frame = natnet.pack_frame(n, bodies, time.monotonic_ns(), time.monotonic_ns(), self.frame_version)
            self.cmd.sendto(frame, ("127.0.0.1", self.data_port))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.cmd.close()


def test_what_the_motioncapture_client_sends_and_where_it_listens():
    """It sends a connect and a model-definition request (no payload) from one socket, then
    nothing, keep-alive included, and reads the frames sent to its host at the data port of
    the server info (the recorder sends them nowhere else)."""
    rec = Recorder()
    try:
        if not HAS_MOTIONCAPTURE:
            with pytest.raises(UserError, match="pip install"):
                MotionCaptureTracker("optitrack", "127.0.0.1", ("tip",), {"port_command": str(rec.port)})
            return
        tr = MotionCaptureTracker("optitrack", "127.0.0.1", ("tip", "mid"), {"port_command": str(rec.port)})
        try:
            assert tr.wait_for_frame(2.0).bodies["mid"] == pytest.approx(POINTS[1], abs=1e-7)
            time.sleep(max(0.0, rec.connected_at + 2.5 - time.monotonic()))  # time for keep-alives a second apart
            assert tr.latest().bodies["tip"] == pytest.approx(POINTS[0], abs=1e-7)
        finally:
            tr.close()
        assert [(msg_id, payload) for _, msg_id, payload in rec.got] == [
            (natnet.NAT_CONNECT, b""),
            (natnet.NAT_REQUEST_MODELDEF, b""),
        ]
        assert rec.got[0][0] == rec.got[1][0]  # one socket
    finally:
        rec.close()


def test_the_motioncapture_client_adds_the_model_offset_and_leaves_out_untracked_bodies():
    """A body its frame marks untracked is not in the client's frame at all (so, in the first
    frame, it reads as a body not streamed); a position is the streamed one plus the offset
    of the body's model description."""
    rec = Recorder(offset=(0.01, 0.02, 0.03), untracked=(2,))
    try:
        opts = {"port_command": str(rec.port)}
        said = "streams no body mid; it has: tip$" if HAS_MOTIONCAPTURE else "pip install"
        with pytest.raises(UserError, match=said):
            MotionCaptureTracker("optitrack", "127.0.0.1", ("tip", "mid"), opts)
        if not HAS_MOTIONCAPTURE:
            return
        tr = MotionCaptureTracker("optitrack", "127.0.0.1", ("tip",), opts)
        try:
            assert tr.wait_for_frame(2.0).bodies["tip"] == pytest.approx(POINTS[0] + [0.01, 0.02, 0.03], abs=1e-6)
        finally:
            tr.close()
    finally:
        rec.close()


def test_the_motioncapture_client_takes_a_numeric_address_only():
    fake = serve((3, 0), None)
    try:
        said = "at localhost: RuntimeError: Invalid argument" if HAS_MOTIONCAPTURE else "pip install"
        with pytest.raises(UserError, match=said):
            MotionCaptureTracker("optitrack", "localhost", ("tip",), {"port_command": str(fake.address[1])}, 2.0)
    finally:
        fake.close()


def test_the_motioncapture_client_parses_frames_by_the_version_in_the_server_info():
    """3.0 frames under a 4.1 server info are misread (here: a count of a billion bodies, and
    the client's process ends): the 4.1 layout the tests above pass with is the one it reads."""
    rec = Recorder(frame_version=(3, 0, 0, 0))
    try:
        said = "sent no frame within" if HAS_MOTIONCAPTURE else "pip install"
        with pytest.raises(UserError, match=said):
            MotionCaptureTracker("optitrack", "127.0.0.1", ("tip",), {"port_command": str(rec.port)}, 2.0)
    finally:
        rec.close()


def test_the_loopback_tracker_refuses_a_version_it_does_not_read():
    rec = Recorder(info_version=(4, 2, 0, 0))
    try:
        with pytest.raises(UserError, match=r"speaks NatNet 4\.2; the loopback tracker reads 3\.0, 4\.0, 4\.1$"):
            LoopbackTracker("127.0.0.1", rec.port, ("tip",))
        assert [msg_id for _, msg_id, _ in rec.got] == [natnet.NAT_CONNECT]  # asked nothing more
    finally:
        rec.close()


# --------------------------------------------------------------------------- harness rig and a robot


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--natnet", "4.2"], "--natnet: NatNet version '4.2' is not served; use 3.0, 4.0, 4.1"),
        (["--natnet", "four"], "--natnet: NatNet version 'four' is not served"),
        (["--multicast", "10.1.2.3"], "--multicast: 10.1.2.3 is not a multicast address"),
        (["--multicast", "239.255.42"], "--multicast: multicast group '239.255.42' is not an IPv4 address"),
        (["--data-port", "0"], "--data-port must be 1..65535"),
        (["--data-port", "70000"], "--data-port must be 1..65535"),
        (["--multicast", "--tracker-port", "1511"], "data port and command port (--tracker-port) must differ"),
    ],
)
def test_bad_natnet_options_are_one_line_and_exit_2(capsys, argv, needle):
    one_line_exit_2(capsys, ["rig", "--duration", "1", *argv], needle)


@pytest.mark.parametrize("multicast", [False, True], ids=["unicast", "multicast"])
def test_the_rig_prints_what_it_streams_and_what_a_robot_needs(capsys, multicast):
    data_port = _free_udp_port()
    extra = ["--natnet", "4.1", "--multicast", "--data-port", str(data_port)] if multicast else []
    assert main(["rig", "--duration", "0.2", *extra]) == 0
    out = capsys.readouterr().out.splitlines()
    tracker = next(line for line in out if line.strip().startswith("tracker:"))
    mc = next(line for line in out if "through the motioncapture package" in line)
    if multicast:
        assert f"(NatNet 4.1, multicast to {GROUP}:{data_port} on 127.0.0.1, 100 Hz, bodies tip)" in tracker
        assert mc.endswith("--robot-set tracker_options=interface_ip=127.0.0.1")
    else:
        assert "(NatNet 3.0, unicast to each client, data port " in tracker
        assert "tracker_options" not in mc


@pytest.mark.parametrize("tracker", ["loopback", "motioncapture"])
def test_a_robot_reads_a_multicast_natnet_4_1_rig_with_the_settings_it_prints(tracker):
    options = RigOptions(watchdog_s=0.3, natnet_version=(4, 1), multicast_group=GROUP, data_port=_free_udp_port())
    with Rig(options) as rig:
        host, port = rig.tracker_address
        settings = {"port": rig.port, "tracker": tracker, "tracker_host": host, "tracker_port": port}
        if tracker == "motioncapture":
            settings.update(mocap_type="optitrack", tracker_options="interface_ip=127.0.0.1")
        config = {**settings, "reset_settle_s": 0.2, "overrun_ms": 60.0}
        if tracker == "motioncapture" and not HAS_MOTIONCAPTURE:
            with pytest.raises(UserError, match="pip install"):
                plugins.instantiate(plugins.get_robot("i-support-hw"), config)
            return
        robot = plugins.instantiate(plugins.get_robot("i-support-hw"), config)
        try:
            robot.reset()
            for _ in range(3):
                obs = robot.step(torch.tensor([[30.0, 60.0, 0.0]], dtype=torch.float64))
            truth = rig.pose_at(time.monotonic())
            assert np.linalg.norm(obs[0].numpy() - truth) < 2e-3
            assert not any(r.dropped for r in robot.timing.rows)
            assert rig.tracker.subscribers == []  # every frame went through the group
        finally:
            robot.close()
