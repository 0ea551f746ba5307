r"""``oracle`` and ``mppi``: sampling model-predictive control (MPPI).

Model Predictive Path Integral control (Williams, Aldrich and Theodorou, "Model predictive
path integral control: from theory to GPU computation", J. Guid. Control Dyn. 2017;
Williams et al., "Information theoretic MPC for model-based reinforcement learning", ICRA
2017), planning over the target trajectory the controller gets at ``reset``. At step
``t``, with the plan ``U`` (``H x k``, the last step's shifted by one period):

1. sample ``K`` perturbation sequences, each an AR(1) process in time, ``eps_h = r eps_h-1
   + sqrt(1 - r^2) xi_h`` with ``xi_h ~ N(0, (sigma * range)^2)`` (``r = correlation``,
   ``sigma = noise``; candidate 0 is the plan itself), ``U_i = clip(U + eps_i, low, high)``;
2. predict the tracked points after each of the ``H`` periods of every candidate, ``x_i,h``;
3. score ``S_i = mean_h |tip_i,h - target_{t+h}|^2`` (mm^2) ``+ w_s mean_h |U_i,h -
   U_i,h-1|^2`` (fraction of the range, ``smoothing``), ``U_i,-1`` the last command;
4. weight ``w_i = exp(-(S_i - min S) / lambda) / Z`` with ``lambda = temperature x (median
   S - min S)`` (a temperature relative to the spread of the costs, so one default fits
   arms whose errors differ tenfold), and set ``U = sum_i w_i U_i``;

repeated ``iterations`` times around the new plan, each round's ``sigma`` ``anneal`` times
the last's (coarse to fine, as in the cross-entropy method); the first row of ``U`` is sent.
The weights are MPPI's without the control-cost term (its gamma = 0: the perturbation size
alone regularises the plan). Measured defaults and their convergence: docs/controllers.md.

Why no library sampler: ``pytorch-mppi`` (the maintained one) expects a dynamics function
of one state tensor; the robots' states here are the twins' (several tensors, a scenario,
a command queue) and the forward model's window, which step the whole horizon at once
(``rollout``), so what it would add is the 20 lines of steps 1 and 4 above.

Two predictors:

- ``oracle``: the robot itself, through its ``rollout`` capability (``harness.Rollout``): a
  clone of its full hidden state (pneumatic lag and delay, hysteresis, creep, the scenario),
  without noise. It is the privileged reference bound: what a controller that knew the arm
  exactly could do with this planner. Robots without the capability have no oracle.
- ``mppi``: an ``fm-lstm`` (Eq. 6.7) fitted on dynamic babbling, as ``trpo``'s pipeline
  fits it, fed with the observations and the commands sent: no privileged access, so it
  can drive a real arm.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

import harness
from harness import datasets
from harness.artifacts import check_spec
from harness.progress import Stages
from harness.settings import derived_seed
from harness_plugins.controllers.settings import MPPISettings, OracleSettings, PlannerSettings
from harness_plugins.models.nets import fit_into

_F64 = torch.float64
_MM2 = 1.0e6  # m^2 -> mm^2


class Planner:
    """MPPI (the module docstring) over a predictor ``(K, H, k) -> (K, H, n_points, 3)``."""

    def __init__(self, settings: PlannerSettings) -> None:
        self.settings = settings
        self._plan: Tensor | None = None

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int) -> None:
        """A new case: the targets ahead, an idle plan, the sampler's stream."""
        s = self.settings
        self.lo = torch.tensor(spec.actuation_low, dtype=_F64)
        self.hi = torch.tensor(spec.actuation_high, dtype=_F64)
        self.span = self.hi - self.lo
        self.targets = torch.as_tensor(np.asarray(trajectory, dtype=np.float64))
        self._plan = self.lo.expand(s.plan_steps, -1).clone()  # the arm starts vented
        self._last = self.lo.clone()
        self._gen = torch.Generator().manual_seed(derived_seed(int(seed) + s.seed))
        self._t = 0

    def _perturbations(self) -> Tensor:
        """``(K, H, k)`` perturbations, each an AR(1) sequence in time of stationary standard
        deviation ``noise x range``: ``e_h = r e_{h-1} + sqrt(1 - r^2) xi_h``."""
        s = self.settings
        xi = torch.randn(s.candidates, s.plan_steps, len(self.lo), generator=self._gen, dtype=_F64)
        r, c = s.correlation, (1.0 - s.correlation**2) ** 0.5
        for h in range(1, s.plan_steps):
            xi[:, h] = r * xi[:, h - 1] + c * xi[:, h]
        return xi * (s.noise * self.span)

    def _cost(self, predict: Callable[[Tensor], Tensor], cand: Tensor, target: Tensor) -> Tensor:
        """``S_i`` of each candidate ``(K, H, k)``: mean squared tip error (mm^2) + smoothing."""
        tips = predict(cand)[:, :, 0, :].to(_F64)  # (K, H, 3)
        cost = ((tips - target) ** 2).sum(-1).mean(1) * _MM2
        if self.settings.smoothing:
            prev = torch.cat([self._last.expand(cand.shape[0], 1, -1), cand[:, :-1]], dim=1)
            cost = cost + self.settings.smoothing * (((cand - prev) / self.span) ** 2).sum(-1).mean(1)
        return cost

    def step(self, predict: Callable[[Tensor], Tensor]) -> Tensor:
        """The command ``(k,)`` for this step; the plan moves on by one period."""
        assert self._plan is not None, "reset() first"
        s, H = self.settings, self.settings.plan_steps
        idx = torch.clamp(torch.arange(self._t, self._t + H), max=len(self.targets) - 1)
        target = self.targets[idx]  # (H, 3): what each predicted period is scored against
        plan = self._plan
        for i in range(s.iterations):
            eps = self._perturbations() * s.anneal**i
            eps[0] = 0.0
            cand = torch.clamp(plan + eps, self.lo, self.hi)
            cost = self._cost(predict, cand, target)
            best = cost.min()
            spread = float(cost.median() - best)
            if not spread > 0:  # every candidate scores the same: keep the plan
                plan = cand[0]
                continue
            w = torch.softmax(-(cost - best) / (s.temperature * spread), dim=0)
            plan = (w[:, None, None] * cand).sum(0)
        u = plan[0].clone()
        self._plan = torch.cat([plan[1:], plan[-1:]])
        self._last = u
        self._t += 1
        return u


# --------------------------------------------------------------------------- oracle


class Oracle(harness.Controller):
    """MPPI on a clone of the robot itself (capability ``rollout``): the reference bound.

    Settings (``--set``): :class:`~harness_plugins.controllers.settings.OracleSettings`.
    """

    requires = ("rollout",)

    def __init__(self, settings: OracleSettings | None = None, **overrides: Any) -> None:
        self.settings = OracleSettings.build(settings, overrides)
        self.planner = Planner(self.settings)
        self._robot: Any = None

    def attach(self, robot: harness.RobotView) -> None:
        """Keep the case's robot, of which the oracle uses ``rollout`` only."""
        self._robot = robot

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        if self._robot is None:
            raise harness.UserError(
                "controller oracle plans on the robot it drives: it runs inside a harness run (which attaches the "
                "robot), not on its own"
            )
        self.planner.reset(spec, trajectory, seed)

    def act(self, obs: Any, target_next: Any) -> Tensor:
        """The plan's first command, after ``iterations`` rounds of MPPI on the robot's clone."""
        u = self.planner.step(self._robot.rollout)
        return u.unsqueeze(0).expand(obs.shape[0], -1).clone()


# --------------------------------------------------------------------------- mppi


class WindowPredictor:
    """The fm-lstm's predictions from the observed past: ``x_{t+1} = x_t + FM([x_j, tau_j],
    j = t-T .. t)`` (Eq. 6.7, the form the LSTM simulator steps), the window holding the
    observations received and the commands sent."""

    def __init__(self, fm: Any) -> None:
        from harness_plugins.robots.lstm_sim import _WindowLSTM

        self.fm = fm
        self.fast = _WindowLSTM(fm)
        self.T = fm.horizon
        self._past: Tensor | None = None  # projections of (x_j, tau_j), j = t-T .. t-1, oldest first

    def reset(self) -> None:
        self._past = None

    def observe(self, x: Tensor) -> None:
        """The newest observation ``(P,)``; at the first, the past is the arm at rest there."""
        self._x = x.to(torch.float32)
        if self._past is None:
            k = self.fm.spec.n_actuators
            rest = self.fast.project(torch.cat([self._x, torch.zeros(k)])[None])[0]
            self._past = rest.expand(self.T, -1).clone()

    def sent(self, u: Tensor) -> None:
        """The command sent after the newest observation joins the window."""
        assert self._past is not None
        p = self.fast.project(torch.cat([self._x, u.to(torch.float32)])[None])
        self._past = torch.cat([self._past[1:], p])

    def __call__(self, cand: Tensor) -> Tensor:
        """Predicted points ``(K, H, n_points, 3)`` for candidates ``(K, H, k)``."""
        assert self._past is not None
        K, H = cand.shape[0], cand.shape[1]
        u = cand.to(torch.float32)
        x = self._x.expand(K, -1)
        ring = self._past.expand(K, -1, -1)
        out = torch.empty(K, H, x.shape[1])
        with torch.no_grad():
            for h in range(H):
                window = torch.cat([ring, self.fast.project(torch.cat([x, u[:, h]], dim=1))[:, None]], dim=1)
                x = x + self.fast.run(window, 0)
                out[:, h] = x
                ring = window[:, 1:]
        return out.reshape(K, H, -1, 3)


class MPPIController(harness.TrainableController):
    """MPPI on an fm-lstm fitted on dynamic babbling (``trpo``'s forward model, its data).

    Settings (``--set``): :class:`~harness_plugins.controllers.settings.MPPISettings`.
    """

    def __init__(self, settings: MPPISettings | None = None, **overrides: Any) -> None:
        self.settings = MPPISettings.build(settings, overrides)
        self.planner = Planner(self.settings)
        self.predictor: WindowPredictor | None = None
        self.meta: dict[str, Any] = {}

    def _forward_model(self, seed: int) -> Any:
        from harness_plugins.models.nets import FMLSTM

        s = self.settings
        return FMLSTM(horizon=s.horizon, epochs=s.fm_epochs, batch_size=s.fm_batch, lr=s.fm_lr, seed=seed)

    def babbling_delta(self, spec: harness.RobotSpec) -> float:
        """The babbling step: the setting, else the one the robot declares (``babbling_delta``:
        the same dynamic babbling that ``trpo``'s forward models learn from), else 0.1."""
        if self.settings.delta is not None:
            return self.settings.delta
        return datasets.default_delta(spec, datasets.Babbling.DYNAMIC)

    def fit(
        self, robot_factory: Callable[[], harness.Robot], *, seed: int, workdir: Path, progress: bool = True
    ) -> dict[str, Any]:
        """Dynamic babbling -> fm-lstm (resumable: a step whose output exists is skipped)."""
        s = self.settings
        stages = Stages(2, enabled=progress)
        data = workdir / "dynamic.mcap"
        if (workdir / "dynamic.done").exists():
            stages.skip("collect dynamic babbling")
        else:
            robot = robot_factory()
            delta = self.babbling_delta(robot.spec)
            stages.start(
                "collect dynamic babbling",
                f"{s.samples} samples on {robot.spec.name} at {robot.spec.control_rate_hz:g} Hz, each actuator "
                f"stepping by up to {delta:.0%} of its range (Alg. 2)",
            )
            datasets.collect(  # closes the robot, however it ends
                robot,
                "dynamic",
                s.samples,
                data,
                seed=seed,
                delta=delta,
                resume=datasets.continue_in_pipeline(data, robot.spec),
                progress=progress,
            )
            (workdir / "dynamic.done").touch()
        fm = self._forward_model(seed)
        if (workdir / "fm-lstm" / "meta.json").exists():
            stages.skip("fit fm-lstm")
        else:
            ds = datasets.load(data)
            stages.start(
                "fit fm-lstm",
                f"{len(ds)} samples, horizon T = {fm.horizon}, at most {fm.settings.epochs} epochs (stopping after "
                f"{fm.settings.patience} without a better validation loss)",
            )
            fit_into(fm, ds, workdir / "fm-lstm", progress=progress)
        test = json.loads((workdir / "fm-lstm" / "meta.json").read_text())["test"]
        self.meta = {"fm_lstm_test": test}
        trained = {k: v for k, v in s.to_dict().items() if k not in s.run_time_settings()}  # the planner's are not
        (workdir / "mppi.json").write_text(json.dumps({"mppi": trained, **self.meta}, indent=2))
        return dict(self.meta)

    def load(self, artifact_dir: Path) -> None:
        """Load the fitted forward model."""
        from harness_plugins.models.nets import FMLSTM

        d = Path(artifact_dir)
        fm = FMLSTM.load(d / "fm-lstm")
        self.predictor = WindowPredictor(fm)
        self.meta = json.loads((d / "mppi.json").read_text()) if (d / "mppi.json").is_file() else {}

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        if self.predictor is None:
            raise RuntimeError("mppi: no forward model (the harness trains it before a run)")
        fm_spec = self.predictor.fm.spec
        check_spec({"robot_spec": fm_spec.to_dict()}, spec.to_dict(), "this mppi forward model")
        self.predictor.reset()
        self.planner.reset(spec, trajectory, seed)

    def act(self, obs: Any, target_next: Any) -> Tensor:
        """MPPI's first command, planned on the forward model from what was observed and sent."""
        assert self.predictor is not None
        x = torch.as_tensor(obs, dtype=torch.float32)
        if x.shape[0] != 1:
            raise ValueError("mppi plans for one robot at a time (batch 1)")
        self.predictor.observe(x.reshape(-1))
        u = self.planner.step(self.predictor)
        self.predictor.sent(u)
        return u.unsqueeze(0)
