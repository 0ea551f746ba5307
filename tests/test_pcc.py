"""PCC kinematics and Lagrangian dynamics (plugins/robots/pcc.py)."""

from __future__ import annotations

import math

import pytest
import torch

from harness_plugins.robots.pcc import PCCArm, arc_angle_and_length, arc_inverse
from harness_plugins.robots.twins import AM_MODULE, I_SUPPORT_MODULE, am_module

F64 = torch.float64


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _classic_tip(q: torch.Tensor, d: float, L0: float, s: float = 1.0) -> torch.Tensor:
    """The textbook (phi, theta, L) arc, hanging along -z (singular at theta = 0)."""
    dx, dy, dl = q.tolist()
    theta = math.hypot(dx, dy) / d * s
    phi = math.atan2(dy, dx)
    L = (L0 + dl) * s
    r = L / theta * (1 - math.cos(theta))
    return torch.tensor([r * math.cos(phi), r * math.sin(phi), -L / theta * math.sin(theta)], dtype=F64)


def test_points_match_the_classic_constant_curvature_arc() -> None:
    arm = PCCArm([I_SUPPORT_MODULE])
    d, L0 = I_SUPPORT_MODULE.chamber_radius, I_SUPPORT_MODULE.length
    for q in ([0.02, -0.01, 0.03], [-0.05, 0.04, -0.01], [0.0, 0.07, 0.05]):
        qt = torch.tensor(q, dtype=F64)
        X = arm.points(qt)
        for j, s in enumerate(arm.s[0].tolist()):
            assert torch.allclose(X[j], _classic_tip(qt, d, L0, s), atol=1e-12)


def test_constant_curvature_identities() -> None:
    """Every point lies on one circle of radius L/theta tangent to -z at the base; the
    chord to the tip is 2 (L/theta) sin(theta/2)."""
    arm = PCCArm([I_SUPPORT_MODULE])
    d, L0 = I_SUPPORT_MODULE.chamber_radius, I_SUPPORT_MODULE.length
    q = torch.tensor([0.03, 0.02, 0.02], dtype=F64)
    theta = float(q[:2].norm()) / d
    rho = (L0 + 0.02) / theta
    X = arm.points(q)
    u = q[:2] / q[:2].norm()
    centre = torch.tensor([float(u[0]) * rho, float(u[1]) * rho, 0.0], dtype=F64)
    assert torch.allclose((X - centre).norm(dim=-1), torch.full((len(X),), rho, dtype=F64), atol=1e-12)
    assert float(X[-1].norm()) == pytest.approx(2 * rho * math.sin(theta / 2), abs=1e-12)


def test_smooth_through_the_straight_configuration() -> None:
    """No singularity at theta = 0: dx_tip/dDelta_x = L0 / (2 d) there, from both sides."""
    arm = PCCArm([I_SUPPORT_MODULE])
    d, L0 = I_SUPPORT_MODULE.chamber_radius, I_SUPPORT_MODULE.length
    for h in (1e-4, 1e-7):
        e = torch.tensor([h, 0.0, 0.0], dtype=F64)
        slope = (arm.tip(e) - arm.tip(-e))[0] / (2 * h)
        assert float(slope) == pytest.approx(L0 / (2 * d), rel=1e-6)
    assert bool(torch.isfinite(arm.points(torch.zeros(3, dtype=F64))).all())


def test_end_rotation_is_a_rotation_and_chains_into_one_arc() -> None:
    """Two equal modules with equal q form one arc of twice the length (same curvature)."""
    mod = am_module(4e-5, 1.0, 1.0, 1.0)
    two = PCCArm([mod, mod])
    long = PCCArm([type(mod)(**{**mod.__dict__, "length": 2 * mod.length})])
    q = torch.tensor([0.025, -0.04, 0.03], dtype=F64)
    R = two._end_rotation(
        q[0],
        q[1],
        torch.sinc(q[:2].norm() / mod.chamber_radius / math.pi) / mod.chamber_radius,
        0.5 * torch.sinc(q[:2].norm() / mod.chamber_radius / 2 / math.pi) ** 2 / mod.chamber_radius**2,
    )
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=F64), atol=1e-12)
    assert float(torch.linalg.det(R)) == pytest.approx(1.0, abs=1e-12)
    tip2 = two.tip(torch.cat([q, q]))
    tip1 = long.tip(torch.tensor([2 * q[0], 2 * q[1], 2 * q[2]], dtype=F64))
    assert torch.allclose(tip2, tip1, atol=1e-12)


def test_arc_inverse_round_trip() -> None:
    arm = PCCArm([I_SUPPORT_MODULE])
    d, L0 = I_SUPPORT_MODULE.chamber_radius, I_SUPPORT_MODULE.length
    g = torch.Generator().manual_seed(0)
    q = (torch.rand(50, 3, generator=g, dtype=F64) - 0.5) * torch.tensor([0.12, 0.12, 0.08], dtype=F64)
    q[0] = torch.tensor([0.0, 0.0, 0.01])
    back = arc_inverse(arm.tip(q), d, L0)
    assert torch.allclose(back, q, atol=1e-10)
    theta, length = arc_angle_and_length(arm.tip(q))
    assert torch.allclose(length, L0 + q[:, 2], atol=1e-10)
    assert torch.allclose(theta, q[:, :2].norm(dim=-1) / d, atol=1e-9)


def test_mass_matrix_is_symmetric_positive_definite() -> None:
    arm = PCCArm([AM_MODULE, AM_MODULE])
    q = torch.tensor([[0.02, -0.01, 0.03, -0.04, 0.02, 0.01]], dtype=F64)
    M, _, _ = arm.dynamics(q, torch.zeros_like(q))
    assert torch.allclose(M, M.transpose(1, 2), atol=1e-12)
    assert float(torch.linalg.eigvalsh(M).min()) > 0


def _free_run(arm: PCCArm, q: torch.Tensor, h: float, steps: int) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    v = torch.zeros_like(q)
    p = torch.zeros(q.shape[0], arm.n_chambers, dtype=F64)
    energies = [float(arm.energy(q, v))]
    dv = torch.zeros_like(q)
    for _ in range(steps):
        q, v, dv = arm.substep(q, v, p, h, dv)
        energies.append(float(arm.energy(q, v)))
    return q, v, energies


@pytest.mark.slow
@pytest.mark.parametrize("n_modules", [1, 2])
def test_energy_is_conserved_without_damping(n_modules: int) -> None:
    """Damping and actuation off, released bent (Coriolis terms active): the total energy
    stays within 0.3 % of the energy that sloshes around, and the error is second order."""
    mod = I_SUPPORT_MODULE if n_modules == 1 else am_module(4.4e-5, 1.0, 0.0, 0.0)
    arm = PCCArm([mod] * n_modules, damping_scale=0.0)
    q0 = torch.tensor([[0.04, -0.02, 0.02] * n_modules], dtype=F64)
    rest = arm.equilibrium(torch.zeros(1, arm.n_chambers, dtype=F64))
    swing = float(arm.energy(q0, torch.zeros_like(q0)) - arm.energy(rest, torch.zeros_like(rest)))
    assert swing > 0.01
    devs = []
    for h in (1e-3, 5e-4):
        _, _, E = _free_run(arm, q0, h, int(round(0.5 / h)))
        devs.append(max(abs(e - E[0]) for e in E))
    assert devs[1] < 3e-3 * swing
    assert devs[0] / devs[1] > 3.0  # halving h divides the error by ~4


def test_damped_motion_settles_at_the_static_equilibrium() -> None:
    arm = PCCArm([I_SUPPORT_MODULE])
    p = torch.tensor([[3e4, 0.0, 1e4]], dtype=F64)
    q_eq = arm.equilibrium(p)
    assert float(arm.static_residual(q_eq, p).abs().max()) < 1e-8
    q, v = torch.zeros(1, 3, dtype=F64), torch.zeros(1, 3, dtype=F64)
    dv = torch.zeros_like(q)
    for _ in range(400):  # 8 s at 20 ms
        q, v, dv = arm.substep(q, v, p, 0.02, dv)
    assert torch.allclose(q, q_eq, atol=1e-7)


def test_gravity_force_is_the_gradient_of_the_potential() -> None:
    arm = PCCArm([AM_MODULE, AM_MODULE])
    q = torch.tensor([[0.02, -0.01, 0.03, -0.04, 0.02, 0.01]], dtype=F64)
    _, f, X = arm.dynamics(q, torch.zeros_like(q))  # with qdot = 0, f = dV_g/dq
    assert torch.allclose(f, arm.gravity_force(q), atol=1e-7)


def test_the_force_drop_off_term_is_consistent_in_statics_and_dynamics() -> None:
    """beta (``Module.dropoff``, 0 on the shipped arms) lowers the force as a chamber
    extends; the equilibrium, the explicit pressures and the static Jacobian agree on it."""
    from dataclasses import replace

    arm = PCCArm([replace(I_SUPPORT_MODULE, dropoff=0.8)])
    p = torch.tensor([[3e4, 0.0, 1e4], [2e4, 2e4, 2e4]], dtype=F64)
    q = arm.equilibrium(p)
    assert float(arm.static_residual(q, p).abs().max()) < 1e-8
    assert torch.allclose(arm.static_pressures(q), p, atol=1e-3)  # the inverse holds the same point (Pa)
    stiff = PCCArm([I_SUPPORT_MODULE]).equilibrium(p)
    assert float(q[1, 2]) < float(stiff[1, 2])  # the drop-off resists extension
    h = 1e-6
    J = arm.static_jacobian(q[:1], p[:1])[0]
    for i in range(3):
        e = torch.zeros(1, 3, dtype=F64)
        e[0, i] = h
        fd = (arm.static_residual(q[:1] + e, p[:1]) - arm.static_residual(q[:1] - e, p[:1]))[0] / (2 * h)
        assert torch.allclose(J[:, i], fd, atol=1e-4 * float(J.abs().max()))
