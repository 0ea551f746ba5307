r"""Static equilibrium of a pneumatic Cosserat rod, batched in torch: the shapes that the
Cosserat twins (:mod:`harness_plugins.robots.cosserat`) settle to, without stepping them.

The rod is the one PyElastica integrates (Gazzola et al., R. Soc. open sci. 2018): a
reference arc length ``s`` in ``[0, L0]``, clamped at the base, hanging along -z, with the
directors ``R = (d1 d2 d3)`` (``d3`` the tangent), unshearable here (PyElastica's rod, with
a shear modulus of 10 E, settles within about 1 mm of these shapes on the I-Support and 4
mm on the AM-I-Support's 40 cm). Modules chained base to tip (the AM's two) each have
their own laws below; the force at ``s`` is the weight of everything below it. Per unit
reference length:

- stretch ``e = |r'|``: the axial force ``n3 = EA (e - 1) - N_a``, the chambers acting as
  axial springs beside the backbone, ``N_a = sum_j F_j`` their pushing force, so
  ``e = 1 + (n3 + N_a) / EA``;
- curvature ``kappa`` (per reference length, local frame): the couple ``m = R (B kappa -
  M_a)``, ``B = diag(EI, EI, GJ)``, with ``M_a = sum_j c_j x F_j d3`` the chambers' couple
  (chamber ``j`` at ``c_j`` in the cross-section, ``F_j = A_eff p_j``). The rings keep the
  chambers at ``c_j``, so a chamber's strain is ``e - 1 - (kappa x c_j) . d3``: the spring
  laws sum to these two, linear in the reference strains (PyElastica's own law, for an
  incompressible rod, softens the couple as ``e^-3``; :mod:`~harness_plugins.robots.cosserat`
  rescales it to this one);
- as active strains (``chamber_strains``): ``sigma0 = N_a / EA`` and ``kappa0 = B^-1 M_a``,
  so that ``e = 1 + sigma0 + n3 / EA`` and ``kappa = kappa0 + B^-1 R^T m``;
- loads: gravity on the rod's own mass ``mu`` per reference length and a tip mass, so the
  internal force is known in closed form, ``n(s) = (mu (L0 - s) + m_below + m_tip) g`` (g
  along -z; ``m_below`` the modules after this one);
- balance: ``m' = -r' x n``, ``r' = e d3``, ``R' = R [kappa]x``, with ``m(L0) = 0``.

The unknown is the base couple ``m(0)`` (3 numbers per rod): shooting, a Newton solve on
``m(L0) = 0`` with the Jacobian by finite differences, RK4 along ``s``. Everything is
float64 and batched over rows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

Tensor = torch.Tensor
_F64 = torch.float64


@dataclass(frozen=True)
class RodModel:
    """A pneumatic rod's mechanics (SI units); see the module docstring."""

    length: float
    """Unstretched length L0 (m)."""
    mass: float
    """Mass of the rod (kg), uniform along it."""
    chamber_radius: float
    """Distance d of the chambers from the backbone (m)."""
    area: float
    """Effective chamber area A_eff (m^2): chamber force per pascal."""
    axial_stiffness: float
    """EA (N)."""
    bending_stiffness: float
    """EI (N m^2)."""
    torsion_stiffness: float
    """GJ (N m^2)."""
    chamber_angles_deg: tuple[float, ...] = (0.0, 120.0, 240.0)
    """Chamber positions around the backbone, from +x towards +y (the PCC twins' angles)."""

    def chamber_offsets(self) -> Tensor:
        """``(k, 3)``: each chamber's offset from the backbone in the base's local frame.

        The local frame at rest is ``d1 = +x``, ``d2 = -y``, ``d3 = -z`` (the rod hangs
        along -z), so a chamber at ``psi`` from +x towards +y sits at ``d (cos psi, -sin
        psi, 0)`` in (d1, d2, d3)."""
        rows = [
            (self.chamber_radius * math.cos(math.radians(a)), -self.chamber_radius * math.sin(math.radians(a)), 0.0)
            for a in self.chamber_angles_deg
        ]
        return torch.tensor(rows, dtype=_F64)

    def section_stiffness(self) -> Tensor:
        """``B = (EI, EI, GJ)``, the diagonal of the section's bending and twisting stiffness."""
        return torch.tensor([self.bending_stiffness, self.bending_stiffness, self.torsion_stiffness], dtype=_F64)

    def chamber_couples(self) -> Tensor:
        """``(k, 3)``: the couple ``c_j x d3`` of a unit force in each chamber, local frame."""
        c = self.chamber_offsets()
        return torch.stack([c[:, 1], -c[:, 0], torch.zeros_like(c[:, 0])], dim=1)

    def chamber_strains(self, force: Tensor) -> tuple[Tensor, Tensor]:
        """Active strains ``(sigma0 (M,), kappa0 (M, 3))`` of chamber forces ``(M, k)`` in N:
        ``N_a / EA`` and ``B^-1 M_a`` (module docstring); a pushing chamber bends the rod
        away from itself."""
        return force.sum(-1) / self.axial_stiffness, (force @ self.chamber_couples()) / self.section_stiffness()


# skew(k) = k @ _SKEW, viewed as 3 x 3: the cross-product matrix [k]x.
_SKEW = torch.zeros(3, 9, dtype=_F64)
for _i, _j, _k, _sign in (
    (0, 2, 1, 1.0),
    (0, 1, 2, -1.0),
    (1, 0, 2, 1.0),
    (1, 2, 0, -1.0),
    (2, 1, 0, 1.0),
    (2, 0, 1, -1.0),
):
    _SKEW[_i, 3 * _j + _k] = _sign


def _skew(k: Tensor) -> Tensor:
    return (k @ _SKEW).view(-1, 3, 3)


REST_DIRECTORS = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]], dtype=_F64)
"""The base's directors as columns (d1 = +x, d2 = -y, d3 = -z)."""


class RodStatics:
    """Batched static shapes of a :class:`RodModel`, or of modules chained base to tip (the
    AM-I-Support's two), see the module docstring.

    Args:
        rod: the mechanics, or a sequence of modules; chamber forces are ``(M, k)`` with the
            modules' chambers in order (``k`` in all).
        gravity: gravitational acceleration along -z (m/s^2).
        tip_mass: a point mass hanging at the tip (kg).
        steps: RK4 steps along each module.
    """

    def __init__(
        self, rod: RodModel | Sequence[RodModel], *, gravity: float, tip_mass: float = 0.0, steps: int = 20
    ) -> None:
        self.modules = (rod,) if isinstance(rod, RodModel) else tuple(rod)
        self.gravity = float(gravity)
        self.tip_mass = float(tip_mass)
        self.steps = int(steps)
        self.length = sum(m.length for m in self.modules)
        self.mass = sum(m.mass for m in self.modules)
        self._b_inv = [1.0 / m.section_stiffness() for m in self.modules]
        self._g = torch.tensor([0.0, 0.0, -self.gravity], dtype=_F64)
        # Each module's mass hanging below its end and its chambers' columns in the forces.
        self._below: list[float] = []
        self._cols: list[slice] = []
        col = 0
        for i, m in enumerate(self.modules):
            k = len(m.chamber_angles_deg)
            self._below.append(sum(x.mass for x in self.modules[i + 1 :]))
            self._cols.append(slice(col, col + k))
            col += k
        self.n_chambers = col

    def strains(self, force: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Each module's active strains (:meth:`RodModel.chamber_strains`) for forces ``(M, k)``."""
        return [m.chamber_strains(force[:, c]) for m, c in zip(self.modules, self._cols, strict=True)]

    def _force(self, i: int, s: float) -> Tensor:
        """The internal force at arc length ``s`` from module ``i``'s base (3,): the weight below."""
        m = self.modules[i]
        return (m.mass / m.length * (m.length - s) + self._below[i] + self.tip_mass) * self._g

    def _rates(
        self, i: int, s: float, R: Tensor, m: Tensor, sigma0: Tensor, kappa0: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        n = self._force(i, s)
        n3 = R[:, :, 2] @ n
        e = (1.0 + sigma0 + n3 / self.modules[i].axial_stiffness).clamp_min(0.05)
        m_local = (m.unsqueeze(1) @ R).squeeze(1)
        kappa = kappa0 + self._b_inv[i] * m_local
        dr = e.unsqueeze(-1) * R[:, :, 2]
        dR = R @ _skew(kappa)
        dm = -torch.linalg.cross(dr, n.expand_as(dr))
        return dr, dR, dm

    def integrate(
        self, m0: Tensor, strains: list[tuple[Tensor, Tensor]], points: int = 0
    ) -> tuple[Tensor, Tensor, Tensor]:
        """From base couples ``m0 (M, 3)`` and the modules' :meth:`strains`: the tip couple
        ``(M, 3)``, the modules' ends ``(M, n_modules, 3)`` (the last is the tip) and, when
        ``points > 0``, ``points + 1`` equally spaced points ``(M, points + 1, 3)`` (``points``
        dividing the RK4 steps of the whole rod)."""
        b = m0.shape[0]
        r = torch.zeros(b, 3, dtype=_F64)
        R = REST_DIRECTORS.expand(b, 3, 3).clone()
        m = m0.clone()
        every = self.steps * len(self.modules) // points if points else 0
        out = [r] if points else []
        ends = []
        step = 0
        for i, (mod, (sigma0, kappa0)) in enumerate(zip(self.modules, strains, strict=True)):
            h = mod.length / self.steps
            for j in range(self.steps):
                s = j * h
                k1 = self._rates(i, s, R, m, sigma0, kappa0)
                k2 = self._rates(i, s + h / 2, R + h / 2 * k1[1], m + h / 2 * k1[2], sigma0, kappa0)
                k3 = self._rates(i, s + h / 2, R + h / 2 * k2[1], m + h / 2 * k2[2], sigma0, kappa0)
                k4 = self._rates(i, s + h, R + h * k3[1], m + h * k3[2], sigma0, kappa0)
                r = r + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
                R = R + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
                m = m + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
                step += 1
                if every and step % every == 0:
                    out.append(r)
            ends.append(r)
        pts = torch.stack(out, 1) if points else r.unsqueeze(1)
        return m, torch.stack(ends, 1), pts

    def solve(self, force: Tensor, points: int = 0, tol: float = 1e-10, iters: int = 30) -> Tensor:
        """Static shapes for chamber forces ``(M, k)`` (N): the tip ``(M, 3)``, or with
        ``points > 0`` the ``points + 1`` equally spaced points ``(M, points + 1, 3)`` (base
        first). Raises ``FloatingPointError`` where Newton does not converge."""
        force = force.to(_F64)
        m0 = self.base_couple(force, None, tol, iters)
        _, ends, pts = self.integrate(m0, self.strains(force), points)
        return pts if points else ends[:, -1]

    def tips(self, force: Tensor, start: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The tips ``(M, 3)`` and base couples ``(M, 3)`` for chamber forces ``(M, k)``, Newton
        starting from the base couples ``start`` (of a nearby load) where given."""
        ends, m0 = self.ends(force, start)
        return ends[:, -1], m0

    def ends(self, force: Tensor, start: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The modules' ends ``(M, n_modules, 3)`` and the base couples ``(M, 3)``, as :meth:`tips`."""
        force = force.to(_F64)
        m0 = self.base_couple(force, start, 1e-10, 30)
        _, ends, _ = self.integrate(m0, self.strains(force))
        return ends, m0

    def base_couple(self, force: Tensor, start: Tensor | None, tol: float, iters: int) -> Tensor:
        """The base couples ``(M, 3)`` that leave the tips free of couple. Raises
        ``FloatingPointError`` where Newton does not converge."""
        b = force.shape[0]
        m0 = torch.zeros(b, 3, dtype=_F64) if start is None else start.clone()
        m0, ok = self._newton(m0, self.strains(force), tol, iters)
        for n in (4, 16):
            if bool(ok.all()):
                return m0
            # Continuation in the load for the rows Newton missed: each n-th of the chamber
            # forces starts from the last one's base couple, which keeps Newton inside its
            # basin on strongly bent shapes.
            rows = torch.nonzero(~ok).squeeze(-1)
            m = torch.zeros(len(rows), 3, dtype=_F64)
            for i in range(1, n + 1):
                m, ok_rows = self._newton(m, self.strains(force[rows] * (i / n)), tol, iters)
            m0[rows], ok[rows] = m, ok_rows
        if not bool(ok.all()):
            raise FloatingPointError("the rod's static solve did not converge")
        return m0

    def _newton(
        self, m0: Tensor, strains: list[tuple[Tensor, Tensor]], tol: float, iters: int
    ) -> tuple[Tensor, Tensor]:
        """The base couples for which the tip is free of couple, from ``m0``, and which rows
        converged ``(M,)``."""
        b = m0.shape[0]
        scale = self.mass * self.gravity * self.length + 1e-9
        eps = 1e-7 * scale
        eye = torch.eye(3, dtype=_F64)
        rep = [(sigma0.repeat(3), kappa0.repeat(3, 1)) for sigma0, kappa0 in strains]
        res, _, _ = self.integrate(m0, strains)
        # A row whose tip couple has not shrunk by a tenth in 4 iterations is left to the
        # load continuation of base_couple: once every other row has converged, Newton stops.
        best = res.norm(dim=-1)
        stalled = torch.zeros(b, dtype=torch.long)
        for _ in range(iters):
            done = res.abs().amax(-1) < tol * scale
            if bool(done.all()) or bool((done | (stalled >= 4)).all()):
                break
            rj, _, _ = self.integrate(torch.cat([m0 + eps * eye[j] for j in range(3)]), rep)
            jac = torch.stack([(rj[j * b : (j + 1) * b] - res) / eps for j in range(3)], dim=-1)
            step = torch.linalg.solve(jac, -res.unsqueeze(-1)).squeeze(-1)
            # Backtracking per row: the step is halved until the tip couple shrinks.
            alpha = torch.ones(b, 1, dtype=_F64)
            norm = res.norm(dim=-1)
            for _ in range(12):
                trial = m0 + alpha * step
                r_new, _, _ = self.integrate(trial, strains)
                worse = ~(r_new.norm(dim=-1) < norm) & (norm > tol * scale)
                if not bool(worse.any()):
                    break
                alpha = torch.where(worse.unsqueeze(-1), alpha / 2, alpha)
            m0, res = trial, r_new
            norm = res.norm(dim=-1)
            better = norm < 0.9 * best
            best = torch.where(better, norm, best)
            stalled = torch.where(better, 0, stalled + 1)
        return m0, torch.isfinite(res).all(-1) & (res.abs().amax(-1) <= 1e-6 * scale)
