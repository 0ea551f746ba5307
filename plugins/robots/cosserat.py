r"""``i-support-cr``: the I-Support (thesis §2.1) as a Cosserat rod on PyElastica, a second
physics beside the PCC twins (docs/robots.md, "The Cosserat I-Support").

The module is one rod of the arm's geometry and mass (PyElastica, Gazzola et al. 2018:
Cosserat rod, symplectic position Verlet), clamped at the base, hanging along -z under
gravity, with analytical linear damping (every node's velocity and every element's spin
decay as ``exp(-c t)``). The chambers are internal actuation: chamber ``j`` at
``c_j = d (cos psi_j, sin psi_j)`` pushes along the backbone with ``F_j = A_eff p_j``, an
axial force ``N_a = sum F_j`` and a couple ``M_a = sum c_j x F_j d3``. The backbone's laws
are those of chambers acting as axial springs held at the radius ``d`` by the rings
(:mod:`~harness_plugins.robots.cosserat_statics` has them, with the static solver the
capabilities use): ``n3 = EA (e - 1) - N_a`` and ``m = B kappa / e - M_a``. PyElastica's
own law is that of an incompressible rod (``n3 = EA (e - 1 - sigma0) / e``, couple ``B
(kappa - kappa0) / e^3``). Before every integrator step the robot sets its stiffness to
``EA e`` and ``B e^2`` and its rest strains to ``sigma0 = N_a / EA``, ``kappa0 = e B^-1
M_a`` at the current stretch, which is the law above.

The rod's section: radius ``sqrt(2) d``, so that ``EI / EA = d^2 / 2`` (three equal axial
springs at the radius ``d``) and its mass moment of inertia is that of the chambers' mass
at ``d``; ``EA`` and ``A_eff`` are the clean I-Support's (its axial stiffness and chamber
area, fitted to the task space of Fig. 6.10), the bending stiffness follows from them,
not from a fit. Shear stiffness ``G = shear_ratio E`` (the rings keep the chambers
parallel); torsion ``GJ = 2 EI / 3``.

Pneumatics, per chamber: the command becomes the target ``p_cmd = clip(u pa_per_unit, 0,
supply)`` after the transport delay ``delay_s``; the pressure follows it with the time
constant ``pressure_tau`` when filling and ``exhaust_tau`` when exhausting, and changes
by at most ``flow_limit_bar_s`` per second (the valve's flow limit; 0: none), updated every
millisecond.

Read-out: the tip ``+ offset + N(0, sigma^2)``, as on the PCC twins. Scenarios: the PCC
twins' (payload as a point mass on the tip node, chamber loss and leak, stiffness, sensor
noise, frame shift). The capabilities ``static_inverse`` and ``sample_reachable`` come
from the static solver; there is no ``rollout`` (the oracle needs the PCC twins).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import torch

import harness
from harness_plugins.robots import measurements
from harness_plugins.robots.cosserat_statics import RodModel, RodStatics
from harness_plugins.robots.settings import CosseratISupportSettings
from harness_plugins.robots.twins import (
    BAR,
    I_SUPPORT_MODULE,
    I_SUPPORT_TRAINING,
    ROBUST_TRAINING,
    TWIN_SCENARIOS,
    ISupport,
    as_points,
    attach_step,
    box_around,
    chamber_of,
    check_payload,
    stiffness_of,
    training_defaults,
)

Tensor = torch.Tensor
_F64 = torch.float64
HINT = "pip install -c constraints.txt -e '.[cosserat]' in the harness checkout, or pip install pyelastica"


def isupport_rod() -> RodModel:
    """The I-Support as a rod: the clean twin's geometry, mass, EA and A_eff; EI = EA d^2 / 2."""
    mod = I_SUPPORT_MODULE
    ea = mod.k_axial * mod.length  # k_axial dL = F with dL = L0 e: EA = k_axial L0
    ei = ea * mod.chamber_radius**2 / 2.0
    return RodModel(
        length=mod.length,
        mass=mod.mass,
        chamber_radius=mod.chamber_radius,
        area=mod.area,
        axial_stiffness=ea,
        bending_stiffness=ei,
        torsion_stiffness=2.0 * ei / 3.0,
        chamber_angles_deg=mod.chamber_angles_deg,
    )


def _elastica() -> Any:
    try:
        import elastica
    except ImportError:
        raise harness.UserError(f"robot i-support-cr needs PyElastica, an optional extra: {HINT}") from None
    return elastica


def _offsets(view: np.ndarray, block: np.ndarray) -> int:
    """The column at which a rod's ``(3, n)`` view starts in the block's ``(3, N)`` array."""
    if not np.shares_memory(view, block):
        raise RuntimeError("PyElastica did not put the rods in one memory block")
    return (view.__array_interface__["data"][0] - block.__array_interface__["data"][0]) // block.itemsize


@functools.cache
def _block_operators(ea: Any) -> tuple[Any, Any, Any]:
    """The clamp at the base, gravity and damping of a :class:`RodBatch`, as PyElastica
    operators that act on the batch's whole memory block (registered on its first rod)."""

    class Clamp(ea.ConstraintBase):  # type: ignore[misc]
        """Every rod's base node fixed at the origin and its first element's directors at rest."""

        def __init__(self, *args: Any, batch: RodBatch, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.batch = batch

        def constrain_values(self, system: Any, time: Any) -> None:
            bt = self.batch
            if not hasattr(bt, "base_directors"):  # finalize() constrains once, before the maps exist
                return
            bt.block.position_collection[:, bt.base_nodes] = 0.0
            bt.block.director_collection[:, :, bt.base_elems] = bt.base_directors[:, :, None]

        def constrain_rates(self, system: Any, time: Any) -> None:
            bt = self.batch
            if not hasattr(bt, "base_directors"):
                return
            bt.block.velocity_collection[:, bt.base_nodes] = 0.0
            bt.block.omega_collection[:, bt.base_elems] = 0.0

    class Gravity(ea.NoForces):  # type: ignore[misc]
        """``m g`` along -z on every node of every rod (a payload's mass included)."""

        def __init__(self, batch: RodBatch, gravity: float) -> None:
            super().__init__()
            self.batch, self.gravity = batch, gravity

        def apply_forces(self, system: Any, time: Any = 0.0) -> None:
            bt = self.batch
            bt.block.external_forces[2, bt.node_idx] -= self.gravity * bt.block.mass[bt.node_idx]

    class Damper(ea.DamperBase):  # type: ignore[misc]
        """Every velocity and spin times ``exp(-c dt)`` per step (PyElastica's uniform analytical damper)."""

        def __init__(self, *args: Any, batch: RodBatch, decay: float, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.batch, self.decay = batch, decay

        def dampen_rates(self, system: Any, time: Any) -> None:
            if not hasattr(self.batch, "base_directors"):
                return
            self.batch.block.velocity_collection *= self.decay
            self.batch.block.omega_collection *= self.decay

    return Clamp, Gravity, Damper


class RodBatch:
    """``b`` rods of one arm in one PyElastica collection, stepped together.

    The rods' arrays are views into one memory block; the updates write the block's
    arrays through index maps, so a step costs the same Python calls for any ``b``.
    """

    def __init__(
        self, rod: RodModel, *, elements: int, b: int, dt: float, damping: float, gravity: float, shear_ratio: float
    ) -> None:
        ea = _elastica()

        class _Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):  # type: ignore[misc]
            pass

        self.rod, self.n, self.dt = rod, elements, dt
        radius = rod.chamber_radius * math.sqrt(2.0)
        area = math.pi * radius**2
        young = rod.axial_stiffness / area
        sim = _Sim()
        self.rods = []
        for _ in range(b):
            r = ea.CosseratRod.straight_rod(
                elements,
                np.zeros(3),
                np.array([0.0, 0.0, -1.0]),
                np.array([1.0, 0.0, 0.0]),
                rod.length,
                radius,
                rod.mass / (area * rod.length),
                youngs_modulus=young,
                shear_modulus=shear_ratio * young,
            )
            sim.append(r)
            self.rods.append(r)
        # The clamp, gravity and damping act on the whole block in one call each, registered
        # on the first rod (PyElastica's own would be one call per rod and step).
        clamp, weight, damper = _block_operators(ea)
        first = self.rods[0]
        sim.constrain(first).using(clamp, batch=self)
        sim.add_forcing_to(first).using(weight, batch=self, gravity=gravity)
        sim.dampen(first).using(damper, batch=self, decay=math.exp(-damping * dt))
        sim.finalize()
        self.sim = sim
        self.stepper = ea.PositionVerlet()
        self.time = 0.0
        blocks = list(sim.final_systems())
        if len(blocks) != 1:
            raise RuntimeError("PyElastica did not put the rods in one memory block")
        blk = self.block = blocks[0]
        # Index maps: each rod's elements, Voronoi points (interior nodes) and tip node in the block.
        e0 = [_offsets(r.rest_sigma, blk.rest_sigma) for r in self.rods]
        v0 = [_offsets(r.rest_kappa, blk.rest_kappa) for r in self.rods]
        n0 = [_offsets(r.position_collection, blk.position_collection) for r in self.rods]
        self.elem_idx = np.concatenate([np.arange(o, o + elements) for o in e0])
        self.vor_idx = np.concatenate([np.arange(o, o + elements - 1) for o in v0])
        self.tip_idx = np.array([o + elements for o in n0])
        self.node_idx = np.concatenate([np.arange(o, o + elements + 1) for o in n0])
        self.base_nodes = np.array(n0)
        self.base_elems = np.array(e0)
        self.base_directors = first.director_collection[:, :, 0].copy()
        self.base_mass = first.mass.copy()
        # The laws of the module docstring, as whole-block arrays (ghost columns stay 0):
        # per step the stiffness follows the stretch, per actuation the rest strains.
        k = blk.shear_matrix
        self._shear_diag = np.array([k[i, i, self.elem_idx[0]] for i in range(3)])
        self._b_diag = rod.section_stiffness().numpy()
        self._couples = rod.chamber_couples().numpy()  # (k, 3)
        self._stiffness = 1.0
        self._kappa0 = np.zeros_like(blk.rest_kappa)
        self._elem_mask = np.zeros(blk.dilatation.shape[0], dtype=bool)
        self._elem_mask[self.elem_idx] = True
        self._vor_mask = np.zeros(blk.voronoi_dilatation.shape[0], dtype=bool)
        self._vor_mask[self.vor_idx] = True

    def set_tip_mass(self, kg: float) -> None:
        """A point mass on every rod's tip node (a payload), in place of any before."""
        for r in self.rods:
            r.mass[:] = self.base_mass
            r.mass[-1] += kg

    def catch_tip_mass(self, kg: float) -> None:
        """Hang ``kg`` more on the moving tips: an inelastic catch that keeps their momentum."""
        for r in self.rods:
            m_old = r.mass[-1]
            r.mass[-1] += kg
            r.velocity_collection[:, -1] *= m_old / (m_old + kg)

    def actuate(self, force: np.ndarray, stiffness: float) -> None:
        """Chamber forces ``(b, k)`` (N) from now on: the rest strains of the laws in the
        module docstring; ``stiffness`` scales EA, EI and GJ."""
        self._stiffness = stiffness
        sigma0 = force.sum(axis=1) / (self.rod.axial_stiffness * stiffness)  # (b,)
        kappa0 = (force @ self._couples) / (self._b_diag * stiffness)  # (b, 3)
        self.block.rest_sigma[2, self.elem_idx] = np.repeat(sigma0, self.n)
        self._kappa0[:, self.vor_idx] = np.repeat(kappa0, self.n - 1, axis=0).T

    def advance(self, steps: int) -> None:
        """``steps`` integrator steps; before each, the stiffness of the current stretch."""
        blk, st = self.block, self._stiffness
        shear, bend = self._shear_diag * st, self._b_diag * st
        e_mask, v_mask = self._elem_mask, self._vor_mask
        for _ in range(steps):
            e = np.where(e_mask, blk.dilatation, 0.0)
            ev = np.where(v_mask, blk.voronoi_dilatation, 0.0)
            ev2 = ev * ev
            for i in range(3):
                blk.shear_matrix[i, i] = shear[i] * e
                blk.bend_matrix[i, i] = bend[i] * ev2
            np.multiply(self._kappa0, ev, out=blk.rest_kappa)
            self.time = float(self.stepper.step(self.sim, self.time, self.dt))

    def tips(self) -> np.ndarray:
        """``(b, 3)`` tip positions."""
        return self.block.position_collection[:, self.tip_idx].T.copy()

    def state(self) -> dict[str, np.ndarray]:
        """The first rod's state (positions, directors, rates), to start others from."""
        r = self.rods[0]
        return {k: getattr(r, k).copy() for k in _STATE}

    def load(self, state: dict[str, np.ndarray]) -> None:
        for r in self.rods:
            for k in _STATE:
                getattr(r, k)[:] = state[k]

    def check_finite(self, name: str) -> None:
        x = self.block.position_collection[:, self.node_idx]
        if not np.isfinite(x).all() or float(np.abs(x).max()) > 10.0:
            raise FloatingPointError(f"{name}: the rod integrator diverged; lower dt_ms")


# What a rod's next step depends on: positions, directors, their rates, and the stretch that
# the stiffness update reads before the step computes it anew.
_STATE = (
    "position_collection",
    "director_collection",
    "velocity_collection",
    "omega_collection",
    "dilatation",
    "voronoi_dilatation",
)


class CosseratISupport(harness.Robot):
    """The I-Support as a PyElastica Cosserat rod (``i-support-cr``); see the module docstring.

    Settings: :class:`~harness_plugins.robots.settings.CosseratISupportSettings` (``--robot-set``).
    """

    control_rate_hz = 10.0
    max_payload_g = 200.0
    _SETTLE_S = 4.0  # a reset's arm starts from rest: settled this long under its own weight

    def __init__(self, settings: CosseratISupportSettings | None = None, **overrides: Any) -> None:
        s = self.settings = CosseratISupportSettings.build(settings, overrides)
        _elastica()
        self.rod = isupport_rod()
        self.pa_per_unit = 1.5 * BAR / 255.0  # §2.1: digits 0-255 -> 0-1.5 bar
        self.supply_pa = 1.5 * BAR
        self.u_high = s.actuation_high
        self.statics = RodStatics(self.rod, gravity=s.gravity)
        self.dt = s.dt_ms / 1000.0
        period = 1.0 / self.control_rate_hz
        self.steps_per_period = max(1, int(round(period / self.dt)))
        if abs(self.steps_per_period * self.dt - period) > 1e-9:
            raise harness.UserError(f"robot i-support-cr: dt_ms must divide the 100 ms period, got {s.dt_ms:g}")
        # The pneumatics and the rod's stiffness are updated every millisecond (or every step).
        self.chunk = max(1, int(round(1e-3 / self.dt)))
        if self.steps_per_period % self.chunk:
            self.chunk = 1
        self._batches: dict[int, RodBatch] = {}
        self._rest: dict[tuple[str, float], dict[str, np.ndarray]] = {}
        self.batch_size = 1
        one = self._batch(1)
        self._straight = one.state()  # every rest is settled from the straight rod
        one.load(self._settled("nominal", 0.0, 1.0))
        rest = one.tips()[0]
        lo, hi = self._workspace_box()
        extra: dict[str, Any] = {"units": "digits", "pa_per_unit": self.pa_per_unit, "physics": "cosserat"}
        defaults = CosseratISupportSettings().to_dict()
        changed = {k: v for k, v in s.to_dict().items() if defaults[k] != v and k != "actuation_high"}
        if changed:
            extra["settings"] = changed
        self.spec = harness.RobotSpec(
            name="i-support-cr",
            n_actuators=3,
            actuation_low=(0.0,) * 3,
            actuation_high=(self.u_high,) * 3,
            tracked_points=("tip",),
            control_rate_hz=self.control_rate_hz,
            workspace_low=lo,
            workspace_high=hi,
            rest_position=tuple(float(x) for x in rest),  # type: ignore[arg-type]
            trajectory_size=0.04,  # the I-Support's benchmark shapes (as on the PCC twins)
            trajectory_depth=0.04,
            scenarios=TWIN_SCENARIOS,
            training_defaults=training_defaults(I_SUPPORT_TRAINING, ROBUST_TRAINING["i-support"]),
            extra=extra,
        )
        self._noise = s.noise_mm / 1000.0
        self._offset = np.zeros(3)
        self._gen = torch.Generator().manual_seed(0)
        self._pcc: ISupport | None = None
        self._check_stable("nominal", 1.0)
        self._begin(1, harness.NOMINAL)

    # ------------------------------------------------------------------ the rods
    def _batch(self, b: int) -> RodBatch:
        if b not in self._batches:
            s = self.settings
            self._batches[b] = RodBatch(
                self.rod,
                elements=s.elements,
                b=b,
                dt=self.dt,
                damping=s.damping,
                gravity=s.gravity,
                shear_ratio=s.shear_ratio,
            )
        return self._batches[b]

    def _settled(self, key: str, tip_kg: float, stiffness: float) -> dict[str, np.ndarray]:
        """The rod hanging still under its own weight (and a payload), from one rod settled
        once per scenario that changes the rest (``key``)."""
        if (key, tip_kg) not in self._rest:
            one = self._batch(1)
            one.load(self._straight)
            one.set_tip_mass(tip_kg)
            zero = np.zeros((1, 3))
            try:
                for i in range(int(round(self._SETTLE_S / (self.chunk * self.dt)))):
                    one.actuate(zero, stiffness)
                    one.advance(self.chunk)
                    if i % 100 == 99:
                        one.check_finite("i-support-cr")
                one.check_finite("i-support-cr")
            except FloatingPointError:
                raise self._diverges(key) from None
            self._rest[(key, tip_kg)] = one.state()
        return self._rest[(key, tip_kg)]

    def _diverges(self, scenario: str) -> harness.UserError:
        defaults = CosseratISupportSettings().to_dict()
        changed = ", ".join(f"{k}={v:g}" for k, v in self.settings.to_dict().items() if v != defaults[k])
        where = ", ".join(x for x in (f"scenario {scenario}" if scenario != "nominal" else "", changed) if x)
        return harness.UserError(
            f"robot i-support-cr: the rod's integrator diverges ({where or 'the defaults'}); lower dt_ms "
            f"(now {self.settings.dt_ms:g})"
        )

    _stable: dict[tuple[Any, ...], bool] = {}
    # The settings the stress test depends on (it applies chamber forces directly, so the
    # pneumatics and the read-out do not enter it).
    _MECHANICS = frozenset({"elements", "dt_ms", "damping", "shear_ratio", "gravity", "actuation_high"})

    def _check_stable(self, scenario: str, stiffness: float) -> None:
        """Refuse settings (or a stiffer scenario) under which the explicit integrator diverges:
        0.6 s of bang-bang and random actuations inside the bounds on 4 rods from rest must
        stay finite. The default mechanics at nominal stiffness or softer are what the tests
        check; anything else is tested once per process."""
        mech = {k: v for k, v in self.settings.to_dict().items() if k in self._MECHANICS}
        if mech == {k: v for k, v in CosseratISupportSettings().to_dict().items() if k in self._MECHANICS}:
            if stiffness <= 1.0:
                return
        key = (tuple(sorted(mech.items())), stiffness)
        if key not in CosseratISupport._stable:
            rods = self._batch(4)
            rods.load(self._settled(scenario, 0.0, stiffness))
            g = np.random.default_rng(2024)
            full = min(self.u_high * self.pa_per_unit, self.supply_pa) * self.rod.area
            ok = True
            try:
                for _ in range(6):
                    f = g.uniform(0.0, full, size=(4, 3))
                    f[:2] = full * (g.uniform(size=(2, 3)) > 0.5)
                    for _ in range(self.steps_per_period // self.chunk):
                        rods.actuate(f, stiffness)
                        rods.advance(self.chunk)
                    rods.check_finite("i-support-cr")
            except FloatingPointError:
                ok = False
            CosseratISupport._stable[key] = ok
        if not CosseratISupport._stable[key]:
            raise self._diverges(scenario)

    def _workspace_box(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """A box around the static task space (corners and random actuations), as on the PCC twins."""
        g = torch.Generator().manual_seed(12345)
        corners = torch.tensor(list(np.ndindex(2, 2, 2)), dtype=_F64)
        u = torch.cat([corners, torch.rand(56, 3, generator=g, dtype=_F64)]) * self.u_high
        return box_around(self.steady_state(u)[:, 0])

    # ------------------------------------------------------------------ scenarios
    def _begin(self, b: int, scenario: harness.Scenario) -> None:
        fam = scenario.family
        self._scenario = scenario
        self._gain = np.ones(3)
        self._leak: np.ndarray | None = None
        self._attach: tuple[int, float] | None = None
        self._stiffness = 1.0
        tip_kg = 0.0
        check_payload(scenario, "i-support-cr", self.max_payload_g, 1000 * self.rod.mass)
        if fam == "payload":
            tip_kg = scenario.get("grams") / 1000.0
        elif fam == "payload-at":
            self._attach = (attach_step(scenario, self.control_rate_hz), scenario.get("grams") / 1000.0)
        elif fam == "chamber-loss":
            self._gain[chamber_of(scenario, 3)] = 1.0 - scenario.get("percent") / 100.0
        elif fam == "chamber-leak":
            self._leak = np.zeros(3)
            self._leak[chamber_of(scenario, 3)] = scenario.get("percent") / 100.0
        elif fam == "stiffness":
            self._stiffness = stiffness_of(scenario)
        self._noise = (scenario.get("mm") if fam == "sensor-noise" else self.settings.noise_mm) / 1000.0
        self._offset = np.zeros(3)
        if fam == "frame-shift":
            self._offset[0] = scenario.get("mm") / 1000.0
        key = scenario.name if fam in ("payload", "stiffness") else "nominal"
        if fam == "stiffness":
            self._check_stable(key, self._stiffness)
        batch = self._batch(b)
        state = self._settled(key, tip_kg, self._stiffness)
        batch.load(state)
        batch.set_tip_mass(tip_kg)
        self._rods = batch
        self._p = np.zeros((b, 3))
        self._prev = np.zeros((b, 3))
        self._t = 0

    def _reset(self, seed: int, scenario: harness.Scenario, batch_size: int) -> Tensor:
        self._begin(batch_size, scenario)
        self._gen = torch.Generator().manual_seed(seed)
        return self._observe(self._rods.tips())

    def _observe(self, tips: np.ndarray) -> Tensor:
        obs = torch.as_tensor(tips + self._offset, dtype=_F64).unsqueeze(1)
        if self._noise > 0:
            obs = obs + self._noise * torch.randn(obs.shape, generator=self._gen, dtype=_F64)
        return obs

    # ------------------------------------------------------------------ dynamics
    def _step(self, actuation: Tensor) -> Tensor:
        s, rods = self.settings, self._rods
        if self._attach is not None and self._t >= self._attach[0]:
            rods.catch_tip_mass(self._attach[1])
            self._attach = None
        gain = self._gain
        if self._leak is not None:
            ramp = min((self._t + 0.5) / self.control_rate_hz / s.leak_ramp_s, 1.0)
            gain = gain * (1.0 - self._leak * ramp)
        target = np.clip(actuation.to(_F64).numpy() * self.pa_per_unit, 0.0, self.supply_pa)
        h = self.chunk * self.dt
        fill, exhaust = math.exp(-h / s.pressure_tau), math.exp(-h / s.exhaust_tau)
        max_dp = s.flow_limit_bar_s * BAR * h if s.flow_limit_bar_s > 0 else math.inf
        p = self._p
        for c in range(self.steps_per_period // self.chunk):
            cmd = self._prev if (c + 0.5) * h < s.delay_s else target
            decay = np.where(cmd > p, fill, exhaust)
            p = p + np.clip((cmd - p) * (1.0 - decay), -max_dp, max_dp)
            rods.actuate(self.rod.area * p * gain, self._stiffness)
            rods.advance(self.chunk)
        rods.check_finite(self.spec.name)
        self._p, self._prev = p, target
        self._t += 1
        return self._observe(rods.tips())

    # ------------------------------------------------------------------ capabilities
    def steady_state(self, actuation: Any) -> Tensor:
        """Static equilibrium points ``(M, 1, 3)`` of the nominal rod for ``actuation (M, 3)``."""
        u = torch.as_tensor(np.asarray(actuation, dtype=np.float64)).reshape(-1, 3)
        p = (u * self.pa_per_unit).clamp(0.0, self.supply_pa)
        return self.statics.tips(p * self.rod.area)[0].unsqueeze(1)

    def sample_reachable(self, n: int, generator: np.random.Generator) -> np.ndarray:
        """Steady-state tip positions ``(n, 3)`` for uniform random actuations in the bounds."""
        u = generator.uniform(0.0, self.u_high, size=(n, 3))
        return self.steady_state(u)[:, 0, :].numpy()

    def static_inverse(self, points: Any, iters: int = 12, tol_m: float = 1e-5) -> Tensor:
        """The actuation ``(M, 3)`` whose static tip is nearest each point ``(M, 3)``, inside the
        bounds: from the PCC twin's exact inverse, Newton on the static solver with the
        Jacobian (finite differences) of the first step, until every tip is within
        ``tol_m`` or ``iters`` steps are done."""
        x = as_points(points).reshape(-1, 3)
        if self._pcc is None:
            self._pcc = ISupport(noise_mm=0.0, actuation_high=self.u_high)
        u = self._pcc.static_inverse(x).clone()
        m = x.shape[0]
        area = self.rod.area * self.pa_per_unit
        du = 0.5
        probe = torch.cat([u] + [u + du * torch.eye(3, dtype=_F64)[j] for j in range(3)])
        tips, couples = self.statics.tips(probe * area)
        f, start = tips[:m], couples[:m]
        jac = torch.stack([(tips[(j + 1) * m : (j + 2) * m] - f) / du for j in range(3)], dim=-1)
        pinv = torch.linalg.pinv(jac)
        for _ in range(iters):
            err = x - f
            if float(err.abs().max()) < tol_m:
                break
            u = (u + (pinv @ err.unsqueeze(-1)).squeeze(-1)).clamp(0.0, self.u_high)
            f, start = self.statics.tips(u * area, start)
        return u

    def describe(self) -> dict[str, float | str]:
        """The static task space (2000 uniform random actuations through the static solver,
        extents in cm), the static inverse played at 10 Hz on 8 random splines (mean error,
        mm) and δm of a 25 g weight on the open-loop circle per axis (Eq. 6.12), as the PCC
        twins report them (``measurements``)."""
        tips = self.sample_reachable(2000, np.random.default_rng(0))
        out: dict[str, float | str] = {"units": "digits"}
        for i, axis in enumerate("xyz"):
            out[f"task_space_{axis}_cm"] = float((tips[:, i].max() - tips[:, i].min()) * 100.0)
        out["static_inverse_10hz_error_mm"] = measurements.open_loop_error_mm(self)  # type: ignore[arg-type]
        dm = measurements.payload_delta_m(self)  # type: ignore[arg-type]
        out.update({f"delta_m_25g_{a}": v for a, v in zip("xyz", dm.mean, strict=True)})
        return out
