"""What the live view (harness.live) costs a paced control loop.

    python benchmarks/live_overhead.py [--steps 300] [--rounds 3] [--period 0.1] [--work-ms 5]

Runs a loop paced to absolute deadlines (``--period`` s apart, 100 ms as the arms' 10 Hz)
under three conditions: without a live view, with a view and no viewer, and with a view
and a viewer (a Foxglove WebSocket client in another process, subscribed to every topic
and reading everything); the conditions take turns (``--rounds``), so that a change in the
machine's load falls on all three. Each step does ``--work-ms`` of busy work (standing in for the controller and
the robot, holding the interpreter lock as they do), then calls ``LiveView.step`` with a
tip-and-mid robot's target, points, three actuations and a ``/timing`` row, then sleeps to
the next deadline. Prints, per run: the ``step()`` call's time (p50, p99, max, µs); the
loop's period, wake-up to wake-up (p50, p99, max, ms) and its lateness against the deadline
(p99, ms); and, with a viewer, what the publishing thread spent per step (p50, p99, µs: what
publishing inline would cost the loop), the messages the viewer got and the steps dropped.
Needs the ``live`` extra (foxglove-sdk) and ``websockets`` (the ``test`` extra).
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from harness.spec import RobotSpec

SPEC = RobotSpec(
    name="bench",
    n_actuators=3,
    actuation_low=(0.0, 0.0, 0.0),
    actuation_high=(1.0, 1.0, 1.0),
    tracked_points=("tip", "mid"),
)
TIMING = {"/timing": ("harness.Timing", {"type": "object"})}


def client(port: int) -> None:
    """The viewer: subscribe to every channel, as it is advertised; read until the server goes."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    counts: dict[str, int] = {}
    topics: dict[int, str] = {}
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        try:
            while True:
                frame = ws.recv()
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise":
                        time.sleep(0.02)  # see tests/test_live.py: a fresh channel takes a moment
                        subs = []
                        for c in msg["channels"]:
                            topics[len(topics) + 1] = c["topic"]
                            subs.append({"id": len(topics), "channelId": c["id"]})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif frame[0] == 0x01:
                    topic = topics[struct.unpack_from("<I", frame, 1)[0]]
                    counts[topic] = counts.get(topic, 0) + 1
        except ConnectionClosed:
            pass
    print(json.dumps(counts), flush=True)


def pct(values: list[float], q: float, scale: float) -> str:
    return f"{np.percentile(values, q) * scale:8.3f}"


def paced_loop(view, steps: int, period: float, work_s: float) -> tuple[list[float], list[float], list[float]]:
    """Call times of ``view.step`` (None: no view), periods and lateness, in s."""
    calls, wakes, late = [], [], []
    mid = np.array([0.0, 0.0, -0.1])
    start = time.perf_counter() + period
    for t in range(steps):
        deadline = start + t * period
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
        woke = time.perf_counter()
        wakes.append(woke)
        late.append(woke - deadline)
        while time.perf_counter() - woke < work_s:  # the controller and the robot
            pass
        phase = 2 * np.pi * t / 100
        target = np.array([0.05 * np.cos(phase), 0.05 * np.sin(phase), -0.2])
        points = np.stack([target + 0.001, mid])
        actuation = np.array([0.3, 0.5, 0.7]) + 0.01 * t % 0.2
        extra = {"/timing": {"step": t, "period_s": period, "compute_s": work_s}}
        if view is not None:
            t0 = time.perf_counter()
            view.step(t, target, points, actuation, extra)
            calls.append(time.perf_counter() - t0)
    return calls, list(np.diff(wakes)), late


def report(label: str, calls: list[float], periods: list[float], late: list[float]) -> None:
    step = f"step() µs p50 {pct(calls, 50, 1e6)} p99 {pct(calls, 99, 1e6)} max {pct(calls, 100, 1e6)}" if calls else ""
    print(
        f"{label:<22} period ms p50 {pct(periods, 50, 1e3)} p99 {pct(periods, 99, 1e3)} "
        f"max {pct(periods, 100, 1e3)} | late p99 {pct(late, 99, 1e3)} ms | {step}"
    )


def with_viewer(steps: int, period: float, work: float, publish_times: list[float], counts: dict[str, int]):
    """One paced loop with a view and a viewer process subscribed to every topic."""
    from harness.live import LiveView

    with LiveView(port=0) as view:
        real = view._publish

        def timed(item):
            t0 = time.perf_counter()
            real(item)
            if item[0] == "step":
                publish_times.append(time.perf_counter() - t0)

        view._publish = timed
        viewer = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--client", str(view.port)], stdout=subprocess.PIPE
        )
        view.start_case("bench", SPEC, np.zeros((200, 3)), channels=TIMING)
        topics = ("/live/tip", "/live/mid", "/live/error", "/live/scene", "/live/timing")
        deadline = time.monotonic() + 10
        while not all(view.subscribed(t) for t in topics):
            if time.monotonic() > deadline:
                sys.exit("the viewer did not subscribe within 10 s")
            time.sleep(0.01)
        result = paced_loop(view, steps, period, work)
        view.wait_idle()
        counts["dropped"] = counts.get("dropped", 0) + view.dropped
    for topic, n in json.loads(viewer.communicate(timeout=10)[0] or b"{}").items():
        counts[topic] = counts.get(topic, 0) + n
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="steps per condition, over all rounds")
    ap.add_argument("--rounds", type=int, default=3, help="the conditions take turns, this many times")
    ap.add_argument("--period", type=float, default=0.1, help="s between deadlines")
    ap.add_argument("--work-ms", type=float, default=5.0, help="busy work per step, ms")
    ap.add_argument("--client", type=int, metavar="PORT", help=argparse.SUPPRESS)  # the viewer process
    args = ap.parse_args()
    if args.client is not None:
        client(args.client)
        return
    from harness.live import LiveView

    work, n = args.work_ms / 1e3, max(2, args.steps // args.rounds)
    print(
        f"{n * args.rounds} steps per condition in {args.rounds} rounds, {args.period * 1e3:g} ms period, "
        f"{args.work_ms:g} ms work; load {os.getloadavg()}"
    )
    runs: dict[str, tuple[list[float], list[float], list[float]]] = {
        k: ([], [], []) for k in ("no live view", "view, no viewer", "view and a viewer")
    }
    publish_times: list[float] = []
    counts: dict[str, int] = {}

    def add(label, result):
        for pooled, part in zip(runs[label], result, strict=True):
            pooled.extend(part)

    for _ in range(args.rounds):
        add("no live view", paced_loop(None, n, args.period, work))
        with LiveView(port=0) as view:
            view.start_case("bench", SPEC, None, channels=TIMING)
            add("view, no viewer", paced_loop(view, n, args.period, work))
        add("view and a viewer", with_viewer(n, args.period, work, publish_times, counts))
    for label, result in runs.items():
        report(label, *result)
    dropped = counts.pop("dropped", 0)
    print(
        f"publishing thread per step: p50 {pct(publish_times, 50, 1e6)} µs, p99 {pct(publish_times, 99, 1e6)} µs; "
        f"dropped {dropped}; the viewer got {sum(counts.values())} messages: {counts}; load {os.getloadavg()}"
    )


if __name__ == "__main__":
    main()
