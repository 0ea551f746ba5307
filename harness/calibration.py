r"""Calibration measurements that need nothing but a robot's public API.

The disturbance ratio of thesis §6.4, Eq. 6.12: the same open-loop actuation plan is
played twice from rest, once undisturbed (``u``) and once under a scenario (``d``, e.g.
``payload-25g``); positions are taken relative to the undisturbed rest position (the
thesis normalises the task space so that the rest is the origin), and per axis
``delta_m^t = x_d^t / x_u^t`` for every step t. ``delta_m < 1`` is a task space that
shrinks under the disturbance (a 25 g weight gave about 0.6 on the real I-Support).

**Where a coordinate crosses zero** (x and y on a circle centred under the rest), the
per-step ratio is noise over nearly nothing. Per axis, only the steps where the
undisturbed coordinate is at least ``min_fraction`` (default 0.25) of its largest
magnitude on the plan enter the mean and the spread, so one ratio's error is at most
(noise + model error) / (0.25 x amplitude). The least-squares scale ``sum(d u) / sum(u^2)``
over all steps, which weights each step by its magnitude and needs no threshold, is
reported beside it; the two agree when the disturbance really is a scaling.

The ``harness calibrate delta-m`` command (:mod:`harness.calibration_cli`) and the
twins' ``describe()`` use
:func:`delta_m`; :func:`record_actuations` turns any controller into an open-loop plan
(the actuations it sent on the undisturbed robot), so a closed-loop controller's reaction
to the disturbance does not enter the ratio.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from harness.errors import UserError
from harness.spec import NOMINAL, Scenario

if TYPE_CHECKING:  # pragma: no cover
    from harness.interfaces import Controller, Robot


@dataclass(frozen=True)
class DeltaM:
    """Eq. 6.12 per axis (x, y, z) of one tracked point."""

    mean: tuple[float, float, float]
    """Mean of the per-step ratios over the steps that count (see the module docstring)."""
    std: tuple[float, float, float]
    """Population standard deviation of those ratios (the spread)."""
    lsq: tuple[float, float, float]
    """Least-squares scale ``sum(d u) / sum(u^2)`` over all steps."""
    n_used: tuple[int, int, int]
    """How many steps entered the mean and spread, per axis."""
    n_steps: int
    """Steps compared (after ``skip``)."""
    min_fraction: float
    """The threshold: steps with ``|u| >= min_fraction * max |u|`` count."""

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, for JSON and printing."""
        return {
            "mean": list(self.mean),
            "std": list(self.std),
            "lsq": list(self.lsq),
            "n_used": list(self.n_used),
            "n_steps": self.n_steps,
            "min_fraction": self.min_fraction,
        }


def play(robot: Robot, plan: Any, *, seed: int = 0, scenario: Scenario = NOMINAL) -> np.ndarray:
    """Play an actuation plan ``(N, k)`` open loop from rest (batch 1); the observations
    after each step, ``(N, n_points, 3)`` in metres."""
    import torch

    u = torch.as_tensor(np.asarray(plan, dtype=np.float64))
    spec = robot.spec
    if u.ndim != 2 or u.shape[1] != spec.n_actuators or len(u) < 1:
        raise UserError(f"an actuation plan must have shape (N, {spec.n_actuators}), got {tuple(u.shape)}")
    if not bool(torch.isfinite(u).all()):
        raise UserError("the actuation plan holds NaN or inf; nothing was sent to the robot")
    lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(spec.actuation_high, dtype=torch.float64)
    u = torch.clamp(u, lo, hi)
    robot.reset(seed, scenario, 1)
    out = np.empty((len(u), spec.n_points, 3))
    for t in range(len(u)):
        out[t] = np.asarray(robot.step(u[t : t + 1])[0], dtype=np.float64)
    return out


def record_actuations(robot: Robot, controller: Controller, targets: Any, *, seed: int = 0) -> np.ndarray:
    """The actuations ``(N, k)`` a controller sends while tracking ``targets (N, 3)`` on the
    undisturbed robot (clipped to the bounds, as the harness clips them)."""
    import torch

    spec = robot.spec
    pts = np.asarray(targets, dtype=np.float64)
    lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(spec.actuation_high, dtype=torch.float64)
    obs = robot.reset(seed, NOMINAL, 1)
    controller.reset(spec, pts.copy(), seed)
    acts = np.empty((len(pts), spec.n_actuators))
    for t in range(len(pts)):
        a = torch.as_tensor(controller.act(obs, torch.as_tensor(pts[t][None, :])), dtype=torch.float64)
        if not bool(torch.isfinite(a).all()):
            raise RuntimeError(f"the controller returned NaN or inf at step {t}")
        a = torch.clamp(a.reshape(1, -1), lo, hi)
        acts[t] = a[0].numpy()
        obs = robot.step(a)
    return acts


def ratio(undisturbed: np.ndarray, disturbed: np.ndarray, rest: Any, *, min_fraction: float = 0.25) -> DeltaM:
    """Eq. 6.12 from two position sequences ``(N, 3)`` and the rest position ``(3,)``."""
    if not 0.0 < min_fraction < 1.0:
        raise UserError(f"min_fraction must be in (0, 1), got {min_fraction}")
    u = np.asarray(undisturbed, dtype=np.float64) - np.asarray(rest, dtype=np.float64)
    d = np.asarray(disturbed, dtype=np.float64) - np.asarray(rest, dtype=np.float64)
    if u.shape != d.shape or u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"positions must both be (N, 3), got {u.shape} and {d.shape}")
    mean, std, lsq, used = [], [], [], []
    for i in range(3):
        amp = float(np.abs(u[:, i]).max()) if len(u) else 0.0
        keep = np.abs(u[:, i]) >= min_fraction * amp if amp > 0 else np.zeros(len(u), dtype=bool)
        r = d[keep, i] / u[keep, i]
        mean.append(float(r.mean()) if keep.any() else float("nan"))
        std.append(float(r.std()) if keep.any() else float("nan"))
        uu = float(np.dot(u[:, i], u[:, i]))
        lsq.append(float(np.dot(d[:, i], u[:, i]) / uu) if uu > 0 else float("nan"))
        used.append(int(keep.sum()))
    return DeltaM(tuple(mean), tuple(std), tuple(lsq), tuple(used), len(u), min_fraction)  # type: ignore[arg-type]


def delta_m(
    robot: Robot,
    plan: Any,
    scenario: Scenario | str,
    *,
    seed: int = 0,
    skip: int = 0,
    point: int = 0,
    min_fraction: float = 0.25,
) -> DeltaM:
    """δm of ``scenario`` (Eq. 6.12) on ``robot`` for the open-loop ``plan (N, k)``.

    Both runs start from rest with the same seed; the first ``skip`` steps (a lead-in
    from rest) are left out; ``point`` indexes ``spec.tracked_points`` (0: the tip).
    Positions are relative to ``spec.rest_position``, the undisturbed rest.
    """
    sc = Scenario.parse(scenario) if isinstance(scenario, str) else scenario
    if not robot.spec.supports(sc):
        raise UserError(f"robot {robot.spec.name} does not support scenario {sc.name}")
    if not 0 <= skip < len(plan):
        raise UserError(f"skip must be in [0, {len(plan)}), got {skip}")
    if not 0 <= point < robot.spec.n_points:
        raise UserError(f"point must be in [0, {robot.spec.n_points}), got {point}")
    u = play(robot, plan, seed=seed)[skip:, point]
    d = play(robot, plan, seed=seed, scenario=sc)[skip:, point]
    rest = np.asarray(robot.spec.rest_position, dtype=np.float64)
    if point != 0:  # only the tip's rest is in the spec: take the other point's from the robot at rest
        rest = np.asarray(robot.reset(seed, NOMINAL, 1)[0, point], dtype=np.float64)
    return ratio(u, d, rest, min_fraction=min_fraction)
