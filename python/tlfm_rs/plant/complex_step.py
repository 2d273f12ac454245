"""Complex-step routes of the arm's inertia: ``dB/dq`` (:func:`mass_matrix_derivatives`), the
Coriolis matrix from its Christoffel symbols (:func:`coriolis_matrix`) and ``B(q)`` by quadrature
of the kinetic energy (:func:`mass_matrix_quadrature`, a test oracle); the methods of
:class:`~tlfm_rs.plant.arm.FlexibleArm` with the same names call these."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from tlfm_rs.plant.arm import ArrayLike, FlexibleArm


def _mass_matrix_numpy(arm: FlexibleArm, q: np.ndarray) -> np.ndarray:
    """``B(q)`` with numpy operations only (accepts complex ``q`` for complex-step use)."""
    n, N = arm._n, arm._N
    d1, d2 = q[2 : 2 + n], q[2 + n : N]
    m_r, s2 = arm._consts
    w1e = arm._Phi1 @ d1
    W = arm._v2 @ d2
    psi = q[1] + arm._dPhi1 @ d1
    cp, sp = np.cos(psi), np.sin(psi)
    S = np.zeros((4, 4), dtype=np.result_type(q, float))
    S[0, 0] = d1 @ arm._Mphi1 @ d1 + m_r * w1e * w1e
    S[1, 1] = d2 @ arm._Mphi2 @ d2
    S[0, 1] = S[1, 0] = w1e * (W * cp + s2 * sp)
    S[1, 2] = S[2, 1] = s2 * cp - W * sp
    S[2, 3] = S[3, 2] = cp
    S[0, 3] = S[3, 0] = w1e * sp
    return arm._B0 + arm._U @ S @ arm._U.T


def mass_matrix_derivatives(arm: FlexibleArm, q: ArrayLike) -> np.ndarray:
    """``dB/dq_k`` by complex-step differentiation (exact to rounding), shape (N, N, N).

    Entry ``[k, i, j]`` is ``dB_ij/dq_k``.
    """
    q = arm._check_q(q)
    h = 1e-30
    out = np.empty((arm._N, arm._N, arm._N))
    for k in range(arm._N):
        qc = q.astype(complex)
        qc[k] += 1j * h
        out[k] = _mass_matrix_numpy(arm, qc).imag / h
    return out


def coriolis_matrix(arm: FlexibleArm, q: ArrayLike, qdot: ArrayLike) -> np.ndarray:
    """Coriolis matrix from the Christoffel symbols of ``B``, shape (N, N).

    ``C_ij = sum_k c_ijk q'_k`` with ``c_ijk = (dB_ij/dq_k + dB_ik/dq_j - dB_jk/dq_i)/2``,
    so that ``h = C q'`` and ``B' - 2C`` is skew-symmetric.
    """
    qd = arm._check_q(qdot, "qdot")
    dB = mass_matrix_derivatives(arm, q)  # [k, i, j]
    term1 = np.einsum("kij,k->ij", dB, qd)
    term2 = np.einsum("jik,k->ij", dB, qd)
    term3 = np.einsum("ijk,k->ij", dB, qd)
    return 0.5 * (term1 + term2 - term3)


def _positions(arm: FlexibleArm, q: np.ndarray):
    """Positions (m) of quadrature points, hub 2, payload and the body rotation angles."""
    p = arm._params
    n, N = arm._n, arm._N
    (x1, _), (x2, _) = arm._quad
    d1, d2 = q[2 : 2 + n], q[2 + n : N]
    phi1 = arm._modes[0].shape(x1)
    phi2 = arm._modes[1].shape(x2)
    th1 = q[0]
    c1, s1 = np.cos(th1), np.sin(th1)
    w1 = d1 @ phi1
    pts1 = np.stack([c1 * x1 - s1 * w1, s1 * x1 + c1 * w1])
    w1e = arm._Phi1 @ d1
    r = np.stack([c1 * p.l1 - s1 * w1e, s1 * p.l1 + c1 * w1e])
    gam = th1 + q[1] + arm._dPhi1 @ d1
    cg, sg = np.cos(gam), np.sin(gam)
    w2 = d2 @ phi2
    pts2 = np.stack([r[0] + cg * x2 - sg * w2, r[1] + sg * x2 + cg * w2])
    w2e = arm._Phi2 @ d2
    tip = np.stack([r[0] + cg * p.l2 - sg * w2e, r[1] + sg * p.l2 + cg * w2e])
    ang_p = gam + arm._dPhi2 @ d2
    ang_h2 = gam if p.elbow_inertia == "absolute" else q[1]
    return pts1, pts2, r, tip, th1, ang_h2, ang_p


def mass_matrix_quadrature(arm: FlexibleArm, q: ArrayLike) -> np.ndarray:
    """``B(q)`` from the kinetic energy by Gauss quadrature along each link (test oracle).

    Uses only the position kinematics: each point's velocity Jacobian is obtained by
    complex-step differentiation of its position, and ``B = sum m J^T J`` over link
    quadrature points, the elbow drive and the payload, plus the three body rotations.
    """
    p = arm._params
    q = arm._check_q(q)
    N = arm._N
    h = 1e-30
    (_, w1), (_, w2) = arm._quad
    jac = []
    for k in range(N):
        qc = q.astype(complex)
        qc[k] += 1j * h
        jac.append([np.imag(part) / h for part in _positions(arm, qc)])
    J1 = np.stack([j[0] for j in jac], axis=-1)  # (2, nq, N)
    J2 = np.stack([j[1] for j in jac], axis=-1)
    Jr = np.stack([j[2] for j in jac], axis=-1)  # (2, N)
    Jt = np.stack([j[3] for j in jac], axis=-1)
    Ja = np.array([[j[4] for j in jac], [j[5] for j in jac], [j[6] for j in jac]])
    B = p.rho1 * np.einsum("q,dqi,dqj->ij", w1, J1, J1)
    B += p.rho2 * np.einsum("q,dqi,dqj->ij", w2, J2, J2)
    B += p.m_h2 * Jr.T @ Jr + p.payload * Jt.T @ Jt
    B += p.J_h1 * np.outer(Ja[0], Ja[0]) + p.J_h2 * np.outer(Ja[1], Ja[1])
    B += p.payload_inertia * np.outer(Ja[2], Ja[2])
    return B
