r"""Realistic twins ``i-support-r1`` and ``am-i-support-r1``: the physical twins plus the
memory and noise of a real pneumatic arm, calibrated to the thesis (docs/robots.md).

Each effect is a robot setting (:class:`~harness_plugins.robots.settings.RealisticEffects`,
0 turns it off) with its own equation; per 100 ms control period, per chamber j:

1. **Quantisation** of the command to the box's resolution ``Q`` (device units):
   ``u_q = Q round(u / Q)``.
2. **Regulator hysteresis / dead band**, a play operator of half-width ``r`` on the set
   pressure ``s = u_q * pa_per_unit``: ``y_t = min(max(y_{t-1}, s - r), s + r)``; the
   output moves only once the set point has moved ``r`` away from it, so a slow triangle
   draws a loop ``2 r`` wide (Prandtl-Ishlinskii's elementary operator).
3. **Regulator drift**, an Ornstein-Uhlenbeck offset with stationary standard deviation
   ``sigma_d`` and correlation time ``T_d``: ``d_t = a d_{t-1} + sigma_d sqrt(1 - a^2)
   xi``, ``a = exp(-dt / T_d)``, from ``d_0 = 0`` at ``reset`` (the regulators are zeroed
   when the arm is vented): the offset grows with the time since reset, as
   ``sigma_d sqrt(1 - exp(-2 t / T_d))``, so a long case drifts further than a short one.
4. **Regulator repeatability**, white noise ``n_t ~ N(0, sigma_n^2)``. The pressure the
   regulator delivers is ``p_cmd = clip(y + d + n, 0, supply)``.
5. **Transport delay varying step to step**, ``tau_d,t ~ U(delay_s - j, delay_s + j)``
   per chamber (at least 0, and it may exceed a period: the commands in flight are
   queued); the lag ``tau dp/dt = p_cmd(t - tau_d) - p`` is solved in closed form per
   substep as on the clean twins.

Inside each substep, two passive elements act on the arm, both integrated with the same
trapezoidal treatment as the stiffness (their tangent stiffness enters the implicit
matrix, their state is updated exactly), so they cannot make the integrator unstable:

6. **Braid friction** (McKibben sheath, Tondu 2012), a Dahl model on each chamber's
   extension ``e_j = a_j^T q``: ``dz/dt = (F_c / delta) de/dt (1 - sgn(de/dt) z / F_c)``;
   the force ``-A^T z`` resists the motion, ``|z| <= F_c`` (the sliding force) and the
   pre-sliding length ``delta`` sets how fast it builds up. Over a substep with extension
   change ``De``: ``z <- sgn(De) F_c + (z - sgn(De) F_c) exp(-|De| / delta)``.
7. **Creep** (stress relaxation of the silicone/TPU body, Case et al. 2015), a standard
   linear solid per coordinate: the body's spring ``K`` in parallel with a Maxwell arm
   (spring ``k_1 = c K``, relaxation time ``T_c``), ``ds/dt = k_1 dq/dt - s / T_c``, force
   ``-s``. At rest ``s -> 0``: the long-term stiffness is ``K``, so the static map, the
   static inverse and the task space are the clean arm's; a step in force first meets
   ``(1 + c) K`` and creeps to ``K`` over ``T_c (1 + c)``.

The read-out, per tracked point:

8. **Sampling jitter**: the tracker reads the arm ``dt_s ~ U(0, J)`` before the control
   tick: ``x(t - dt_s) = x(t) - dt_s v(t)`` with ``v`` the point's velocity over the
   last substep.
9. **Tracker noise** growing with speed (Merriaux et al. 2017: 0.15 mm static, up to
   2 mm moving): ``N(0, (sigma_0 + c_v |v|)^2)`` per axis.

Process noise (2-5) and sensor noise (8-9) come from two ``torch.Generator``\ s seeded
from ``reset``'s seed (``(seed, 1)`` and ``seed``), so changing the tracker never moves the arm.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import torch

import harness
from harness_plugins.robots import measurements
from harness_plugins.robots.pcc import MassLayout, Module
from harness_plugins.robots.settings import AMISupportR1Settings, ISupportR1Settings, RealisticEffects, TwinSettings
from harness_plugins.robots.twins import AMISupport, ISupport, PCCTwin, am_module

Tensor = torch.Tensor
_F64 = torch.float64
MBAR = 100.0  # Pa
_MAX_DELAY_S = 0.35  # the longest transport delay the command queue holds (s)
_QUEUE = 6  # periods of commands kept in flight (covers _MAX_DELAY_S at 10 Hz)

# The realistic I-Support module: the clean twin's geometry and mass (§2.1) with the mass
# where it is (uniform along the module, not at the ring ends), and bending stiffness and
# chamber area lowered together, which keeps Fig. 6.10's task space but makes a 25 g tip
# weight shrink the open-loop circle to about 0.6 (§6.4) instead of 0.8.
I_SUPPORT_R1_MODULE = Module(
    length=0.20,
    mass=0.16,
    chamber_radius=0.03,
    area=1.4e-5,
    k_bend=2.0,
    k_axial=24.0,
    c_bend=3.8,
    c_axial=1.6,
    mass_layout=MassLayout.UNIFORM,
)


# The dynamic babbling of the realistic twins' closed-loop pipeline (``trpo``,
# ``trpo-robust``; and so of ``harness collect dynamic`` and ``harness models sweep``):
# §6.1's 20 % of the range, not Alg. 2's 10 %. The thesis's forward-model tables (6.2,
# 6.3), measured on the real arm, fit 20 % (docs/robots.md, "Calibration of the realistic
# twins"); the clean twins keep 10 %, so their baselines stay.
BABBLING_DELTA = 0.2
# The calibration the defaults belong to, written into ``spec.extra``: an arm at its defaults
# writes no settings there, and the spec keys the artifact cache, so without it a model
# trained on an earlier calibration's defaults would be reused on this one. Bump it with
# any change of a default that changes the arm or its data, and the robot records' version
# with it (plugins/robots/__init__.py).
CALIBRATION = 2


def _process_seed(seed: int) -> int:
    """The process generator's seed, derived from ``reset``'s seed and kept apart from it."""
    return int(np.random.SeedSequence([seed, 1]).generate_state(1, dtype=np.uint64)[0] >> 1)


class RealisticMixin(PCCTwin):
    """The effects of the module docstring on top of a physical twin (see ``ISupportR1``)."""

    settings: RealisticEffects  # type: ignore[assignment]

    def _effects_setup(self) -> None:
        defaults = dict(self.spec.training_defaults)
        for name in ("trpo", "trpo-robust"):  # the controllers that babble (their ``delta``)
            defaults[name] = {**defaults.get(name, {}), "delta": BABBLING_DELTA}
        extra = {**self.spec.extra, "calibration": CALIBRATION}
        self.spec = replace(self.spec, training_defaults=defaults, extra=extra, babbling_delta=BABBLING_DELTA)
        e = self.settings
        k, n = self.nominal.n_chambers, self.nominal.n
        self._band = e.regulator_band_mbar * MBAR
        self._sigma_n = e.regulator_noise_mbar * MBAR
        self._sigma_d = e.drift_mbar * MBAR
        self._drift_a = math.exp(-self.spec.dt / e.drift_tau_s)
        self._fc = e.friction_n
        self._delta = e.friction_mm / 1000.0
        # Creep: mean-force coefficients of the exact SLS solution over one substep.
        tc, h = e.creep_tau_s, self.h
        self._creep_e = math.exp(-h / tc)
        self._creep_phi = tc * (1.0 - self._creep_e) / h
        self._pgen = torch.Generator().manual_seed(0)
        self._k, self._n = k, n

    def _zero_state(self, b: int, q0: Tensor | None = None) -> None:
        super()._zero_state(b, q0)
        k, n = self.nominal.n_chambers, self.nominal.n
        self._y = torch.zeros(b, k, dtype=_F64)  # play-operator output (Pa)
        self._drift = torch.zeros(b, k, dtype=_F64)  # regulator drift (Pa)
        self._z = torch.zeros(b, k, dtype=_F64)  # braid friction force (N)
        self._s = torch.zeros(b, n, dtype=_F64)  # creep: Maxwell-arm force (N)
        self._q_before = self._q.clone()  # q one substep before the tick (jitter, speed)
        # Regulator outputs of the last periods, newest first (the transport delay's queue).
        self._queue = torch.zeros(_QUEUE, b, k, dtype=_F64)

    def _batched_state(self) -> dict[str, int]:
        return {**super()._batched_state(), "_y": 0, "_drift": 0, "_z": 0, "_s": 0, "_q_before": 0, "_queue": 1}

    def _reset(self, seed: int, scenario: harness.Scenario, batch_size: int) -> Tensor:
        obs = super()._reset(seed, scenario, batch_size)
        self._pgen = torch.Generator().manual_seed(_process_seed(seed))
        return obs

    # ------------------------------------------------------------------ command path
    def _regulated(self, actuation: Tensor) -> Tensor:
        """The pressure each regulator delivers for the command (steps 1-4)."""
        e = self.settings
        u = actuation.to(_F64)
        if e.quantum > 0:
            u = torch.round(u / e.quantum) * e.quantum
        s = (u * self.pa_per_unit).clamp(0.0, self.supply_pa)
        if self._band > 0:
            self._y = torch.minimum(torch.maximum(self._y, s - self._band), s + self._band)
        else:
            self._y = s
        p = self._y
        if self._sigma_d > 0 and self._deterministic:  # a rollout: the drift's expected path
            self._drift = self._drift_a * self._drift
            p = p + self._drift
        elif self._sigma_d > 0:
            a = self._drift_a
            xi = torch.randn(self._drift.shape, generator=self._pgen, dtype=_F64)
            self._drift = a * self._drift + self._sigma_d * math.sqrt(1.0 - a * a) * xi
            p = p + self._drift
        if self._sigma_n > 0 and not self._deterministic:
            p = p + self._sigma_n * torch.randn(p.shape, generator=self._pgen, dtype=_F64)
        return p.clamp(0.0, self.supply_pa)

    def _delays(self, b: int) -> Tensor:
        """This period's transport delay per element and chamber (step 5), at least 0."""
        j = self.settings.delay_jitter_s
        base = torch.full((b, self._k), self.delay_s, dtype=_F64)
        if j <= 0 or self._deterministic:  # a rollout: the mean delay
            return base
        jitter = (2.0 * torch.rand(b, self._k, generator=self._pgen, dtype=_F64) - 1.0) * j
        return (base + jitter).clamp(0.0, _MAX_DELAY_S)

    def _step(self, actuation: Tensor) -> Tensor:
        leak = self._apply_events()
        target = self._regulated(actuation)
        # Commands in flight, newest first: a delay of m periods and r seconds means the
        # chamber sees the command of m + 1 periods ago for r seconds, then that of m ago.
        self._queue = torch.cat([target.unsqueeze(0), self._queue[:-1]])
        delay = self._delays(target.shape[0])
        m = torch.floor(delay / self.spec.dt).clamp(max=self._queue.shape[0] - 2)
        r = delay - m * self.spec.dt
        idx = m.long().unsqueeze(0)
        new = torch.gather(self._queue, 0, idx)[0]
        old = torch.gather(self._queue, 0, idx + 1)[0]
        q, v, p, dv = self._q, self._v, self._p, self._dv
        tau, h = self.pressure_tau, self.h
        q_before = q
        for k in range(self.substeps):
            # The delayed lag of the clean twins, with a delay per element and chamber.
            a = (r - k * h).clamp(0.0, h)  # time of this substep under the older command
            b = h - a
            ea, eb = torch.exp(-a / tau), torch.exp(-b / tau)
            ga, gb = tau * (1 - ea), tau * (1 - eb)
            mean = ((ga + ea * gb) * p + (a - ga + (1 - ea) * gb) * old + (b - gb) * new) / h
            q_before = q
            q, v, dv = self._substep(q, v, mean if leak is None else mean * leak, h, dv)
            p = ea * eb * p + (1 - ea) * eb * old + (1 - eb) * new
        self._check_finite(q)
        self._q, self._v, self._p, self._dv = q, v, p, dv
        self._q_before = q_before
        self._t += 1
        return self._observe_moving(q_before, q)

    def _substep(self, q: Tensor, v: Tensor, p: Tensor, h: float, dv_prev: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """One substep of the arm with braid friction and creep (steps 6-7)."""
        e, arm = self.settings, self.arm
        A = arm.A  # (k, n): chamber extension rates are v A^T, chamber forces act as F A
        force = torch.zeros_like(q)
        diag = torch.zeros_like(q)  # implicit damping-like terms, h/2 c (trapezoid)
        matrix: Tensor | None = None
        if e.creep_ratio > 0:
            k1 = e.creep_ratio * arm.K
            c_eff = k1 * e.creep_tau_s * (1.0 - self._creep_phi)
            force = force - (self._creep_phi * self._s + c_eff * v)
            diag = diag + 0.5 * h * c_eff
        if self._fc > 0:
            rate = torch.matmul(v, A.T)
            kt = (self._fc / self._delta) * (1.0 - torch.sign(rate) * self._z / self._fc).clamp(0.0, 2.0)
            force = force - torch.matmul(self._z + 0.5 * h * kt * rate, A)
            matrix = (0.25 * h * h) * torch.matmul(A.T * kt.unsqueeze(-2), A)  # (B, n, n)
        extra = torch.diag_embed(diag) if matrix is None else torch.diag_embed(diag) + matrix
        q_new, v_new, dv = arm.substep(q, v, p, h, dv_prev, extra_force=force, extra_matrix=extra)
        dq = h * (v + 0.5 * dv)  # q_new - q under the trapezoid
        if e.creep_ratio > 0:
            k1 = e.creep_ratio * arm.K
            self._s = self._creep_e * self._s + k1 * e.creep_tau_s * (1.0 - self._creep_e) * dq / h
        if self._fc > 0:
            de = torch.matmul(dq, A.T)
            sgn = torch.sign(de)
            self._z = sgn * self._fc + (self._z - sgn * self._fc) * torch.exp(-de.abs() / self._delta)
        return q_new, v_new, dv

    # ------------------------------------------------------------------ read-out
    def _observe_moving(self, q_before: Tensor, q: Tensor) -> Tensor:
        """Tracked points read with sampling jitter and speed-dependent noise (steps 8-9)."""
        e = self.settings
        X = self.arm.points(torch.stack([q_before, q]))[:, :, self._track_idx, :]  # (2, B, P, 3)
        x, vel = X[1], (X[1] - X[0]) / self.h
        obs = x + self._offset
        if self._deterministic:  # a rollout: what the tracker reads without its noise
            return obs
        b = x.shape[0]
        if e.sampling_jitter_s > 0:
            lag = e.sampling_jitter_s * torch.rand(b, 1, 1, generator=self._gen, dtype=_F64)
            obs = obs - lag * vel
        if self._scenario.family == "sensor-noise":
            sigma: Tensor | float = self._noise
        else:
            speed = vel.norm(dim=-1, keepdim=True)
            sigma = self._noise + (e.tracker_noise_mm_per_m_s / 1000.0) * speed
        if isinstance(sigma, Tensor) or sigma > 0:
            obs = obs + sigma * torch.randn(obs.shape, generator=self._gen, dtype=_F64)
        return obs

    # ------------------------------------------------------------------ calibration
    def describe(self) -> dict[str, float | str]:
        """The clean twin's numbers plus the effects: hysteresis, creep, repeatability."""
        out = super().describe()
        out.update(measurements.describe_effects(self))
        return out


class ISupportR1(RealisticMixin, ISupport):
    """The realistic I-Support (``i-support-r1``): see the module docstring.

    Settings: :class:`~harness_plugins.robots.settings.ISupportR1Settings` (``--robot-set``).
    """

    def __init__(self, settings: ISupportR1Settings | None = None, **overrides: Any) -> None:
        s = ISupportR1Settings.build(settings, overrides)
        module = replace(I_SUPPORT_R1_MODULE, c_bend=s.c_bend, c_axial=s.c_axial)
        self._init_isupport(s, [module], "i-support-r1")
        self._effects_setup()
        self.check_stable()


class AMISupportR1(RealisticMixin, AMISupport):
    """The realistic AM-I-Support (``am-i-support-r1``): see the module docstring.

    Its modules are the clean twin's with the mass spread uniformly along each module.
    Settings: :class:`~harness_plugins.robots.settings.AMISupportR1Settings` (``--robot-set``).
    """

    def __init__(self, settings: AMISupportR1Settings | None = None, **overrides: Any) -> None:
        s = AMISupportR1Settings.build(settings, overrides)
        base = replace(am_module(s.area, 1.0, s.c_bend, s.c_axial), mass_layout=MassLayout.UNIFORM)
        self._init_am(s, [base, replace(base, gain=s.distal_gain)], name="am-i-support-r1")
        self._effects_setup()
        self.check_stable()

    def single_module(self, index: int = 0, gravity: float = 0.0, delay_s: float | None = None) -> PCCTwin:
        """One module alone on the bench, without the effects (Fig. 2.4 is a static test):
        the clean twin's pneumatics, whose delay stays inside one period (this arm's may not)."""
        return super().single_module(index, gravity, TwinSettings().delay_s if delay_s is None else delay_s)
