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

import math
from dataclasses import replace
from typing import Any

from harness import UserError, plugins
from harness.hardware import (
    BoxDriver,
    FrameTransform,
    GateLimits,
    HardwareRobot,
    Safety,
    TimingLimits,
    import_motioncapture,
    load_frame,
    open_tracker,
    require_port,
)
from harness_plugins.hardware.settings import AMISupportHWSettings, ArmSettings, ISupportHWSettings, TrackerKind

BAR = 1.0e5


def _twin_spec(twin: str, actuation_high: float) -> Any:
    robot = plugins.instantiate(plugins.get_robot(twin), {"actuation_high": actuation_high})
    try:
        return robot.spec
    finally:
        robot.close()


class HardwareArm(HardwareRobot):
    """A thesis arm on the real rig; subclasses name the robot, its twin and its bodies."""

    Settings: type[ArmSettings] = ArmSettings
    robot_name = ""
    twin = ""

    def __init__(self, settings: ArmSettings | None = None, **overrides: Any) -> None:
        self.settings = s = self.Settings.build(settings, overrides)
        tspec = _twin_spec(self.twin, s.actuation_high)
        pa_per_unit = float(tspec.extra["pa_per_unit"])
        digits_per_unit = pa_per_unit / (s.full_scale_bar * BAR / 255.0)
        top = max(tspec.actuation_high) * digits_per_unit
        if top > 255 + 1e-6:
            raise UserError(
                f"{self.robot_name}: actuation_high {max(tspec.actuation_high):g} needs {top:.0f} box digits; the box "
                f"has 0-255 (lower actuation_high or check full_scale_bar={s.full_scale_bar:g})"
            )
        spec = replace(
            tspec,
            name=self.robot_name,
            hardware=True,
            scenarios=("nominal",),
            extra={
                **tspec.extra,
                "twin": self.twin,
                "box_digits_per_unit": digits_per_unit,
                "full_scale_bar": s.full_scale_bar,
            },
        )
        # Everything a user can get wrong is refused before the port opens.
        frame = self._own_frame(s.frame) if s.frame else None
        options = s.mocap_options()
        require_port(s.port)  # the first thing to name, with or without the motion-capture extra
        if s.tracker is TrackerKind.MOTIONCAPTURE:
            import_motioncapture()  # one line naming what to install
        box = BoxDriver(s.port, baud=s.baud, limit=math.floor(top + 1e-6), ack_timeout_s=s.ack_timeout_ms / 1000.0)
        try:
            tracker = open_tracker(
                str(s.tracker),
                host=s.tracker_host,
                port=s.tracker_port,
                bodies=self.bodies(s),
                mocap_type=str(s.mocap_type),
                options=options,
            )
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
                    gates=GateLimits(
                        rest_tolerance_m=None if s.rest_tolerance_mm is None else s.rest_tolerance_mm / 1000.0,
                        rest_wait_s=s.rest_wait_s,
                        max_speed_m_s=None if s.max_speed_mm_s is None else s.max_speed_mm_s / 1000.0,
                        workspace_margin_m=None if s.workspace_margin_mm is None else s.workspace_margin_mm / 1000.0,
                    ),
                ),
            )
        except BaseException:
            tracker.close()
            box.close()
            raise

    def bodies(self, s: Any) -> tuple[str, ...]:
        """The tracker's body names, one per tracked point of the spec."""
        return (s.tip_body,)

    def _own_frame(self, path: str) -> FrameTransform:
        """The frame file, if ``harness calibrate frame`` wrote it for this arm and its twin: a
        frame of another arm maps every pose wrongly, and nothing later would notice."""
        frame = load_frame(path)
        for key, ours in (("robot", self.robot_name), ("twin", self.twin)):
            theirs = frame.meta.get(key)
            if theirs != ours:
                shown = repr(theirs) if len(repr(theirs)) <= 40 else repr(theirs)[:37] + "..."
                said = f"is for {key} {shown}" if theirs is not None else f"names no {key}"
                raise UserError(
                    f"{self.robot_name}: frame file {path} {said}, not {ours!r}; calibrate this arm "
                    f"('harness calibrate frame --robot {self.robot_name} --out FILE')"
                )
        return frame


class ISupportHW(HardwareArm):
    """``i-support-hw``: the real I-Support, its spec the ``i-support`` twin's; units are box digits."""

    Settings = ISupportHWSettings
    robot_name = "i-support-hw"
    twin = "i-support"


class AMISupportHW(HardwareArm):
    """``am-i-support-hw``: the real AM-I-Support, its spec the ``am-i-support`` twin's (tip, mid)."""

    Settings = AMISupportHWSettings
    robot_name = "am-i-support-hw"
    twin = "am-i-support"

    def bodies(self, s: Any) -> tuple[str, ...]:
        return (s.tip_body, s.mid_body)
