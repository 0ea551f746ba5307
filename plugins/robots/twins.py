r"""Physical twins of the I-Support (thesis §2.1) and the AM-I-Support (thesis §2.2).

Both are chains of piecewise-constant-curvature modules in the singularity-free
parametrisation of Della Santina et al. (2020), hanging under gravity, with Lagrangian
dynamics from lumped masses (equations in :mod:`harness_plugins.robots.pcc` and in
``docs/robots.md``). This module adds what makes them *robots*: device units, pneumatics
(delay, first-order lag, saturation), scenarios, a motion-capture read-out, the exact
static inverse and the calibration measurements of ``describe()``.

Frames and units: base at the origin, z up, the arm hangs along -z; observations are
float64 tensors in metres, ``(B, n_points, 3)``, tip first (then the mid-section, i.e.
the end of the proximal module, for the AM-I-Support).

Device units:

- I-Support: *digits* of the actuation box. The box maps digits 0-255 to 0-1.5 bar
  (§2.1), so ``p = u * 1.5 bar / 255``; the spec's bounds are 0-100 digits (0-0.59 bar),
  the range of the thesis datasets (Alg. 1, ``max_range = 100``). ``actuation_high``
  (up to 255) widens them; the disturbance test of §6.5.5 saturated at 150.
- AM-I-Support: percent of 4 bar, the modules' activation range (§2.2); ``p = u * 4 bar /
  100``. Actuators 1-3 drive the proximal module, 4-6 the distal one, chambers at
  0/120/240 deg in each.

Pneumatics, per chamber: the command ``u`` (device units) becomes the target pressure
``p_cmd = clip(u * pa_per_unit, 0, supply)`` (saturation); the chamber sees it after a
transport delay ``tau_d`` and follows it through a first-order lag,
``tau dp/dt = p_cmd(t - tau_d) - p``, solved in closed form per substep (the dynamics use
the substep's mean pressure). The chamber force is ``F = g A_eff p (1 - beta eps)``
(see :mod:`harness_plugins.robots.pcc`).

Read-out: ``y = p_tracked(q) + offset + N(0, sigma^2 I)`` with ``sigma = noise_mm``
(default 0.15 mm, a VICON) drawn from a ``torch.Generator`` seeded by ``reset``'s seed.

Scenarios (``reset(seed, scenario)``): ``nominal``; ``payload-<g>g`` (a point mass at the
tip; §6.4 hangs 25 g); ``chamber-loss-<i>-<percent>`` (chamber i, 1-based, gives
``percent`` % less force: a leak or ageing); ``stiffness-<percent>`` (the body stiffness
is ``percent`` % of nominal: 80 means 20 % softer); ``sensor-noise-<mm>`` (the mocap
noise standard deviation per axis, replacing ``noise_mm``); ``frame-shift-<mm>`` (the
mocap frame moved by ``mm`` along +x, as the VICON frame does between sessions, §6.5.4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch

import harness
from harness_plugins.robots.pcc import G0, Module, PCCArm, arc_angle_and_length, arc_inverse

Tensor = torch.Tensor
BAR = 1.0e5  # Pa
_F64 = torch.float64

# I-Support (§2.1): one module, ~20 cm, 160 g, chambers on a 3 cm radius. The effective
# area and stiffnesses are calibrated to the task space of Fig. 6.10 (15 x 15 x 10 cm
# for digits 0-100); the damping to the 2 s settling that Alg. 1 waits for.
I_SUPPORT_MODULE = Module(
    length=0.20,
    mass=0.16,
    chamber_radius=0.03,
    area=3.0e-5,
    k_bend=32.0,
    k_axial=52.0,
    c_bend=6.5,
    c_axial=2.8,
)

# AM-I-Support (§2.2): two modules of L0 = 20 cm, 0-4 bar. Stiffness per unit force is
# fixed by Fig. 2.4 (47 % elongation at 4 bar on all chambers, 137 deg with one, gravity
# off); the force scale against the modules' weight by the task space of Fig. 6.11. The
# distal module is a few percent weaker (Fig. 2.5).
AM_MODULE = Module(
    length=0.20,
    mass=0.20,
    chamber_radius=0.03,
    area=1.0e-5,
    k_bend=1.0,
    k_axial=1.0,
    c_bend=1.0,
    c_axial=1.0,
)


def _am_module(area: float, gain: float, c_bend: float, c_axial: float) -> Module:
    """An AM module whose stiffness reproduces Fig. 2.4 for force scale ``area * 4 bar``."""
    F = area * 4.0 * BAR
    L0, d = AM_MODULE.length, AM_MODULE.chamber_radius
    # All three chambers at 4 bar, gravity off: k_a dL = 3 F, dL = 0.47 L0 (§2.2).
    k_axial = 3.0 * F / (0.47 * L0)
    # One chamber at 4 bar: k_b Delta = F with Delta = theta d, theta = 137 deg (§2.2).
    k_bend = F / (math.radians(137.0) * d)
    return replace(AM_MODULE, area=area, k_axial=k_axial, k_bend=k_bend, gain=gain, c_bend=c_bend, c_axial=c_axial)


def _as_points(points: Any) -> Tensor:
    return torch.as_tensor(np.asarray(points, dtype=np.float64) if not isinstance(points, Tensor) else points).to(_F64)


class PCCTwin(harness.Robot):
    """A simulated pneumatic PCC arm (see the module docstring); subclasses fix the robot.

    Args:
        modules: the PCC modules, base to tip.
        name: robot id.
        pa_per_unit: chamber pressure (Pa) per device unit.
        supply_pa: the highest pressure the regulators deliver (saturation).
        actuation_high: upper actuation bound (device units) written into the spec.
        tracked: names of the tracked points, tip first; "mid" is the end of module 1.
        noise_mm: motion-capture noise, standard deviation per axis (mm).
        substeps: integrator substeps per control period.
        pressure_tau: time constant (s) of the chamber pressure lag.
        delay_s: transport delay (s) between a command and the chamber (< one period).
        gravity: m/s^2 along -z.
    """

    exact_static_inverse = True  # the twins solve their own equilibrium (the "static_inverse" capability)
    _sweep_n = 2000  # random actuations in the task-space sweep of describe()

    def __init__(
        self,
        modules: Sequence[Module],
        *,
        name: str,
        pa_per_unit: float,
        supply_pa: float,
        actuation_high: float,
        tracked: tuple[str, ...],
        noise_mm: float,
        substeps: int,
        pressure_tau: float,
        delay_s: float,
        gravity: float = G0,
        trajectory_size: float,
        trajectory_depth: float,
    ) -> None:
        if substeps < 1:
            raise harness.UserError("substeps must be at least 1")
        if noise_mm < 0:
            raise harness.UserError("noise_mm must be non-negative")
        if pressure_tau <= 0:
            raise harness.UserError("pressure_tau must be positive")
        self.modules = tuple(modules)
        self.pa_per_unit = float(pa_per_unit)
        self.supply_pa = float(supply_pa)
        self.noise_mm = float(noise_mm)
        self.substeps = int(substeps)
        self.pressure_tau = float(pressure_tau)
        self.gravity = float(gravity)
        self.control_dt = 0.1  # 10 Hz, Alg. 2
        self.h = self.control_dt / self.substeps
        if not 0.0 <= delay_s < self.control_dt:
            raise harness.UserError("delay_s must be in [0, 0.1) s")
        self.delay_s = float(delay_s)
        self.nominal = PCCArm(self.modules, gravity=self.gravity)
        k = self.nominal.n_chambers
        if self.nominal.n_chambers != self.nominal.n:
            raise ValueError("the twins need three chambers per module")
        self.tracked = tracked
        self._track_idx = [self.nominal.module_ends[-1] if t == "tip" else self.nominal.module_ends[0] for t in tracked]
        u_high = float(actuation_high)
        if not 0.0 < u_high * self.pa_per_unit <= self.supply_pa + 1e-9:
            raise harness.UserError(f"actuation_high must be in (0, {self.supply_pa / self.pa_per_unit:g}]")
        self.u_high = u_high
        rest = self.nominal.tip(self.nominal.equilibrium(torch.zeros(1, k, dtype=_F64)))[0]
        lo, hi = self._workspace_box()
        self.spec = harness.RobotSpec(
            name=name,
            n_actuators=k,
            actuation_low=(0.0,) * k,
            actuation_high=(u_high,) * k,
            tracked_points=tracked,
            control_rate_hz=10.0,
            workspace_low=lo,
            workspace_high=hi,
            rest_position=tuple(float(x) for x in rest),
            trajectory_size=trajectory_size,
            trajectory_depth=trajectory_depth,
            scenarios=("nominal", "payload", "chamber-loss", "stiffness", "sensor-noise", "frame-shift"),
            extra={"units": "digits" if name == "i-support" else "percent of 4 bar", "pa_per_unit": self.pa_per_unit},
        )
        self._rest_cache: dict[str, Tensor] = {}
        self.arm = self.nominal
        self.batch_size = 1
        self._gen = torch.Generator().manual_seed(0)
        self._noise = self.noise_mm / 1000.0
        self._offset = torch.zeros(3, dtype=_F64)
        self._lag = self._lag_coefficients()
        self._zero_state(1)

    def _lag_coefficients(self) -> list[tuple[float, float, float, float, float, float]]:
        """Per substep, the exact delayed first-order lag as linear maps of (p0, prev, new):
        ``p_end = c1 p0 + c2 prev + c3 new`` and the substep mean ``d1 p0 + d2 prev + d3 new``.

        The command switches from ``prev`` to ``new`` at ``t = delay_s`` into the period,
        possibly inside a substep; both pieces are integrated in closed form, so the
        result does not depend on how the delay falls on the substep grid.
        """
        tau, h, out = self.pressure_tau, self.h, []
        for k in range(self.substeps):
            a = min(max(self.delay_s - k * h, 0.0), h)  # time under the old command
            b = h - a
            ea, eb = math.exp(-a / tau), math.exp(-b / tau)
            # Piece 1: p1 = prev + (p0 - prev) ea, integral I1 = prev a + (p0 - prev) tau (1 - ea).
            # Piece 2: p2 = new + (p1 - new) eb, integral I2 = new b + (p1 - new) tau (1 - eb).
            c1, c2, c3 = ea * eb, (1 - ea) * eb, 1 - eb
            ga, gb = tau * (1 - ea), tau * (1 - eb)
            d1 = (ga + ea * gb) / h
            d2 = (a - ga + (1 - ea) * gb) / h
            d3 = (b - gb) / h
            out.append((c1, c2, c3, d1, d2, d3))
        return out

    # ------------------------------------------------------------------ geometry
    def _workspace_box(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """A box around the steady-state task space, with room for overshoot and scenarios."""
        k = self.nominal.n_chambers
        g = torch.Generator().manual_seed(12345)
        corners = torch.tensor(list(np.ndindex(*(2,) * k)), dtype=_F64) if k <= 6 else torch.zeros(0, k, dtype=_F64)
        u = torch.cat([corners, torch.rand(256, k, generator=g, dtype=_F64)]) * self.u_high
        tips = self.nominal.tip(self.nominal.equilibrium(u * self.pa_per_unit))
        lo, hi = tips.min(0).values, tips.max(0).values
        # Dynamic overshoot, payloads and frame shifts go beyond the static set: 30 % margin.
        margin = 0.3 * (hi - lo).max()
        lo, hi = lo - margin, hi + margin
        hi[2] = min(float(hi[2]), 0.05)
        return tuple(float(x) for x in lo), tuple(float(x) for x in hi)  # type: ignore[return-value]

    # ------------------------------------------------------------------ scenarios
    def _arm_for(self, scenario: harness.Scenario) -> PCCArm:
        fam = scenario.family
        k = self.nominal.n_chambers
        if fam == "payload":
            return PCCArm(self.modules, gravity=self.gravity, tip_mass=scenario.get("grams") / 1000.0)
        if fam == "chamber-loss":
            i, pct = int(scenario.get("chamber")), scenario.get("percent")
            if not 1 <= i <= k or pct > 100:
                raise harness.UserError(f"{scenario.name}: chamber must be 1..{k} and percent at most 100")
            gain = [1.0] * k
            gain[i - 1] = 1.0 - pct / 100.0
            return PCCArm(self.modules, gravity=self.gravity, chamber_gain=gain)
        if fam == "stiffness":
            pct = scenario.get("percent")
            if pct <= 0:
                raise harness.UserError(f"{scenario.name}: the stiffness percent must be positive")
            return PCCArm(self.modules, gravity=self.gravity, stiffness_scale=pct / 100.0)
        return self.nominal

    def _zero_state(self, b: int, q0: Tensor | None = None) -> None:
        n = self.arm.n
        self._q = torch.zeros(b, n, dtype=_F64) if q0 is None else q0.expand(b, n).clone()
        self._v = torch.zeros(b, n, dtype=_F64)
        self._dv = torch.zeros(b, n, dtype=_F64)
        self._p = torch.zeros(b, self.arm.n_chambers, dtype=_F64)
        self._prev = torch.zeros(b, self.arm.n_chambers, dtype=_F64)

    def _reset(self, seed: int, scenario: harness.Scenario, batch_size: int) -> Tensor:
        self.arm = self._arm_for(scenario)
        self._noise = (scenario.get("mm") if scenario.family == "sensor-noise" else self.noise_mm) / 1000.0
        self._offset = torch.zeros(3, dtype=_F64)
        if scenario.family == "frame-shift":
            self._offset[0] = scenario.get("mm") / 1000.0
        if scenario.name not in self._rest_cache:
            # The arm starts hanging still at its own rest, payload included.
            z = torch.zeros(1, self.arm.n_chambers, dtype=_F64)
            self._rest_cache[scenario.name] = self.arm.equilibrium(z)
        self._zero_state(batch_size, self._rest_cache[scenario.name])
        self._gen = torch.Generator().manual_seed(seed)
        return self._observe(self.arm.points(self._q))

    def _observe(self, X: Tensor) -> Tensor:
        obs = X[:, self._track_idx, :] + self._offset
        if self._noise > 0:
            obs = obs + self._noise * torch.randn(obs.shape, generator=self._gen, dtype=_F64)
        return obs

    # ------------------------------------------------------------------ dynamics
    def _step(self, actuation: Tensor) -> Tensor:
        # Saturation at the regulators' supply; the harness already clips to the spec.
        target = (actuation.to(_F64) * self.pa_per_unit).clamp(0.0, self.supply_pa)
        q, v, p, prev, dv = self._q, self._v, self._p, self._prev, self._dv
        arm, h = self.arm, self.h
        for c1, c2, c3, d1, d2, d3 in self._lag:
            # Delay + exact first-order lag; the force uses the substep's mean pressure.
            q, v, dv = arm.substep(q, v, d1 * p + d2 * prev + d3 * target, h, dv)
            p = c1 * p + c2 * prev + c3 * target
        if not bool(torch.isfinite(q).all()) or float(q.abs().max()) > 10.0:
            raise FloatingPointError(f"{self.spec.name}: the integrator diverged; lower dt (raise substeps)")
        self._q, self._v, self._p, self._prev, self._dv = q, v, p, target, dv
        return self._observe(arm.points(q))

    # ------------------------------------------------------------------ capabilities
    def steady_state(self, actuation: Any) -> Tensor:
        """Static equilibrium points ``(M, n_points, 3)`` of the nominal arm for ``actuation (M, k)``."""
        u = torch.as_tensor(np.asarray(actuation, dtype=np.float64) if not isinstance(actuation, Tensor) else actuation)
        p = (u.to(_F64) * self.pa_per_unit).clamp(0.0, self.supply_pa)
        q = self.nominal.equilibrium(p)
        return self.nominal.points(q)[:, self._track_idx, :]

    def sample_reachable(self, n: int, generator: np.random.Generator) -> np.ndarray:
        """Steady-state tip positions ``(n, 3)`` for uniform random actuations in the bounds."""
        u = generator.uniform(0.0, self.u_high, size=(n, self.nominal.n_chambers))
        return self.steady_state(u)[:, 0, :].numpy()

    def static_inverse(self, points: Any) -> Tensor:
        """The actuation ``(M, k)`` that holds each tip point ``(M, 3)`` still (nominal arm)."""
        raise NotImplementedError

    def _pressures_to_units(self, p: Tensor) -> Tensor:
        return (p / self.pa_per_unit).clamp(0.0, self.u_high)

    # ------------------------------------------------------------------ calibration
    def _steady_sweep(self, n: int, seed: int, steps: int = 40) -> np.ndarray:
        """Hold n random actuations for ``steps`` periods through the robot's API; final obs."""
        g = torch.Generator().manual_seed(seed)
        u = torch.rand(n, self.spec.n_actuators, generator=g, dtype=_F64) * self.u_high
        self.reset(seed, harness.NOMINAL, n)
        for _ in range(steps):
            obs = self.step(u)
        return obs.numpy()

    def _settle_time(self, n: int = 32, seed: int = 1, tol_m: float = 1e-3, horizon_s: float = 6.0) -> float:
        """Worst time after a step from rest to a random actuation until the tip stays within tol."""
        g = torch.Generator().manual_seed(seed)
        u = torch.rand(n, self.spec.n_actuators, generator=g, dtype=_F64) * self.u_high
        self.reset(seed, harness.Scenario.parse("sensor-noise-0"), n)
        tips = np.stack([self.step(u)[:, 0].numpy() for _ in range(int(round(horizon_s / self.control_dt)))])
        final = self.steady_state(u)[:, 0].numpy()
        dev = np.linalg.norm(tips - final[None], axis=-1)  # (T, n)
        outside = dev > tol_m
        last = np.array([np.nonzero(outside[:, j])[0].max() + 1 if outside[:, j].any() else 0 for j in range(n)])
        return float(last.max() * self.control_dt)

    def open_loop_error_mm(self, n_trajectories: int = 8, seed: int = 0, n_points: int = 90) -> float:
        """Mean Euclidean error (mm) of the static inverse played at 10 Hz on random splines."""
        from harness import trajectories

        trajs = [
            trajectories.random_spline(self.spec, seed=seed + i, n_points=n_points, sampler=self.sample_reachable)
            for i in range(n_trajectories)
        ]
        T = np.stack(trajs)  # (n, N, 3)
        acts = self.static_inverse(T.reshape(-1, 3)).reshape(n_trajectories, n_points, -1)
        self.reset(seed, harness.NOMINAL, n_trajectories)
        errs = []
        for t in range(n_points):
            obs = self.step(acts[:, t])
            errs.append(np.linalg.norm(obs[:, 0].numpy() - T[:, t], axis=-1))
        return float(np.mean(errs) * 1000.0)

    def describe(self) -> dict[str, float | str]:
        """Measure the calibration numbers through the robot's own API.

        Task space: extents (max - min, cm) of the tracked points after holding 2000
        uniform random actuations for 4 s each; settle time: worst of 32 steps from rest
        to a random actuation until the tip stays within 1 mm; the static inverse played
        at 10 Hz on 8 random splines (90 points each): mean Euclidean error (mm).
        """
        obs = self._steady_sweep(self._sweep_n, seed=0)
        out: dict[str, float | str] = {"units": str(self.spec.extra.get("units", ""))}
        for j, point in enumerate(self.tracked):
            ext = (obs[:, j].max(0) - obs[:, j].min(0)) * 100.0
            label = "task_space" if point == "tip" else f"{point}_space"
            out.update({f"{label}_{a}_cm": float(e) for a, e in zip("xyz", ext, strict=True)})
        out["settle_time_s"] = self._settle_time()
        out["static_inverse_10hz_error_mm"] = self.open_loop_error_mm()
        return out


class ISupport(PCCTwin):
    """The I-Support (thesis §2.1): one PCC module, 3 chambers, actuation in box digits.

    Args:
        noise_mm: motion-capture noise per axis (mm); a VICON is about 0.1-0.2 mm.
        substeps: integrator substeps per 10 Hz period (default 5: 20 ms, checked
            against a 10x finer step by the tests).
        pressure_tau: chamber pressure time constant (s).
        delay_s: transport delay in the tubes (s).
        actuation_high: upper bound in digits (the datasets use 100; the box allows 255).
        gravity: m/s^2 (0 for a bench check).
    """

    def __init__(
        self,
        noise_mm: float = 0.15,
        substeps: int = 5,
        pressure_tau: float = 0.2,
        delay_s: float = 0.05,
        actuation_high: float = 100.0,
        gravity: float = G0,
    ) -> None:
        super().__init__(
            [I_SUPPORT_MODULE],
            name="i-support",
            pa_per_unit=1.5 * BAR / 255.0,  # §2.1: digits 0-255 -> 0-1.5 bar
            supply_pa=1.5 * BAR,
            actuation_high=actuation_high,
            tracked=("tip",),
            noise_mm=noise_mm,
            substeps=substeps,
            pressure_tau=pressure_tau,
            delay_s=delay_s,
            gravity=gravity,
            # A 4 cm circle 4 cm below rest: inside the reachable set with margin (at that
            # depth, radii up to ~6 cm are held with 0-100 digits; nearer rest, bending
            # alone lifts the tip above the plane and the plane is smaller).
            trajectory_size=0.04,
            trajectory_depth=0.04,
        )

    def static_inverse(self, points: Any) -> Tensor:
        """Exact: the PCC arc through each tip point, then ``p = B(q)^-1 (K q + dV_g/dq)``."""
        x = _as_points(points).reshape(-1, 3)
        mod = self.modules[0]
        q = arc_inverse(x, mod.chamber_radius, mod.length)
        return self._pressures_to_units(self.nominal.static_pressures(q))


class AMISupport(PCCTwin):
    """The AM-I-Support (thesis §2.2): two PCC modules, 6 chambers, actuation in % of 4 bar.

    Args:
        noise_mm: motion-capture noise per axis (mm).
        substeps: integrator substeps per 10 Hz period.
        pressure_tau: chamber pressure time constant (s).
        delay_s: transport delay (s).
        distal_gain: force of the distal module relative to the proximal (Fig. 2.5).
        actuation_high: upper bound in percent of 4 bar.
        gravity: m/s^2.
    """

    def __init__(
        self,
        noise_mm: float = 0.15,
        substeps: int = 5,
        pressure_tau: float = 0.2,
        delay_s: float = 0.05,
        distal_gain: float = 0.96,
        actuation_high: float = 100.0,
        gravity: float = G0,
        area: float = 4.4e-5,
        c_bend: float = 40.0,
        c_axial: float = 20.0,
    ) -> None:
        self.area = area
        prox = _am_module(area, 1.0, c_bend=c_bend, c_axial=c_axial)
        dist = _am_module(area, distal_gain, c_bend=c_bend, c_axial=c_axial)
        super().__init__(
            [prox, dist],
            name="am-i-support",
            pa_per_unit=4.0 * BAR / 100.0,  # §2.2: 0-4 bar as 0-100 %
            supply_pa=4.0 * BAR,
            actuation_high=actuation_high,
            tracked=("tip", "mid"),
            noise_mm=noise_mm,
            substeps=substeps,
            pressure_tau=pressure_tau,
            delay_s=delay_s,
            gravity=gravity,
            trajectory_size=0.15,
            trajectory_depth=0.03,
        )

    def single_module(self, index: int = 0, gravity: float = 0.0) -> PCCTwin:
        """One module alone on the bench (Fig. 2.4 is measured with gravity off), tip tracked."""
        return PCCTwin(
            [self.modules[index]],
            name="am-i-support-module",
            pa_per_unit=self.pa_per_unit,
            supply_pa=self.supply_pa,
            actuation_high=self.u_high,
            tracked=("tip",),
            noise_mm=0.0,
            substeps=self.substeps,
            pressure_tau=self.pressure_tau,
            delay_s=self.delay_s,
            gravity=gravity,
            trajectory_size=0.05,
            trajectory_depth=0.02,
        )

    def module_extremes(self, index: int = 0) -> tuple[float, float]:
        """Measured on one module, gravity off: elongation (% of L0) with all chambers at 4 bar
        and bending angle (deg) with one chamber at 4 bar (thesis Fig. 2.4), held 6 s."""
        mod = self.single_module(index)
        full = 4.0 * BAR / self.pa_per_unit
        u = torch.tensor([[full, full, full], [full, 0.0, 0.0]], dtype=_F64)
        mod.reset(0, harness.NOMINAL, 2)
        for _ in range(60):
            obs = mod.step(u)
        theta, length = arc_angle_and_length(obs[:, 0])
        L0 = self.modules[index].length
        return float((length[0] / L0 - 1.0) * 100.0), float(theta[1] * 180.0 / math.pi)

    def describe(self) -> dict[str, float | str]:
        """The common numbers (mid-section extents included) plus Fig. 2.4 per module."""
        out = super().describe()
        for i, label in enumerate(("proximal", "distal")):
            el, bend = self.module_extremes(i)
            out[f"{label}_elongation_pct"] = el
            out[f"{label}_bending_deg"] = bend
        return out

    def static_inverse(self, points: Any, iters: int = 12) -> Tensor:
        """Smallest pressures holding each tip point still: ``min sum p_j^2`` over the
        equilibria ``q`` with ``tip(q) = x`` and ``0 <= p(q) <= p_high``.

        The pressures are explicit in q, ``p(q) = B(q)^-1 (K q + dV_g/dq)``, and ``dp/dq`` is
        invertible, so each Gauss-Newton iteration linearises both ``p`` and the tip in q
        and solves, in pressure space, the convex QP ``min |y|^2`` s.t. ``J_x (dp/dq)^-1
        (y - p) = x - tip`` and ``0 <= y <= 1`` exactly (a small active-set loop: with an
        identity Hessian each active set has a closed form); then ``q += (dp/dq)^-1 (y -
        p)``. It starts from one arc split equally between the modules (which meets the
        tip exactly) and stops at a local minimiser with the tip met to ~1e-12 m.
        """
        x = _as_points(points).reshape(-1, 3)
        arm, n = self.nominal, self.nominal.n
        L0 = sum(m.length for m in self.modules)
        d = self.modules[0].chamber_radius
        q1 = arc_inverse(x, d, L0) * 0.5  # two equal halves of one arc: exact tip
        # Unreachable targets (beyond any sensible arc) start from a sane configuration.
        lim = torch.tensor([3.0 * d, 3.0 * d, 0.6 * L0 / 2], dtype=_F64)
        q1 = torch.maximum(torch.minimum(q1, lim), -lim)
        q = torch.cat([q1, q1], -1)
        p_hi = self.u_high * self.pa_per_unit
        hfd = 1e-5
        E = hfd * torch.eye(n, dtype=_F64)
        eye3, eye_n = torch.eye(3, dtype=_F64), torch.eye(n, dtype=_F64)

        def restore(q: Tensor, steps: int = 2) -> Tensor:
            # Minimum-norm Newton steps back onto tip(q) = x.
            for _ in range(steps):
                Qs = torch.cat([q.unsqueeze(1), q.unsqueeze(1) + E, q.unsqueeze(1) - E], 1)
                tips = arm.tip(Qs)
                Jx = ((tips[:, 1 : n + 1] - tips[:, n + 1 :]) / (2 * hfd)).transpose(1, 2)
                c = (tips[:, 0] - x).unsqueeze(-1)
                JJ = Jx @ Jx.transpose(1, 2) + 1e-12 * eye3
                step = -torch.matmul(Jx.transpose(1, 2), torch.linalg.solve(JJ, c)).squeeze(-1)
                q = q + step * torch.clamp(0.05 / step.abs().amax(-1, keepdim=True).clamp_min(1e-300), max=1.0)
            return q

        def merit(p: Tensor) -> Tensor:
            # The objective plus a stiff penalty on bound violations (normalised pressures).
            return (p * p).sum(-1) + 1e4 * ((-p).clamp_min(0) ** 2 + (p - 1.0).clamp_min(0) ** 2).sum(-1)

        # Several starts, batched: the bending split between the modules (equal, mostly
        # proximal, mostly distal, and two S-shapes), each pulled onto tip(q) = x. The
        # penalised problem has several basins (an S-shaped arm reaches points near the
        # axis that a C-shaped one cannot with positive pressures); the best start wins.
        splits = (0.5, 0.8, 0.2, -0.4, 1.4)
        starts = []
        for lam in splits:
            qs = torch.cat([q1 * 2.0, q1 * 2.0], -1)
            qs[:, 0:2] *= lam
            qs[:, 3:5] *= 1.0 - lam
            qs[:, 2] = q1[:, 2]
            qs[:, 5] = q1[:, 2]
            starts.append(qs)
        M0 = len(x)
        x = torch.cat([x] * len(splits))
        q = restore(torch.cat(starts), steps=6)
        trust = torch.full((len(x), 1), 0.02, dtype=_F64)
        f = merit(arm.static_pressures(q) / p_hi)
        for _ in range(iters):
            Qs = torch.cat([q.unsqueeze(1), q.unsqueeze(1) + E, q.unsqueeze(1) - E], 1)
            P = arm.static_pressures(Qs) / p_hi  # (M, 2n+1, n_ch), normalised to [0, 1]
            tips = arm.tip(Qs)
            p0 = P[:, 0]
            Jp = ((P[:, 1 : n + 1] - P[:, n + 1 :]) / (2 * hfd)).transpose(1, 2)  # (M, n_ch, n)
            Jx = ((tips[:, 1 : n + 1] - tips[:, n + 1 :]) / (2 * hfd)).transpose(1, 2)  # (M, 3, n)
            # Tip Jacobian with respect to the pressures: J = Jx (dp/dq)^-1.
            Jp = Jp + 1e-9 * eye_n  # dp/dq is regular on the arm; this only guards degenerate targets
            J = torch.linalg.solve(Jp.transpose(1, 2), Jx.transpose(1, 2)).transpose(1, 2)  # (M, 3, n_ch)
            b = torch.matmul(J, p0.unsqueeze(-1)).squeeze(-1) - (tips[:, 0] - x)  # J y = b
            y = self._box_min_norm(J, b)
            dq = torch.linalg.solve(Jp, (y - p0).unsqueeze(-1)).squeeze(-1)
            scale = torch.clamp(trust / dq.abs().amax(-1, keepdim=True).clamp_min(1e-300), max=1.0)
            q_try = restore(q + scale * dq)
            f_try = merit(arm.static_pressures(q_try) / p_hi)
            ok = (f_try <= f + 1e-12).unsqueeze(-1)
            q = torch.where(ok, q_try, q)
            f = torch.where(ok.squeeze(-1), f_try, f)
            trust = torch.where(ok, (trust * 1.5).clamp(max=0.05), trust * 0.3)
        miss = (arm.tip(q) - x).norm(dim=-1)
        f = torch.where(miss < 1e-9, f, f + 1e12)  # a start that never met the tip loses
        best = f.reshape(len(splits), M0).argmin(0)
        q = q.reshape(len(splits), M0, n)[best, torch.arange(M0)]
        if not bool(torch.isfinite(q).all()):
            raise FloatingPointError("am-i-support static inverse diverged")
        return self._pressures_to_units(arm.static_pressures(q))

    @staticmethod
    def _box_min_norm(J: Tensor, b: Tensor, rounds: int = 8) -> Tensor:
        """``argmin |y|^2`` s.t. ``J y = b``, ``0 <= y <= 1``, batched (primal active set)."""
        M, _, k = J.shape
        lo = torch.zeros(M, k, dtype=torch.bool)
        hi = torch.zeros(M, k, dtype=torch.bool)
        reg = 1e-10 * torch.eye(J.shape[1], dtype=J.dtype)
        y = torch.zeros(M, k, dtype=J.dtype)
        for _ in range(rounds):
            free = ~(lo | hi)
            ya = hi.to(J.dtype)  # active variables sit on their bound (0 or 1)
            Jf = J * free.unsqueeze(1).to(J.dtype)
            rhs = b - torch.matmul(J, ya.unsqueeze(-1)).squeeze(-1)
            nu = torch.linalg.solve(torch.matmul(Jf, Jf.transpose(1, 2)) + reg, rhs.unsqueeze(-1))
            want = torch.matmul(J.transpose(1, 2), nu).squeeze(-1)  # unconstrained optimum per variable
            y = torch.where(free, want, ya)
            # Release bounds the multipliers no longer hold; fix violated free variables.
            new_lo = (lo & (want <= 0)) | (free & (want < 0))
            new_hi = (hi & (want >= 1)) | (free & (want > 1))
            if bool((new_lo == lo).all()) and bool((new_hi == hi).all()):
                break
            lo, hi = new_lo, new_hi
        return y.clamp(0.0, 1.0)
