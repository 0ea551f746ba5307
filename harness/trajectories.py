"""Benchmark and training trajectories, in metres, at the control rate.

Every generator has the signature ``factory(spec, *, seed=0, **params) -> (N, 3)`` and
is registered as a versioned id (``circle-v1``) through the ``harness_trajectories``
hook, so a plugin can ship its own. ``build`` turns an id plus parameters into a
:class:`Trajectory`: the scored points, preceded by an unscored lead-in that brings the
tip from rest to the first point and holds it there (the thesis drops the arm a few
centimetres below rest before it draws, §5.5).

The plane shapes are drawn in the horizontal plane ``depth`` below the rest position,
centred under it, at constant speed along the path (arc-length parametrised).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import UserError
from harness.spec import MM_PER_M, RobotSpec

Sampler = Callable[[int, np.random.Generator], np.ndarray]

# Inner-to-outer radius of a regular pentagram: sin(18 deg) / sin(126 deg).
STAR_INNER_RATIO = float(np.sin(np.radians(18.0)) / np.sin(np.radians(126.0)))


@dataclass(frozen=True)
class Trajectory:
    """Targets for one case: ``points[:n_lead_in]`` bring the tip to the start (unscored),
    ``points[n_lead_in:]`` are the benchmark proper (scored)."""

    name: str
    points: np.ndarray
    n_lead_in: int = 0
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def scored(self) -> np.ndarray:
        """The scored part of the trajectory ``(N, 3)``."""
        return self.points[self.n_lead_in :]

    def __len__(self) -> int:
        return len(self.points)


def _centre(spec: RobotSpec, depth: float | None) -> np.ndarray:
    depth = spec.trajectory_depth if depth is None else float(depth)
    rest = np.asarray(spec.rest_position, dtype=float)
    return rest - np.array([0.0, 0.0, depth])


def _resample_closed(curve: Callable[[np.ndarray], np.ndarray], points_per_lap: int, laps: int) -> np.ndarray:
    """Sample a closed planar curve (parameter in [0, 1)) at equal arc-length steps."""
    if points_per_lap < 3:
        raise UserError("points_per_lap must be at least 3")
    if laps < 1:
        raise UserError("laps must be at least 1")
    dense_u = np.linspace(0.0, 1.0, 20001)
    dense = curve(dense_u)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    targets = np.arange(points_per_lap) * (s[-1] / points_per_lap)
    u = np.interp(targets, s, dense_u)
    lap = curve(u)
    return np.tile(lap, (laps, 1))


def _planar(spec: RobotSpec, xy: np.ndarray, depth: float | None) -> np.ndarray:
    c = _centre(spec, depth)
    out = np.empty((len(xy), 3))
    out[:, 0] = c[0] + xy[:, 0]
    out[:, 1] = c[1] + xy[:, 1]
    out[:, 2] = c[2]
    return out


def circle(
    spec: RobotSpec,
    *,
    seed: int = 0,
    size: float | None = None,
    depth: float | None = None,
    laps: int = 2,
    points_per_lap: int = 100,
) -> np.ndarray:
    """A circle of radius ``size`` (default ``spec.trajectory_size``), starting at +x."""
    r = spec.trajectory_size if size is None else float(size)

    def curve(u: np.ndarray) -> np.ndarray:
        a = 2 * np.pi * u
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)

    return _planar(spec, _resample_closed(curve, points_per_lap, laps), depth)


def infinity(
    spec: RobotSpec,
    *,
    seed: int = 0,
    size: float | None = None,
    depth: float | None = None,
    laps: int = 2,
    points_per_lap: int = 100,
) -> np.ndarray:
    """A figure-eight (lemniscate of Gerono) ``2 * size`` wide and ``size`` high, from its centre."""
    a = spec.trajectory_size if size is None else float(size)

    def curve(u: np.ndarray) -> np.ndarray:
        t = 2 * np.pi * u
        return np.stack([a * np.sin(t), a * np.sin(t) * np.cos(t)], axis=1)

    return _planar(spec, _resample_closed(curve, points_per_lap, laps), depth)


def star(
    spec: RobotSpec,
    *,
    seed: int = 0,
    size: float | None = None,
    depth: float | None = None,
    laps: int = 2,
    points_per_lap: int = 100,
) -> np.ndarray:
    """The outline of a regular five-pointed star of outer radius ``size``, from its top point."""
    R = spec.trajectory_size if size is None else float(size)
    k = np.arange(11)
    radius = np.where(k % 2 == 0, R, R * STAR_INNER_RATIO)
    ang = np.pi / 2 + k * np.pi / 5
    verts = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    seg = np.linalg.norm(np.diff(verts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()

    def curve(u: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(u, s, verts[:, 0]), np.interp(u, s, verts[:, 1])], axis=1)

    return _planar(spec, _resample_closed(curve, points_per_lap, laps), depth)


def _inside(points: np.ndarray, spec: RobotSpec, margin: float = 0.0) -> np.ndarray:
    lo = np.asarray(spec.workspace_low) + margin
    hi = np.asarray(spec.workspace_high) - margin
    return np.all((points >= lo) & (points <= hi), axis=1)


def random_spline(
    spec: RobotSpec,
    *,
    seed: int = 0,
    n_points: int = 90,
    n_knots: int = 5,
    sampler: Sampler | None = None,
    max_tries: int = 1000,
    include_rest: bool = True,
) -> np.ndarray:
    """Rest position plus ``n_knots`` random task-space points through a cubic spline,
    sampled at ``n_points`` equal arc-length steps (thesis §5.4; ``include_rest=False``
    drops the rest position, as Alg. 3 draws its training episodes).

    The knots come from ``sampler(n, generator)`` (a robot's reachable set) when given,
    otherwise uniformly from the workspace box; a spline that leaves the box is redrawn.
    """
    from scipy.interpolate import CubicSpline

    if n_points < 2:
        raise UserError("n_points must be at least 2")
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(spec.workspace_low), np.asarray(spec.workspace_high)
    rest = np.asarray(spec.rest_position, dtype=float)
    for _ in range(max_tries):
        knots = sampler(n_knots, rng) if sampler is not None else rng.uniform(lo, hi, size=(n_knots, 3))
        pts = np.vstack([rest, np.asarray(knots, dtype=float)]) if include_rest else np.asarray(knots, dtype=float)
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        if np.any(np.diff(chord) <= 1e-9):
            continue
        spline = CubicSpline(chord, pts, axis=0)
        dense_u = np.linspace(0.0, chord[-1], 5001)
        dense = spline(dense_u)
        if not _inside(dense, spec).all():
            continue
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
        u = np.interp(np.linspace(0.0, s[-1], n_points), s, dense_u)
        return spline(u)
    raise UserError(f"could not draw a random spline inside the workspace of {spec.name} in {max_tries} tries")


def from_csv(spec: RobotSpec, *, seed: int = 0, path: str | Path = "") -> np.ndarray:
    """An ``N x 3`` trajectory in metres from a CSV file (an optional header row is skipped)."""
    p = Path(path)
    if not str(path):
        raise UserError("a CSV trajectory needs a path")
    if not p.is_file():
        raise UserError(f"trajectory file {p} does not exist")
    rows: list[list[float]] = []
    for lineno, line in enumerate(p.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if not rows and lineno == 1:
                continue  # header
            raise UserError(f"{p}:{lineno}: expected three numbers (x, y, z in metres), got {line!r}") from None
        if len(values) != 3 or not all(np.isfinite(values)):
            raise UserError(f"{p}:{lineno}: expected three finite numbers (x, y, z in metres), got {line!r}")
        rows.append(values)
    if len(rows) < 2:
        raise UserError(f"{p}: a trajectory needs at least two points")
    return np.asarray(rows, dtype=float)


def check_inside(points: np.ndarray, spec: RobotSpec, name: str = "trajectory") -> None:
    """Refuse a trajectory that leaves the robot's workspace box, naming the first bad point."""
    ok = _inside(points, spec)
    if not ok.all():
        i = int(np.argmin(ok))
        p = points[i] * MM_PER_M
        lo = np.asarray(spec.workspace_low) * MM_PER_M
        hi = np.asarray(spec.workspace_high) * MM_PER_M
        raise UserError(
            f"{name} leaves the workspace of {spec.name}: point {i} at "
            f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm is outside the box "
            f"x {lo[0]:.0f}..{hi[0]:.0f}, y {lo[1]:.0f}..{hi[1]:.0f}, z {lo[2]:.0f}..{hi[2]:.0f} mm; "
            "make it smaller or shallower (size=..., depth=...)"
        )


def lead_in(start: np.ndarray, first: np.ndarray, n_steps: int) -> np.ndarray:
    """``n_steps`` targets from ``start`` to ``first``: two thirds a smooth (cosine) move,
    one third a hold, so the arm starts the benchmark at rest on its first point."""
    if n_steps <= 0:
        return np.zeros((0, 3))
    n_move = (2 * n_steps) // 3
    s = np.ones(n_steps)
    if n_move > 0:
        s[:n_move] = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, n_move + 1) / n_move)
    return start[None, :] + s[:, None] * (first - start)[None, :]


def build(
    name: str,
    spec: RobotSpec,
    params: dict[str, Any] | None = None,
    *,
    seed: int = 0,
    sampler: Sampler | None = None,
    lead_in_s: float = 3.0,
) -> Trajectory:
    """Generate trajectory ``name`` for ``spec``, check it against the workspace, add the lead-in."""
    from harness import plugins

    params = dict(params or {})
    record = plugins.registry().get("trajectory", name)
    factory = record.load()
    sig = inspect.signature(factory)
    accepted = {n for n, p in sig.parameters.items() if p.kind is p.KEYWORD_ONLY}
    unknown = sorted(set(params) - accepted - {"sampler"})
    if unknown:
        raise UserError(
            f"trajectory {name!r} has no parameter {', '.join(map(repr, unknown))}; "
            f"it accepts: {', '.join(sorted(accepted - {'seed', 'sampler'}))}"
        )
    kwargs = dict(params)
    if "sampler" in accepted and sampler is not None:
        kwargs["sampler"] = sampler
    try:
        pts = np.asarray(factory(spec, seed=seed, **kwargs), dtype=float)
    except (TypeError, ValueError) as exc:
        raise UserError(f"trajectory {name!r}: bad parameters {params}: {exc}") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise UserError(f"trajectory {name!r} produced shape {pts.shape}, expected (N, 3) with N >= 2")
    if not np.isfinite(pts).all():
        raise UserError(f"trajectory {name!r} holds NaN or inf")
    check_inside(pts, spec, f"trajectory {name}")
    n_lead = int(round(lead_in_s * spec.control_rate_hz))
    rest = np.asarray(spec.rest_position, dtype=float)
    full = np.vstack([lead_in(rest, pts[0], n_lead), pts])
    return Trajectory(name=name, points=full, n_lead_in=n_lead, params=params)
