"""``harness calibrate frame``: find the base frame of a real arm in its tracker's frame.

The procedure (one robot, its twin as the model):

1. with the arm vented and at rest, average the tracked points over ``samples`` steps;
2. for each actuator in turn, hold ``level`` of its range, wait ``settle_s``, average again;
3. play the same actuations on the twin (through the ``harness.Robot`` interface, held
   ``settle_s`` as well) for where each point should be in the base frame;
4. the transform maps the measured rest exactly onto the twin's rest and turns the measured
   displacement directions onto the twin's (:func:`harness_plugins.hardware.frames.fit_frame`).

The residual angle per pose says how well the arm's bending directions match the twin's;
large residuals mean a chamber is plumbed to another channel than the twin assumes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import UserError
from harness_plugins.hardware.frames import FrameTransform, fit_frame, save


@dataclass
class FrameCalibration:
    """What a calibration measured and fitted."""

    frame: FrameTransform
    residual_deg: np.ndarray
    measured: np.ndarray  # (1 + k, n_points, 3), tracker frame: rest, then one pose per actuator
    model: np.ndarray  # the twin's, base frame
    actuations: np.ndarray  # (1 + k, k)


def _hold(robot: Any, u: np.ndarray, settle_steps: int, samples: int) -> np.ndarray:
    """Hold ``u`` (B, k); return the mean of the last ``samples`` observations (B, n_points, 3)."""
    import torch

    a = torch.as_tensor(u, dtype=torch.float64)
    obs = []
    for i in range(settle_steps + samples):
        o = robot.step(a)
        if i >= settle_steps:
            obs.append(o.detach().cpu().numpy())
    return np.mean(obs, axis=0)


def calibrate_frame(
    robot: Any,
    twin: Any,
    *,
    level: float = 0.6,
    settle_s: float = 3.0,
    samples: int = 10,
    echo: Callable[[str], None] = print,
) -> FrameCalibration:
    """Measure rest and one pose per actuator on ``robot`` (a hardware robot, built without a
    frame file: it measures in the tracker's frame) and fit the frame against ``twin`` (a
    simulated robot with the same spec)."""
    spec = robot.spec
    if twin.spec.n_actuators != spec.n_actuators or twin.spec.tracked_points != spec.tracked_points:
        raise UserError(f"{twin.spec.name} is not a model of {spec.name}: other actuators or tracked points")
    if not 0 < level <= 1:
        raise UserError("--level must be in (0, 1] (a fraction of each actuator's range)")
    k = spec.n_actuators
    lo, hi = np.asarray(spec.actuation_low), np.asarray(spec.actuation_high)
    acts = np.tile(lo, (k + 1, 1))
    for j in range(k):
        acts[j + 1, j] = lo[j] + level * (hi[j] - lo[j])
    settle_steps = max(1, int(round(settle_s * spec.control_rate_hz)))

    # In the tracker's frame, no pose can be judged against the rest pose or the workspace:
    # only the speed gate stays on (a glitch is a glitch in any frame).
    with robot.measuring_in_tracker_frame():
        robot.reset()
        measured = []
        for i, u in enumerate(acts):
            what = "rest" if i == 0 else f"actuator {i} at {u[i - 1]:g}"
            echo(f"calibrate: {what} ({settle_s:g} s to settle, then {samples} samples)")
            measured.append(_hold(robot, u[None], settle_steps, samples)[0])
        robot.vent()
    measured_a = np.stack(measured)

    twin.reset(seed=0, batch_size=k + 1)
    model = _hold(twin, acts, settle_steps, samples)
    n = spec.n_points
    # Every tracked point's displacement under every pose is one direction to match; the
    # tip comes first, so its rest is the one mapped exactly.
    frame, residual = fit_frame(
        np.concatenate([np.repeat(measured_a[0:1, j], k, 0) for j in range(n)]),
        np.concatenate([measured_a[1:, j] for j in range(n)]),
        np.concatenate([np.repeat(model[0:1, j], k, 0) for j in range(n)]),
        np.concatenate([model[1:, j] for j in range(n)]),
    )
    return FrameCalibration(frame, residual, measured_a, model, acts)


def write(path: Path, cal: FrameCalibration, robot_name: str, twin_name: str, level: float) -> Path:
    """The frame file for later runs (``--robot-set frame=PATH``)."""
    return save(
        path,
        cal.frame,
        robot=robot_name,
        twin=twin_name,
        level=level,
        rest_tracker=cal.measured[0, 0].tolist(),
        rest_base=cal.model[0, 0].tolist(),
        # every tracked point's measured rest in the base frame (the tip's is rest_base), so
        # that a reset checks the mid-section's too, against this arm's rest, not its twin's
        rest_base_points=cal.frame.apply(cal.measured[0]).tolist(),
        residual_deg=[round(float(r), 3) for r in cal.residual_deg],
        actuations=cal.actuations.tolist(),
        measured_tracker=cal.measured.reshape(len(cal.measured), -1).tolist(),
    )
