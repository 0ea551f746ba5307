"""``harness rig`` (the simulated rig), ``harness hw check`` (a dry run of a real arm: the
tracker read, the box never armed) and ``harness calibrate frame`` (an action of the
``calibrate`` command of :mod:`harness.calibration`).

The plugin's commands, registered through the ``harness.commands`` entry point ``rig``;
every command loads this module, so it imports nothing heavy at import.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from harness import argtypes
from harness.calibration_cli import add_calibrate_action
from harness.errors import UserError
from harness_plugins.hardware.facts import ARMS, for_twin


def _check_out_file(path: Path) -> None:
    """Refuse, before the rig starts or the arm moves, an output file that could not be
    written at the end: a folder, a missing parent folder, one this process cannot write in."""
    import tempfile

    from harness import _atomic

    _atomic.check_writable(path)
    parent = path.parent
    if not parent.is_dir():
        raise UserError(f"cannot write {path}: the folder {parent} does not exist")
    try:
        # Permission bits do not tell (root, read-only mounts, /proc): a file made and removed does.
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror or exc} in {parent}") from None


def _number_list(text: str, n: int) -> list[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n:
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
    return values


def _frame_offset(text: str) -> list[float]:
    """X,Y,Z in mm within the rig's room, ROLL,PITCH,YAW in degrees within one turn: a value
    past these (or NaN, inf) is refused here, not in the tracker's thread at its first frame."""
    from harness_plugins.hardware.rig import MAX_OFFSET_M

    values = _number_list(text, 6)
    limit_mm = MAX_OFFSET_M * 1000.0
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    if any(abs(v) > limit_mm for v in values[:3]) or any(abs(v) > 360.0 for v in values[3:]):
        raise argparse.ArgumentTypeError(
            f"expected X,Y,Z within +-{limit_mm:g} mm and ROLL,PITCH,YAW within +-360 degrees, got {text!r}"
        )
    return values


# ---------------------------------------------------------------------------- rig


def _configure_rig(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="i-support", help="the twin to simulate (default i-support)")
    p.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="twin setting")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="the twin's noise seed")
    p.add_argument("--watchdog-ms", type=float, default=500.0, help="box: vent after this long without a valid command")
    p.add_argument("--cap", type=int, default=255, help="box: the firmware's digit cap (0-255)")
    p.add_argument("--baud", type=int, default=250000, help="box: emulate this line speed (0: no delay)")
    defaults = ", ".join(f"{a.full_scale_bar:g} {a.title}" for a in ARMS)
    p.add_argument("--full-scale-bar", type=float, help=f"box: bar at digit 255 (default: {defaults})")
    p.add_argument("--rate-hz", type=float, default=100.0, help="tracker: frame rate")
    p.add_argument("--latency-ms", type=float, default=0.0, help="tracker: age of each frame when it is sent")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="tracker: extra uniform random age, 0..this")
    p.add_argument("--drop-rate", type=float, default=0.0, help="tracker: fraction of frames not sent")
    p.add_argument("--drop-burst", type=int, default=1, help="tracker: dropped frames come in bursts of this many")
    p.add_argument(
        "--frame-offset",
        type=_frame_offset,
        default=None,
        metavar="X,Y,Z,ROLL,PITCH,YAW",
        help="tracker: the base frame's pose in the tracker's frame (mm within +-10000, degrees within +-360)",
    )
    p.add_argument("--tip-body", default="tip", help="tracker: the tip's rigid-body name")
    p.add_argument("--mid-body", default="mid", help="tracker: the mid-section's rigid-body name (two-module arms)")
    p.add_argument("--tracker-port", type=int, default=0, help="tracker: UDP command port (default: a free one)")
    p.add_argument(
        "--natnet", default="3.0", metavar="VERSION", help="tracker: the NatNet version to speak, 3.0 4.0 or 4.1"
    )
    p.add_argument(
        "--multicast",
        nargs="?",
        const="239.255.42.99",
        default=None,
        metavar="GROUP",
        help="tracker: send frames to this multicast group on the loopback interface (default group "
        "239.255.42.99, Motive's), not unicast to each client",
    )
    p.add_argument(
        "--data-port",
        type=int,
        default=None,
        help="tracker: UDP port frames go to (default: 1511 with --multicast, else a free one)",
    )
    p.add_argument(
        "--readback",
        action="store_true",
        help="box: fit a pressure readback (P answered with the twin's chamber pressures; default: an old box)",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: at Ctrl-C or SIGTERM)")
    p.add_argument(
        "--log",
        type=argtypes.nonempty_path,
        help="write the box's events and received lines here (JSON) at exit (checked at start)",
    )


def rig_options(args: argparse.Namespace) -> Any:
    """``RigOptions`` from the command line (validated: one line and exit 2 otherwise)."""
    from harness_plugins.hardware import natnet
    from harness_plugins.hardware.frames import FrameTransform
    from harness_plugins.hardware.rig import RigOptions

    checks = [
        (0 < args.watchdog_ms <= 60_000, "--watchdog-ms must be in (0, 60000]"),
        (0 <= args.cap <= 255, "--cap must be 0..255"),
        (0 <= args.baud <= 4_000_000, "--baud must be 0..4000000"),
        (0 < args.rate_hz <= 1000, "--rate-hz must be in (0, 1000]"),
        (0 <= args.latency_ms <= 5000 and 0 <= args.jitter_ms <= 5000, "--latency-ms and --jitter-ms must be 0..5000"),
        (0 <= args.drop_rate < 1, "--drop-rate must be in [0, 1)"),
        (1 <= args.drop_burst <= 1000, "--drop-burst must be 1..1000"),
        (0 <= args.tracker_port <= 65535, "--tracker-port must be 0..65535"),
        (args.full_scale_bar is None or 0 < args.full_scale_bar <= 20, "--full-scale-bar must be in (0, 20]"),
        (args.duration is None or 0 < args.duration <= 1e7, "--duration must be in (0, 10000000] s"),
        (args.data_port is None or 1 <= args.data_port <= 65535, "--data-port must be 1..65535"),
    ]
    for ok, message in checks:
        if not ok:
            raise UserError(message)
    try:
        version = natnet.parse_version(args.natnet)
    except ValueError as exc:
        raise UserError(f"--natnet: {exc}") from None
    try:
        group = None if args.multicast is None else natnet.check_multicast_group(args.multicast)
    except ValueError as exc:
        raise UserError(f"--multicast: {exc}") from None
    data_port = args.data_port if args.data_port is not None else (natnet.DATA_PORT if group else 0)
    if data_port and data_port == args.tracker_port:
        raise UserError(f"the tracker's data port and command port (--tracker-port) must differ, both are {data_port}")
    offset = None
    if args.frame_offset is not None:
        x, y, z, r, p, yw = args.frame_offset
        offset = FrameTransform.from_pose([x / 1000.0, y / 1000.0, z / 1000.0], [r, p, yw])
    return RigOptions(
        robot=args.robot,
        robot_config=argtypes.parse_sets(args.robot_sets, "--robot-set"),
        seed=args.seed,
        watchdog_s=args.watchdog_ms / 1000.0,
        cap=args.cap,
        baud=args.baud or None,
        full_scale_bar=args.full_scale_bar,
        rate_hz=args.rate_hz,
        latency_s=args.latency_ms / 1000.0,
        jitter_s=args.jitter_ms / 1000.0,
        drop_rate=args.drop_rate,
        drop_burst=args.drop_burst,
        frame_offset=offset,
        body_names={"tip": args.tip_body, "mid": args.mid_body},
        tracker_port=args.tracker_port,
        natnet_version=version,
        multicast_group=group,
        data_port=data_port,
        readback=args.readback,
    )


def _cmd_rig(args: argparse.Namespace) -> int:
    from harness import _atomic
    from harness_plugins.hardware.rig import Rig

    options = rig_options(args)
    if args.log is not None:
        _check_out_file(args.log)  # now, not after a rehearsal of an hour
    rig = Rig(options)

    def stop(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    # SIGTERM is the rig's ordinary stop, as Ctrl-C is: it closes, writes its log and exits 0.
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        _serve(rig, args)
    except KeyboardInterrupt:
        pass
    finally:
        # A second signal must not cut the log short.
        sigint = signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            rig.close()
            if args.log is not None:
                _atomic.write_text(args.log, _rig_log(rig))
        finally:
            signal.signal(signal.SIGINT, sigint)
            signal.signal(signal.SIGTERM, previous)
    ev = rig.box.events()
    sets = sum(e.kind == "set" for e in ev)
    vents = sum(e.kind == "vent" for e in ev)
    trips = sum(e.kind == "trip" for e in ev)
    print(
        f"rig: stopped; {sets} set-all commands applied, {vents} vents, {trips} watchdog trips; slowest twin step "
        f"{rig.max_tick_s * 1000:.1f} ms, longest box loop gap {rig.box.max_gap_s * 1000:.1f} ms",
        file=sys.stderr,
    )
    if (why := rig.failure) is not None:
        # Not bad input (that is refused before the rig starts): a rig that lost a part must
        # not look like one that was stopped.
        print(f"harness: rig failed: {why}", file=sys.stderr)
        return 1
    return 0


def _serve(rig: Any, args: argparse.Namespace) -> None:
    """Start the rig, print how to reach it, and serve until the duration, a signal or a failure."""
    rig.start()
    host, port = rig.tracker_address
    arm = for_twin(args.robot)
    hw = arm.robot if arm is not None else f"{args.robot}-hw"
    b = rig.box.logic
    print(f"rig: the {args.robot} twin behind a fake pressure box and a fake tracker (Ctrl-C stops it)")
    wd_ms = b.watchdog_s * 1000
    print(f"  box:     {rig.port}  (protocol 1, {b.channels} channels, cap {b.cap}, watchdog {wd_ms:.0f} ms)")
    tr = rig.tracker
    version = ".".join(str(v) for v in tr.natnet_version[:2])
    if tr.multicast_group is None:
        streams, extra = f"unicast to each client, data port {tr.data_port}", ""
    else:
        # The motioncapture package joins the group on interface_ip (default 0.0.0.0: the
        # interface the kernel routes the group to, not loopback); the rig sends on loopback.
        streams = f"multicast to {tr.multicast_group}:{tr.data_port} on {host}"
        extra = f" --robot-set tracker_options=interface_ip={host}"
    print(
        f"  tracker: {host}:{port}  (NatNet {version}, {streams}, {rig.options.rate_hz:g} Hz, bodies "
        f"{', '.join(tr.bodies)})"
    )
    print(
        f"  use:     --robot {hw} --robot-set port={rig.port} --robot-set tracker=loopback "
        f"--robot-set tracker_host={host} --robot-set tracker_port={port}"
    )
    print(
        "  or, through the motioncapture package: --robot-set tracker=motioncapture "
        f"--robot-set mocap_type=optitrack --robot-set tracker_host={host} --robot-set tracker_port={port}{extra}",
        flush=True,
    )
    t0 = time.monotonic()
    while (args.duration is None or time.monotonic() - t0 < args.duration) and rig.failure is None:
        time.sleep(0.05)


def _rig_log(rig: Any) -> str:
    """The ``--log`` file: the box's events, the lines it received, and what failed, if anything."""
    import json

    events = [{"t": e.t, "kind": e.kind, "digits": list(e.digits), "detail": e.detail} for e in rig.box.events()]
    lines = [{"t": t, "line": line.decode("ascii", "replace")} for t, line in rig.box.lines]
    log: dict[str, Any] = {"events": events, "lines": lines}
    if rig.failure is not None:
        log["failure"] = {
            "reason": rig.failure,
            "traceback": rig.box.error_traceback or rig.tracker.error_traceback,
        }
    return json.dumps(log, indent=1) + "\n"


# ---------------------------------------------------------------------------- calibrate frame


def _configure_frame(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", required=True, help="the hardware robot (e.g. i-support-hw)")
    p.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot setting")
    p.add_argument(
        "--out",
        type=argtypes.nonempty_path,
        required=True,
        help="the frame file to write (TOML; checked before the arm moves)",
    )
    p.add_argument("--level", type=float, default=0.6, help="each actuator in turn at this fraction of its range")
    p.add_argument("--settle", type=float, default=3.0, help="seconds to settle at each pose")
    p.add_argument("--samples", type=int, default=10, help="steps averaged at each pose")
    p.add_argument("--twin", help="the model robot (default: the one the robot's spec names)")
    p.add_argument("--twin-set", action="append", dest="twin_sets", metavar="KEY=VALUE", help="twin setting")


def _twin_of(robot: Any) -> str | None:
    """The twin a hardware robot is modelled on: this package's arms name it in a typed field
    (``HardwareArm.twin``); another hardware robot in its spec (``extra["twin"]``)."""
    from harness_plugins.hardware.arms import HardwareArm

    if isinstance(robot, HardwareArm) and robot.twin:
        return robot.twin
    return robot.spec.extra.get("twin")


def _cmd_frame(args: argparse.Namespace) -> int:
    import numpy as np

    from harness import plugins
    from harness.runner import make_robot
    from harness_plugins.hardware.calibrate import calibrate_frame, write

    if not 0 < args.settle <= 120 or not 1 <= args.samples <= 1000:
        raise UserError("--settle must be in (0, 120] s and --samples in 1..1000")
    if not 0 < args.level <= 1:
        raise UserError("--level must be in (0, 1] (a fraction of each actuator's range)")
    # The calibration drives the arm for a minute or more: refuse an --out it could not write now.
    _check_out_file(args.out)
    config = argtypes.parse_sets(args.robot_sets, "--robot-set")
    if config.get("frame"):
        print(f"calibrate: measuring in the tracker's frame; {config['frame']} is not applied", file=sys.stderr)
    config["frame"] = ""
    robot, _ = make_robot(args.robot, config)
    try:
        if not robot.spec.hardware:
            raise UserError(f"{args.robot} is not a hardware robot; a frame is calibrated on a real arm")
        twin_name = args.twin or _twin_of(robot)
        if not twin_name:
            raise UserError(f"{args.robot} names no twin in its spec; pass --twin")
        twin_config = {
            "actuation_high": max(robot.spec.actuation_high),
            **argtypes.parse_sets(args.twin_sets, "--twin-set"),
        }
        twin = plugins.instantiate(plugins.get_robot(twin_name), twin_config)
        try:
            cal = calibrate_frame(robot, twin, level=args.level, settle_s=args.settle, samples=args.samples)
        finally:
            twin.close()
    finally:
        robot.close()
    write(args.out, cal, args.robot, twin_name, args.level)
    rest = cal.measured[0, 0]
    print(f"frame of {args.robot} written to {args.out}")
    print(f"  rest (tracker frame): {np.array2string(rest * 1000, precision=1)} mm")
    print(f"  rotation rows: {np.array2string(cal.frame.rotation, precision=4)}")
    print(f"  translation: {np.array2string(cal.frame.translation * 1000, precision=1)} mm")
    print(f"  direction residuals: {', '.join(f'{r:.1f}' for r in cal.residual_deg)} deg")
    if cal.residual_deg.max() > 10.0:
        print(
            "calibrate: a residual above 10 deg: check that each chamber is on the channel the twin expects",
            file=sys.stderr,
        )
    print(f"  use it with --robot-set frame={args.out}")
    return 0


add_calibrate_action(
    "frame",
    "record the rest position and axes in the tracker's frame (a frame file for later runs)",
    configure=_configure_frame,
    run=_cmd_frame,
)


# ---------------------------------------------------------------------------- hw check


def _configure_check(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", required=True, help="the hardware robot (e.g. i-support-hw)")
    p.add_argument(
        "--robot-set",
        action="append",
        dest="robot_sets",
        metavar="KEY=VALUE",
        help="robot setting, as for a run (config=rig.toml reads the lab's file)",
    )
    p.add_argument("--duration", type=float, default=2.0, help="seconds of tracker frames to read (default 2)")
    p.add_argument(
        "--rate-hz", type=float, help="the tracker's expected frame rate (default: the one its frame intervals show)"
    )
    p.add_argument("--json", action="store_true", help="the findings as JSON (a list of {level, topic, text})")


def _cmd_hw(args: argparse.Namespace) -> int:
    if getattr(args, "hw_action", None) != "check":
        raise UserError("say what to do: check (see 'harness hw --help')")
    return _cmd_check(args)


def _cmd_check(args: argparse.Namespace) -> int:
    """The robot's dry run (its class's ``dry_run(config, duration_s)``, found by duck typing):
    one line per finding; 0 when none failed, 1 when one did."""
    import json

    from harness import plugins
    from harness.errors import PluginError
    from harness_plugins.hardware.dryrun import MAX_DURATION_S, Finding

    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_DURATION_S):
        raise UserError(f"--duration must be in (0, {MAX_DURATION_S:g}] s")
    if args.rate_hz is not None and not (math.isfinite(args.rate_hz) and 0 < args.rate_hz <= 10_000):
        raise UserError("--rate-hz must be in (0, 10000]")
    config = argtypes.parse_sets(args.robot_sets, "--robot-set")
    record = plugins.get_robot(args.robot)
    try:
        factory = record.load()
    except (Exception, SystemExit) as exc:
        raise PluginError(
            f"robot {args.robot!r}: cannot load its factory {record.factory!r} ({plugins.one_line(exc)})"
        ) from None
    dry = getattr(factory, "dry_run", None)
    if not callable(dry):
        raise UserError(f"{args.robot} has no dry run (not a hardware robot)")
    extra = {} if args.rate_hz is None else {"expected_rate_hz": args.rate_hz}
    found = dry(config, args.duration, **extra)
    try:
        findings = [Finding(str(f.level), str(f.topic), str(f.text)) for f in found]
    except (AttributeError, TypeError, ValueError) as exc:
        raise PluginError(f"robot {args.robot!r}: its dry run returned no list of findings ({exc})") from None
    if args.json:
        print(json.dumps([f.to_dict() for f in findings], indent=1))
    else:
        for f in findings:
            print(f.line())
    return 1 if any(f.level == "fail" for f in findings) else 0


def register(sub: Any) -> dict[str, Callable[[argparse.Namespace], int]]:
    """Add ``rig`` and ``hw`` (``hw check``) to the ``harness`` subcommands; return their handlers."""
    rg = sub.add_parser("rig", help="simulated rig: a fake pressure box (pty) and tracker driving a twin in real time")
    _configure_rig(rg)
    hw = sub.add_parser("hw", help="real arms: 'hw check' is a dry run (the tracker read, the box never armed)")
    hw_sub = hw.add_subparsers(dest="hw_action", metavar="ACTION", parser_class=type(hw))
    _configure_check(
        hw_sub.add_parser(
            "check",
            help="dry run: bodies, frame file, rest pose, frame rate, gaps, latency, the box's port; "
            "no byte is sent to the box",
        )
    )
    return {"rig": _cmd_rig, "hw": _cmd_hw}
