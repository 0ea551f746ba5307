"""The live view (harness.live) against a minimal client of Foxglove's WebSocket protocol."""

from __future__ import annotations

import json
import re
import socket
import struct
import sys
import threading
import time
from collections import defaultdict
from typing import Any

import numpy as np
import pytest

from harness import UserError
from harness.spec import RobotSpec

# The subprotocols of Foxglove's WebSocket protocol: foxglove-sdk 0.30 speaks the first, the
# app accepts both.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]

SPEC = RobotSpec(
    name="live-test",
    n_actuators=3,
    actuation_low=(0.0, 0.0, 0.0),
    actuation_high=(1.0, 1.0, 1.0),
    tracked_points=("tip", "mid"),
    trajectory_size=0.05,
)
TIMING_CHANNEL = {
    "/timing": (
        "harness.Timing",
        {"type": "object", "properties": {"step": {"type": "integer"}, "period_s": {"type": "number"}}},
    )
}


@pytest.fixture
def live():
    """The ``harness.live`` module, when foxglove-sdk is installed."""
    pytest.importorskip("foxglove")
    from harness import live

    return live


class Client:
    """A minimal Foxglove WebSocket client: serverInfo, (un)advertise, subscribe, messageData."""

    def __init__(self, port: int) -> None:
        pytest.importorskip("websockets")
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=5).__enter__()
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[str, dict[str, Any]] = {}  # by topic
        self.topic_of_sub: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)  # topic -> (log time ns, payload)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.ws.close()

    def pump(self, timeout: float) -> None:
        """Handle one frame, or none within ``timeout``."""
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in msg["channels"]})
            elif msg["op"] == "unadvertise":
                gone = set(msg["channelIds"])
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
            return
        opcode, sub_id, log_time = struct.unpack_from("<BIQ", frame)
        if opcode == 0x01:  # messageData
            self.messages[self.topic_of_sub[sub_id]].append((log_time, bytes(frame[13:])))

    def until(self, condition, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, "timed out waiting for the server"
            self.pump(0.05)

    def subscribe(self, view, *topics: str) -> None:
        """Subscribe to ``topics`` once advertised, and wait until the server has the subscriptions."""
        self.until(lambda: all(t in self.channels for t in topics))
        # foxglove-sdk 0.30 can send a new channel's advertisement a moment before it accepts
        # subscriptions to it (about 1 in 20 subscriptions sent at once were refused as "unknown
        # channel"); a viewer answers in milliseconds, so the client waits as long.
        time.sleep(0.02)
        subs = []
        for topic in topics:
            sub_id = len(self.topic_of_sub) + 1
            self.topic_of_sub[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        self.until(lambda: all(view.subscribed(t) for t in topics))

    def json(self, topic: str) -> list[dict[str, Any]]:
        return [json.loads(payload) for _, payload in self.messages[topic]]


def test_the_stepped_values_arrive_on_their_topics(live):
    path = np.array([[0.01, 0.0, -0.02], [0.0, 0.01, -0.02], [-0.01, 0.0, -0.02]])
    steps = [
        (
            t,
            np.array([0.011 * (t + 1), -0.0021, -0.0203]),  # target
            np.array([[0.0123456789 + t, 0.00234, -0.0199], [0.001, 0.002 * (t + 1), -0.1]]),  # tip, mid
            np.array([0.1 * t, 0.25, 0.5]),
            {"/timing": {"step": t, "period_s": 0.1 + 0.001 * t}, "/gates": {"ok": True, "margin_mm": 3.5 - t}},
        )
        for t in range(3)
    ]
    with live.LiveView(port=0) as view:
        assert view.port > 0 and view.url == f"ws://localhost:{view.port}"
        with Client(view.port) as client:
            client.until(lambda: client.server_info is not None and "/live/tip" in client.channels)
            assert client.ws.subprotocol in SUBPROTOCOLS
            view.start_case("circle-nominal-s0", SPEC, path, n_lead_in=1, channels=TIMING_CHANNEL)
            assert view.wait_idle()
            json_topics = ["case", "target", "tip", "mid", "actuation", "error", "timing"]
            client.subscribe(view, *[f"/live/{t}" for t in json_topics], "/live/scene")
            view.step(*steps[0])  # /live/gates is not declared: advertised now, subscribed from here on
            client.subscribe(view, "/live/gates")
            before = time.time_ns()
            for s in steps[1:]:
                view.step(*s)
            view.end_case("failed", "the tip left the workspace")
            after = time.time_ns()
            assert view.wait_idle()
            client.until(lambda: any(m["status"] == "failed" for m in client.json("/live/case")))
            client.until(lambda: len(client.messages["/live/gates"]) == 2)
    assert view.dropped == 0 and view.errors == 0

    ch = client.channels
    assert ch["/live/tip"]["encoding"] == "json" and ch["/live/tip"]["schemaEncoding"] == "jsonschema"
    assert "metres" in json.loads(ch["/live/tip"]["schema"])["description"]
    assert ch["/live/timing"]["schemaName"] == "harness.Timing"
    assert ch["/live/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert ch["/live/scene"]["encoding"] == "protobuf"

    for key, pick in (("target", lambda s: s[1]), ("tip", lambda s: s[2][0]), ("mid", lambda s: s[2][1])):
        got = client.json(f"/live/{key}")
        assert [m["step"] for m in got] == [0, 1, 2], key
        for m, s in zip(got, steps, strict=True):
            assert [m["x"], m["y"], m["z"]] == pick(s).tolist(), key
            assert m["t"] == pytest.approx((s[0] + 1) * SPEC.dt)
    assert [m["actuation"] for m in client.json("/live/actuation")] == [s[3].tolist() for s in steps]
    errors = client.json("/live/error")
    assert [m["error_mm"] for m in errors] == pytest.approx(
        [1000 * np.linalg.norm(s[2][0] - s[1]) for s in steps], rel=1e-12
    )
    assert errors[1]["error_xyz_mm"] == pytest.approx((1000 * (steps[1][2][0] - steps[1][1])).tolist())
    assert [m["lead_in"] for m in errors] == [True, False, False]
    assert client.json("/live/timing") == [s[4]["/timing"] for s in steps]
    assert client.json("/live/gates") == [s[4]["/gates"] for s in steps[1:]]
    assert all(before <= ts <= after for ts, _ in client.messages["/live/gates"])

    case = client.json("/live/case")
    assert case[0]["name"] == "circle-nominal-s0" and case[0]["status"] == "running"
    assert case[0]["robot"] == "live-test" and case[0]["tracked_points"] == ["tip", "mid"]
    assert case[-1]["status"] == "failed" and case[-1]["reason"] == "the tip left the workspace"
    assert case[-1]["steps"] == 3 and case[-1]["dropped"] == 0

    # The 3D panel's SceneUpdate (protobuf): each step carries the target's, the tip's and the
    # mid's coordinates as doubles (none is 0, which protobuf leaves out); the first also the path.
    scenes = [payload for _, payload in client.messages["/live/scene"]]
    assert len(scenes) == 3
    for payload, s in zip(scenes, steps, strict=True):
        for value in (*s[1], *s[2][0], *s[2][1]):
            assert struct.pack("<d", value) in payload, value
    assert struct.pack("<d", path[1][1]) in scenes[0]
    assert struct.pack("<d", path[1][1]) not in scenes[1]  # the path goes again once a second, not each step


def test_a_robot_without_a_mid_section_has_no_mid_topic(live):
    tip_only = RobotSpec(name="tip-only", n_actuators=2, actuation_low=(0.0, 0.0), actuation_high=(1.0, 1.0))
    with live.LiveView(port=0) as view:
        with Client(view.port) as client:
            view.start_case("a", SPEC, None)
            client.until(lambda: "/live/mid" in client.channels)
            view.start_case("b", tip_only, None)
            client.until(lambda: "/live/mid" not in client.channels)
            client.subscribe(view, "/live/tip", "/live/error")
            view.step(0, np.zeros(3), np.array([[0.0, 0.003, 0.004]]), np.zeros(2))
            client.until(lambda: len(client.messages["/live/error"]) == 1)
    assert client.json("/live/error")[0]["error_mm"] == pytest.approx(5.0)
    assert client.json("/live/tip")[0]["z"] == 0.004


def test_nan_is_null_and_a_bad_message_does_not_stop_the_stream(live):
    odd = {"/odd": ("harness.Odd", {"type": "array"})}  # a schema the SDK refuses: schemaless instead
    with live.LiveView(port=0) as view:
        with Client(view.port) as client:
            view.start_case("a", SPEC, None, channels=odd)
            view.step(0, np.zeros(3), np.zeros((2, 3)), np.zeros(3), {"/gates": {"ok": True}})
            client.subscribe(view, "/live/tip", "/live/gates")
            view.step(1, np.zeros(3), np.full((2, 3), np.nan), np.zeros(3), {"/gates": {"bad": object()}})
            numpy_scalars = {"ok": np.bool_(False), "n": np.int64(2)}
            view.step(2, np.zeros(3), np.zeros((2, 3)), np.zeros(3), {"/gates": numpy_scalars})
            client.until(lambda: len(client.messages["/live/gates"]) == 1 and len(client.messages["/live/tip"]) == 2)
    assert view.errors == 1  # the object() of step 1
    assert client.channels["/live/odd"]["schema"] == ""
    assert client.json("/live/tip")[0] == {"step": 1, "t": 0.2, "x": None, "y": None, "z": None}
    assert client.json("/live/gates") == [{"ok": False, "n": 2}]


def _timed_steps(view, n: int) -> list[float]:
    target, points, actuation = np.zeros(3), np.zeros((2, 3)), np.zeros(3)
    extra = {"/timing": {"step": 0, "period_s": 0.1}}
    times = []
    for t in range(n):
        t0 = time.perf_counter()
        view.step(t, target, points, actuation, extra)
        times.append(time.perf_counter() - t0)
    return times


def test_step_does_not_block_without_a_client(live):
    with live.LiveView(port=0) as view:
        view.start_case("a", SPEC, None, channels=TIMING_CHANNEL)
        times = _timed_steps(view, 200)  # back to back, fewer than the queue holds
        assert view.wait_idle()
    assert view.dropped == 0 and view.steps == 200
    assert float(np.median(times)) < 100e-6, np.median(times)


def test_step_drops_instead_of_waiting_for_a_stalled_publisher(live, monkeypatch):
    release, handled = threading.Event(), []

    with live.LiveView(port=0, queue_size=1) as view:
        real = view._publish

        def stalled(item):
            release.wait(10)  # a publisher stuck (a slow serialiser, a sink that does not drain)
            handled.append(item[0])
            real(item)

        monkeypatch.setattr(view, "_publish", stalled)
        times = _timed_steps(view, 50)
        assert max(times) < 0.05, max(times)
        assert view.steps == 50 and view.dropped in (48, 49)  # one in the publisher's hands, one queued at most
        release.set()
        assert view.wait_idle()
    assert handled == ["step"] * (50 - view.dropped)


def test_close_stops_the_server(live):
    view = live.LiveView(port=0)
    port = view.port
    view.close()
    view.close()  # twice is fine
    view.step(0, np.zeros(3), np.zeros((1, 3)), np.zeros(3))  # after close: ignored, counted
    assert view.dropped == 1
    deadline = time.monotonic() + 2.0  # the SDK closes its listener in the background, at once or nearly
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
        except OSError:
            break
        time.sleep(0.01)
    else:
        pytest.fail(f"port {port} still accepts connections after close()")


def test_missing_foxglove_sdk_is_a_one_line_user_error(monkeypatch):
    from harness import live

    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove raises ImportError
    with pytest.raises(UserError) as err:
        live.LiveView(port=0)
    msg = str(err.value)
    assert "\n" not in msg and "foxglove-sdk" in msg and "pip install" in msg and "[live]" in msg


def test_a_port_in_use_is_refused_in_one_line(live):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        with pytest.raises(UserError) as err:
            live.LiveView(port=port)
    msg = str(err.value)
    assert "\n" not in msg and f"127.0.0.1:{port}" in msg and "in use" in msg


def test_a_port_out_of_range_is_refused_in_one_line():
    from harness import live

    with pytest.raises(UserError, match="0 to 65535"):
        live.LiveView(port=70000)


def _resolve(message: Any, path: str) -> Any:
    """A Foxglove message path's value (``.field``, ``[index]``) in ``message``."""
    for field, index in re.findall(r"\.(\w+)|\[(\d+)\]", path):
        message = message[field] if field else message[int(index)]
    return message


def test_the_shipped_layout_names_what_the_view_streams(live):
    layout = json.loads(live.LAYOUT_PATH.read_text())

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    configs = layout["configById"]
    kinds = {pid.split("!")[0] for pid in configs}
    assert {"3D", "Plot", "RawMessages"} <= kinds
    raw_topics = {c["topicPath"] for pid, c in configs.items() if pid.startswith("RawMessages!")}
    assert {"/live/timing", "/live/gates"} <= raw_topics
    plot_paths = [p["value"] for pid, c in configs.items() if pid.startswith("Plot!") for p in c["paths"]]
    assert "/live/error.error_mm" in plot_paths and "/live/actuation.actuation[0]" in plot_paths
    scene_topics = set(configs["3D!live"]["topics"])

    with live.LiveView(port=0) as view:
        with Client(view.port) as client:
            view.start_case("a", SPEC, None, channels=TIMING_CHANNEL)
            view.step(0, np.zeros(3), np.zeros((2, 3)), np.zeros(3), {"/timing": {"step": 0}, "/gates": {}})
            topics = {re.match(r"/[\w/]+", p).group(0) for p in plot_paths} | raw_topics | scene_topics
            client.until(lambda: topics <= set(client.channels))
            plotted = sorted({re.match(r"/[\w/]+", p).group(0) for p in plot_paths})
            client.subscribe(view, *plotted)
            view.step(1, np.ones(3), np.ones((2, 3)), np.ones(3))
            client.until(lambda: all(client.messages[t] for t in plotted))
    assert client.channels["/live/scene"]["schemaName"] == "foxglove.SceneUpdate"
    for path in plot_paths:
        topic = re.match(r"/[\w/]+", path).group(0)
        value = _resolve(client.json(topic)[0], path[len(topic) :])
        assert isinstance(value, float | int) and not isinstance(value, bool), path


def test_a_run_streams_every_step_of_every_case_and_each_cases_end(live, tmp_path):
    from harness import runner, suite

    path = tmp_path / "s.toml"
    path.write_text(
        '[suite]\nname = "live-run"\nseeds = [0]\nscenarios = ["nominal"]\nlead_in_s = 0.3\n'
        '[[cases]]\ntrajectory = "circle-v1"\nparams = { laps = 1, points_per_lap = 12 }\n'
        '[[cases]]\ntrajectory = "infinity-v1"\nparams = { laps = 1, points_per_lap = 10 }\n'
    )
    request = runner.RunRequest(suite=suite.load(str(path)), controller="static-inverse", robot="i-support")
    with live.LiveView(port=0) as view:
        with Client(view.port) as client:
            client.subscribe(view, "/live/case", "/live/error", "/live/tip")
            run_dir, results = runner.run(request, tmp_path / "run", progress=False, live=view)
            assert view.wait_idle()
            client.until(lambda: sum(m["status"] == "ok" for m in client.json("/live/case")) == 2)
    assert [r.ok for r in results] == [True, True] and view.dropped == 0
    errors = client.json("/live/error")
    assert len(errors) == sum(r.steps for r in results) + 2 * 3  # every step, the 0.3 s lead-ins too
    scored = [m["error_mm"] for m in errors if not m["lead_in"]]
    first = results[0].steps
    assert np.mean(scored[:first]) == pytest.approx(results[0].metrics["e_mean_mm"], rel=1e-9)
    names = [m["name"] for m in client.json("/live/case") if m["status"] == "ok"]
    assert names == [p.stem for p in sorted((run_dir / "cases").glob("*.mcap"))]


def test_run_live_refuses_a_busy_or_bad_port_before_anything_runs(live, tmp_path, capsys):
    from harness import cli

    argv = ["run", "suite", "standard", "--controller", "static-inverse", "--robot", "i-support"]
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        assert cli.main([*argv, "--out", str(tmp_path / "run"), "--live", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"cannot listen on 127.0.0.1:{port}" in err[0]
    assert not (tmp_path / "run").exists()  # nothing ran
    with pytest.raises(SystemExit) as code:
        cli.main([*argv, "--live", "70000"])
    assert code.value.code == 2 and "a port is 0 to 65535" in capsys.readouterr().err
