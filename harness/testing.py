"""A conformance kit for plugin authors, in the style of gymnasium's ``check_env``.

Run it in your plugin's tests::

    from harness.testing import check_robot, check_controller
    check_robot(MyRobot())
    check_controller(MyController(), MyRobot().spec)

Each check raises :class:`ConformanceError` with a message saying what to fix.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness._arrays import to_numpy
from harness.interfaces import Controller, Robot
from harness.spec import NOMINAL, RobotSpec


class ConformanceError(AssertionError):
    """A plugin breaks the harness's interface contract."""


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ConformanceError(msg)


def _actuations(spec: RobotSpec, n: int, batch: int, seed: int) -> Any:
    import torch

    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(spec.actuation_high, dtype=torch.float64)
    return [lo + (hi - lo) * torch.rand(batch, spec.n_actuators, generator=g, dtype=torch.float64) for _ in range(n)]


def check_robot(robot: Robot, *, steps: int = 20, batch_size: int = 3, rest_tolerance_m: float = 0.005) -> None:
    """Check a robot against the interface: spec, shapes, determinism, batching,
    rest position, workspace and refusal of bad actuations."""
    import torch

    _require(isinstance(robot, Robot), f"{type(robot).__name__} is not a harness.Robot")
    spec = getattr(robot, "spec", None)
    _require(isinstance(spec, RobotSpec), "robot.spec must be a harness.RobotSpec")
    assert spec is not None
    k, p = spec.n_actuators, spec.n_points

    obs = robot.reset(seed=0, scenario=NOMINAL, batch_size=1)
    o = to_numpy(obs)
    _require(o.shape == (1, p, 3), f"reset returned shape {o.shape}, expected (1, {p}, 3)")
    _require(bool(np.isfinite(o).all()), "reset returned NaN or inf")
    rest = np.asarray(spec.rest_position)
    err = float(np.linalg.norm(o[0, 0] - rest))
    _require(
        err <= rest_tolerance_m,
        f"after reset the tip is {err * 1000:.1f} mm from spec.rest_position; the spec must say where rest is",
    )

    def rollout(seed: int, batch: int) -> np.ndarray:
        robot.reset(seed=seed, scenario=NOMINAL, batch_size=batch)
        out = []
        for a in _actuations(spec, steps, batch, seed=1234):
            ob = to_numpy(robot.step(a))
            _require(ob.shape == (batch, p, 3), f"step returned shape {ob.shape}, expected ({batch}, {p}, 3)")
            _require(bool(np.isfinite(ob).all()), "step returned NaN or inf for an actuation inside the bounds")
            out.append(ob)
        return np.stack(out)

    first, second = rollout(7, 1), rollout(7, 1)
    _require(np.array_equal(first, second), "the same seed and actuations gave different observations")

    lo = np.asarray(spec.workspace_low) - 1e-3
    hi = np.asarray(spec.workspace_high) + 1e-3
    tips = first[:, :, 0, :].reshape(-1, 3)
    _require(
        bool(np.all((tips >= lo) & (tips <= hi))),
        "the tip left spec.workspace_low/high under actuations inside the bounds; enlarge the workspace box",
    )

    batched = rollout(7, batch_size)
    _require(batched.shape[1] == batch_size, "batched rollout lost its batch dimension")

    robot.reset(seed=0, scenario=NOMINAL, batch_size=1)
    for bad, what in (
        (torch.zeros(1, k + 1, dtype=torch.float64), "a wrong shape"),
        (torch.full((1, k), float("nan"), dtype=torch.float64), "NaN"),
    ):
        try:
            robot.step(bad)
        except ValueError:
            pass
        except Exception as exc:
            raise ConformanceError(
                f"step raised {type(exc).__name__} for an actuation with {what}; it must raise ValueError"
            ) from exc
        else:
            raise ConformanceError(f"step accepted an actuation with {what}; it must raise ValueError")
    robot.close()


def check_controller(controller: Controller, spec: RobotSpec, *, trajectory: np.ndarray | None = None) -> None:
    """Check a controller against the interface on a short circle (or ``trajectory``):
    shapes, finite outputs, determinism for a seed."""
    import torch

    from harness import trajectories

    _require(isinstance(controller, Controller), f"{type(controller).__name__} is not a harness.Controller")
    if trajectory is None:
        trajectory = trajectories.circle(spec, laps=1, points_per_lap=20)
    traj = np.asarray(trajectory, dtype=np.float64)
    rest = torch.tensor(spec.rest_position, dtype=torch.float64)

    def play(seed: int) -> np.ndarray:
        controller.reset(spec, traj.copy(), seed)
        obs = rest.repeat(1, spec.n_points, 1)
        out = []
        for t in range(len(traj)):
            a = to_numpy(controller.act(obs, torch.as_tensor(traj[t][None, :], dtype=torch.float64)))
            _require(
                a.shape == (1, spec.n_actuators), f"act returned shape {a.shape}, expected (1, {spec.n_actuators})"
            )
            _require(bool(np.isfinite(a).all()), f"act returned NaN or inf at step {t}")
            out.append(a)
            # Feed back the target as if tracked perfectly: closed-loop controllers see motion.
            obs = torch.as_tensor(traj[t], dtype=torch.float64).repeat(1, spec.n_points, 1)
        return np.concatenate(out)

    a1, a2 = play(3), play(3)
    _require(np.array_equal(a1, a2), "the same seed, trajectory and observations gave different actuations")
