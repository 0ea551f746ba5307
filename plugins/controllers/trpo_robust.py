"""``trpo-robust``: the disturbance-resistant TRPO controller of thesis §6.4 (Fig. 6.7).

``trpo``'s pipeline and TRPO, with one more input. A forward model (the pipeline's
``fm-lstm``) runs beside the arm as a parallel model: from rest, fed the actuations the
controller sends and its own predictions, it moves as the undisturbed arm would. The
ratio of the measured tip to its prediction per axis, in the task space with the rest
position at the origin,

    delta_m = (x - x_rest) / (x_hat - x_rest)          (per axis; thesis §6.4, Eq. 6.12)

tells how the arm has changed: below 1 it reaches less far than the model expects (a
weight at the tip), above 1 further (a softer body). It enters the policy's observation
as ``delta_m - 1``. The thesis writes the ratio as x_hat / x, but calibrates it as
disturbed / undisturbed (Eq. 6.12) and trains by multiplying the model's predictions by
it; those agree only with measured / predicted, which is what is used here. A parallel
model rather than a one-step prediction from the measured past: fed the measured
(disturbed) positions, the model mostly predicts that the arm stays where it is, and the
ratio stays near 1 whatever the disturbance; the parallel model's ratio is Eq. 6.12's
disturbed / undisturbed comparison, made online.

In training (the LSTM simulator), the simulator's read-out is scaled about rest by the
episode's delta_m while its own state stays the model's (``LSTMSimulator.scale``): the
simulator is the parallel model, and the ratio the policy sees is the episode's delta_m.
The variants of §6.4 (``--set variant=``): 1, delta_m ~ U(delta_low,
delta_high) per episode; 2, the same plus U(-jitter, jitter) at each step with
probability jitter_prob (the model is never exact); 3, delta_m drawn from {1,
delta_m_cal}, delta_m_cal measured on the arm under ``calibration_scenario`` (Eq. 6.12,
:func:`harness.calibration.delta_m`) or given with ``--set delta_m=``.

On the arm the ratio also carries the parallel model's drift and wobbles (the forward
model's error made variant 1 fail on the real I-Support, §6.5.5). ``--set filter=ema|window`` smooths it
(an exponential average, or the least-squares scale over the last ``filter_steps``
steps, which weights each step by how far from rest it is and so never divides by a
coordinate near zero); the same filter runs in training. A coordinate closer to rest
than ``min_coordinate`` (in the data's stds) keeps the last ratio rather than divide
0 by 0. The ratio is clipped to [0, 3].

``--set rescale=true`` (the I-Support's default) also shows the policy every position,
target and error divided by delta_m about rest (``Task.unscaled``, delta_m bounded to
[0.5, 2] there): an arm whose reach is a scale of the model's then looks like the model's
arm, in training (where the simulator's read-out is that scale) as on the arm.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

import harness
from harness.progress import Stages
from harness_plugins.controllers.settings import DeltaFilter, TRPORobustSettings
from harness_plugins.controllers.trpo import TRPOController
from harness_plugins.controllers.trpo_env import Task, TrackingCore

MAX_RATIO = 3.0


class DeltaEstimator:
    """delta_m per batch element and tip axis from measured and predicted positions, with
    the filter of the settings; the same code in training and on the arm."""

    def __init__(self, batch: int, rest: Tensor, std: Tensor, settings: TRPORobustSettings) -> None:
        self.rest, self.std = rest.reshape(1, 3).float(), std.reshape(1, 3).float()
        self.kind, self.n, self.min = settings.filter, settings.filter_steps, settings.min_coordinate
        self.raw = torch.ones(batch, 3)
        self.estimate = torch.ones(batch, 3)
        # the window filter's ring of (measured * predicted, predicted^2), per axis
        self.mp = torch.zeros(batch, self.n, 3)
        self.pp = torch.zeros(batch, self.n, 3)
        self.slot = 0

    def reset(self, idx: Tensor | None = None) -> None:
        """Start again (all, or the batch elements ``idx``): delta_m 1, nothing measured."""
        sel = slice(None) if idx is None else idx
        self.raw[sel], self.estimate[sel] = 1.0, 1.0
        self.mp[sel], self.pp[sel] = 0.0, 0.0

    def update(self, measured: Tensor, predicted: Tensor) -> Tensor:
        """Fold in one step's measured and predicted tips ``(B, 3)``; the estimate ``(B, 3)``."""
        zm = (measured[:, :3].float() - self.rest) / self.std
        zp = (predicted[:, :3].float() - self.rest) / self.std
        valid = zp.abs() >= self.min
        ratio = torch.where(valid, zm / torch.where(valid, zp, torch.ones_like(zp)), self.raw).clamp(0.0, MAX_RATIO)
        self.raw = ratio
        if self.kind is DeltaFilter.NONE:
            self.estimate = ratio
        elif self.kind is DeltaFilter.EMA:
            self.estimate = torch.where(valid, self.estimate + (ratio - self.estimate) / self.n, self.estimate)
        else:
            self.mp[:, self.slot], self.pp[:, self.slot] = zm * zp, zp * zp
            self.slot = (self.slot + 1) % self.n
            den = self.pp.sum(1)
            lsq = self.mp.sum(1) / den.clamp_min(1e-12)
            self.estimate = torch.where(den >= self.min**2, lsq, self.estimate).clamp(0.0, MAX_RATIO)
        return self.estimate


def draw_delta(settings: TRPORobustSettings, n: int, delta_cal: Tensor | None, gen: torch.Generator) -> Tensor:
    """The delta_m of ``n`` new episodes ``(n, 3)`` for the settings' variant."""
    s = settings
    if s.variant == 3:
        assert delta_cal is not None
        disturbed = torch.rand(n, generator=gen) < 0.5
        return torch.where(disturbed[:, None], delta_cal.reshape(1, 3), torch.ones(1, 3))
    shape = (n, 3) if s.per_axis else (n, 1)
    u = torch.rand(shape, generator=gen)
    return (s.delta_low + (s.delta_high - s.delta_low) * u).expand(n, 3).clone()


class RobustCore(TrackingCore):
    """The tracking episodes of ``trpo`` with a delta_m per episode applied to the
    simulator and the measured delta_m in the observation."""

    def __init__(self, backend: Any, task: Task, bank: Any, settings: TRPORobustSettings, delta_cal: Tensor | None):
        self.settings, self.delta_cal = settings, delta_cal
        super().__init__(backend, task, bank, settings.n_envs, seed=settings.seed)
        B, P = self.B, task.P
        self.points_per_obs = P // 3
        self.delta = torch.ones(B, 3)
        self.estimator = DeltaEstimator(B, self.rest[:3], task.std[:3], settings)
        backend.scale = torch.ones(B, P)

    def reset(self, mask: Tensor | None = None) -> Tensor:
        if mask is None:
            mask = torch.ones(self.B, dtype=torch.bool)
        idx = mask.nonzero().squeeze(1)
        self.delta[idx] = draw_delta(self.settings, len(idx), self.delta_cal, self.gen)
        self.estimator.reset(idx)
        self.backend.scale[idx] = self.delta[idx].repeat(1, self.points_per_obs)
        return super().reset(mask)

    def _advance(self, tau: Tensor) -> Tensor:
        s = self.settings
        if s.variant == 2 and s.jitter > 0:
            shape = (self.B, 3) if s.per_axis else (self.B, 1)
            step = (torch.rand(shape, generator=self.gen) * 2 - 1) * s.jitter
            on = torch.rand(self.B, 1, generator=self.gen) < s.jitter_prob
            applied = self.delta + torch.where(on, step, torch.zeros_like(step))
            self.backend.scale = applied.repeat(1, self.points_per_obs)
        x = super()._advance(tau)
        self.estimator.update(x.reshape(self.B, -1)[:, :3], self.backend.prediction[:, :3])
        return x

    def observation(self) -> Tensor:
        extra = self.estimator.estimate - 1.0
        unscale = (self.estimator.estimate, self.rest) if self.settings.rescale else None
        return self.task.observe(
            self._target(1), self.hist, self._target(0), self.tau_prev, extra, self._preview(), self.err_avg, unscale
        )


class TRPORobustController(TRPOController):
    """Closed loop with delta_m as an input: TRPO trained in the LSTM simulator under
    simulated disturbances (thesis §6.4); settings ``TRPORobustSettings``."""

    Settings = TRPORobustSettings
    n_extra = 3

    def __init__(self, settings: TRPORobustSettings | None = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self.delta_cal: Tensor | None = None
        self.fm: Any = None

    # ------------------------------------------------------------------ pipeline
    def fit(self, robot_factory: Any, *, seed: int, workdir: Path, progress: bool = True) -> dict[str, Any]:
        """``trpo``'s pipeline; variant 3 first measures delta_m_cal on the arm when not given."""
        s = self.settings
        calibrate = s.variant == 3 and s.delta_m is None
        stages = Stages(4 + calibrate, enabled=progress)
        if s.variant == 3:
            if calibrate:
                stages.start(
                    "calibrate delta_m",
                    f"an open-loop circle from the static inverse under {s.calibration_scenario} (Eq. 6.12)",
                )
            cal = [s.delta_m] * 3 if not calibrate else self._calibrate(robot_factory, seed)
            self.delta_cal = torch.tensor(cal, dtype=torch.float32)
        meta = self._pipeline(robot_factory, seed, workdir, stages)
        return {**meta, "delta_m_cal": None if self.delta_cal is None else self.delta_cal.tolist()}

    def _calibrate(self, robot_factory: Any, seed: int) -> list[float]:
        """delta_m of ``calibration_scenario`` on the arm (Eq. 6.12): the least-squares scale
        per axis of an open-loop circle played from its static inverse."""
        from harness import calibration, trajectories

        robot = robot_factory()
        try:
            if not isinstance(robot, harness.StaticInverse):
                raise harness.UserError(
                    f"trpo-robust variant 3 measures delta_m with the arm's static inverse, which {robot.spec.name} "
                    "lacks: give it with --set delta_m=VALUE (see 'harness calibrate delta-m')"
                )
            scenario = harness.Scenario.parse(self.settings.calibration_scenario)
            if not robot.spec.supports(scenario):
                raise harness.UserError(
                    f"trpo-robust variant 3 measures delta_m under calibration_scenario {scenario.name}, which "
                    f"{robot.spec.name} does not support (it supports: {', '.join(robot.spec.scenarios)})"
                )
            targets = trajectories.build("circle-v1", robot.spec, {"laps": 1}, lead_in_s=3.0)
            plan = np.asarray(robot.static_inverse(targets.points), dtype=np.float64)
            found = calibration.delta_m(
                robot, plan, self.settings.calibration_scenario, seed=seed, skip=targets.n_lead_in
            )
        finally:
            robot.close()
        return [float(v) for v in found.lsq]

    def _make_core(self, sim: Any, task: Task, bank: Any, cfg: Any) -> TrackingCore:
        return RobustCore(sim, task, bank, cfg, self.delta_cal)

    def _training_perturbations(self, cfg: Any) -> list[str]:
        return [*super()._training_perturbations(cfg), "the reach scaled by a drawn delta_m"]

    def load(self, artifact_dir: Path) -> None:
        """The policy and scaling (as ``trpo``), and the forward model that measures delta_m."""
        from harness_plugins.models.nets import FMLSTM

        super().load(artifact_dir)
        self.fm = FMLSTM.load(Path(artifact_dir) / "fm-lstm")
        self.rest = torch.tensor(self.fm.meta["rest_positions"], dtype=torch.float32)

    # ------------------------------------------------------------------ control
    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        super().reset(spec, trajectory, seed, n_lead_in=n_lead_in)
        assert self.task is not None
        self.estimator = DeltaEstimator(1, self.rest[:3], self.task.std[:3], self.settings)
        self._fm_x: Tensor | None = None  # the parallel model's positions, newest first (T + 1)
        self._fm_u = torch.zeros(1, self.fm.horizon + 1, spec.n_actuators)
        self._predicted: Tensor | None = None

    def _features(self, x: Tensor) -> Tensor:
        if self._fm_x is None:  # the first step: the arm at rest, its past is rest too
            self._fm_x = x[:, None].float().expand(-1, self.fm.horizon + 1, -1).clone()
        if self._predicted is not None:
            self.estimator.update(x[:, :3], self._predicted[:, :3])
        return self.estimator.estimate - 1.0

    def _unscale(self) -> tuple[Tensor, Tensor] | None:
        return (self.estimator.estimate, self.rest) if self.settings.rescale else None

    def _acted(self, x: Tensor, tau: Tensor) -> None:
        # the parallel model: the forward model fed the actuations sent and its own
        # predictions, the undisturbed arm's motion (the simulator's state in training)
        assert self._fm_x is not None
        self._fm_u = torch.cat([tau[:, None].float(), self._fm_u[:, :-1]], dim=1)
        self._predicted = self.fm.predict((self._fm_x, self._fm_u))
        self._fm_x = torch.cat([self._predicted[:, None].float(), self._fm_x[:, :-1]], dim=1)
