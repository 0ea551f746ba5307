r"""Piecewise-constant-curvature (PCC) pneumatic arms: kinematics, Lagrangian dynamics,
pneumatics and static equilibria, batched in torch (float64).

Configuration (Della Santina, Bicchi, Rus, "On an improved state parametrization for soft
robots with piecewise constant curvature and its use in model based control", RA-L 2020).
Each module ``i`` has ``q_i = (Delta_x, Delta_y, delta_L)``: ``delta_L`` is the elongation
of the backbone (length ``L = L0 + delta_L``) and ``(Delta_x, Delta_y) = theta d (cos phi,
sin phi)`` with ``theta`` the bending angle, ``phi`` the direction the arm bends towards
and ``d`` the chamber radius. The length of chamber ``j`` at angle ``psi_j`` is linear in q:

.. math:: l_j = L_0 + \delta L - (\Delta_x \cos\psi_j + \Delta_y \sin\psi_j) = L_0 + a_j^\top q

Kinematics (base at the origin, arm hanging along -z). With ``Delta^2 = Delta_x^2 +
Delta_y^2`` and, for the point at arc fraction ``s``, ``alpha = s Delta / d``:

.. math::

    p(s, q) = \big( s^2 L\,c(\alpha^2)\,\Delta_x / d,\; s^2 L\,c(\alpha^2)\,\Delta_y / d,\;
              -s L\,\mathrm{sinc}(\alpha) \big),\qquad
    c = \frac{1-\cos\alpha}{\alpha^2} = \tfrac12\,\mathrm{sinc}^2(\alpha/2)

Both ``c`` and ``sinc`` are even, smooth functions of ``alpha``, so p is smooth in q at the
straight configuration: this is the point of the parametrisation (no singularity at
``theta = 0``, unlike ``(phi, theta, L)``). The frame at the end of a module is the
rotation by ``theta`` about ``k = (Delta_y, -Delta_x, 0) / Delta``:

.. math::

    R(q) = I + \frac{\mathrm{sinc}\,\theta}{d}
    \begin{pmatrix}0&0&-\Delta_x\\0&0&-\Delta_y\\\Delta_x&\Delta_y&0\end{pmatrix}
    + \frac{c(\theta^2)}{d^2}
    \begin{pmatrix}-\Delta_x^2&-\Delta_x\Delta_y&0\\-\Delta_x\Delta_y&-\Delta_y^2&0\\
    0&0&-\Delta^2\end{pmatrix}

Modules are chained: the points of module ``i+1`` are ``p_i(1) + R_i p_{i+1}(s)``, so the
distal module's weight and inertia load the proximal one through the equations below.

Dynamics (Lagrange). Each module's mass is lumped into ``n_masses`` point masses at
``s = 1/n, 2/n, ..., 1``: equal ones (``MassLayout.ENDS``, the clean twins: the rings and
the end plate) or trapezoidal weights that put the centre of mass at mid-module
(``MassLayout.UNIFORM``, the realistic twins); a payload adds to the last point. With the
point Jacobians ``J_k = dp_k/dq``:

.. math::

    M(q)\ddot q + \sum_k m_k J_k^\top\big(\dot J_k \dot q + g\,e_z\big)
      + K q + D \dot q = A^\top F,\qquad M(q) = \sum_k m_k J_k^\top J_k

which is exactly ``d/dt dT/dqdot - dT/dq + dV/dq = Q`` for ``T = 1/2 sum m |pdot|^2``
(the Coriolis/centrifugal term is ``sum m J^T Jdot qdot``), ``V`` = gravity + elastic
``1/2 q^T K q`` with ``K = diag(k_b, k_b, k_a)`` per module, ``D = diag(c_b, c_b, c_a)``.
``J`` and ``Jdot qdot`` are evaluated from the closed-form ``p(s, q)`` by central
differences (step 1e-6 m for J; ``(p(q + e qdot) + p(q - e qdot) - 2 p(q)) / e^2`` with
``e = 1e-3`` s for ``Jdot qdot``), all perturbations in one batched call: their error is
below 1e-8 relative, far under anything the tests resolve.

Actuation. Chamber ``j`` pushes along its own length: the generalised force is ``A^T F``
(``A`` stacks the rows ``a_j``), which is constant in this parametrisation. The force is
proportional to the chamber pressure, ``F_j = g_j A_eff p_j (1 - beta eps_j)`` with the
chamber strain ``eps_j = a_j^T q / L0`` (``beta > 0`` gives the McKibben-like drop-off with
extension; ``g_j`` is a per-chamber gain, used for module differences and leaks). The
chamber pressure follows the commanded one through a transport delay ``tau_d`` and a
first-order lag ``tau`` (solved exactly over each substep), saturated at the supply.

Integration, one substep of length h (drift-kick-drift): ``q' = q_n + h/2 v_n``; the
nonlinear forces (inertia, Coriolis, gravity, actuation) at ``q'``; stiffness and damping
by the trapezoidal rule (Newmark average acceleration),
``(M + h/2 D + h^2/4 K) dv = h (A^T F - K q' - D v_n - f(q', v_n))``,
``v_{n+1} = v_n + dv``, ``q_{n+1} = q' + h/2 v_{n+1}``; the Coriolis term uses the
mid-step velocity extrapolated from the previous step. It is second order and, on a
small enough step, conserves energy without damping (up to an O(h^2) oscillation). It
is *not* unconditionally stable: the linear stiff part is implicit, but the
velocity-dependent and gravity terms are explicit, and through them a poorly resolved,
undamped mode (the AM-I-Support's axial modes reach ~150 rad/s) pumps energy until the
arm diverges (undamped, the AM-I-Support diverges within 0.3 s at h = 20 ms, released
bent). The twins therefore stress-test every non-default combination of their settings
when they are built and refuse one that diverges; the tests check the defaults, energy
conservation, second-order convergence and the distance to a 20x finer step under
bang-bang inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import torch

Tensor = torch.Tensor
G0 = 9.81
_FD_H = 1e-6  # m, central-difference step for the point Jacobians
_FD_E = 1e-3  # s, step for the second directional difference Jdot qdot
_FD_H2 = 1e-4  # m, outer step where a derivative of an already differenced quantity is needed


class MassLayout(StrEnum):
    """Where a module's lumped masses sit along its arc (fraction ``s`` of the length)."""

    ENDS = "ends"
    """``n`` equal masses at ``s = 1/n .. 1`` (centre of mass at ``(n + 1) / 2n``: 0.625 for n = 4)."""
    UNIFORM = "uniform"
    """Trapezoidal weights of a uniform module: ``m/n`` at ``s = 1/n .. (n-1)/n``, ``m/2n`` at the end
    and ``m/2n`` at the base (on the previous module's end; the first module's base is fixed). The
    centre of mass is exactly at ``L/2`` and gravity's bending stiffness within 6 % (n = 4) of a
    uniform module's, instead of 56 % above it."""


@dataclass(frozen=True)
class Module:
    """Physical parameters of one PCC module (SI units)."""

    length: float
    """Unstretched backbone length L0 (m)."""
    mass: float
    """Module mass (kg), split into ``n_masses`` equal lumped masses."""
    chamber_radius: float
    """Distance d of the chambers from the backbone (m)."""
    area: float
    """Effective area A_eff (m^2): chamber force per pascal."""
    k_bend: float
    """Bending stiffness on Delta_x, Delta_y (N/m)."""
    k_axial: float
    """Axial stiffness on delta_L (N/m)."""
    c_bend: float
    """Bending damping (N s/m)."""
    c_axial: float
    """Axial damping (N s/m)."""
    gain: float = 1.0
    """Force factor of this module's chambers (the two AM modules differ, thesis Fig. 2.5)."""
    dropoff: float = 0.0
    """beta: force drop-off per unit chamber strain (0: force exactly proportional to p)."""
    n_masses: int = 4
    """Number of lumped masses along the module."""
    mass_layout: MassLayout = MassLayout.ENDS
    """Where the lumped masses sit (see :class:`MassLayout`)."""
    chamber_angles_deg: tuple[float, ...] = (0.0, 120.0, 240.0)
    """Angular positions of the chambers around the backbone."""


class PCCArm:
    """A chain of PCC modules with lumped masses, gravity along -z.

    ``tip_mass`` (kg) hangs at the end; ``stiffness_scale`` multiplies every K (ageing);
    ``chamber_gain`` multiplies the force of each chamber (a leak). ``gravity`` in m/s^2.
    """

    def __init__(
        self,
        modules: Sequence[Module],
        *,
        gravity: float = G0,
        tip_mass: float = 0.0,
        stiffness_scale: float = 1.0,
        chamber_gain: Sequence[float] | None = None,
        damping_scale: float = 1.0,
    ) -> None:
        self.modules = tuple(modules)
        self.n_modules = len(self.modules)
        self.n = 3 * self.n_modules
        self.gravity = float(gravity)
        dt = torch.float64
        s, m, rows, gains, l0, kk, dd = [], [], [], [], [], [], []
        for i, mod in enumerate(self.modules):
            nl = mod.n_masses
            s.append(torch.arange(1, nl + 1, dtype=dt) / nl)
            if mod.mass_layout is MassLayout.UNIFORM:
                # Trapezoidal rule along the arc: exact centre of mass (see MassLayout).
                if m:
                    m[-1] += mod.mass / (2 * nl)  # this module's base is the previous one's end
                m += [mod.mass / nl] * (nl - 1) + [mod.mass / (2 * nl)]
            else:
                m += [mod.mass / nl] * nl
            for ang in mod.chamber_angles_deg:
                r = [0.0] * self.n
                psi = math.radians(ang)
                # Pressurising chamber j lengthens it: it pushes along a_j (bends away).
                r[3 * i : 3 * i + 3] = [-math.cos(psi), -math.sin(psi), 1.0]
                rows.append(r)
                gains.append(mod.gain * mod.area)
                l0.append(mod.length)
            kk += [mod.k_bend, mod.k_bend, mod.k_axial]
            dd += [mod.c_bend, mod.c_bend, mod.c_axial]
        m[-1] += tip_mass
        self.s = s
        # Per module: s / (pi d), s / (2 pi d), s^2 / (2 d), s (constants of points()).
        self._consts = [
            (
                si / (math.pi * mod.chamber_radius),
                si / (2 * math.pi * mod.chamber_radius),
                si * si / (2 * mod.chamber_radius),
                si,
            )
            for si, mod in zip(s, self.modules, strict=True)
        ]
        self.masses = torch.tensor(m, dtype=dt)
        self.n_points = len(m)
        self.A = torch.tensor(rows, dtype=dt)  # (n_ch, n)
        self.n_chambers = self.A.shape[0]
        g = torch.tensor(gains, dtype=dt)
        if chamber_gain is not None:
            g = g * torch.as_tensor(chamber_gain, dtype=dt)
        self.force_gain = g  # N/Pa per chamber
        self.dropoff = torch.tensor(
            [mod.dropoff for mod in self.modules for _ in mod.chamber_angles_deg], dtype=dt
        ) / torch.tensor(l0, dtype=dt)  # beta / L0: drop-off per metre of chamber extension
        self._has_dropoff = bool(self.dropoff.any())
        self.K = torch.tensor(kk, dtype=dt) * stiffness_scale
        self.D = torch.tensor(dd, dtype=dt) * damping_scale
        self.g_vec = torch.tensor([0.0, 0.0, self.gravity], dtype=dt)
        # Index of each module's end point among the lumped points (tip = last).
        ends, c = [], 0
        for mod in self.modules:
            c += mod.n_masses
            ends.append(c - 1)
        self.module_ends = tuple(ends)
        n = self.n
        self._implicit_h, self._implicit_diag = -1.0, self.K
        self._pert = torch.cat(
            [torch.zeros(1, n, dtype=dt), _FD_H * torch.eye(n, dtype=dt), -_FD_H * torch.eye(n, dtype=dt)]
        )

    # ------------------------------------------------------------------ kinematics
    def points(self, q: Tensor) -> Tensor:
        """Positions of all lumped points, ``q (..., n) -> (..., n_points, 3)``, base frame."""
        out = []
        base_p: Tensor | None = None
        base_R: Tensor | None = None
        for i, mod in enumerate(self.modules):
            dx, dy, dl = q[..., 3 * i], q[..., 3 * i + 1], q[..., 3 * i + 2]
            d = mod.chamber_radius
            s_pid, s_half_pid, s2_half_d, s = self._consts[i]
            L = (mod.length + dl).unsqueeze(-1)  # (..., 1)
            r = torch.sqrt(dx * dx + dy * dy).unsqueeze(-1)  # Delta = theta d
            # torch.sinc(x) = sin(pi x) / (pi x): alpha / pi = Delta s / (pi d).
            half = torch.sinc(r * s_half_pid)
            sn = torch.sinc(r * s_pid)
            Lc = L * half * half  # L c / (1/2) at each point
            coef = Lc * s2_half_d
            p = torch.stack([coef * dx.unsqueeze(-1), coef * dy.unsqueeze(-1), -(L * s) * sn], dim=-1)
            if base_R is not None and base_p is not None:
                p = base_p.unsqueeze(-2) + torch.matmul(p, base_R.transpose(-1, -2))
            out.append(p)
            if i < self.n_modules - 1:
                R = self._end_rotation(dx, dy, sn[..., -1] / d, half[..., -1] * half[..., -1] * (0.5 / (d * d)))
                base_R = R if base_R is None else torch.matmul(base_R, R)
                base_p = p[..., -1, :]
        return out[0] if len(out) == 1 else torch.cat(out, dim=-2)

    @staticmethod
    def _end_rotation(dx: Tensor, dy: Tensor, a: Tensor, b: Tensor) -> Tensor:
        # R = I + a [[0,0,-dx],[0,0,-dy],[dx,dy,0]] + b [[-dx2,-dxdy,0],[-dxdy,-dy2,0],[0,0,-D2]]
        dxdy = -b * dx * dy
        r00 = 1.0 - b * dx * dx
        r11 = 1.0 - b * dy * dy
        r22 = 1.0 - b * (dx * dx + dy * dy)
        rows = [
            torch.stack([r00, dxdy, -a * dx], -1),
            torch.stack([dxdy, r11, -a * dy], -1),
            torch.stack([a * dx, a * dy, r22], -1),
        ]
        return torch.stack(rows, dim=-2)

    # ------------------------------------------------------------------ forces
    def chamber_forces(self, q: Tensor, p: Tensor) -> Tensor:
        """Chamber forces (N) for configuration q and chamber pressures p (Pa)."""
        if self._has_dropoff:
            ext = torch.matmul(q, self.A.T)  # chamber extension l_j - L0 (m)
            return self.force_gain * p * (1.0 - self.dropoff * ext)
        return self.force_gain * p

    def actuation_matrix(self, q: Tensor) -> Tensor:
        """``B(q)`` with generalised actuation force ``B(q) p``: shape (..., n, n_ch)."""
        if self._has_dropoff:
            ext = torch.matmul(q, self.A.T)
            w = self.force_gain * (1.0 - self.dropoff * ext)
        else:
            w = self.force_gain.expand(*q.shape[:-1], self.n_chambers)
        return self.A.T * w.unsqueeze(-2)

    def gravity_force(self, q: Tensor) -> Tensor:
        """dV_gravity/dq, shape (..., n)."""
        Q = q.unsqueeze(-2) + self._pert  # (..., 2n+1, n)
        z = self.points(Q)[..., 2]  # (..., 2n+1, N)
        U = torch.matmul(z, self.masses) * self.gravity
        n = self.n
        return (U[..., 1 : n + 1] - U[..., n + 1 :]) / (2 * _FD_H)

    def dynamics(self, q: Tensor, v: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``M(q)``, the velocity+gravity force ``sum m J^T (Jdot qdot + g e_z)`` and the points."""
        n = self.n
        Q = torch.cat([q.unsqueeze(-2) + self._pert, (q + _FD_E * v).unsqueeze(-2), (q - _FD_E * v).unsqueeze(-2)], -2)
        X = self.points(Q)  # (B, 2n+3, N, 3)
        X0 = X[:, 0]
        J = (X[:, 1 : n + 1] - X[:, n + 1 : 2 * n + 1]) * (0.5 / _FD_H)  # (B, n, N, 3)
        acc = (X[:, -2] + X[:, -1] - 2.0 * X0) * (1.0 / (_FD_E * _FD_E)) + self.g_vec
        mJ = J * self.masses.unsqueeze(-1)
        Jf = J.flatten(-2)
        mJf = mJ.flatten(-2)
        M = torch.matmul(mJf, Jf.transpose(-1, -2))
        f = torch.matmul(mJf, acc.flatten(-2).unsqueeze(-1)).squeeze(-1)
        return M, f, X0

    def substep(
        self,
        q: Tensor,
        v: Tensor,
        p: Tensor,
        h: float,
        dv_prev: Tensor | None = None,
        *,
        extra_force: Tensor | None = None,
        extra_matrix: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """One step of length h (drift-kick-drift, linear part trapezoidal).

        ``dv_prev`` is the previous step's velocity change: the Coriolis term is evaluated
        at the extrapolated mid-step velocity ``v + dv_prev / 2``, which keeps the scheme
        second order (at ``v`` alone, energy would creep up at O(h)). Returns (q, v, dv).

        ``extra_force`` (generalised, ``(B, n)``) and ``extra_matrix`` (``(B, n, n)``) let
        passive elements join the implicit solve: their mean force over the step is
        ``extra_force - extra_matrix dv / h`` (friction and creep of the realistic twins).
        """
        # Drift half a step, evaluate the nonlinear forces there (second order, as leapfrog).
        qh = q + (0.5 * h) * v
        M, f, _ = self.dynamics(qh, v if dv_prev is None else v + 0.5 * dv_prev)
        Q = torch.matmul(self.chamber_forces(qh, p), self.A)
        if extra_force is None and extra_matrix is None:
            rhs = h * (Q - self.K * qh - self.D * v - f)
            # Stiffness and damping by the trapezoidal rule (Newmark average acceleration):
            # no numerical damping; stable on the stiff linear modes, not on their coupling
            # through the explicit terms without enough damping (docs/robots.md).
            dv = torch.linalg.solve(M + self._implicit(h), rhs.unsqueeze(-1)).squeeze(-1)
        else:
            extra = torch.zeros_like(q) if extra_force is None else extra_force
            rhs = h * (Q - self.K * qh - self.D * v - f + extra)
            lhs = M + self._implicit(h) if extra_matrix is None else M + self._implicit(h) + extra_matrix
            dv = torch.linalg.solve(lhs, rhs.unsqueeze(-1)).squeeze(-1)
        v = v + dv
        return qh + (0.5 * h) * v, v, dv

    def _implicit(self, h: float) -> Tensor:
        if self._implicit_h != h:
            self._implicit_h, self._implicit_diag = h, torch.diag(0.5 * h * self.D + 0.25 * h * h * self.K)
        return self._implicit_diag

    def energy(self, q: Tensor, v: Tensor) -> Tensor:
        """Kinetic + gravitational + elastic energy (J), shape (B,)."""
        M, _, X0 = self.dynamics(q, torch.zeros_like(v))
        T = 0.5 * torch.einsum("bi,bij,bj->b", v, M, v)
        Vg = self.gravity * torch.matmul(X0[..., 2], self.masses)
        Ve = 0.5 * (self.K * q * q).sum(-1)
        return T + Vg + Ve

    # ------------------------------------------------------------------ statics
    def static_residual(self, q: Tensor, p: Tensor) -> Tensor:
        """``B(q) p - K q - dV_g/dq``: zero at a static equilibrium."""
        return torch.matmul(self.chamber_forces(q, p), self.A) - self.K * q - self.gravity_force(q)

    def static_jacobian(self, q: Tensor, p: Tensor) -> Tensor:
        """d(static_residual)/dq, shape (..., n, n)."""
        n = self.n
        E = _FD_H2 * torch.eye(n, dtype=q.dtype)
        Qp = q.unsqueeze(-2) + E
        Qm = q.unsqueeze(-2) - E
        G = self.gravity_force(torch.cat([Qp, Qm], -2))  # (..., 2n, n)
        H = (G[..., :n, :] - G[..., n:, :]) * (0.5 / _FD_H2)  # H[j, i] = dG_i/dq_j
        dB = -torch.matmul(self.A.T * (self.force_gain * p * self.dropoff).unsqueeze(-2), self.A)
        return dB - torch.diag_embed(self.K.expand_as(q)) - H.transpose(-1, -2)

    def equilibrium(self, p: Tensor, q0: Tensor | None = None, iters: int = 40, tol: float = 1e-11) -> Tensor:
        """The static configuration held by chamber pressures ``p (B, n_ch)`` (Newton)."""
        q = torch.zeros(p.shape[0], self.n, dtype=p.dtype) if q0 is None else q0.clone()
        for _ in range(iters):
            r = self.static_residual(q, p)
            step = torch.linalg.solve(self.static_jacobian(q, p), -r)
            # A trust region keeps early Newton steps on the physical branch.
            scale = torch.clamp(0.02 / step.abs().amax(-1, keepdim=True).clamp_min(1e-300), max=1.0)
            q = q + scale * step
            if float(step.abs().max()) < tol:
                break
        if not bool(torch.isfinite(q).all()):
            raise FloatingPointError("static equilibrium solve diverged")
        return q

    def static_pressures(self, q: Tensor) -> Tensor:
        """The pressures that hold q in equilibrium (needs n_ch == n): ``B(q)^-1 (K q + dV_g/dq)``."""
        rhs = self.K * q + self.gravity_force(q)
        return torch.linalg.solve(self.actuation_matrix(q), rhs.unsqueeze(-1)).squeeze(-1)

    def tip(self, q: Tensor) -> Tensor:
        """Tip position, ``(..., 3)``."""
        return self.points(q)[..., -1, :]


def arc_inverse(tip: Tensor, chamber_radius: float, length0: float) -> Tensor:
    """Exact inverse kinematics of one PCC arc hanging from the origin: tip -> q.

    A circular arc tangent to -z at the origin through ``(r, -h)`` has bending angle
    ``theta = 2 atan2(r, h)`` and length ``L = theta (r^2 + h^2) / (2 r)`` (``-> h`` as
    r -> 0); then ``Delta = theta d`` along the tip's horizontal direction.
    """
    x, y, z = tip[..., 0], tip[..., 1], tip[..., 2]
    r = torch.sqrt(x * x + y * y)
    h = -z
    theta = 2.0 * torch.atan2(r, h)
    # theta / (2 r) -> 1/h as r -> 0, evaluated without the 0/0.
    safe_r = torch.where(r > 1e-12, r, torch.ones_like(r))
    # (A target on the axis above the base is unreachable; clamping keeps it finite.)
    ratio = torch.where(r > 1e-12, theta / (2.0 * safe_r), 1.0 / h.clamp_min(1e-9))
    L = ratio * (r * r + h * h)
    # Delta_x = theta d x / r, i.e. 2 ratio d x (regular at r = 0).
    dxq = 2.0 * ratio * chamber_radius * x
    dyq = 2.0 * ratio * chamber_radius * y
    return torch.stack([dxq, dyq, L - length0], dim=-1)


def arc_angle_and_length(tip: Tensor) -> tuple[Tensor, Tensor]:
    """Bending angle (rad) and arc length (m) of the PCC arc from the origin through ``tip``."""
    x, y, z = tip[..., 0], tip[..., 1], tip[..., 2]
    r = torch.sqrt(x * x + y * y)
    h = -z
    theta = 2.0 * torch.atan2(r, h)
    safe_r = torch.where(r > 1e-12, r, torch.ones_like(r))
    L = torch.where(r > 1e-12, theta / (2.0 * safe_r), 1.0 / h.clamp_min(1e-9)) * (r * r + h * h)
    return theta, L
