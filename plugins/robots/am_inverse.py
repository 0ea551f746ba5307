r"""The AM-I-Support's static inverse: the smallest pressures that hold a tip point still.

Six chambers and a 3D target leave the inverse redundant; the documented choice is the
smallest pressures, ``min sum p_j^2`` over the equilibria ``q`` with ``tip(q) = x`` and
``0 <= p(q) <= p_high``. The pressures are explicit in q, ``p(q) = B(q)^-1 (K q +
dV_g/dq)``, and ``dp/dq`` is invertible on the arm, so each Gauss-Newton iteration
linearises both ``p`` and the tip in q and solves, in pressure space, the convex QP
``min |y|^2`` s.t. ``J_x (dp/dq)^-1 (y - p) = x - tip`` and ``0 <= y <= 1`` exactly (a
small active-set loop: with an identity Hessian each active set has a closed form);
then ``q += (dp/dq)^-1 (y - p)``, inside a trust region, accepted on a penalty merit,
and pulled back onto ``tip(q) = x``. Five starts (the bending split equally between the
modules, mostly proximal, mostly distal, two S-shapes) run batched and the best wins.
"""

from __future__ import annotations

import torch

from harness_plugins.robots.pcc import PCCArm, arc_inverse

Tensor = torch.Tensor
_F64 = torch.float64

# Bending split between the proximal and distal module of each start (1 = all proximal);
# the S-shapes (-0.4, 1.4) reach points near the axis that a C-shaped arm cannot hold with
# positive pressures.
_SPLITS = (0.5, 0.8, 0.2, -0.4, 1.4)
_HFD = 1e-5  # m, central-difference step of the Jacobians in q


def _restore(arm: PCCArm, q: Tensor, x: Tensor, steps: int = 2) -> Tensor:
    """Minimum-norm Newton steps of ``q (M, n)`` back onto ``tip(q) = x``."""
    n = arm.n
    E = _HFD * torch.eye(n, dtype=_F64)
    eye3 = torch.eye(3, dtype=_F64)
    for _ in range(steps):
        Qs = torch.cat([q.unsqueeze(1), q.unsqueeze(1) + E, q.unsqueeze(1) - E], 1)
        tips = arm.tip(Qs)
        Jx = ((tips[:, 1 : n + 1] - tips[:, n + 1 :]) / (2 * _HFD)).transpose(1, 2)
        c = (tips[:, 0] - x).unsqueeze(-1)
        JJ = Jx @ Jx.transpose(1, 2) + 1e-12 * eye3
        step = -torch.matmul(Jx.transpose(1, 2), torch.linalg.solve(JJ, c)).squeeze(-1)
        q = q + step * torch.clamp(0.05 / step.abs().amax(-1, keepdim=True).clamp_min(1e-300), max=1.0)
    return q


def _merit(p: Tensor) -> Tensor:
    """The objective plus a stiff penalty on bound violations (pressures normalised to [0, 1])."""
    return (p * p).sum(-1) + 1e4 * ((-p).clamp_min(0) ** 2 + (p - 1.0).clamp_min(0) ** 2).sum(-1)


def _starts(x: Tensor, length: float, chamber_radius: float) -> Tensor:
    """One start per bending split, each meeting the tip exactly or nearly (``(S*M, n)``)."""
    q1 = arc_inverse(x, chamber_radius, length) * 0.5  # two equal halves of one arc: exact tip
    # Unreachable targets (beyond any sensible arc) start from a sane configuration.
    lim = torch.tensor([3.0 * chamber_radius, 3.0 * chamber_radius, 0.6 * length / 2], dtype=_F64)
    q1 = torch.maximum(torch.minimum(q1, lim), -lim)
    starts = []
    for lam in _SPLITS:
        qs = torch.cat([q1 * 2.0, q1 * 2.0], -1)
        qs[:, 0:2] *= lam
        qs[:, 3:5] *= 1.0 - lam
        qs[:, 2] = q1[:, 2]
        qs[:, 5] = q1[:, 2]
        starts.append(qs)
    return torch.cat(starts)


def smallest_pressures(arm: PCCArm, x: Tensor, p_high: float, iters: int = 12) -> Tensor:
    """Pressures ``(M, 6)`` (Pa) of the smallest-pressure equilibrium holding each tip ``x (M, 3)``.

    ``arm`` is a two-module arm; ``p_high`` the upper pressure bound. It meets the tip to
    ~1e-12 m for almost every reachable point and is a local minimiser.
    """
    n = arm.n
    length = sum(m.length for m in arm.modules)
    d = arm.modules[0].chamber_radius
    E = _HFD * torch.eye(n, dtype=_F64)
    eye_n = torch.eye(n, dtype=_F64)
    M0 = len(x)
    x = torch.cat([x] * len(_SPLITS))
    q = _restore(arm, _starts(x[:M0], length, d), x, steps=6)
    trust = torch.full((len(x), 1), 0.02, dtype=_F64)
    f = _merit(arm.static_pressures(q) / p_high)
    for _ in range(iters):
        Qs = torch.cat([q.unsqueeze(1), q.unsqueeze(1) + E, q.unsqueeze(1) - E], 1)
        P = arm.static_pressures(Qs) / p_high  # (M, 2n+1, n_ch), normalised to [0, 1]
        tips = arm.tip(Qs)
        p0 = P[:, 0]
        Jp = ((P[:, 1 : n + 1] - P[:, n + 1 :]) / (2 * _HFD)).transpose(1, 2)  # (M, n_ch, n)
        Jx = ((tips[:, 1 : n + 1] - tips[:, n + 1 :]) / (2 * _HFD)).transpose(1, 2)  # (M, 3, n)
        # Tip Jacobian with respect to the pressures: J = Jx (dp/dq)^-1.
        Jp = Jp + 1e-9 * eye_n  # dp/dq is regular on the arm; this only guards degenerate targets
        J = torch.linalg.solve(Jp.transpose(1, 2), Jx.transpose(1, 2)).transpose(1, 2)  # (M, 3, n_ch)
        b = torch.matmul(J, p0.unsqueeze(-1)).squeeze(-1) - (tips[:, 0] - x)  # J y = b
        y = box_min_norm(J, b)
        dq = torch.linalg.solve(Jp, (y - p0).unsqueeze(-1)).squeeze(-1)
        scale = torch.clamp(trust / dq.abs().amax(-1, keepdim=True).clamp_min(1e-300), max=1.0)
        q_try = _restore(arm, q + scale * dq, x)
        f_try = _merit(arm.static_pressures(q_try) / p_high)
        ok = (f_try <= f + 1e-12).unsqueeze(-1)
        q = torch.where(ok, q_try, q)
        f = torch.where(ok.squeeze(-1), f_try, f)
        trust = torch.where(ok, (trust * 1.5).clamp(max=0.05), trust * 0.3)
    miss = (arm.tip(q) - x).norm(dim=-1)
    f = torch.where(miss < 1e-9, f, f + 1e12)  # a start that never met the tip loses
    best = f.reshape(len(_SPLITS), M0).argmin(0)
    q = q.reshape(len(_SPLITS), M0, n)[best, torch.arange(M0)]
    if not bool(torch.isfinite(q).all()):
        raise FloatingPointError("am-i-support static inverse diverged")
    return arm.static_pressures(q)


def box_min_norm(J: Tensor, b: Tensor, rounds: int = 8) -> Tensor:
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
