"""Frames: from the motion-capture system's frame into the robot's base frame.

A frame file (written by ``harness calibrate frame``) holds the rigid transform
``x_base = R x_tracker + t`` that makes the tracked rest position the twin's rest
position and the directions in which the chambers bend the twin's, so that controllers
trained on the twin and trajectories placed by the spec mean the same thing on the arm
(the thesis shifted its benchmarks by hand because the VICON frame moved, §6.5.3).

The file is TOML, written atomically::

    [frame]
    robot = "i-support-hw"
    created_utc = "2025-01-01T12:00:00+00:00"
    rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]   # R, rows
    translation = [0.0, 0.0, 0.0]                                    # t, metres
    rest_tracker = [0.1, 0.2, 1.3]     # the rest position measured (tracker frame, m)
    rest_base = [0.0, 0.0, -0.219]     # where it maps: the twin's rest (base frame, m)
    rest_base_points = [[0.0, 0.0, -0.219]]  # every tracked point's measured rest (base frame, m)
    twin = "i-support"                 # the model robot; robot and twin are checked when the file is used
    residual_deg = [0.4, 0.6, 0.2]     # per calibration pose, angle between measured and model directions
"""

from __future__ import annotations

import datetime as _dt
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from harness import _atomic
from harness.errors import UserError


@dataclass(frozen=True)
class FrameTransform:
    """``x_base = rotation @ x_tracker + translation`` (metres)."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation, dtype=np.float64)
        if r.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(r).all() and np.isfinite(t).all()):
            raise ValueError("a frame needs a finite 3 x 3 rotation and a 3-vector translation")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("the rotation of a frame must be orthonormal with determinant +1")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    @classmethod
    def from_pose(cls, translation_m: Sequence[float], rpy_deg: Sequence[float]) -> FrameTransform:
        """The transform of a frame placed at ``translation_m`` and turned by roll, pitch, yaw (deg, x-y-z)."""
        return cls(rotation_rpy(rpy_deg), np.asarray(translation_m, dtype=np.float64))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points ``(..., 3)`` from the tracker frame into the base frame."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def inverse(self) -> FrameTransform:
        """The transform from the base frame back into the tracker frame."""
        return FrameTransform(self.rotation.T, -self.rotation.T @ self.translation)

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.rotation, np.eye(3)) and np.allclose(self.translation, 0.0))


def rotation_rpy(rpy_deg: Sequence[float]) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` for angles in degrees."""
    r, p, y = (math.radians(float(a)) for a in rpy_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def fit_frame(
    rest_tracker: np.ndarray, moved_tracker: np.ndarray, rest_base: np.ndarray, moved_base: np.ndarray
) -> tuple[FrameTransform, np.ndarray]:
    """The transform that maps the measured rest exactly onto the model's rest and turns the
    measured displacement directions onto the model's, and each pose's angular residual (deg).

    ``moved_*`` are ``(M, 3)`` positions of M >= 2 poses whose displacements from rest are
    not all parallel; ``rest_*`` is ``(3,)``, or ``(M, 3)`` when the poses are of several
    tracked points, each with its own rest (the first row's rest is mapped exactly). The
    rotation is the Kabsch / Horn solution on unit displacement vectors (magnitudes are
    left out: a real arm bends more or less than its twin, its directions are what the
    frame fixes); the translation then puts rest on rest.
    """
    rest_t = np.asarray(rest_tracker, dtype=np.float64).reshape(-1, 3)
    rest_b = np.asarray(rest_base, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(moved_tracker, dtype=np.float64) - rest_t
    b = np.asarray(moved_base, dtype=np.float64) - rest_b
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    if len(a) < 2 or (na < 1e-4).any() or (nb < 1e-4).any():
        raise UserError("frame calibration: a calibration pose did not move the tip away from rest (>= 0.1 mm)")
    a, b = a / na[:, None], b / nb[:, None]
    if np.linalg.matrix_rank(a, tol=1e-3) < 2:
        raise UserError("frame calibration: the calibration poses all moved the tip along one line")
    h = a.T @ b
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    trans = rest_b[0] - rot @ rest_t[0]
    turned = a @ rot.T
    residual = np.degrees(np.arccos(np.clip((turned * b).sum(1), -1.0, 1.0)))
    return FrameTransform(rot, trans), residual


def save(path: str | Path, frame: FrameTransform, **info: Any) -> Path:
    """Write a frame file (atomically); ``info`` adds entries such as the robot name."""
    data = {
        "frame": {
            **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in info.items()},
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "rotation": frame.rotation.tolist(),
            "translation": frame.translation.tolist(),
        }
    }
    path = Path(path)
    _atomic.write_text(path, tomli_w.dumps(data))
    return path


def load(path: str | Path) -> FrameTransform:
    """Read a frame file; a missing or malformed one is a ``UserError`` naming it."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"frame file {path} does not exist (write one with 'harness calibrate frame')")
    try:
        table = tomllib.loads(path.read_text())["frame"]
        frame = FrameTransform(np.array(table["rotation"], dtype=np.float64), np.array(table["translation"]), table)
        # The rest pose every reset is checked against: finite metres, one row per point.
        for key, shape in (("rest_base", (3,)), ("rest_base_points", (-1, 3))):
            if key in table:
                rest = np.asarray(table[key], dtype=np.float64)
                if rest.ndim != len(shape) or rest.shape[-1] != 3 or not np.isfinite(rest).all():
                    raise ValueError(f"{key} must be {'3' if len(shape) == 1 else 'rows of 3'} finite numbers (m)")
        return frame
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path} is not a valid frame file: {exc}") from None


def load_own(path: str | Path, robot: str, twin: str) -> FrameTransform:
    """The frame file at ``path``, if ``harness calibrate frame`` wrote it for the arm
    ``robot`` and its twin ``twin``: a frame of another arm maps every pose wrongly, and
    nothing later would notice. Anything else is a one-line ``UserError``."""
    frame = load(path)
    for key, ours in (("robot", robot), ("twin", twin)):
        theirs = frame.meta.get(key)
        if theirs != ours:
            shown = repr(theirs) if len(repr(theirs)) <= 40 else repr(theirs)[:37] + "..."
            said = f"is for {key} {shown}" if theirs is not None else f"names no {key}"
            raise UserError(
                f"{robot}: frame file {path} {said}, not {ours!r}; calibrate this arm "
                f"('harness calibrate frame --robot {robot} --out FILE')"
            )
    return frame
