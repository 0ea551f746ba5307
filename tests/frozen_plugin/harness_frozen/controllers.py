"""Controllers for frozen-arm: open loop, closed loop, and one that learns its gain.

Frozen at harness plugin contract 1.0: never edit this file to follow a change of the
harness (README.md). In 1.0, ``reset(spec, trajectory, seed)`` had no ``n_lead_in`` and a
trainable controller was any controller with ``fit(robot_factory, config, *, seed,
workdir)`` and ``load(artifact_dir)``.
"""

from pathlib import Path

import numpy as np
import torch

from harness import Controller
from harness.artifacts import load_tensors, save_tensors
from harness_frozen.arm import GAIN, REST


def _plan(gain, offset, spec, trajectory):
    u = np.linalg.solve(gain, (np.asarray(trajectory) - offset).T).T * 100.0
    return np.clip(u, spec.actuation_low, spec.actuation_high)


class OpenLoop(Controller):
    """Plays the static inverse of the nominal gain along the whole trajectory."""

    def reset(self, spec, trajectory, seed=0):
        self._plan = _plan(GAIN, np.asarray(REST), spec, trajectory)
        self._t = 0

    def act(self, obs, target_next):
        a = torch.as_tensor(self._plan[min(self._t, len(self._plan) - 1)][None, :])
        self._t += 1
        return a


class Feedback(Controller):
    """u = u_ff(target) + G^-1 (kp e + I), I += ki e: feed-forward and PI feedback on the tip."""

    def __init__(self, kp=0.5, ki=0.1):
        self.kp, self.ki = float(kp), float(ki)
        self._ginv = torch.tensor(np.linalg.inv(GAIN), dtype=torch.float64)
        self._rest = torch.tensor(REST, dtype=torch.float64)

    def reset(self, spec, trajectory, seed=0):
        self._integral = torch.zeros(1, 3, dtype=torch.float64)
        self._lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
        self._hi = torch.tensor(spec.actuation_high, dtype=torch.float64)

    def act(self, obs, target_next):
        error = target_next - obs[:, 0, :].to(torch.float64)
        self._integral = self._integral + self.ki * error
        goal = (target_next - self._rest) + self.kp * error + self._integral
        return torch.clamp(goal @ self._ginv.T * 100.0, self._lo, self._hi)


class LearnedInverse(Controller):
    """Babbles ``samples`` held actuations on the robot, fits tip = G u / 100 + c by least
    squares, and then plays that fit's inverse open loop."""

    def __init__(self, samples=16, settle_steps=15):
        self.samples, self.settle_steps = int(samples), int(settle_steps)
        self._fit = None

    def fit(self, robot_factory, config, *, seed, workdir):
        samples = int(config.get("samples", self.samples))
        rng = np.random.default_rng(seed)
        robot = robot_factory()
        try:
            spec = robot.spec
            lo, hi = np.asarray(spec.actuation_low), np.asarray(spec.actuation_high)
            u = lo + (hi - lo) * rng.random((samples, spec.n_actuators))
            robot.reset(seed=seed, batch_size=samples)
            held = torch.as_tensor(u, dtype=torch.float64)
            for _ in range(self.settle_steps):
                obs = robot.step(held)
            tips = obs[:, 0, :].numpy()
        finally:
            robot.close()
        x = np.hstack([u / 100.0, np.ones((samples, 1))])
        w, *_ = np.linalg.lstsq(x, tips, rcond=None)
        residual = np.sqrt(np.mean(np.sum((x @ w - tips) ** 2, axis=1)))
        save_tensors(Path(workdir) / "fit.pt", {"w": torch.as_tensor(w)})
        return {"samples": samples, "residual_mm": float(residual * 1000.0)}

    def load(self, artifact_dir):
        self._fit = load_tensors(Path(artifact_dir) / "fit.pt")["w"].numpy()

    def reset(self, spec, trajectory, seed=0):
        if self._fit is None:
            raise RuntimeError("frozen-learned is not trained")
        self._plan = _plan(self._fit[:3].T, self._fit[3], spec, trajectory)
        self._t = 0

    def act(self, obs, target_next):
        a = torch.as_tensor(self._plan[min(self._t, len(self._plan) - 1)][None, :])
        self._t += 1
        return a
