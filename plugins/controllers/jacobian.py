"""``jacobian``: model-less closed-loop control with an online-estimated Jacobian.

The baseline of Yip and Camarillo, "Model-less feedback control of continuum manipulators
in constrained environments", IEEE Transactions on Robotics 30(4):880-889, 2014: no model
and no training, only the tip it observes. The actuation is normalised to the range,
``v = (u - low) / (high - low)`` in [0, 1]; ``J`` (3 x k) is the tip's displacement per
unit of ``v``.

Initial estimate (their initialisation, by small actuator perturbations): at the start of
a case each actuator in turn is raised by ``probe`` and held for ``probe_steps`` control
periods (cumulatively, from rest), and column ``i`` is the tip's displacement over its hold
divided by ``probe``::

    J[:, i] = (x((i + 1) P) - x(i P)) / probe

Online update, from the observed motion ``dx = x(t) - x(t - w)`` and the command change that
produced it, ``du = v(t - 1 - d) - v(t - 1 - d - w)`` (``w = update_window``; ``d =
delay`` steps of the pneumatics' lag), whenever ``|du| >= min_step``. Two published
forms:

- Broyden's rank-one update (Broyden 1965), the smallest change of ``J`` (Frobenius norm)
  that explains the last motion, as in uncalibrated visual servoing (Jagersand, Fuentes and
  Nelson, ICRA 1997)::

      J <- J + beta (dx - J du) du^T / (du^T du)            (beta = update_rate)

- exponentially weighted recursive least squares over all past motions (Hosoda and Asada,
  IROS 1994), with ``0 < lambda = forgetting < 1``::

      g = P du / (lambda + du^T P du);   J <- J + (dx - J du) g^T;   P <- (P - g du^T P) / lambda

Control, the resolved-rate law of Yip and Camarillo (a desired tip step from feedback on the
error plus the target's own motion, mapped through the damped pseudoinverse)::

    dx_d = K (r(t) - x_hat(t)) + F (x*(t + L) - x*(t - 1 + L))
    dv   = J^T (J J^T + mu^2 I)^-1 dx_d  +  nu (I - J^+ J)(0 - v)      (mu = damping * sigma_max(J))
    v(t + 1) = clip(v(t) + dv, 0, 1)

with ``x*(t)`` the target of step ``t`` (the one the tip should reach once this step's
command has acted), ``K = gain``, ``F = feedforward``, ``L = lead`` (a preview of the target:
the pneumatics lag the command by a few periods, and the trajectory is known from
``reset``). With ``predict`` (a Smith predictor for the lag) ``x_hat = x + J (v_sent -
v_lagged)``, the tip once the commands sent have passed the first-order lag ``lag_s`` and
the ``delay``, and ``r(t) = x*(t - 1 + L)``, the last step's previewed target; without it
``x_hat = x`` and ``r(t) = x*(t - 1)``. ``nu =
null_gain`` (redundant arms only). Actuators the step would drive past a bound are held at
it and the step is solved again for the others (an active set, in place of their
constrained optimisation); ``|dv|`` is at most ``max_step`` per actuator. ``dither`` adds a
seeded random perturbation to each command (it is not integrated) to keep the estimate
excited. The tip is the only point used; an arm's other tracked points are ignored.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import harness
from harness_plugins.controllers.settings import JacobianSettings


def damped_solve(J: np.ndarray, dx: np.ndarray, v: np.ndarray, *, damping: float, null_gain: float = 0.0) -> np.ndarray:
    """``dv`` with ``J dv ~ dx`` by the damped pseudoinverse, keeping ``v + dv`` in [0, 1].

    An actuator the step would take past a bound is fixed at it and the rest solved again.
    """
    k = J.shape[1]
    dv = np.zeros(k)
    free = np.ones(k, dtype=bool)
    rest = dx.copy()
    smax = float(np.linalg.norm(J, 2)) if J.size else 0.0
    mu2 = (damping * smax) ** 2 + 1e-18
    for _ in range(k):
        Jf = J[:, free]
        A = Jf @ Jf.T + mu2 * np.eye(J.shape[0])
        step = Jf.T @ np.linalg.solve(A, rest)
        if null_gain > 0:
            pinv = Jf.T @ np.linalg.solve(Jf @ Jf.T + mu2 * np.eye(J.shape[0]), np.eye(J.shape[0]))
            proj = np.eye(Jf.shape[1]) - pinv @ Jf
            step = step + null_gain * proj @ (-v[free])
        new = v[free] + step
        bad = (new < 0.0) | (new > 1.0)
        if not bad.any():
            dv[free] = step
            return dv
        idx = np.flatnonzero(free)[bad]
        dv[idx] = np.clip(v[idx] + step[bad], 0.0, 1.0) - v[idx]
        rest = rest - J[:, idx] @ dv[idx]
        free[idx] = False
        if not free.any():
            return dv
    return dv


class JacobianController(harness.Controller):
    """Probe the Jacobian, then track with its damped pseudoinverse while updating it."""

    def __init__(self, settings: JacobianSettings | None = None, **overrides: Any) -> None:
        self.settings = JacobianSettings.build(settings, overrides)
        self._traj: np.ndarray | None = None
        self.J: np.ndarray | None = None

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        """Keep the bounds and targets; the Jacobian is probed again at the start of the case."""
        s = self.settings
        self._lo = np.asarray(spec.actuation_low, dtype=np.float64)
        self._hi = np.asarray(spec.actuation_high, dtype=np.float64)
        self._range = self._hi - self._lo
        self._k = spec.n_actuators
        self._traj = np.asarray(trajectory, dtype=np.float64).copy()
        self._rng = np.random.default_rng([int(seed), int(s.seed)])
        self._alpha = 1.0 if s.lag_s == 0 else 1.0 - float(np.exp(-spec.dt / s.lag_s))
        self._t = 0
        # the probes, then the lag's worth of steps for the last one to show
        self._n_probe = self._k * s.probe_steps + s.delay + 1
        self._B = 0
        self.J = None  # (B, 3, k), metres per unit of normalised actuation

    # ----------------------------------------------------------------- state
    def _start(self, B: int) -> None:
        self._B = B
        self.J = np.zeros((B, 3, self._k))
        self._P = np.repeat(np.eye(self._k)[None] / self.settings.probe**2, B, axis=0)
        self._v = np.zeros((B, self._k))  # the integrated command (no dither)
        self._X: list[np.ndarray] = []  # tips seen at each act
        self._V: list[np.ndarray] = []  # normalised commands sent at each act
        self._F: list[np.ndarray] = []  # the command the tip reflects at each act (lagged)

    def _lagged(self, t: int) -> np.ndarray:
        """``F[t]``: the sent commands through the delay and the first-order lag."""
        if t == 0:
            return np.zeros((self._B, self._k))
        j = t - 1 - self.settings.delay
        src = self._V[j] if j >= 0 else np.zeros((self._B, self._k))
        return self._F[t - 1] + self._alpha * (src - self._F[t - 1])

    def _probe_command(self, t: int) -> np.ndarray:
        i = min(t // self.settings.probe_steps, self._k - 1)
        v = np.zeros(self._k)
        v[: i + 1] = self.settings.probe
        return v

    def _initial(self, t: int) -> None:
        """Least squares over the probes: ``X[j] - X[0] = J (F[j] - F[0])`` for ``j <= t``."""
        dX = np.stack(self._X[: t + 1]) - self._X[0]  # (t+1, B, 3)
        dF = np.stack(self._F[: t + 1]) - self._F[0]  # (t+1, B, k)
        for b in range(self._B):
            sol, *_ = np.linalg.lstsq(dF[:, b], dX[:, b], rcond=None)
            self.J[b] = sol.T

    def _update(self, t: int) -> None:
        s = self.settings
        w = s.update_window
        if t - w < 0:
            return
        dx = self._X[t] - self._X[t - w]  # (B, 3)
        du = self._F[t] - self._F[t - w]  # (B, k)
        for b in range(self._B):
            n2 = float(du[b] @ du[b])
            if n2 <= 0 or np.sqrt(n2) < s.min_step:
                continue
            J = self.J[b]
            err = dx[b] - J @ du[b]
            if s.forgetting > 0:
                P = self._P[b]
                lam = s.forgetting
                g = P @ du[b] / (lam + du[b] @ P @ du[b])
                J += np.outer(err, g)
                P = (P - np.outer(g, du[b] @ P)) / lam
                # bound the covariance where motion has not excited it (no wind-up)
                tr = np.trace(P)
                cap = self._k / s.probe**2
                self._P[b] = P * (cap / tr) if tr > cap else P
            elif s.update_rate > 0:
                J += s.update_rate * np.outer(err, du[b]) / n2

    # ----------------------------------------------------------------- act
    def act(self, obs: Any, target_next: Any) -> Any:
        """The next actuation ``(B, k)`` from the tip in ``obs`` and the tip target."""
        import torch

        if self._traj is None:
            raise RuntimeError("jacobian: act() before reset()")
        s = self.settings
        x = np.asarray(obs, dtype=np.float64)[:, 0, :]
        target = np.asarray(target_next, dtype=np.float64).reshape(-1, 3)
        t = self._t
        self._t += 1
        if t == 0:
            self._start(x.shape[0])
        self._X.append(x.copy())
        self._F.append(self._lagged(t))
        n = len(self._traj)
        if t < n and np.allclose(self._traj[t], target):
            ahead = np.repeat(self._traj[min(t + s.lead, n - 1)][None], self._B, axis=0)
        else:
            ahead = target
        if t < self._n_probe:
            self._v = np.repeat(self._probe_command(t)[None], self._B, axis=0)
        else:
            if t == self._n_probe:
                self._initial(t)
            else:
                self._update(t)
            # where the tip goes once what was sent has acted (the lag's Smith predictor)
            x_hat = x + np.einsum("bij,bj->bi", self.J, self._V[-1] - self._F[-1]) if s.predict else x
            # the first step after the probes starts the feed-forward from where the tip is
            ff = ahead - (x_hat if t == self._n_probe else self._ahead)
            ref = self._ahead if (s.predict and t > self._n_probe) else self._prev_target
            dx_d = s.gain * (ref - x_hat) + s.feedforward * ff
            v = self._v.copy()
            for b in range(self._B):
                dv = damped_solve(self.J[b], dx_d[b], v[b], damping=s.damping, null_gain=s.null_gain)
                m = float(np.abs(dv).max())
                if m > s.max_step:
                    dv *= s.max_step / m
                v[b] = np.clip(v[b] + dv, 0.0, 1.0)
            self._v = v
        self._ahead = ahead
        self._prev_target = target.copy()
        sent = self._v
        if s.dither > 0 and t >= self._n_probe:
            sent = np.clip(self._v + self._rng.uniform(-s.dither, s.dither, size=self._v.shape), 0.0, 1.0)
        self._V.append(sent.copy())
        return torch.as_tensor(self._lo + sent * self._range, dtype=torch.float64)
