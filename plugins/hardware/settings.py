"""Settings of the hardware robots (``--robot-set``), also readable from a lab's TOML file.

``--robot-set config=rig.toml`` reads the file's ``[robot]`` table as settings; any other
``--robot-set`` given with it wins over the file. Paths in the file (``frame``) are
relative to the file. The format is in ``docs/hardware.md``; ``examples/lab-rig.toml`` is
a complete example. This module imports nothing heavy (listing plugins reads it).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from harness import SettingError, Settings, UserError, setting
from harness.settings import coerce
from harness_plugins.hardware.facts import AM_I_SUPPORT, I_SUPPORT, ArmFacts

S = TypeVar("S", bound="ArmSettings")


class TrackerKind(StrEnum):
    """Where the poses come from."""

    MOTIONCAPTURE = "motioncapture"  # a real system through the motioncapture package
    LOOPBACK = "loopback"  # the simulated rig's tracker ('harness rig'), without that package


class MocapType(StrEnum):
    """The motion-capture systems the motioncapture package speaks to."""

    VICON = "vicon"
    OPTITRACK = "optitrack"
    QUALISYS = "qualisys"
    VRPN = "vrpn"
    MOCK = "mock"  # the package's static test source


class RealTimeMode(StrEnum):
    """Whether the control loop runs under SCHED_FIFO while the arm is armed."""

    AUTO = "auto"  # when this process may (else one line says so, and it runs at normal priority)
    FIFO = "fifo"  # required: refused at start-up when not permitted
    OFF = "off"


class Quantise(StrEnum):
    """How device units become the box's whole digits."""

    DIFFUSE = "diffuse"  # each chamber's rounding error is carried into its next command
    ROUND = "round"  # each command rounded on its own


@dataclass(frozen=True)
class ArmSettings(Settings):
    """What both arms share: the box, the tracker, the frame, safety and timing limits."""

    arm: ClassVar[ArmFacts | None] = None  # the first-party arm these settings are of (not a setting)
    config: str = setting("", "lab TOML file whose [robot] table holds these settings; other --robot-set values win")
    port: str = setting("", "serial port of the pressure box, e.g. /dev/ttyACM0 ('harness rig' prints one)")
    baud: int = setting(250000, "serial line speed (the firmware's)", ge=1200, le=4_000_000)
    ack_timeout_ms: float = setting(
        50.0, "wait this long for the box's acknowledgement before it counts as stalled", gt=0, le=2000
    )
    # The base class defaults to the I-Support's box, as it always did.
    full_scale_bar: float = setting(I_SUPPORT.full_scale_bar, "pressure at box digit 255 (bar)", gt=0, le=20)
    actuation_high: float = setting(
        100.0, "upper actuation bound in device units (the twin's; the spec's)", gt=0, le=255
    )
    tracker: TrackerKind = setting(TrackerKind.MOTIONCAPTURE, "motion-capture source")
    mocap_type: MocapType = setting(MocapType.VICON, "system type for tracker=motioncapture")
    tracker_host: str = setting("localhost", "address of the motion-capture system (or of the rig)")
    tracker_port: int | None = setting(
        None,
        "its port: OptiTrack command port, Qualisys, Vicon/VRPN host:port; the rig's port (loopback)",
        ge=1,
        le=65535,
    )
    tracker_options: str = setting("", "more motioncapture configuration: key=value pairs separated by commas")
    tip_body: str = setting("tip", "name of the tip's rigid body in the motion-capture system")
    frame: str = setting("", "frame file from 'harness calibrate frame' (empty: the tracker frame is the base frame)")
    quantise: Quantise = setting(
        Quantise.DIFFUSE,
        "whole digits for the box: diffuse (carry each chamber's rounding error into its next command) or round",
    )
    max_slew: float | None = setting(None, "largest change per step and chamber, device units (empty: no limit)", gt=0)
    reset_settle_s: float = setting(3.0, "vented wait at each reset for the arm to come to rest (s)", ge=0, le=120)
    max_pose_age_ms: float = setting(50.0, "a pose older than this is not fresh (ms)", gt=0, le=2000)
    max_stale_steps: int = setting(3, "consecutive steps without a fresh pose before the case fails", ge=0, le=100)
    sync_to_frame: bool = setting(
        True, "read the first frame after each period's end (false: the newest frame at the period's end)"
    )
    overrun_ms: float = setting(5.0, "a loop period longer than 1/rate + this is an overrun (ms)", gt=0, le=1000)
    command_jitter_ms: float = setting(
        20.0, "a command period further than this from 1/rate, either way, is off period (ms)", gt=0, le=1000
    )
    max_overrun_pct: float = setting(
        2.0,
        "a case with more overruns, or more off-period commands, than this percentage of its steps fails",
        ge=0,
        le=100,
    )
    max_dropped_pct: float = setting(
        5.0, "a case with more steps without a fresh pose than this percentage fails", ge=0, le=100
    )
    rest_tolerance_mm: float | None = setting(
        5.0,
        "at each reset the vented arm must come within this of the rest pose (the frame file's, else the spec's) "
        "or the case fails (empty: not checked)",
        gt=0,
        le=1000,
    )
    rest_wait_s: float = setting(
        5.0,
        "longest extra vented wait at a reset, after reset_settle_s, for the arm to reach its rest pose (s)",
        ge=0,
        le=120,
    )
    max_speed_mm_s: float | None = setting(
        1500.0,
        "fastest a tracked point may move between two tracker frames (plus 2 mm of noise, frames at least 10 ms "
        "apart); faster is a glitch: the arm is vented and the case fails (empty: not checked)",
        gt=0,
        le=100_000,
    )
    workspace_margin_mm: float | None = setting(
        20.0,
        "the tip may leave the spec's workspace box by this much before the case fails (empty: not checked)",
        ge=0,
        le=1000,
    )
    realtime: RealTimeMode = setting(
        RealTimeMode.AUTO, "the control loop under SCHED_FIFO while armed: auto (when permitted), fifo, off"
    )
    stop_key: bool = setting(True, "space or Esc on the terminal vents the arm at once and stops the run")
    pressure_readback: bool = setting(
        False,
        "read the chambers' pressures back from the box after each command and record them in /timing "
        "(the firmware needs READBACK_PINS; a box without them is refused at start-up)",
    )

    @classmethod
    def from_config(cls: type[S], config: Mapping[str, Any] | None, owner: str = "") -> S:
        """Settings from ``--robot-set``; with ``config=FILE``, the file's ``[robot]`` table under them."""
        given = dict(config or {})
        path = given.get("config")
        if path:
            try:
                path = coerce("config", path, str)  # a lab file's path: a string, no control characters
            except SettingError as exc:
                raise SettingError(f"{owner} {exc}" if owner else str(exc)) from None
            given = {**read_lab_file(path, cls, owner), **given}
        return super().from_config(given, owner)

    def preflight(self) -> None:
        """What the command line checks before torch or the twin loads, in the order the robot
        checks it: the frame file is this arm's (first-party arms), the tracker options parse,
        the box's port exists (a device path; the driver opens it later and says more if it
        cannot)."""
        import os

        if self.frame and self.arm is not None:  # another arm's frame file: refused first, as the robot does
            from harness_plugins.hardware.frames import load_own

            load_own(self.frame, self.arm.robot, self.arm.twin)
        self.mocap_options()
        if self.port.startswith("/") and not os.path.exists(self.port):
            raise UserError(
                f"the pressure box's serial port {self.port} does not exist "
                "(is the box plugged in? 'ls /dev/tty*' lists ports)"
            )

    def mocap_options(self) -> dict[str, str]:
        """``tracker_options`` as a dict; a malformed entry is a one-line error."""
        out = {}
        for item in filter(None, (p.strip() for p in self.tracker_options.split(","))):
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                raise UserError(f"tracker_options expects key=value pairs separated by commas, got {item!r}")
            out[key.strip()] = value.strip()
        return out


def read_lab_file(path: str, cls: type[Settings], owner: str = "") -> dict[str, Any]:
    """The ``[robot]`` table of a lab's TOML file, with ``frame`` made relative to the file."""
    p = Path(path).expanduser()
    where = f"{owner} config {p}" if owner else str(p)
    if not p.is_file():
        raise UserError(f"{where} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{where}: malformed TOML: {exc}") from None
    table = data.get("robot")
    if not isinstance(table, dict) or set(data) - {"robot"}:
        raise UserError(f"{where}: expected a single [robot] table of settings")
    if "config" in table:
        raise UserError(f"{where}: a lab file cannot name another config")
    unknown = sorted(set(table) - set(cls.names()))
    if unknown:
        raise UserError(f"{where}: unknown setting(s) {', '.join(unknown)}; known: {', '.join(cls.names())}")
    out = dict(table)
    if out.get("frame"):
        out["frame"] = str((p.parent / out["frame"]).resolve())
    return out


@dataclass(frozen=True)
class ISupportHWSettings(ArmSettings):
    """``i-support-hw``: device units are box digits (§2.1: 0-255 -> 0-1.5 bar); the spec's 0-100."""

    arm = I_SUPPORT

    full_scale_bar: float = setting(
        I_SUPPORT.full_scale_bar,
        f"pressure at box digit 255 (bar); §2.1: {I_SUPPORT.full_scale_bar:g}",
        gt=0,
        le=20,
    )
    actuation_high: float = setting(
        100.0, "upper bound in digits (the datasets use 100; the box allows 255)", gt=0, le=255
    )


@dataclass(frozen=True)
class AMISupportHWSettings(ArmSettings):
    """``am-i-support-hw``: device units are percent of 4 bar (§2.2), tip and mid-section tracked."""

    arm = AM_I_SUPPORT

    full_scale_bar: float = setting(
        AM_I_SUPPORT.full_scale_bar,
        f"pressure at box digit 255 (bar); the modules work over 0-{AM_I_SUPPORT.full_scale_bar:g} bar",
        gt=0,
        le=20,
    )
    actuation_high: float = setting(100.0, "upper bound in percent of 4 bar", gt=0, le=100)
    # Two modules at 0-4 bar move the tip up to 0.2 m in a step of 100 ms when babbling (the twins).
    max_speed_mm_s: float | None = setting(
        5000.0,
        "fastest a tracked point may move between two tracker frames (plus 2 mm of noise, frames at least 10 ms "
        "apart); faster is a glitch: the arm is vented and the case fails (empty: not checked)",
        gt=0,
        le=100_000,
    )
    mid_body: str = setting("mid", "name of the mid-section's rigid body (end of the proximal module)")
