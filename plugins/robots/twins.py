r"""Physical twins of the I-Support (thesis §2.1) and the AM-I-Support (thesis §2.2).

Both are chains of piecewise-constant-curvature modules in the singularity-free
parametrisation of Della Santina et al. (2020), hanging under gravity, with Lagrangian
dynamics from lumped masses (equations in :mod:`harness_plugins.robots.pcc` and in
``docs/robots.md``). This module adds what makes them *robots*: device units, pneumatics
(delay, first-order lag, saturation), scenarios, a motion-capture read-out and the
static inverse. The AM-I-Support's inverse solver lives in
:mod:`harness_plugins.robots.am_inverse`, the calibration measurements of ``describe()``
in :mod:`harness_plugins.robots.measurements`, the realistic ``-r1`` variants in
:mod:`harness_plugins.robots.realistic`.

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

Scenarios (``reset(seed, scenario)``, table in docs/robots.md): ``nominal``;
``payload-<g>g``; ``payload-<g>g-at-<s>s`` (attached ``s`` seconds after reset);
``chamber-loss-<i>-<pct>``; ``chamber-leak-<i>-<pct>`` (the loss ramps from 0 to pct over
``leak_ramp_s``); ``stiffness-<pct>``; ``sensor-noise-<mm>``; ``frame-shift-<mm>``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch

import harness
from harness_plugins.robots import measurements
from harness_plugins.robots.am_inverse import smallest_pressures
from harness_plugins.robots.pcc import Module, PCCArm, arc_inverse
from harness_plugins.robots.settings import AMISupportSettings, ISupportSettings, TwinSettings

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

# The scenario families every twin plays (docs/robots.md has the table).
TWIN_SCENARIOS = (
    "nominal",
    "payload",
    "payload-at",
    "chamber-loss",
    "chamber-leak",
    "stiffness",
    "sensor-noise",
    "frame-shift",
)

# Defaults a controller should use on each arm (thesis §6.5.2: 750 000 steps on the
# I-Support, 3 000 000 on the AM-I-Support, which reaches its precision in 1 000 000 with
# the discount and preview of docs/learning.md; Table 6.4: Model 3 / Model 4).
# On the AM-I-Support trpo's training episodes also shift the observed arm by up to 1 cm
# per axis (``offset_jitter``: a sag or a weight moves it; docs/learning.md); measured on
# the I-Support it cost precision at nominal. trpo-robust does not inherit it (its own
# defaults below may set a smaller one).
I_SUPPORT_TRAINING = {"observation": "model3", "steps": 750_000}
AM_TRAINING = {"observation": "model4", "steps": 1_000_000, "offset_jitter": 0.01}
# trpo-robust learns a harder task (an arm that changes from episode to episode): about
# 1.47 times trpo's steps, measured on the I-Support. On the I-Support its policy also sees
# the arm divided by the measured delta_m (``rescale``, which measured worse on the
# AM-I-Support), that ratio filtered over 20 steps, and episodes shifted by up to 2 mm
# (docs/learning.md).
ROBUST_TRAINING = {
    "i-support": {"steps": 1_100_000, "rescale": True, "filter_steps": 20, "offset_jitter": 0.002},
    "am-i-support": {"steps": 1_470_000},
}


# How each arm's commands map to pressure (the box's units): §2.1, digits 0-255 -> 0-1.5
# bar; §2.2, 0-4 bar as 0-100 %.
I_SUPPORT_PA_PER_UNIT, I_SUPPORT_SUPPLY_PA = 1.5 * BAR / 255.0, 1.5 * BAR
AM_PA_PER_UNIT, AM_SUPPLY_PA = 4.0 * BAR / 100.0, 4.0 * BAR


def am_module(area: float, gain: float, c_bend: float, c_axial: float, base: Module = AM_MODULE) -> Module:
    """An AM module whose stiffness reproduces Fig. 2.4 for force scale ``area * 4 bar``."""
    F = area * 4.0 * BAR
    L0, d = base.length, base.chamber_radius
    # All three chambers at 4 bar, gravity off: k_a dL = 3 F, dL = 0.47 L0 (§2.2).
    k_axial = 3.0 * F / (0.47 * L0)
    # One chamber at 4 bar: k_b Delta = F with Delta = theta d, theta = 137 deg (§2.2).
    k_bend = F / (math.radians(137.0) * d)
    return replace(base, area=area, k_axial=k_axial, k_bend=k_bend, gain=gain, c_bend=c_bend, c_axial=c_axial)


def as_points(points: Any) -> Tensor:
    """Any ``(M, 3)`` array-like as a float64 tensor."""
    return torch.as_tensor(np.asarray(points, dtype=np.float64) if not isinstance(points, Tensor) else points).to(_F64)


def box_around(tips: Tensor) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The spec's workspace box around static tips ``(M, 3)``: dynamic overshoot, payloads and
    frame shifts go beyond the static set, so 30 % of its largest extent on every side, and
    at most 5 cm above the base."""
    lo, hi = tips.min(0).values, tips.max(0).values
    margin = 0.3 * (hi - lo).max()
    lo, hi = lo - margin, hi + margin
    hi[2] = min(float(hi[2]), 0.05)
    return tuple(float(x) for x in lo), tuple(float(x) for x in hi)  # type: ignore[return-value]


def chamber_of(scenario: harness.Scenario, k: int) -> int:
    """The 0-based chamber a chamber-loss/leak scenario names, checked with its percent."""
    i, pct = int(scenario.get("chamber")), scenario.get("percent")
    if not 1 <= i <= k or pct > 100:
        raise harness.UserError(f"{scenario.name}: chamber must be 1..{k} and percent at most 100")
    return i - 1


def stiffness_of(scenario: harness.Scenario) -> float:
    """The stiffness factor of a stiffness-<pct> scenario, checked: pct in 10..1000."""
    pct = scenario.get("percent")
    if not 10 <= pct <= 1000:
        raise harness.UserError(f"{scenario.name}: the stiffness percent must be in 10..1000")
    return pct / 100.0


def attach_step(scenario: harness.Scenario, rate_hz: float) -> int:
    """The control step at which a payload-<g>g-at-<s>s weight is attached: the start of the
    first control period that begins at or after ``s`` seconds."""
    return math.ceil(scenario.get("seconds") * rate_hz - 1e-9)


def check_payload(scenario: harness.Scenario, robot: str, max_g: float, own_g: float) -> None:
    """Refuse a payload scenario heavier than ``max_g``, in one line."""
    if scenario.family in ("payload", "payload-at") and scenario.get("grams") > max_g:
        raise harness.UserError(f"{scenario.name}: {robot} carries at most {max_g:g} g (its own mass is {own_g:g} g)")


def training_defaults(settings: dict[str, Any], robust: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The spec's ``training_defaults``: ``trpo``'s, and ``trpo-robust``'s with its own on top
    of trpo's, less trpo's shifted episodes (``robust`` sets its own)."""
    shared = {k: v for k, v in settings.items() if k != "offset_jitter"}
    return {"trpo": dict(settings), "trpo-robust": {**shared, **robust}}


class PCCTwin(harness.Robot):
    """A simulated pneumatic PCC arm (see the module docstring); subclasses fix the robot.

    Args:
        modules: the PCC modules, base to tip.
        name: robot id.
        units: what the device units are (written into ``spec.extra``).
        pa_per_unit: chamber pressure (Pa) per device unit.
        supply_pa: the highest pressure the regulators deliver (saturation).
        tracked: names of the tracked points, tip first; "mid" is the end of module 1.
        trajectory_size, trajectory_depth: the benchmark shapes' size and depth (m).
        settings: the validated robot settings (noise, substeps, pneumatics, bounds...).
        training_defaults: the spec's defaults for controllers, by controller name.
    """

    control_rate_hz = 10.0  # Alg. 2: the thesis's arms are driven at 10 Hz
    task_space_samples = 2000  # random actuations in the task-space sweep of describe()

    def __init__(
        self,
        modules: Sequence[Module],
        *,
        name: str,
        units: str,
        pa_per_unit: float,
        supply_pa: float,
        tracked: tuple[str, ...],
        trajectory_size: float,
        trajectory_depth: float,
        settings: TwinSettings,
        training_defaults: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        self.settings = settings
        self.modules = tuple(modules)
        self.pa_per_unit = float(pa_per_unit)
        self.supply_pa = float(supply_pa)
        self.noise_mm = settings.noise_mm
        self.substeps = settings.substeps
        self.pressure_tau = settings.pressure_tau
        self.gravity = settings.gravity
        self.delay_s = settings.delay_s
        self.nominal = PCCArm(self.modules, gravity=self.gravity)
        k = self.nominal.n_chambers
        if self.nominal.n_chambers != self.nominal.n:
            raise ValueError("the twins need three chambers per module")
        self.tracked = tracked
        self._track_idx = [self.nominal.module_ends[-1] if t == "tip" else self.nominal.module_ends[0] for t in tracked]
        u_high = settings.actuation_high
        if not u_high * self.pa_per_unit <= self.supply_pa + 1e-9:
            raise harness.UserError(
                f"robot {name}: setting actuation_high must be at most {self.supply_pa / self.pa_per_unit:g}"
                f" (the {self.supply_pa / BAR:g} bar supply), got {u_high:g}"
            )
        self.u_high = u_high
        rest = self.nominal.tip(self.nominal.equilibrium(torch.zeros(1, k, dtype=_F64)))[0]
        lo, hi = self._workspace_box()
        self.spec = harness.RobotSpec(
            name=name,
            n_actuators=k,
            actuation_low=(0.0,) * k,
            actuation_high=(u_high,) * k,
            tracked_points=tracked,
            control_rate_hz=self.control_rate_hz,
            workspace_low=lo,
            workspace_high=hi,
            rest_position=tuple(float(x) for x in rest),
            trajectory_size=trajectory_size,
            trajectory_depth=trajectory_depth,
            scenarios=TWIN_SCENARIOS,
            training_defaults=training_defaults or {},
            extra=self._spec_extra(units),
        )
        # The integrator's step, from the spec's control period.
        self.h = self.spec.dt / self.substeps
        self._rest_cache: dict[str, Tensor] = {}
        self.arm = self.nominal
        self.batch_size = 1
        self._gen = torch.Generator().manual_seed(0)
        self._noise = self.noise_mm / 1000.0
        self._offset = torch.zeros(3, dtype=_F64)
        self._lag = self._lag_coefficients()
        self._scenario = harness.NOMINAL
        self._leak: Tensor | None = None  # per-chamber final loss fraction of a chamber-leak
        self._attach: tuple[int, PCCArm] | None = None  # (step, loaded arm) of a payload-at
        self._zero_state(1)

    # Settings that do not change the arm's dynamics (the stress test ignores them).
    _READ_OUT_SETTINGS = frozenset({"noise_mm", "leak_ramp_s", "tracker_noise_mm_per_m_s", "sampling_jitter_s"})
    _STRESS_STEPS = 100  # 10 s of the stress test
    _stable_checked: dict[tuple[Any, ...], float | None] = {}

    def check_stable(self) -> None:
        """Refuse settings under which the integrator diverges, with one line.

        The integrator treats stiffness and damping implicitly but the velocity-dependent
        (Coriolis) and gravity terms explicitly, so too little damping for the substep
        lets it diverge (docs/robots.md, "Integrator"). The defaults are checked by the
        tests (so are finer steps of the defaults); any other combination of the settings
        that shape the dynamics is stress-tested here once per process: 10 s of inputs switching between the bounds
        (bang-bang) and uniform random inputs, 16 copies, must stay finite and bounded.
        """
        dynamic = {k: v for k, v in self.settings.to_dict().items() if k not in self._READ_OUT_SETTINGS}
        defaults = {k: v for k, v in type(self.settings)().to_dict().items() if k not in self._READ_OUT_SETTINGS}
        # The defaults, and the defaults on a finer step (the scheme converges as h -> 0),
        # are what the tests check: no stress test for them.
        if {**dynamic, "substeps": defaults["substeps"]} == defaults and dynamic["substeps"] >= defaults["substeps"]:
            return
        key = (type(self), tuple(sorted(dynamic.items())))
        if key not in PCCTwin._stable_checked:
            PCCTwin._stable_checked[key] = self._stress_test()
        failed_at = PCCTwin._stable_checked[key]
        if failed_at is not None:
            changed = ", ".join(f"{k}={v:g}" for k, v in dynamic.items() if defaults.get(k) != v)
            raise harness.UserError(
                f"robot {self.spec.name}: with {changed} the integrator diverges ({failed_at:.1f} s into a stress "
                f"test of bang-bang inputs); raise substeps (now {self.substeps}) or the damping, or go back "
                "towards the defaults"
            )

    def _stress_test(self) -> float | None:
        """Seconds until the arm diverged under the stress inputs, or None if it never did."""
        g = torch.Generator().manual_seed(2024)
        k = self.spec.n_actuators
        steps = 0
        try:
            self.reset(0, harness.NOMINAL, 16)
            while steps < self._STRESS_STEPS:
                u = torch.rand(16, k, generator=g, dtype=_F64)
                u[:8] = (u[:8] > 0.5).to(_F64)
                steps += 1
                self.step(u * self.u_high)
        except FloatingPointError:
            return steps * self.spec.dt
        finally:
            self._zero_state(1)
        return None

    def _spec_extra(self, units: str) -> dict[str, Any]:
        """``spec.extra``: the units, and every setting that differs from the robot's
        defaults. The spec keys the artifact cache, so a controller trained on an arm with
        other physics (or another tracker) is never reused on this one; an arm at its
        defaults keeps the spec it always had."""
        extra: dict[str, Any] = {"units": units, "pa_per_unit": self.pa_per_unit}
        defaults = type(self.settings)().to_dict()
        changed = {k: v for k, v in self.settings.to_dict().items() if defaults[k] != v and k != "actuation_high"}
        if changed:
            extra["settings"] = changed
        return extra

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
        return box_around(self.nominal.tip(self.nominal.equilibrium(u * self.pa_per_unit)))

    # ------------------------------------------------------------------ scenarios
    def _chamber(self, scenario: harness.Scenario) -> int:
        return chamber_of(scenario, self.nominal.n_chambers)

    def _arm_for(self, scenario: harness.Scenario) -> PCCArm:
        fam = scenario.family
        k = self.nominal.n_chambers
        if fam == "payload":
            return PCCArm(self.modules, gravity=self.gravity, tip_mass=scenario.get("grams") / 1000.0)
        if fam == "chamber-loss":
            gain = [1.0] * k
            gain[self._chamber(scenario)] = 1.0 - scenario.get("percent") / 100.0
            return PCCArm(self.modules, gravity=self.gravity, chamber_gain=gain)
        if fam == "stiffness":
            return PCCArm(self.modules, gravity=self.gravity, stiffness_scale=stiffness_of(scenario))
        return self.nominal

    def _events_for(self, scenario: harness.Scenario) -> None:
        """Disturbances that arrive during a case: a growing leak, a weight attached later."""
        self._leak, self._attach = None, None
        if scenario.family == "chamber-leak":
            leak = torch.zeros(self.nominal.n_chambers, dtype=_F64)
            leak[self._chamber(scenario)] = scenario.get("percent") / 100.0
            self._leak = leak
        elif scenario.family == "payload-at":
            loaded = PCCArm(self.modules, gravity=self.gravity, tip_mass=scenario.get("grams") / 1000.0)
            self._attach = (attach_step(scenario, self.spec.control_rate_hz), loaded)

    def _check_payload(self, scenario: harness.Scenario) -> None:
        check_payload(scenario, self.spec.name, self.max_payload_g, 1000 * sum(m.mass for m in self.modules))

    max_payload_g = 200.0
    """The heaviest payload a scenario may hang (beyond it the PCC model is not an arm)."""

    def _zero_state(self, b: int, q0: Tensor | None = None) -> None:
        n = self.arm.n
        self._q = torch.zeros(b, n, dtype=_F64) if q0 is None else q0.expand(b, n).clone()
        self._v = torch.zeros(b, n, dtype=_F64)
        self._dv = torch.zeros(b, n, dtype=_F64)
        self._p = torch.zeros(b, self.arm.n_chambers, dtype=_F64)
        self._prev = torch.zeros(b, self.arm.n_chambers, dtype=_F64)
        self._t = 0  # control steps since reset

    def _reset(self, seed: int, scenario: harness.Scenario, batch_size: int) -> Tensor:
        self._check_payload(scenario)
        self.arm = self._arm_for(scenario)
        self._events_for(scenario)
        self._scenario = scenario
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

    def _apply_events(self) -> Tensor | None:
        """Advance the time-varying scenario by one control period; the pressure factor of a leak."""
        if self._attach is not None and self._t >= self._attach[0]:
            loaded = self._attach[1]
            # The weight hangs still until it is attached: an inelastic catch that keeps the
            # generalised momentum, M_new v_new = M_old v_old.
            M_old, _, _ = self.arm.dynamics(self._q, torch.zeros_like(self._v))
            M_new, _, _ = loaded.dynamics(self._q, torch.zeros_like(self._v))
            mom = torch.matmul(M_old, self._v.unsqueeze(-1))
            self._v = torch.linalg.solve(M_new, mom).squeeze(-1)
            self._dv = torch.zeros_like(self._v)
            self.arm, self._attach = loaded, None
        if self._leak is None:
            return None
        # Linear in time over leak_ramp_s, evaluated at the middle of this period.
        ramp = min((self._t + 0.5) * self.spec.dt / self.settings.leak_ramp_s, 1.0)
        return 1.0 - self._leak * ramp

    # ------------------------------------------------------------------ dynamics
    def _step(self, actuation: Tensor) -> Tensor:
        leak = self._apply_events()
        # Saturation at the regulators' supply; the harness already clips to the spec.
        target = (actuation.to(_F64) * self.pa_per_unit).clamp(0.0, self.supply_pa)
        q, v, p, prev, dv = self._q, self._v, self._p, self._prev, self._dv
        arm, h = self.arm, self.h
        for c1, c2, c3, d1, d2, d3 in self._lag:
            # Delay + exact first-order lag; the force uses the substep's mean pressure.
            mean = d1 * p + d2 * prev + d3 * target
            q, v, dv = arm.substep(q, v, mean if leak is None else mean * leak, h, dv)
            p = c1 * p + c2 * prev + c3 * target
        self._check_finite(q)
        self._q, self._v, self._p, self._prev, self._dv = q, v, p, target, dv
        self._t += 1
        return self._observe(arm.points(q))

    # ------------------------------------------------------------------ rollout
    _deterministic = False  # inside ``rollout``: no measurement or process noise
    _BATCHED = ("_q", "_v", "_dv", "_p", "_prev")  # the state, batch first

    def _batched_state(self) -> dict[str, int]:
        """The state tensors, by attribute, with the index of their batch dimension."""
        return {name: 0 for name in self._BATCHED}

    def rollout(self, actuation: Any) -> Tensor:
        """Capability ``rollout`` (``harness.Rollout``): the points ``(B, H, n_points, 3)``
        the robot would read after each of ``H`` periods of each candidate ``(B, H, k)``,
        from its current state (batch 1), without noise; the robot is left as it was.

        The copy steps the same equations as ``step`` (scenario events included), with the
        read-out's noise left out and, on the realistic twins, the process noise at its
        mean (docs/robots.md, "Rollout")."""
        u = torch.as_tensor(actuation).to(_F64)
        k = self.spec.n_actuators
        if u.dim() != 3 or u.shape[2] != k or u.shape[0] < 1 or u.shape[1] < 1:
            raise ValueError(f"rollout takes actuation sequences of shape (B, H, {k}), got {tuple(u.shape)}")
        if self.batch_size != 1:
            raise ValueError(f"rollout starts from one state; the robot holds a batch of {self.batch_size}")
        if not bool(torch.isfinite(u).all()):
            raise ValueError("rollout: the actuation holds NaN or inf")
        b, horizon = u.shape[0], u.shape[1]
        saved = dict(self.__dict__)
        try:
            for name, dim in self._batched_state().items():
                x = getattr(self, name)
                shape = list(x.shape)
                shape[dim] = b
                setattr(self, name, x.expand(*shape).clone())
            self._deterministic, self._noise = True, 0.0
            out = torch.empty(b, horizon, self.spec.n_points, 3, dtype=_F64)
            for h in range(horizon):
                out[:, h] = self._step(u[:, h])
            return out
        finally:
            self.__dict__.clear()
            self.__dict__.update(saved)

    def _check_finite(self, q: Tensor) -> None:
        if not bool(torch.isfinite(q).all()) or float(q.abs().max()) > 10.0:
            raise FloatingPointError(f"{self.spec.name}: the integrator diverged; lower dt (raise substeps)")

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

    def pressures_to_units(self, p: Tensor) -> Tensor:
        """Chamber pressures (Pa) as actuations in device units, inside the bounds."""
        return (p / self.pa_per_unit).clamp(0.0, self.u_high)

    # ------------------------------------------------------------------ calibration
    def describe(self) -> dict[str, float | str]:
        """Measure the calibration numbers through the robot's own API (see ``measurements``)."""
        return measurements.describe_twin(self)


class ISupport(PCCTwin):
    """The I-Support (thesis §2.1): one PCC module, 3 chambers, actuation in box digits.

    Settings: :class:`~harness_plugins.robots.settings.ISupportSettings` (``--robot-set``).
    """

    def __init__(self, settings: ISupportSettings | None = None, **overrides: Any) -> None:
        self._init_isupport(ISupportSettings.build(settings, overrides), [I_SUPPORT_MODULE], "i-support")
        self.check_stable()

    def _init_isupport(self, settings: ISupportSettings, modules: list[Module], name: str) -> None:
        super().__init__(
            modules,
            name=name,
            units="digits",
            pa_per_unit=I_SUPPORT_PA_PER_UNIT,
            supply_pa=I_SUPPORT_SUPPLY_PA,
            tracked=("tip",),
            # A 4 cm circle 4 cm below rest: inside the reachable set with margin (at that
            # depth, radii up to ~6 cm are held with 0-100 digits; nearer rest, bending
            # alone lifts the tip above the plane and the plane is smaller).
            trajectory_size=0.04,
            trajectory_depth=0.04,
            settings=settings,
            training_defaults=training_defaults(I_SUPPORT_TRAINING, ROBUST_TRAINING["i-support"]),
        )

    def static_inverse(self, points: Any) -> Tensor:
        """Exact: the PCC arc through each tip point, then ``p = B(q)^-1 (K q + dV_g/dq)``."""
        x = as_points(points).reshape(-1, 3)
        mod = self.modules[0]
        q = arc_inverse(x, mod.chamber_radius, mod.length)
        return self.pressures_to_units(self.nominal.static_pressures(q))


class AMISupport(PCCTwin):
    """The AM-I-Support (thesis §2.2): two PCC modules, 6 chambers, actuation in % of 4 bar.

    Settings: :class:`~harness_plugins.robots.settings.AMISupportSettings` (``--robot-set``).
    """

    max_payload_g = 400.0

    def __init__(self, settings: AMISupportSettings | None = None, **overrides: Any) -> None:
        s = AMISupportSettings.build(settings, overrides)
        self._init_am(
            s, [am_module(s.area, 1.0, s.c_bend, s.c_axial), am_module(s.area, s.distal_gain, s.c_bend, s.c_axial)]
        )
        self.check_stable()

    def _init_am(self, settings: AMISupportSettings, modules: list[Module], name: str = "am-i-support") -> None:
        self.area = settings.area
        super().__init__(
            modules,
            name=name,
            units="percent of 4 bar",
            pa_per_unit=AM_PA_PER_UNIT,
            supply_pa=AM_SUPPLY_PA,
            tracked=("tip", "mid"),
            trajectory_size=0.15,
            trajectory_depth=0.03,
            settings=settings,
            training_defaults=training_defaults(AM_TRAINING, ROBUST_TRAINING["am-i-support"]),
        )

    def single_module(self, index: int = 0, gravity: float = 0.0, delay_s: float | None = None) -> PCCTwin:
        """One module alone on the bench (Fig. 2.4 is measured with gravity off), tip tracked;
        ``delay_s`` defaults to this arm's."""
        return PCCTwin(
            [self.modules[index]],
            name="am-i-support-module",
            units="percent of 4 bar",
            pa_per_unit=self.pa_per_unit,
            supply_pa=self.supply_pa,
            tracked=("tip",),
            trajectory_size=0.05,
            trajectory_depth=0.02,
            settings=TwinSettings(
                noise_mm=0.0,
                substeps=self.substeps,
                pressure_tau=self.pressure_tau,
                delay_s=self.delay_s if delay_s is None else delay_s,
                actuation_high=self.u_high,
                gravity=gravity,
            ),
        )

    def describe(self) -> dict[str, float | str]:
        """The common numbers (mid-section extents included) plus Fig. 2.4 per module."""
        return measurements.describe_am(self)

    def static_inverse(self, points: Any, iters: int = 12) -> Tensor:
        """Smallest pressures holding each tip point still (see :mod:`~harness_plugins.robots.am_inverse`)."""
        x = as_points(points).reshape(-1, 3)
        p = smallest_pressures(self.nominal, x, self.u_high * self.pa_per_unit, iters=iters)
        return self.pressures_to_units(p)
