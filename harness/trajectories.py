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
from harness.settings import coerce, known_type
from harness.spec import MAX_CASE_SECONDS, MM_PER_M, RobotSpec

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


def max_points(spec: RobotSpec) -> int:
    """The most points a case may have on ``spec``: ``MAX_CASE_SECONDS`` at its control rate."""
    return int(MAX_CASE_SECONDS * spec.control_rate_hz)


def check_size(spec: RobotSpec, n: int, what: str = "the trajectory") -> None:
    """Refuse, before anything is allocated, a trajectory longer than ``max_points``."""
    limit = max_points(spec)
    if n > limit:
        raise UserError(
            f"{what} would have {n} points, more than the {limit} of one case ({MAX_CASE_SECONDS:.0f} s at "
            f"{spec.control_rate_hz:g} Hz); make it shorter"
        )


def _size(spec: RobotSpec, size: float | None) -> float:
    r = spec.trajectory_size if size is None else float(size)
    if not r > 0:
        raise UserError(f"size must be positive, got {r:g}")
    return r


def _centre(spec: RobotSpec, depth: float | None) -> np.ndarray:
    depth = spec.trajectory_depth if depth is None else float(depth)
    rest = np.asarray(spec.rest_position, dtype=float)
    return rest - np.array([0.0, 0.0, depth])


def _resample_closed(
    spec: RobotSpec, curve: Callable[[np.ndarray], np.ndarray], points_per_lap: int, laps: int
) -> np.ndarray:
    """Sample a closed planar curve (parameter in [0, 1)) at equal arc-length steps."""
    if points_per_lap < 3:
        raise UserError("points_per_lap must be at least 3")
    if laps < 1:
        raise UserError("laps must be at least 1")
    check_size(spec, laps * points_per_lap, f"{laps} laps of {points_per_lap} points")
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
    r = _size(spec, size)

    def curve(u: np.ndarray) -> np.ndarray:
        a = 2 * np.pi * u
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)

    return _planar(spec, _resample_closed(spec, curve, points_per_lap, laps), depth)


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
    a = _size(spec, size)

    def curve(u: np.ndarray) -> np.ndarray:
        t = 2 * np.pi * u
        return np.stack([a * np.sin(t), a * np.sin(t) * np.cos(t)], axis=1)

    return _planar(spec, _resample_closed(spec, curve, points_per_lap, laps), depth)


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
    R = _size(spec, size)
    k = np.arange(11)
    radius = np.where(k % 2 == 0, R, R * STAR_INNER_RATIO)
    ang = np.pi / 2 + k * np.pi / 5
    verts = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    seg = np.linalg.norm(np.diff(verts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()

    def curve(u: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(u, s, verts[:, 0]), np.interp(u, s, verts[:, 1])], axis=1)

    return _planar(spec, _resample_closed(spec, curve, points_per_lap, laps), depth)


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
    if not 1 <= n_knots <= 100:
        raise UserError(f"n_knots must be between 1 and 100, got {n_knots}")
    if not 1 <= max_tries <= 100_000:
        raise UserError(f"max_tries must be between 1 and 100000, got {max_tries}")
    check_size(spec, n_points, f"a spline of {n_points} points")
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


def from_csv(spec: RobotSpec, *, seed: int = 0, path: str = "") -> np.ndarray:
    """An ``N x 3`` trajectory from a CSV file (format in ``docs/plugins.md``): one row
    ``x, y, z`` per control step, in metres, in the robot's base frame (absolute, not
    relative to rest); an optional header row, blank lines and ``#`` comments are skipped,
    a UTF-8 byte-order mark is allowed."""
    path = str(path) if isinstance(path, Path) else path
    if not isinstance(path, str) or not path:
        raise UserError("a CSV trajectory needs a path (params.path)")
    p = Path(path)
    if not p.is_file():
        raise UserError(f"trajectory file {p} does not exist")
    limit = max_points(spec)
    rows: list[list[float]] = []
    try:
        with open(p, encoding="utf-8-sig") as f:
            for lineno, line in enumerate(f, start=1):
                row = _csv_row(p, lineno, line, header_allowed=not rows and lineno == 1)
                if row is not None:
                    rows.append(row)
                if len(rows) > limit:
                    check_size(spec, len(rows), f"{p} (read so far)")
    except UnicodeDecodeError:
        raise UserError(f"{p} is not a UTF-8 text file") from None
    if len(rows) < 2:
        raise UserError(f"{p}: a trajectory needs at least two points")
    return np.asarray(rows, dtype=float)


def _csv_row(p: Path, lineno: int, line: str, header_allowed: bool) -> list[float] | None:
    """One CSV row as three floats, None for a blank, comment or header line. An error
    names the line and the field, never the file's contents."""
    line = line.strip()
    if not line or line.startswith("#"):
        return None
    cells = [c.strip() for c in line.split(",")]
    if len(cells) != 3:
        if header_allowed:
            return None
        raise UserError(f"{p}:{lineno}: expected three fields (x, y, z in metres), found {len(cells)}")
    values = []
    for i, c in enumerate(cells, start=1):
        try:
            v = float(c)
        except ValueError:
            if header_allowed:
                return None  # a header row
            raise UserError(f"{p}:{lineno}: field {i} is not a number (x, y, z in metres)") from None
        if not np.isfinite(v):
            raise UserError(f"{p}:{lineno}: field {i} is NaN or infinite")
        values.append(v)
    return values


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
    kwargs = _typed_params(name, factory, params)
    if sampler is not None and "sampler" in inspect.signature(factory).parameters:
        kwargs["sampler"] = sampler
    try:
        with np.errstate(all="ignore"):  # a degenerate shape is refused below, not warned about
            pts = np.asarray(factory(spec, seed=seed, **kwargs), dtype=float)
    except (TypeError, ValueError) as exc:
        raise UserError(f"trajectory {name!r}: bad parameters {params}: {exc}") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise UserError(f"trajectory {name!r} produced shape {pts.shape}, expected (N, 3) with N >= 2")
    if not np.isfinite(pts).all():
        raise UserError(f"trajectory {name!r} holds NaN or inf")
    check_inside(pts, spec, f"trajectory {name}")
    n_lead = int(round(lead_in_s * spec.control_rate_hz))
    check_size(spec, n_lead + len(pts), f"trajectory {name} with its lead-in")
    rest = np.asarray(spec.rest_position, dtype=float)
    full = np.vstack([lead_in(rest, pts[0], n_lead), pts])
    return Trajectory(name=name, points=full, n_lead_in=n_lead, params=params)


def _typed_params(name: str, factory: Callable[..., Any], params: dict[str, Any]) -> dict[str, Any]:
    """``params`` checked against the generator's keyword-only parameters and their
    annotations (``laps = true`` or ``points_per_lap = 3.5`` are refused, not rounded)."""
    import typing

    sig = inspect.signature(factory)
    accepted = {n for n, p in sig.parameters.items() if p.kind is p.KEYWORD_ONLY} - {"seed", "sampler"}
    # Contract 1.0 documented generators as ``factory(spec, *, seed=0, **params)``: such a
    # generator takes any parameter and checks its own.
    open_ended = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
    unknown = sorted(set(params) - accepted)
    if unknown and not open_ended:
        raise UserError(
            f"trajectory {name!r} has no parameter {', '.join(map(repr, unknown))}; "
            f"it accepts: {', '.join(sorted(accepted))}"
        )
    try:
        hints = typing.get_type_hints(factory)
    except Exception:  # a plugin's annotations that do not resolve: its own checks apply
        hints = {}
    out = {}
    for key, value in params.items():
        tp = hints.get(key)
        known = tp is not None and known_type(tp)
        out[key] = coerce(key, value, tp, what=f"trajectory {name}: parameter") if known else value
    return out
