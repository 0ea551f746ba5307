"""The tracking task of thesis §6.3 (Alg. 3) as a batched torchrl environment and a
gymnasium environment, over the LSTM simulator or over any harness robot.

**Episode** (Alg. 3): a random cubic spline of N points (N uniform in ``[n_min, n_max]``,
60-120 by default for both arms, so that the episodes cover the benchmark's speeds; Alg.
3 gives the AM-I-Support 120-240: ``docs/learning.md`` has the measurements) through 5
task-space points drawn from the babbling dataset. In the simulator the position history
is the trajectory's first T + 1 points and the actuation history zeros; the simple FM
(``fm-ann``) predicts the first T steps, the LSTM the rest. On a robot (the twin) the episode starts at rest and
the spline starts at the rest position, since a real arm cannot be placed on a path.
For the AM-I-Support the mid-section is in the state (its history starts at rest in
the simulator) and there are 6 actuations; the target and the reward are the tip's.

**Observation** (Table 6.4), positions standardised with the babbling data's per-axis
mean and std, errors divided by the tip's std:

- ``model1``: [x_tar(t+1), x(t)]
- ``model2``: [x_tar(t+1), x(t), x(t-1), x(t-2), x(t-3)]
- ``model3``: [x_tar(t+1), x(t), e(t)] with e(t) = x_tar(t) - x_tip(t) (Alg. 3; the
  default, and the I-Support's)
- ``model4``: model3 and tau(t-1) (scaled to [-1, 1]; the AM-I-Support declares it: its
  pneumatics are slow, and tau(t-1) tells where the pressures are heading)

where x is the tip (I-Support) or tip and mid-section (AM-I-Support).

**Action**: a in R^k (the Gaussian policy's sample), mapped to device units as
``tau = low + (high - low) * clip((a + 1) / 2, 0, 1)``.

**Reward**: Eq. 6.8 ``-||x_tar(t+1) - x_tip(t+1)||`` in mm (default); Eq. 6.9 adds 0.25
within 3-10 mm and 1 within 3 mm; Eq. 6.10 gives -1 whenever the error did not
shrink; Eq. 6.11 ``-(q ||dx||^2 + r ||dtau||^2)`` with dx in mm and dtau in % of range.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from harness import RobotSpec, UserError
from harness import trajectories as trajs
from harness_plugins.controllers.settings import Observation, Reward, TaskSettings
from harness_plugins.robots.lstm_sim import LSTMSimulator


class Task:
    """Observation, action and reward of the tracking task for one robot spec."""

    def __init__(
        self, spec: RobotSpec, pos_mean: Tensor, pos_std: Tensor, settings: TaskSettings, n_extra: int = 0
    ) -> None:
        self.spec, self.settings, self.n_extra = spec, settings, n_extra
        self.P = 3 * spec.n_points
        self.k = spec.n_actuators
        self.mean = pos_mean.to(torch.float32).reshape(self.P)
        self.std = pos_std.to(torch.float32).reshape(self.P).clamp_min(1e-6)
        self.low = torch.tensor(spec.actuation_low, dtype=torch.float32)
        self.high = torch.tensor(spec.actuation_high, dtype=torch.float32)
        # what the actuation is clipped to: the training bounds, or a run's wider ones
        self.cap_low, self.cap_high = self.low, self.high
        sizes = {
            Observation.MODEL1: 3 + self.P,
            Observation.MODEL2: 3 + 4 * self.P,
            Observation.MODEL3: 6 + self.P,
            Observation.MODEL4: 6 + self.P + self.k,
        }
        # preview: the targets after the next one; the error's running average; extra: what a
        # variant adds (trpo-robust: delta_m)
        integral = 3 if settings.integral_steps else 0
        self.obs_dim = sizes[settings.observation] + 3 * settings.preview + integral + n_extra
        self.err_scale = self.std[:3] if settings.error_scale is None else torch.full((3,), settings.error_scale)

    def average_error(self, average: Tensor, target_now: Tensor, hist: Tensor) -> Tensor:
        """The running average of the tracking error e(t) = x_tar(t) - x_tip(t), folded in
        one step (``integral_steps`` its time constant; the average itself when off)."""
        n = self.settings.integral_steps
        return average + (target_now - hist[:, 0, :3] - average) / n if n else average

    def actuation(self, action: Tensor) -> Tensor:
        """Device units from the policy's action: [-1, 1] spans the training bounds; the
        result is clipped to ``cap_low, cap_high`` (see ``limit_to``)."""
        tau = self.low + (self.high - self.low) * ((action.to(torch.float32) + 1) / 2)
        return torch.minimum(torch.maximum(tau, self.cap_low), self.cap_high)

    def limit_to(self, spec: RobotSpec) -> None:
        """Act on an arm whose bounds are wider than the training ones (a higher box limit
        for a payload, thesis §6.5.5): an action keeps the meaning it had in training, and
        a policy that pushes past the training bound (an action beyond 1, which training
        clipped) gets up to the arm's bound."""
        self.cap_low = torch.tensor(spec.actuation_low, dtype=torch.float32)
        self.cap_high = torch.tensor(spec.actuation_high, dtype=torch.float32)

    def observe(
        self,
        target_next: Tensor,
        hist: Tensor,
        target_now: Tensor,
        tau_prev: Tensor,
        extra: Tensor | None = None,
        preview: Tensor | None = None,
        error_average: Tensor | None = None,
        unscale: tuple[Tensor, Tensor] | None = None,
    ) -> Tensor:
        """Observation from the next target ``(B, 3)``, the observed history ``(B, 4, P)``
        (newest first), the current target ``(B, 3)``, the last actuation ``(B, k)``, the
        ``n_extra`` features a variant adds ``(B, n_extra)`` and the targets after the next
        one ``(B, preview, 3)``. ``unscale``, a scale ``(B, 3)`` and the rest positions
        ``(P,)``: every position and target is first divided by the scale per axis about
        its rest (the errors with them), so that an arm whose reach is that scale of the
        model's is seen as the model's (trpo-robust's ``rescale``)."""
        if unscale is not None:
            target_next, hist, target_now, preview, error_average = self.unscaled(
                *unscale, target_next, hist, target_now, preview, error_average
            )
        tip_mean, tip_std = self.mean[:3], self.std[:3]
        parts = [(target_next - tip_mean) / tip_std, (hist[:, 0] - self.mean) / self.std]
        obs = self.settings.observation
        if obs is Observation.MODEL2:
            parts += [(hist[:, j] - self.mean) / self.std for j in (1, 2, 3)]
        if obs in (Observation.MODEL3, Observation.MODEL4):
            parts.append((target_now - hist[:, 0, :3]) / self.err_scale)
        if obs is Observation.MODEL4:
            parts.append(2 * (tau_prev - self.low) / (self.high - self.low) - 1)
        if self.settings.preview:
            assert preview is not None and preview.shape[1] == self.settings.preview
            parts.append(((preview - tip_mean) / tip_std).reshape(len(preview), -1))
        if self.settings.integral_steps:
            assert error_average is not None
            parts.append(error_average / self.err_scale)
        if self.n_extra:
            assert extra is not None and extra.shape[-1] == self.n_extra
            parts.append(extra)
        return torch.cat(parts, dim=1)

    def unscaled(
        self,
        delta: Tensor,
        rest: Tensor,
        target_next: Tensor,
        hist: Tensor,
        target_now: Tensor,
        preview: Tensor | None,
        error_average: Tensor | None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor | None, Tensor | None]:
        """The inputs of :meth:`observe` divided by ``delta`` ``(B, 3)`` about ``rest`` (every
        tracked point about its own rest by the same per-axis scale, as the simulator's
        ``scale`` applies it in training)."""
        rest = rest.reshape(1, -1, 3).to(hist.dtype)
        # a ratio near 0 (a coordinate crossing rest) must not blow the positions up
        d = delta.clamp(0.5, 2.0).reshape(-1, 1, 3)
        tip = rest[:, :1]

        def about(p: Tensor, r: Tensor, scale: Tensor) -> Tensor:  # p scaled about its rest r
            return r + (p - r) / scale

        b = len(hist)
        h = about(hist.reshape(b, 4, -1, 3), rest[:, None], d[:, None]).reshape(b, 4, -1)
        return (
            about(target_next[:, None], tip, d)[:, 0],
            h,
            about(target_now[:, None], tip, d)[:, 0],
            None if preview is None else about(preview, tip, d),
            None if error_average is None else error_average / d[:, 0],
        )

    def reward(self, err_mm: Tensor, prev_err_mm: Tensor, dtau: Tensor) -> Tensor:
        """Reward per batch element from this and the previous tracking error (mm)."""
        kind = self.settings.reward
        if kind is Reward.EQ6_8:
            return -err_mm
        if kind is Reward.EQ6_9:
            bonus = torch.where(err_mm < 3.0, 1.0, torch.where(err_mm < 10.0, 0.25, 0.0))
            return -err_mm + bonus
        if kind is Reward.EQ6_10:
            return torch.where(err_mm < prev_err_mm, -err_mm, torch.full_like(err_mm, -1.0))
        pct = dtau / (self.high - self.low) * 100.0
        return -(self.settings.q * err_mm**2 + self.settings.r * (pct**2).sum(1))


def trajectory_bank(
    spec: RobotSpec,
    knots: np.ndarray,
    n_min: int,
    n_max: int,
    size: int,
    seed: int,
    include_rest: bool,
) -> tuple[Tensor, Tensor]:
    """``size`` random splines (Alg. 3) with knots drawn from ``knots`` ``(M, 3)``: padded
    points ``(size, n_max, 3)`` and lengths ``(size,)``. Drawn once, so episodes cost no
    Python work per environment."""
    rng = np.random.default_rng(seed)

    def sampler(n: int, g: np.random.Generator) -> np.ndarray:
        return knots[g.integers(0, len(knots), size=n)]

    pts = np.zeros((size, n_max, 3), dtype=np.float32)
    lengths = rng.integers(n_min, n_max + 1, size=size)
    for i, n in enumerate(lengths):
        p = trajs.random_spline(
            spec, seed=int(rng.integers(2**31)), n_points=int(n), sampler=sampler, include_rest=include_rest
        )
        pts[i, :n] = p
        pts[i, n:] = p[-1]
    return torch.from_numpy(pts), torch.from_numpy(lengths)


class TrackingCore:
    """The batched episode logic shared by the torchrl and gymnasium environments.

    ``backend`` is an LSTM simulator (anything with ``reset_history``: partial resets,
    Alg. 3 starts) or another harness robot (full resets from rest).
    """

    def __init__(self, backend: Any, task: Task, bank: tuple[Tensor, Tensor], batch_size: int, seed: int = 0) -> None:
        self.backend, self.task = backend, task
        self.points, self.lengths = bank
        self.B = batch_size
        self.learned = isinstance(backend, LSTMSimulator)
        if not self.learned and batch_size != 1:
            raise UserError("a tracking task on a robot (not the simulator) runs one episode at a time")
        self.T = backend.T if self.learned else 0
        self.gen = torch.Generator().manual_seed(seed)
        self.seed = seed
        P, k = task.P, task.k
        self.traj = torch.zeros(batch_size, self.points.shape[1], 3)
        self.n = torch.zeros(batch_size, dtype=torch.int64)
        self.t = torch.zeros(batch_size, dtype=torch.int64)
        self.hist = torch.zeros(batch_size, 4, P)
        self.tau_prev = torch.zeros(batch_size, k)
        self.err_prev = torch.zeros(batch_size)
        self.err_avg = torch.zeros(batch_size, 3)
        self.gain = torch.ones(batch_size, k)  # the episode's actuator efficiency (gain_jitter)
        self.offset = torch.zeros(batch_size, P)  # the episode's shift of the observed arm (offset_jitter)
        self.ep_err_sum = torch.zeros(batch_size)
        self.ep_steps = torch.zeros(batch_size)
        self.rows = torch.arange(batch_size)
        if self.learned:
            self.backend.reset(seed, batch_size=batch_size)
            self.rest = self.backend.rest.reshape(P)

    def _target(self, offset: int = 0) -> Tensor:
        idx = (self.t + offset).clamp(max=self.points.shape[1] - 1)
        return self.traj[self.rows, idx]

    def reset(self, mask: Tensor | None = None) -> Tensor:
        """Start new episodes where ``mask`` (all when None); return every observation."""
        if mask is None:
            mask = torch.ones(self.B, dtype=torch.bool)
        idx = mask.nonzero().squeeze(1)
        pick = torch.randint(0, len(self.lengths), (len(idx),), generator=self.gen)
        self.traj[idx] = self.points[pick]
        self.n[idx] = self.lengths[pick]
        P = self.task.P
        if self.learned:
            T = self.T
            start = self.rest.expand(len(idx), T + 1, P).clone()
            start[:, :, :3] = self.traj[idx, : T + 1].flip(1)  # newest first (Alg. 3)
            full = self.backend.hx.clone()
            full[idx] = start
            self.backend.reset_history(full, bridge=True, mask=mask)
            self.t[idx] = T
            hist = torch.cat([start, start[:, -1:].expand(-1, max(0, 4 - (T + 1)), -1)], dim=1)[:, :4]
            self.hist[idx] = hist
        else:
            obs = self.backend.reset(seed=int(torch.randint(0, 2**31, (1,), generator=self.gen)), batch_size=1)
            x = obs.reshape(1, P).to(torch.float32)
            self.t[idx] = 0
            self.hist[idx] = x[:, None].expand(-1, 4, -1)
        self.tau_prev[idx] = 0.0
        self.err_prev[idx] = 0.0
        self.err_avg[idx] = 0.0
        jitter = self.task.settings.gain_jitter
        if jitter:  # an arm whose chambers push more or less than the model's: the policy must correct
            self.gain[idx] = 1 + jitter * (2 * torch.rand(len(idx), self.task.k, generator=self.gen) - 1)
        shift = self.task.settings.offset_jitter
        if shift:  # an arm that sits elsewhere than the model says (a sag, a weight): the same per point
            d = shift * (2 * torch.rand(len(idx), 3, generator=self.gen) - 1)
            self.offset[idx] = d.repeat(1, self.task.P // 3)
        self.ep_err_sum[idx] = 0.0
        self.ep_steps[idx] = 0.0
        return self.observation()

    def observation(self) -> Tensor:
        return self.task.observe(
            self._target(1),
            self.hist,
            self._target(0),
            self.tau_prev,
            preview=self._preview(),
            error_average=self.err_avg,
        )

    def _preview(self) -> Tensor | None:
        """The targets after the next one ``(B, preview, 3)`` (the last point repeats past the end)."""
        n = self.task.settings.preview
        return torch.stack([self._target(2 + j) for j in range(n)], dim=1) if n else None

    def _advance(self, tau: Tensor) -> Tensor:
        """The backend's next observation under ``tau``."""
        if self.task.settings.gain_jitter:
            tau = torch.minimum(torch.maximum(tau * self.gain, self.task.low), self.task.high)
        if self.learned:
            # the simulator's step without the public wrapper's per-call checks: this is the
            # training hot loop, and the action mapping already bounds tau
            return self.backend.advance(tau)
        return self.backend.step(tau.double())

    def step(self, action: Tensor) -> tuple[Tensor, Tensor, Tensor, dict[str, Tensor]]:
        """Apply ``action`` ``(B, k)``; return (observation, reward, done, info)."""
        tau = self.task.actuation(action)  # finite and inside the bounds by construction
        x = self._advance(tau).reshape(self.B, self.task.P).to(torch.float32)
        if self.task.settings.offset_jitter:
            # the read-out only: the simulator keeps its own state (and trpo-robust's delta_m,
            # measured in _advance, is the simulator's scale without the shift)
            x = x + self.offset
        target = self._target(1)
        err_mm = (x[:, :3] - target).norm(dim=1) * 1000.0
        reward = self.task.reward(err_mm, self.err_prev, tau - self.tau_prev)
        self.hist = torch.cat([x[:, None], self.hist[:, :-1]], dim=1)
        self.tau_prev, self.err_prev = tau, err_mm
        self.t = self.t + 1
        self.err_avg = self.task.average_error(self.err_avg, self._target(0), self.hist)
        self.ep_err_sum += err_mm
        self.ep_steps += 1
        done = self.t >= self.n - 1
        info = {"error_mm": err_mm, "episode_error_mm": self.ep_err_sum / self.ep_steps}
        return self.observation(), reward, done, info


# ---------------------------------------------------------------------------- torchrl


def make_torchrl_env(core: TrackingCore) -> Any:
    """A batched torchrl ``EnvBase`` over ``core`` (batch size ``[B]``)."""
    from tensordict import TensorDict
    from torchrl.data import Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class TrackingEnv(EnvBase):
        """Alg. 3 as a torchrl environment; public reset/step come from EnvBase."""

        def __init__(self) -> None:
            super().__init__(batch_size=torch.Size([core.B]))
            B = core.B
            self.core = core
            self.observation_spec = Composite(
                observation=Unbounded((B, core.task.obs_dim)),
                episode_error_mm=Unbounded((B,)),
                shape=(B,),
            )
            self.action_spec = Unbounded((B, core.task.k))
            self.reward_spec = Unbounded((B, 1))
            flag = Categorical(2, (B, 1), dtype=torch.bool)
            self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(B,))

        def _reset(self, tensordict: Any = None, **kwargs: Any) -> Any:
            mask = None
            if tensordict is not None and "_reset" in tensordict.keys():
                mask = tensordict["_reset"].reshape(core.B)
            obs = core.reset(mask)
            done = torch.zeros(core.B, 1, dtype=torch.bool)
            return TensorDict(
                {
                    "observation": obs,
                    "episode_error_mm": torch.zeros(core.B),
                    "done": done,
                    "terminated": done.clone(),
                    "truncated": done.clone(),
                },
                batch_size=self.batch_size,
            )

        def _step(self, tensordict: Any) -> Any:
            obs, reward, done, info = core.step(tensordict["action"])
            d = done[:, None]
            return TensorDict(
                {
                    "observation": obs,
                    "episode_error_mm": info["episode_error_mm"],
                    "reward": reward[:, None],
                    "done": d,
                    # the end of a path is a time limit, not a terminal state: tracking
                    # would go on, so GAE bootstraps from the critic there (the critic
                    # cannot see how many steps an episode has left)
                    "terminated": torch.zeros_like(d),
                    "truncated": d.clone(),
                },
                batch_size=self.batch_size,
            )

        def _set_seed(self, seed: int | None) -> None:
            if seed is not None:
                core.gen.manual_seed(seed)

    return TrackingEnv()
