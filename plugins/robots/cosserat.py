r"""``i-support-cr`` and ``am-i-support-cr``: the I-Support (thesis §2.1) and the
AM-I-Support (§2.2) as Cosserat rods on PyElastica, a second physics beside the PCC twins
(docs/robots.md, "The Cosserat I-Support", "The Cosserat AM-I-Support").

Each module is a rod of its geometry and mass (PyElastica, Gazzola et al. 2018: Cosserat
rod, symplectic position Verlet; the AM's two modules are one rod, each module's elements
with its own stiffness and chambers, a Voronoi point between them with their mean),
clamped at the base, hanging along -z under gravity, with analytical linear damping (every
node's velocity and every element's spin decay as ``exp(-c t)``). The chambers are
internal actuation: chamber ``j`` at ``c_j = d (cos psi_j, sin psi_j)`` pushes along the
backbone with ``F_j = A_eff p_j``, an axial force ``N_a = sum F_j`` and a couple ``M_a =
sum c_j x F_j d3``. The backbone's laws are those of chambers acting as axial springs held
at the radius ``d`` by the rings (:mod:`~harness_plugins.robots.cosserat_statics` has
them, with the static solver the capabilities use): ``n3 = EA (e - 1) - N_a`` and ``m = B
kappa - M_a``, linear in the stretch ``e`` and the curvature ``kappa`` per reference
length. PyElastica's own law is that of an incompressible rod (``n3 = EA (e - 1 - sigma0)
/ e``, couple ``B (kappa - kappa0) / e^3``). Before every integrator step the robot sets
its stiffness to ``EA e`` and ``B e^3`` at the current stretch, with the rest strains
``sigma0 = N_a / EA`` and ``kappa0 = B^-1 M_a``, which is the law above.

The rod's section: radius ``sqrt(2) d``, so that ``EI / EA = d^2 / 2`` (three equal axial
springs at the radius ``d``) and its mass moment of inertia is that of the chambers' mass
at ``d``; ``EA`` and ``A_eff`` are the clean PCC twin's (the I-Support's fitted to the task
space of Fig. 6.10, the AM's to the elongation of Fig. 2.4), the bending stiffness follows
from them, not from a fit. Shear stiffness ``G = shear_ratio E`` (the rings keep the chambers
parallel); torsion ``GJ = 2 EI / 3``.

Pneumatics, per chamber: the command becomes the target ``p_cmd = clip(u pa_per_unit, 0,
supply)`` after the transport delay ``delay_s``; the pressure follows it with the time
constant ``pressure_tau`` when filling and ``exhaust_tau`` when exhausting, and changes
by at most ``flow_limit_bar_s`` per second (the valve's flow limit; 0: none), updated every
millisecond.

Read-out: the tip (and the AM's mid-section) ``+ offset + N(0, sigma^2)``, as on the PCC
twins. Scenarios: the PCC
twins' (payload as a point mass on the tip node, chamber loss and leak, stiffness, sensor
noise, frame shift). The capabilities ``static_inverse`` and ``sample_reachable`` come
from the static solver; there is no ``rollout`` (the oracle needs the PCC twins).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

import harness
from harness_plugins.robots import measurements
from harness_plugins.robots.cosserat_statics import RodModel, RodStatics
from harness_plugins.robots.settings import CosseratAMISupportSettings, CosseratISupportSettings
from harness_plugins.robots.twins import (
    AM_PA_PER_UNIT,
    AM_SUPPLY_PA,
    AM_TRAINING,
    BAR,
    I_SUPPORT_MODULE,
    I_SUPPORT_PA_PER_UNIT,
    I_SUPPORT_SUPPLY_PA,
    I_SUPPORT_TRAINING,
    ROBUST_TRAINING,
    TWIN_SCENARIOS,
    AMISupport,
    ISupport,
    PCCTwin,
    am_module,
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
    """``b`` rods of one arm in one PyElastica collection, stepped together; each rod is the
    arm's modules in a row (``elements`` each), base first.

    The rods' arrays are views into one memory block; the updates write the block's
    arrays through index maps, so a step costs the same Python calls for any ``b``.
    """

    def __init__(
        self,
        rod: RodModel | Sequence[RodModel],
        *,
        elements: int,
        b: int,
        dt: float,
        damping: float,
        gravity: float,
        shear_ratio: float,
    ) -> None:
        ea = _elastica()

        class _Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):  # type: ignore[misc]
            pass

        mods = self.modules = (rod,) if isinstance(rod, RodModel) else tuple(rod)
        first_mod = mods[0]
        length, mass = sum(m.length for m in mods), sum(m.mass for m in mods)
        if any(m.chamber_radius != first_mod.chamber_radius or m.mass / m.length != mass / length for m in mods):
            raise ValueError("a rod's modules must share the chamber radius and the mass per length")
        self.elements = elements
        self.n = n = elements * len(mods)
        self.dt = dt
        radius = first_mod.chamber_radius * math.sqrt(2.0)
        area = math.pi * radius**2
        young = first_mod.axial_stiffness / area
        sim = _Sim()
        self.rods = []
        for _ in range(b):
            r = ea.CosseratRod.straight_rod(
                n,
                np.zeros(3),
                np.array([0.0, 0.0, -1.0]),
                np.array([1.0, 0.0, 0.0]),
                length,
                radius,
                mass / (area * length),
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
        # Index maps: each rod's elements, Voronoi points (interior nodes) and nodes in the block.
        e0 = [_offsets(r.rest_sigma, blk.rest_sigma) for r in self.rods]
        v0 = [_offsets(r.rest_kappa, blk.rest_kappa) for r in self.rods]
        n0 = [_offsets(r.position_collection, blk.position_collection) for r in self.rods]
        self.elem_idx = np.concatenate([np.arange(o, o + n) for o in e0])
        self.vor_idx = np.concatenate([np.arange(o, o + n - 1) for o in v0])
        self.tip_idx = np.array([o + n for o in n0])
        # Each module's end node per rod, (b, n_modules): the mid-section and the tip on the AM.
        self.end_idx = np.array([[o + elements * (i + 1) for i in range(len(mods))] for o in n0])
        self.node_idx = np.concatenate([np.arange(o, o + n + 1) for o in n0])
        self.base_nodes = np.array(n0)
        self.base_elems = np.array(e0)
        self.base_directors = first.director_collection[:, :, 0].copy()
        self.base_mass = first.mass.copy()
        # The laws of the module docstring, as whole-block arrays (ghost columns stay 0): per
        # step the stiffness follows the stretch, per actuation the rest strains. Each element
        # is its module's; a Voronoi point between two modules has the mean of their section
        # stiffness and of their chambers' couples.
        self._elem_mod = np.arange(n) // elements
        vor = np.arange(n - 1)
        self._vor_left, self._vor_right = vor // elements, (vor + 1) // elements
        ea_of = np.array([m.axial_stiffness for m in mods])
        k = blk.shear_matrix
        shear0 = np.array([k[i, i, self.elem_idx[0]] for i in range(3)])
        self._shear = np.zeros((3, k.shape[2]))
        self._shear[:, self.elem_idx] = np.tile(np.outer(shear0, ea_of[self._elem_mod] / ea_of[0]), b)
        b_of = np.stack([m.section_stiffness().numpy() for m in mods])  # (n_modules, 3)
        self._b_vor = 0.5 * (b_of[self._vor_left] + b_of[self._vor_right])  # (n - 1, 3)
        self._bend = np.zeros((3, blk.bend_matrix.shape[2]))
        self._bend[:, self.vor_idx] = np.tile(self._b_vor.T, b)
        self._ea = ea_of
        self._couples = [m.chamber_couples().numpy() for m in mods]  # (k_i, 3) each
        self._cols = np.cumsum([0] + [len(m.chamber_angles_deg) for m in mods])
        self._stiffness = 1.0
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
        """Chamber forces ``(b, k)`` (N), the modules' chambers in order, from now on: the rest
        strains of the laws in the module docstring; ``stiffness`` scales EA, EI and GJ."""
        self._stiffness = stiffness
        c = self._cols
        sigma0 = np.stack(
            [force[:, c[i] : c[i + 1]].sum(axis=1) / (self._ea[i] * stiffness) for i in range(len(self.modules))], 1
        )  # (b, n_modules)
        couple = np.stack([force[:, c[i] : c[i + 1]] @ cp for i, cp in enumerate(self._couples)], 1)  # (b, n_mod, 3)
        couple = 0.5 * (couple[:, self._vor_left] + couple[:, self._vor_right])  # (b, n - 1, 3)
        kappa0 = couple / (self._b_vor * stiffness)
        self.block.rest_sigma[2, self.elem_idx] = sigma0[:, self._elem_mod].ravel()
        self.block.rest_kappa[:, self.vor_idx] = kappa0.reshape(-1, 3).T

    def advance(self, steps: int) -> None:
        """``steps`` integrator steps; before each, the stiffness of the current stretch."""
        blk, st = self.block, self._stiffness
        shear, bend = self._shear * st, self._bend * st
        e_mask, v_mask = self._elem_mask, self._vor_mask
        for _ in range(steps):
            e = np.where(e_mask, blk.dilatation, 0.0)
            ev = np.where(v_mask, blk.voronoi_dilatation, 0.0)
            ev3 = ev * ev * ev
            for i in range(3):
                blk.shear_matrix[i, i] = shear[i] * e
                blk.bend_matrix[i, i] = bend[i] * ev3
            self.time = float(self.stepper.step(self.sim, self.time, self.dt))

    def tips(self) -> np.ndarray:
        """``(b, 3)`` tip positions."""
        return self.block.position_collection[:, self.tip_idx].T.copy()

    def ends(self) -> np.ndarray:
        """``(b, n_modules, 3)``: where each module ends (the last is the tip)."""
        return np.moveaxis(self.block.position_collection[:, self.end_idx], 0, -1).copy()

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


@dataclass(frozen=True)
class Arm:
    """What a Cosserat twin's arm is: its modules and how its commands map to pressure."""

    name: str
    modules: tuple[RodModel, ...]
    units: str
    pa_per_unit: float
    supply_pa: float
    tracked: tuple[str, ...]
    trajectory_size: float
    trajectory_depth: float
    training_defaults: dict[str, dict[str, Any]]


class CosseratTwin(harness.Robot):
    """An arm of PyElastica Cosserat rods (see the module docstring); subclasses fix the arm.

    Every setting of :class:`~harness_plugins.robots.settings.CosseratISupportSettings` is
    read; ``settings_type`` is the arm's own subclass of it.
    """

    control_rate_hz = 10.0
    max_payload_g = 200.0
    settings_type: type[CosseratISupportSettings] = CosseratISupportSettings
    _SETTLE_S = 4.0  # a reset's arm starts from rest: settled this long under its own weight

    def _arm(self, s: Any) -> Arm:
        raise NotImplementedError

    def _pcc_twin(self) -> PCCTwin:
        """The PCC twin of the same arm, whose exact static inverse starts the rod's."""
        raise NotImplementedError

    def __init__(self, settings: CosseratISupportSettings | None = None, **overrides: Any) -> None:
        s = self.settings = self.settings_type.build(settings, overrides)
        _elastica()
        arm = self.arm = self._arm(s)
        self.name = arm.name
        self.n_chambers = sum(len(m.chamber_angles_deg) for m in arm.modules)
        # Each chamber's force per pascal, the modules' chambers in order.
        self._areas = np.concatenate([[m.area] * len(m.chamber_angles_deg) for m in arm.modules])
        self.mass = sum(m.mass for m in arm.modules)
        self.pa_per_unit = arm.pa_per_unit
        self.supply_pa = arm.supply_pa
        self.u_high = s.actuation_high
        self.statics = RodStatics(arm.modules, gravity=s.gravity)
        self.dt = s.dt_ms / 1000.0
        period = 1.0 / self.control_rate_hz
        self.steps_per_period = max(1, int(round(period / self.dt)))
        if abs(self.steps_per_period * self.dt - period) > 1e-9:
            raise harness.UserError(f"robot {self.name}: dt_ms must divide the 100 ms period, got {s.dt_ms:g}")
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
        rest = one.ends()[0]
        lo, hi = self._workspace_box()
        extra: dict[str, Any] = {"units": arm.units, "pa_per_unit": self.pa_per_unit, "physics": "cosserat"}
        defaults = self.settings_type().to_dict()
        changed = {k: v for k, v in s.to_dict().items() if defaults[k] != v and k != "actuation_high"}
        if changed:
            extra["settings"] = changed
        self.spec = harness.RobotSpec(
            name=self.name,
            n_actuators=self.n_chambers,
            actuation_low=(0.0,) * self.n_chambers,
            actuation_high=(self.u_high,) * self.n_chambers,
            tracked_points=arm.tracked,
            control_rate_hz=self.control_rate_hz,
            workspace_low=lo,
            workspace_high=hi,
            rest_position=tuple(float(x) for x in rest[-1]),  # type: ignore[arg-type]
            trajectory_size=arm.trajectory_size,  # the arm's benchmark shapes (as on the PCC twins)
            trajectory_depth=arm.trajectory_depth,
            scenarios=TWIN_SCENARIOS,
            training_defaults=arm.training_defaults,
            extra=extra,
        )
        self._noise = s.noise_mm / 1000.0
        self._offset = np.zeros(3)
        self._gen = torch.Generator().manual_seed(0)
        self._pcc: PCCTwin | None = None
        self._check_stable("nominal", 1.0)
        self._begin(1, harness.NOMINAL)

    # ------------------------------------------------------------------ the rods
    def _batch(self, b: int) -> RodBatch:
        if b not in self._batches:
            s = self.settings
            self._batches[b] = RodBatch(
                self.arm.modules,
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
            zero = np.zeros((1, self.n_chambers))
            try:
                for i in range(int(round(self._SETTLE_S / (self.chunk * self.dt)))):
                    one.actuate(zero, stiffness)
                    one.advance(self.chunk)
                    if i % 100 == 99:
                        one.check_finite(self.name)
                one.check_finite(self.name)
            except FloatingPointError:
                raise self._diverges(key) from None
            self._rest[(key, tip_kg)] = one.state()
        return self._rest[(key, tip_kg)]

    def _diverges(self, scenario: str) -> harness.UserError:
        defaults = self.settings_type().to_dict()
        changed = ", ".join(f"{k}={v:g}" for k, v in self.settings.to_dict().items() if v != defaults[k])
        where = ", ".join(x for x in (f"scenario {scenario}" if scenario != "nominal" else "", changed) if x)
        return harness.UserError(
            f"robot {self.name}: the rod's integrator diverges ({where or 'the defaults'}); lower dt_ms "
            f"(now {self.settings.dt_ms:g})"
        )

    _stable: dict[tuple[Any, ...], bool] = {}
    # The settings the stress test depends on (it applies chamber forces directly, so the
    # pneumatics and the read-out do not enter it).
    _MECHANICS = frozenset({"elements", "dt_ms", "damping", "shear_ratio", "gravity", "actuation_high"})
    # Periods of 100 ms the stress test runs: the AM at 0.08 or 0.1 ms survives 0.6 s of it and
    # diverges within 2.5 s (docs/robots.md).
    _stress_periods = 6

    def _check_stable(self, scenario: str, stiffness: float, always: bool = False) -> None:
        """Refuse settings (or a stiffer scenario) under which the explicit integrator diverges:
        bang-bang and random chamber forces inside the bounds, switched at once every 100 ms
        for ``_stress_periods`` periods (0.6 s; on the AM 2.5 s), on 4 rods from rest must stay
        finite. The default mechanics at nominal stiffness or softer are what the tests check
        (``always``); anything else is tested once per process."""
        mech = {k: v for k, v in self.settings.to_dict().items() if k in self._MECHANICS}
        if mech == {k: v for k, v in self.settings_type().to_dict().items() if k in self._MECHANICS}:
            if stiffness <= 1.0 and not always:
                return
        key = (self.name, tuple(sorted(mech.items())), stiffness)
        if key not in CosseratTwin._stable:
            rods = self._batch(4)
            rods.load(self._settled(scenario, 0.0, stiffness))
            g = np.random.default_rng(2024)
            k = self.n_chambers
            top = min(self.u_high * self.pa_per_unit, self.supply_pa)
            ok = True
            try:
                for _ in range(self._stress_periods):
                    level = g.uniform(0.0, 1.0, size=(4, k)) * top
                    level[:2] = top * (g.uniform(size=(2, k)) > 0.5)
                    for _ in range(self.steps_per_period // self.chunk):
                        rods.actuate(level * self._areas, stiffness)
                        rods.advance(self.chunk)
                    rods.check_finite(self.name)
            except FloatingPointError:
                ok = False
            CosseratTwin._stable[key] = ok
        if not CosseratTwin._stable[key]:
            raise self._diverges(scenario)

    def _workspace_box(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """A box around the static task space (corners and random actuations), as on the PCC twins."""
        g = torch.Generator().manual_seed(12345)
        k = self.n_chambers
        corners = torch.tensor(list(np.ndindex(*(2,) * k)), dtype=_F64)
        u = torch.cat([corners, torch.rand(max(0, 64 - len(corners)), k, generator=g, dtype=_F64)]) * self.u_high
        return box_around(self.steady_state(u)[:, 0])

    # ------------------------------------------------------------------ scenarios
    def _begin(self, b: int, scenario: harness.Scenario) -> None:
        fam = scenario.family
        self._scenario = scenario
        k = self.n_chambers
        self._gain = np.ones(k)
        self._leak: np.ndarray | None = None
        self._attach: tuple[int, float] | None = None
        self._stiffness = 1.0
        tip_kg = 0.0
        check_payload(scenario, self.name, self.max_payload_g, 1000 * self.mass)
        if fam == "payload":
            tip_kg = scenario.get("grams") / 1000.0
        elif fam == "payload-at":
            self._attach = (attach_step(scenario, self.control_rate_hz), scenario.get("grams") / 1000.0)
        elif fam == "chamber-loss":
            self._gain[chamber_of(scenario, k)] = 1.0 - scenario.get("percent") / 100.0
        elif fam == "chamber-leak":
            self._leak = np.zeros(k)
            self._leak[chamber_of(scenario, k)] = scenario.get("percent") / 100.0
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
        self._p = np.zeros((b, k))
        self._prev = np.zeros((b, k))
        self._t = 0

    def _reset(self, seed: int, scenario: harness.Scenario, batch_size: int) -> Tensor:
        self._begin(batch_size, scenario)
        self._gen = torch.Generator().manual_seed(seed)
        return self._observe(self._rods.ends())

    def _observe(self, ends: np.ndarray) -> Tensor:
        """The tracked points ``(b, n_points, 3)`` (tip first, then the mid-section) as read."""
        obs = torch.as_tensor(np.ascontiguousarray(ends[:, ::-1]) + self._offset, dtype=_F64)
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
            rods.actuate(self._areas * p * gain, self._stiffness)
            rods.advance(self.chunk)
        rods.check_finite(self.spec.name)
        self._p, self._prev = p, target
        self._t += 1
        return self._observe(rods.ends())

    # ------------------------------------------------------------------ capabilities
    def steady_state(self, actuation: Any) -> Tensor:
        """Static equilibrium points ``(M, n_points, 3)`` (tip first) of the nominal rod for
        ``actuation (M, k)``."""
        u = torch.as_tensor(np.asarray(actuation, dtype=np.float64)).reshape(-1, self.n_chambers)
        return self._ends(u)[0].flip(1)

    def _ends(self, u: Tensor, start: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The modules' static ends ``(M, n_modules, 3)`` and base couples for actuations ``(M, k)``."""
        p = (u * self.pa_per_unit).clamp(0.0, self.supply_pa)
        return self.statics.ends(p * torch.as_tensor(self._areas), start)

    def sample_reachable(self, n: int, generator: np.random.Generator) -> np.ndarray:
        """Steady-state tip positions ``(n, 3)`` for uniform random actuations in the bounds."""
        u = generator.uniform(0.0, self.u_high, size=(n, self.n_chambers))
        return self.steady_state(u)[:, 0, :].numpy()

    def static_inverse(self, points: Any, iters: int = 12, tol_m: float = 1e-5) -> Tensor:
        """The actuation ``(M, k)`` whose static tip is nearest each point ``(M, 3)``, inside the
        bounds: from the PCC twin's exact inverse, Newton on the static solver with the
        Jacobian (finite differences) of the first step, until every tip is within ``tol_m``
        or ``iters`` steps are done. With more chambers than coordinates (the AM's six) each
        step is the smallest change of the actuation that moves the tip where it should go."""
        x = as_points(points).reshape(-1, 3)
        if self._pcc is None:
            self._pcc = self._pcc_twin()
        u = self._pcc.static_inverse(x).clone()
        m, k = x.shape[0], self.n_chambers
        du = 0.5
        eye = torch.eye(k, dtype=_F64)
        ends, couples = self._ends(torch.cat([u] + [u + du * eye[j] for j in range(k)]))
        tips = ends[:, -1]
        f, start = tips[:m], couples[:m]
        jac = torch.stack([(tips[(j + 1) * m : (j + 2) * m] - f) / du for j in range(k)], dim=-1)
        pinv = torch.linalg.pinv(jac)
        for _ in range(iters):
            err = x - f
            if float(err.abs().max()) < tol_m:
                break
            u = (u + (pinv @ err.unsqueeze(-1)).squeeze(-1)).clamp(0.0, self.u_high)
            ends, start = self._ends(u, start)
            f = ends[:, -1]
        return u

    def task_space(self, n: int = 2000) -> dict[str, float]:
        """Extents (cm) of each tracked point's static positions for ``n`` uniform random
        actuations through the static solver."""
        u = np.random.default_rng(0).uniform(0.0, self.u_high, size=(n, self.n_chambers))
        pts = self.steady_state(u).numpy()
        out = {}
        for j, point in enumerate(self.spec.tracked_points):
            label = "task_space" if point == "tip" else f"{point}_space"
            ext = (pts[:, j].max(0) - pts[:, j].min(0)) * 100.0
            out.update({f"{label}_{a}_cm": float(e) for a, e in zip("xyz", ext, strict=True)})
        return out

    def describe(self) -> dict[str, float | str]:
        """The static task space (:meth:`task_space`), the static inverse played at 10 Hz on 8
        random splines (mean error, mm) and δm of a 25 g weight on the open-loop circle per
        axis (Eq. 6.12), as the PCC twins report them (``measurements``)."""
        out: dict[str, float | str] = {"units": self.arm.units}
        out.update(self.task_space())
        out["static_inverse_10hz_error_mm"] = measurements.open_loop_error_mm(self)  # type: ignore[arg-type]
        dm = measurements.payload_delta_m(self)  # type: ignore[arg-type]
        out.update({f"delta_m_25g_{a}": v for a, v in zip("xyz", dm.mean, strict=True)})
        return out


class CosseratISupport(CosseratTwin):
    """The I-Support as a PyElastica Cosserat rod (``i-support-cr``); see the module docstring.

    Settings: :class:`~harness_plugins.robots.settings.CosseratISupportSettings` (``--robot-set``).
    """

    def _arm(self, s: CosseratISupportSettings) -> Arm:
        return Arm(
            name="i-support-cr",
            modules=(isupport_rod(),),
            units="digits",
            pa_per_unit=I_SUPPORT_PA_PER_UNIT,
            supply_pa=I_SUPPORT_SUPPLY_PA,
            tracked=("tip",),
            trajectory_size=0.04,
            trajectory_depth=0.04,
            training_defaults=training_defaults(I_SUPPORT_TRAINING, ROBUST_TRAINING["i-support"]),
        )

    def _pcc_twin(self) -> PCCTwin:
        return ISupport(noise_mm=0.0, actuation_high=self.u_high)


class CosseratAMISupport(CosseratTwin):
    """The AM-I-Support as two PyElastica Cosserat rods in a row (``am-i-support-cr``): one rod
    of both modules' elements, each module with its own chambers; tip and mid-section
    tracked. See the module docstring and docs/robots.md.

    Settings: :class:`~harness_plugins.robots.settings.CosseratAMISupportSettings` (``--robot-set``).
    """

    max_payload_g = 400.0
    settings_type = CosseratAMISupportSettings
    _stress_periods = 25

    def _arm(self, s: CosseratAMISupportSettings) -> Arm:  # type: ignore[override]
        return Arm(
            name="am-i-support-cr",
            modules=am_rods(s.area, s.distal_gain),
            units="percent of 4 bar",
            pa_per_unit=AM_PA_PER_UNIT,
            supply_pa=AM_SUPPLY_PA,
            tracked=("tip", "mid"),
            trajectory_size=0.15,
            trajectory_depth=0.03,
            training_defaults=training_defaults(AM_TRAINING, ROBUST_TRAINING["am-i-support"]),
        )

    def _pcc_twin(self) -> PCCTwin:
        s = self.settings
        return AMISupport(
            noise_mm=0.0,
            actuation_high=self.u_high,
            area=s.area,  # type: ignore[attr-defined]
            distal_gain=s.distal_gain,  # type: ignore[attr-defined]
        )

    def describe(self) -> dict[str, float | str]:
        """:meth:`CosseratTwin.describe` plus Fig. 2.4 per module (:func:`module_extremes`)."""
        out = super().describe()
        for i, label in enumerate(("proximal", "distal")):
            el, bend = module_extremes(self.arm.modules[i], self.supply_pa)
            out[f"{label}_elongation_pct"] = el
            out[f"{label}_bending_deg"] = bend
        return out


def module_extremes(rod: RodModel, pa: float) -> tuple[float, float]:
    """One module alone, gravity off, through the static solver (thesis Fig. 2.4): its
    elongation (% of L0) with all chambers at ``pa`` and its bending angle (deg, between the
    base's and the tip's tangent) with one chamber at ``pa``. Unloaded, the module is an arc,
    whose chord from base to tip makes half the bending angle with the base's tangent."""
    statics = RodStatics(rod, gravity=0.0)
    k = len(rod.chamber_angles_deg)
    f = torch.zeros(2, k, dtype=_F64)
    f[0], f[1, 0] = rod.area * pa, rod.area * pa
    tips = statics.solve(f)
    elongation = float(-tips[0, 2] / rod.length - 1.0) * 100.0
    bend = 2.0 * math.degrees(math.atan2(float(tips[1, :2].norm()), float(-tips[1, 2])))
    return elongation, bend


def am_rods(area: float, distal_gain: float) -> tuple[RodModel, RodModel]:
    """The AM-I-Support's modules as rods: each the PCC twin's module (Fig. 2.4's axial
    stiffness for the force scale ``area * 4 bar``, 200 g), ``EI = EA d^2 / 2`` as on the
    I-Support, the distal module's chambers pushing ``distal_gain`` times as hard."""
    out = []
    for gain in (1.0, distal_gain):
        mod = am_module(area, gain, 0.0, 0.0)
        ea = mod.k_axial * mod.length
        ei = ea * mod.chamber_radius**2 / 2.0
        out.append(
            RodModel(
                length=mod.length,
                mass=mod.mass,
                chamber_radius=mod.chamber_radius,
                area=area * gain,
                axial_stiffness=ea,
                bending_stiffness=ei,
                torsion_stiffness=2.0 * ei / 3.0,
                chamber_angles_deg=mod.chamber_angles_deg,
            )
        )
    return out[0], out[1]
