"""Calibration measurements of the twins, taken through the robot's own API.

``describe()`` of every twin calls :func:`describe_twin` (the AM-I-Support adds Fig. 2.4
per module, the realistic twins the effect measurements of :func:`describe_effects`).
Each function plays actuations on the robot exactly as a user would (``reset`` and
``step``), so what it reports is what a controller meets. Targets and measured values
are tabled in docs/robots.md.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

import harness
from harness import calibration
from harness import trajectories as trajs
from harness.settings import derived_seed
from harness_plugins.robots.pcc import arc_angle_and_length

if TYPE_CHECKING:  # pragma: no cover
    from harness_plugins.robots.twins import AMISupport, PCCTwin

_F64 = torch.float64
_QUIET = harness.Scenario.parse("sensor-noise-0")  # the read-out without tracker noise


def _uniform(robot: PCCTwin, n: int, seed: int) -> Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, robot.spec.n_actuators, generator=g, dtype=_F64) * robot.u_high


Tensor = torch.Tensor


def steady_sweep(robot: PCCTwin, n: int, seed: int, steps: int = 40) -> np.ndarray:
    """Hold n random actuations for ``steps`` periods through the robot's API; final obs."""
    u = _uniform(robot, n, seed)
    robot.reset(seed, harness.NOMINAL, n)
    for _ in range(steps):
        obs = robot.step(u)
    return obs.numpy()


def settle_time(
    robot: PCCTwin, n: int = 32, seed: int = 1, speed_mm_s: float = 5.0, window_s: float = 0.5, horizon_s: float = 6.0
) -> float:
    """Worst time after a step from rest to a random actuation until the tip stands still.

    "Still" is what Alg. 1's 2 s pause waits for (§5.2), measured on the robot as it is
    (process noise included, tracker noise off): from then on, over every ``window_s``
    (0.5 s) of the ``horizon_s`` window, the tip moves less than ``speed_mm_s`` (5 mm/s,
    i.e. 2.5 mm per half second). A realistic arm never returns to within 1 mm of the
    nominal equilibrium (drift, hysteresis, creep) and its regulators jitter it by a
    fraction of a millimetre each period, but it does stop oscillating.
    """
    u = _uniform(robot, n, seed)
    obs0 = robot.reset(seed, _QUIET, n)[:, 0].numpy()
    steps = int(round(horizon_s * robot.spec.control_rate_hz))
    tips = np.stack([obs0] + [robot.step(u)[:, 0].numpy() for _ in range(steps)])  # (T+1, n, 3)
    w = max(1, int(round(window_s * robot.spec.control_rate_hz)))
    speed = np.linalg.norm(tips[w:] - tips[:-w], axis=-1) * 1000.0 / (w * robot.spec.dt)  # mm/s, (T+1-w, n)
    moving = speed > speed_mm_s
    # a window starting at step i ends at i + w: the tip stands still from the end of the last moving one
    last = np.array([np.nonzero(moving[:, j])[0].max() + 1 if moving[:, j].any() else 0 for j in range(n)])
    return float(last.max() * robot.spec.dt)


def open_loop_error_mm(robot: PCCTwin, n_trajectories: int = 8, seed: int = 0, n_points: int = 90) -> float:
    """Mean Euclidean error (mm) of the static inverse played at 10 Hz on random splines."""
    splines = [
        trajs.random_spline(robot.spec, seed=derived_seed(seed + i), n_points=n_points, sampler=robot.sample_reachable)
        for i in range(n_trajectories)
    ]
    T = np.stack(splines)  # (n, N, 3)
    acts = robot.static_inverse(T.reshape(-1, 3)).reshape(n_trajectories, n_points, -1)
    robot.reset(seed, harness.NOMINAL, n_trajectories)
    errs = []
    for t in range(n_points):
        obs = robot.step(acts[:, t])
        errs.append(np.linalg.norm(obs[:, 0].numpy() - T[:, t], axis=-1))
    return float(np.mean(errs) * 1000.0)


def circle_plan(robot: PCCTwin, lead_in_s: float = 3.0) -> tuple[np.ndarray, int]:
    """The static inverse of the standard circle (2 laps) with its lead-in from rest; the
    plan ``(N, k)`` and the number of lead-in steps."""
    traj = trajs.build("circle-v1", robot.spec, {"laps": 2}, lead_in_s=lead_in_s)
    return robot.static_inverse(traj.points).numpy(), traj.n_lead_in


def payload_delta_m(robot: PCCTwin, grams: float = 25.0, seed: int = 0) -> calibration.DeltaM:
    """δm (Eq. 6.12) of a ``grams`` weight on the open-loop circle of §6.4: the static
    inverse of the standard circle played with and without the weight."""
    plan, lead = circle_plan(robot)
    return calibration.delta_m(robot, plan, f"payload-{grams:g}g", seed=seed, skip=lead)


def describe_twin(robot: PCCTwin) -> dict[str, float | str]:
    """The numbers every twin reports.

    Task space: extents (max - min, cm) of the tracked points after holding 2000 uniform
    random actuations for 4 s each; settle time: worst of 32 steps from rest to a random
    actuation until the tip stands still (:func:`settle_time`); the static inverse played
    at 10 Hz on 8 random splines (90 points each): mean Euclidean error (mm); δm of a 25 g
    weight on the open-loop circle, per axis (:func:`payload_delta_m`).
    """
    obs = steady_sweep(robot, robot.task_space_samples, seed=0)
    out: dict[str, float | str] = {"units": str(robot.spec.extra.get("units", ""))}
    for j, point in enumerate(robot.tracked):
        ext = (obs[:, j].max(0) - obs[:, j].min(0)) * 100.0
        label = "task_space" if point == "tip" else f"{point}_space"
        out.update({f"{label}_{a}_cm": float(e) for a, e in zip("xyz", ext, strict=True)})
    out["settle_time_s"] = settle_time(robot)
    out["static_inverse_10hz_error_mm"] = open_loop_error_mm(robot)
    dm = payload_delta_m(robot)
    out.update({f"delta_m_25g_{a}": v for a, v in zip("xyz", dm.mean, strict=True)})
    return out


def module_extremes(robot: AMISupport, index: int = 0) -> tuple[float, float]:
    """Measured on one module, gravity off: elongation (% of L0) with all chambers at 4 bar
    and bending angle (deg) with one chamber at 4 bar (thesis Fig. 2.4), held 6 s."""
    mod = robot.single_module(index)
    full = 4.0 * 1e5 / robot.pa_per_unit
    u = torch.tensor([[full, full, full], [full, 0.0, 0.0]], dtype=_F64)
    mod.reset(0, harness.NOMINAL, 2)
    for _ in range(60):
        obs = mod.step(u)
    theta, length = arc_angle_and_length(obs[:, 0])
    L0 = robot.modules[index].length
    return float((length[0] / L0 - 1.0) * 100.0), float(theta[1] * 180.0 / math.pi)


def describe_am(robot: AMISupport) -> dict[str, float | str]:
    """:func:`describe_twin` plus Fig. 2.4 (elongation and bending) per module."""
    out = describe_twin(robot)
    for i, label in enumerate(("proximal", "distal")):
        el, bend = module_extremes(robot, i)
        out[f"{label}_elongation_pct"] = el
        out[f"{label}_bending_deg"] = bend
    return out


# ---------------------------------------------------------------- the realistic effects


def hysteresis_mm(robot: PCCTwin, period_s: float = 200.0, chamber: int = 0, seed: int = 0) -> float:
    """Width of the hysteresis loop of a slow triangle on one chamber (0 -> top -> 0 over
    ``period_s``): the largest distance (mm) between the tip on the way up and on the way
    down at the same command, tracker noise off. At 200 s the arm's own lag (delay,
    pressure lag, motion) adds about half a millimetre; the rest is memory."""
    n = int(round(period_s * robot.spec.control_rate_hz / 2))
    k = robot.spec.n_actuators
    ramp = np.linspace(0.0, robot.u_high, n)
    plan = np.zeros((2 * n, k))
    plan[:n, chamber] = ramp
    plan[n:, chamber] = ramp[::-1]
    x = _play_quiet(robot, plan, seed)[:, 0]
    up, down = x[:n], x[n:][::-1]
    return float(np.linalg.norm(up - down, axis=-1).max() * 1000.0)


def creep_mm(robot: PCCTwin, hold_s: float = 60.0, level: float = 0.6, seed: int = 0) -> float:
    """How far (mm) the tip creeps during a ``hold_s`` hold of one chamber at ``level`` of
    the range, from 2 s after the step (when Alg. 1 would read it) to the end."""
    n = int(round(hold_s * robot.spec.control_rate_hz))
    plan = np.zeros((n, robot.spec.n_actuators))
    plan[:, 0] = level * robot.u_high
    x = _play_quiet(robot, plan, seed)[:, 0]
    t2 = int(round(2.0 * robot.spec.control_rate_hz))
    return float(np.linalg.norm(x[-1] - x[t2], axis=-1) * 1000.0)


def repeatability_mm(robot: PCCTwin, repeats: int = 16, seed: int = 0) -> float:
    """Spread of where the tip comes to rest (mm, RMS distance from the mean) when the same
    plan, 4 s of random actuations and then 2 s holding the last one, is played ``repeats``
    times from rest with different seeds: process noise only (the tracker's is off)."""
    g = np.random.default_rng(seed)
    plan = g.uniform(0.0, robot.u_high, size=(40, robot.spec.n_actuators))
    plan = np.vstack([plan, np.repeat(plan[-1:], 20, axis=0)])
    ends = np.stack([_play_quiet(robot, plan, derived_seed(seed + 1 + r))[-1, 0] for r in range(repeats)])
    return float(np.sqrt(((ends - ends.mean(0)) ** 2).sum(-1).mean()) * 1000.0)


def _play_quiet(robot: PCCTwin, plan: np.ndarray, seed: int) -> np.ndarray:
    return calibration.play(robot, plan, seed=seed, scenario=_QUIET)


def describe_effects(robot: PCCTwin) -> dict[str, Any]:
    """The slow-triangle hysteresis, the 60 s creep and the spread under repeated inputs."""
    return {
        "hysteresis_200s_triangle_mm": hysteresis_mm(robot),
        "creep_60s_hold_mm": creep_mm(robot),
        "repeatability_mm": repeatability_mm(robot),
    }
