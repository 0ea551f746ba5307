"""Plausibility gates: is a measured pose one the arm can be in?

A motion-capture system can be wrong without saying so: its frame moved since the frame
file was written (every pose then is off by as much, and a controller trained on the twin
tracks the wrong place), a reflection or a mislabelled marker gives a false pose for a
few frames, or the tip's and the mid-section's bodies are swapped. A hardware robot runs
every frame it reads through :class:`PoseGates`; a gate that trips vents the arm and
fails the case with the gate's reason (``docs/hardware.md``, "Plausibility gates").

- **rest**: at each reset, vented, every checked point within ``rest_tolerance_m`` of the
  rest pose: the frame file's (``rest_base`` for the tip, ``rest_base_points`` for every
  point when the file has them), else the spec's ``rest_position``;
- **speed**: no tracked point moves faster than ``max_speed_m_s`` between two frames,
  with ``NOISE_M`` allowed for the tracker's noise and at least ``MIN_DT_S`` between
  frames (frames that arrive together were not captured together); a move that an
  exchange of the tip and the mid-section explains is reported as a swap;
- **workspace**: the tip stays inside the spec's workspace box, widened by
  ``workspace_margin_m`` (a real arm bends a little more or less than its twin);
- **marker order** (arms that track a mid-section): the tip is farther from the base
  than the mid-section, which hangs at the end of the first module.

The rest, workspace and marker-order gates need poses in the base frame; a frame
calibration measures in the tracker's frame and runs only the speed gate
(:meth:`PoseGates.tracker_frame_only`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from harness.spec import RobotSpec

NOISE_M = 0.002  # what a tracker's noise may add to a move between two frames
MIN_DT_S = 0.01  # the shortest time assumed between two frames (a 100 Hz system's period)


@dataclass(frozen=True)
class GateLimits:
    """The gates' settings; None turns a gate off."""

    rest_tolerance_m: float | None = 0.005
    rest_wait_s: float = 5.0  # longest extra vented wait for the arm to come within rest_tolerance_m
    max_speed_m_s: float | None = 1.5
    workspace_margin_m: float | None = 0.02
    base_frame: bool = True  # False: poses in the tracker's frame (a calibration): speed gate only


def _mm(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v * 1000:.1f}" for v in p) + ") mm"


class PoseGates:
    """The gates of one arm (see the module docstring).

    Args:
        spec: the arm's spec (tracked points, workspace, rest position).
        limits: the settings.
        rest: the rest pose to check, ``(n_points, 3)`` base frame, NaN rows for points not
            checked (None: the spec's rest position for the tip only).
        rest_source: what ``rest`` came from, for the reason (``the frame file's rest pose``).
    """

    def __init__(
        self,
        spec: RobotSpec,
        limits: GateLimits,
        rest: np.ndarray | None = None,
        rest_source: str = "the spec's rest position",
    ) -> None:
        self.spec, self.limits = spec, limits
        self.points = spec.tracked_points
        if rest is None:
            rest = np.full((spec.n_points, 3), np.nan)
            rest[0] = spec.rest_position
        self.rest = np.asarray(rest, dtype=np.float64).reshape(spec.n_points, 3)
        self.rest_source = rest_source
        self.mid = self.points.index("mid") if "mid" in self.points else None
        self.low = np.asarray(spec.workspace_low, dtype=np.float64)
        self.high = np.asarray(spec.workspace_high, dtype=np.float64)

    def tracker_frame_only(self) -> PoseGates:
        """The same gates for poses in the tracker's frame: the speed gate only."""
        return PoseGates(self.spec, replace(self.limits, base_frame=False), self.rest, self.rest_source)

    # ------------------------------------------------------------------ rest
    @property
    def checks_rest(self) -> bool:
        """Whether a reset waits for, and checks, the rest pose."""
        return self.limits.base_frame and self.limits.rest_tolerance_m is not None

    def rest_error(self, pts: np.ndarray) -> tuple[float, str]:
        """The largest distance of a checked point from its rest ``(m, point name)``."""
        d = np.linalg.norm(pts - self.rest, axis=1)
        d = np.where(np.isnan(d), -1.0, d)
        i = int(np.argmax(d))
        return float(d[i]), self.points[i]

    def rest_reason(self, pts: np.ndarray, waited_s: float) -> str | None:
        """Why the vented arm's pose ``pts`` is no rest pose, or None."""
        tol = self.limits.rest_tolerance_m
        if not self.checks_rest or tol is None:
            return None
        err, point = self.rest_error(pts)
        if err <= tol:
            return None
        return (
            f"the {point} rests {err * 1000:.1f} mm from {self.rest_source} after {waited_s:.1f} s vented "
            f"(rest_tolerance_mm {tol * 1000:g}): the tracker's frame moved or the frame file is another "
            "arm's; calibrate again ('harness calibrate frame')"
        )

    # ------------------------------------------------------------------ every frame
    def pose_reason(self, pts: np.ndarray) -> str | None:
        """Why the pose ``pts`` (base frame) cannot be the arm's (workspace, marker order), or None."""
        if not self.limits.base_frame:
            return None
        if self.mid is not None:
            r_tip, r_mid = float(np.linalg.norm(pts[0])), float(np.linalg.norm(pts[self.mid]))
            if r_tip <= r_mid:
                return (
                    f"the tip is nearer the base than the mid-section ({r_tip * 1000:.0f} mm against "
                    f"{r_mid * 1000:.0f} mm): the tip and mid markers are swapped (check tip_body and mid_body)"
                )
        m = self.limits.workspace_margin_m
        if m is not None:
            out = np.maximum(self.low - m - pts[0], pts[0] - self.high - m)
            if (out > 0).any():
                return (
                    f"the tip at {_mm(pts[0])} is {float(out.max()) * 1000:.1f} mm outside the spec's workspace "
                    f"widened by workspace_margin_mm {m * 1000:g}: a marker glitch or a wrong frame"
                )
        return None

    def move_reason(self, before: np.ndarray, after: np.ndarray, dt_s: float) -> str | None:
        """Why the move from ``before`` to ``after`` (points, ``dt_s`` apart) is no move of the arm, or None."""
        v = self.limits.max_speed_m_s
        if v is None:
            return None
        dt = max(dt_s, MIN_DT_S)
        allowed = NOISE_M + v * dt
        moved = np.linalg.norm(after - before, axis=1)
        i = int(np.argmax(moved))
        if moved[i] <= allowed:
            return None
        if self.mid is not None:
            crossed = np.linalg.norm(after[[self.mid, 0]] - before[[0, self.mid]], axis=1)
            if crossed.max() <= allowed:
                return (
                    f"the tip and mid markers swapped between two tracker frames {dt_s * 1000:.0f} ms apart "
                    "(check tip_body and mid_body, and that the two rigid bodies differ)"
                )
        return (
            f"the {self.points[i]} moved {moved[i] * 1000:.1f} mm in {dt_s * 1000:.0f} ms between two tracker "
            f"frames, more than max_speed_mm_s {v * 1000:g} allows ({allowed * 1000:.1f} mm): a marker glitch "
            "or a reflection, not the arm"
        )
