"""The real I-Support and AM-I-Support: a pressure box and a tracker behind ``harness.Robot``.

Their spec is the twin's (obtained through the plugin registry, with the same
``actuation_high``): actuators, bounds, tracked points, rate, workspace, rest position and
trajectory sizes, so that a controller trained on the twin applies unchanged, with
``hardware=True`` and only the ``nominal`` scenario (a real arm plays no simulated
disturbance). Device units become box digits by the pressures they stand for: the twin's
``pa_per_unit`` over the box's ``full_scale_bar / 255``: 1 digit per digit on the
I-Support (§2.1), 2.55 digits per percent of 4 bar on the AM-I-Support (§2.2).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from harness import RobotSpec, UserError, plugins
from harness_plugins.hardware import (
    BoxDriver,
    FrameTransform,
    GateLimits,
    HardwareRobot,
    Safety,
    TimingLimits,
    Tracker,
    import_motioncapture,
    open_tracker,
    require_port,
)
from harness_plugins.hardware.dryrun import Finding, dry_run
from harness_plugins.hardware.facts import AM_I_SUPPORT, I_SUPPORT, ArmFacts, pa_per_unit
from harness_plugins.hardware.frames import load_own
from harness_plugins.hardware.settings import AMISupportHWSettings, ArmSettings, ISupportHWSettings, TrackerKind

BAR = 1.0e5


def _twin_spec(twin: str, actuation_high: float) -> Any:
    robot = plugins.instantiate(plugins.get_robot(twin), {"actuation_high": actuation_high})
    try:
        return robot.spec
    finally:
        robot.close()


class HardwareArm(HardwareRobot):
    """A thesis arm on the real rig; subclasses name the robot, its twin and its bodies.

    ``dry_run`` (``harness hw check``) checks the same settings and reads only the tracker:
    the box's port is opened and closed, never written to, so the box is never armed."""

    Settings: type[ArmSettings] = ArmSettings
    arm: ArmFacts | None = None
    """The arm's fixed facts (``facts``), for the first-party arms; ``robot_name`` and ``twin`` are its."""
    robot_name = ""
    twin = ""

    def __init__(self, settings: ArmSettings | None = None, **overrides: Any) -> None:
        self.settings = s = self.Settings.build(settings, overrides)
        spec, digits_per_unit, top = self._hardware_spec(s)
        # Everything a user can get wrong is refused before the port opens.
        frame, options = self._refuse_bad_settings(s)
        box = BoxDriver(s.port, baud=s.baud, limit=math.floor(top + 1e-6), ack_timeout_s=s.ack_timeout_ms / 1000.0)
        try:
            tracker = self._open_tracker(s, options)
        except BaseException:
            box.close()
            raise
        try:
            super().__init__(
                spec,
                box,
                tracker,
                digits_per_unit=digits_per_unit,
                frame=frame,
                limits=TimingLimits(
                    overrun_tolerance_s=s.overrun_ms / 1000.0,
                    command_tolerance_s=s.command_jitter_ms / 1000.0,
                    max_overrun_fraction=s.max_overrun_pct / 100.0,
                    max_dropped_fraction=s.max_dropped_pct / 100.0,
                ),
                safety=Safety(
                    max_slew=s.max_slew,
                    max_stale_steps=s.max_stale_steps,
                    max_pose_age_s=s.max_pose_age_ms / 1000.0,
                    reset_settle_s=s.reset_settle_s,
                    sync_to_frame=s.sync_to_frame,
                    quantise=str(s.quantise),
                    realtime=str(s.realtime),
                    stop_key=s.stop_key,
                    pressure_readback=s.pressure_readback,
                    gates=self._gate_limits(s),
                ),
            )
        except BaseException:
            tracker.close()
            box.close()
            raise

    @classmethod
    def dry_run(
        cls,
        config: Mapping[str, Any] | ArmSettings | None = None,
        duration_s: float = 2.0,
        *,
        expected_rate_hz: float | None = None,
    ) -> list[Finding]:
        """A dry run (``harness_plugins.hardware.dryrun``): the settings ``config`` (``--robot-set``
        values, or settings) checked and refused as the robot's constructor refuses them, the
        tracker opened and read for ``duration_s``, the box's port only opened and closed:
        no byte is sent to the box, so it is never armed. One finding per topic."""
        if isinstance(config, ArmSettings):
            s = cls.Settings.build(config)
        else:
            s = cls.Settings.from_config(config, owner=f"robot {cls.robot_name}")
        spec, _, _ = cls._hardware_spec(s)
        frame, options = cls._refuse_bad_settings(s)
        tracker = cls._open_tracker(s, options)
        try:
            return dry_run(
                tracker,
                spec,
                frame,
                cls._gate_limits(s),
                duration_s=duration_s,
                port=s.port,
                frame_path=s.frame or None,
                twin=cls.twin,
                expected_rate_hz=expected_rate_hz,
                max_pose_age_s=s.max_pose_age_ms / 1000.0,
                max_stale_steps=s.max_stale_steps,
            )
        finally:
            tracker.close()

    @classmethod
    def _hardware_spec(cls, s: ArmSettings) -> tuple[RobotSpec, float, float]:
        """The spec (the twin's, ``hardware=True``), box digits per device unit, and the top of
        the range in digits; an ``actuation_high`` the box cannot reach is refused."""
        tspec = _twin_spec(cls.twin, s.actuation_high)
        pa = pa_per_unit(tspec)
        if pa is None:
            raise UserError(f"{cls.robot_name}: the twin {cls.twin} names no pascals per device unit (pa_per_unit)")
        digits_per_unit = pa / (s.full_scale_bar * BAR / 255.0)
        top = max(tspec.actuation_high) * digits_per_unit
        if top > 255 + 1e-6:
            raise UserError(
                f"{cls.robot_name}: actuation_high {max(tspec.actuation_high):g} needs {top:.0f} box digits; the box "
                f"has 0-255 (lower actuation_high or check full_scale_bar={s.full_scale_bar:g})"
            )
        spec = replace(
            tspec,
            name=cls.robot_name,
            hardware=True,
            scenarios=("nominal",),
            extra={
                **tspec.extra,
                "twin": cls.twin,
                "box_digits_per_unit": digits_per_unit,
                "full_scale_bar": s.full_scale_bar,
            },
        )
        return spec, digits_per_unit, top

    @classmethod
    def _refuse_bad_settings(cls, s: ArmSettings) -> tuple[FrameTransform | None, dict[str, str]]:
        """The frame file (refused if it is another arm's) and the tracker's options; a missing
        port or motion-capture package is refused too, each in one line."""
        frame = cls._own_frame(s.frame) if s.frame else None
        options = s.mocap_options()
        require_port(s.port)  # the first thing to name, with or without the motion-capture extra
        if s.tracker is TrackerKind.MOTIONCAPTURE:
            import_motioncapture()  # one line naming what to install
        return frame, options

    @classmethod
    def _open_tracker(cls, s: ArmSettings, options: dict[str, str]) -> Tracker:
        return open_tracker(
            str(s.tracker),
            host=s.tracker_host,
            port=s.tracker_port,
            bodies=cls._body_names(s),
            mocap_type=str(s.mocap_type),
            options=options,
        )

    @staticmethod
    def _gate_limits(s: ArmSettings) -> GateLimits:
        return GateLimits(
            rest_tolerance_m=None if s.rest_tolerance_mm is None else s.rest_tolerance_mm / 1000.0,
            rest_wait_s=s.rest_wait_s,
            max_speed_m_s=None if s.max_speed_mm_s is None else s.max_speed_mm_s / 1000.0,
            workspace_margin_m=None if s.workspace_margin_mm is None else s.workspace_margin_mm / 1000.0,
        )

    @classmethod
    def bodies(cls, s: Any) -> tuple[str, ...]:
        """The tracker's body names, one per tracked point of the spec."""
        return (s.tip_body,)

    @classmethod
    def _body_names(cls, s: Any) -> tuple[str, ...]:
        """``bodies(s)``; a subclass of 0.5 or earlier overrides it as a plain method (it was
        one): that one is called on an instance not yet built, which it never looked at."""
        if isinstance(inspect.getattr_static(cls, "bodies"), classmethod):
            return cls.bodies(s)
        return cls.bodies(cls.__new__(cls), s)  # type: ignore[arg-type]

    @classmethod
    def _own_frame(cls, path: str) -> FrameTransform:
        """The frame file, if ``harness calibrate frame`` wrote it for this arm and its twin: a
        frame of another arm maps every pose wrongly, and nothing later would notice."""
        return load_own(path, cls.robot_name, cls.twin)


class ISupportHW(HardwareArm):
    """``i-support-hw``: the real I-Support, its spec the ``i-support`` twin's; units are box digits."""

    Settings = ISupportHWSettings
    arm = I_SUPPORT
    robot_name = I_SUPPORT.robot
    twin = I_SUPPORT.twin


class AMISupportHW(HardwareArm):
    """``am-i-support-hw``: the real AM-I-Support, its spec the ``am-i-support`` twin's (tip, mid)."""

    Settings = AMISupportHWSettings
    arm = AM_I_SUPPORT
    robot_name = AM_I_SUPPORT.robot
    twin = AM_I_SUPPORT.twin

    @classmethod
    def bodies(cls, s: Any) -> tuple[str, ...]:
        return (s.tip_body, s.mid_body)
