"""The closed-form dynamics of :class:`~tlfm_rs.plant.arm.FlexibleArm`: its blocks and the
reference evaluation of one state derivative.

Kinetic energy
--------------
With ``omega1 = theta1'``, the absolute angle of link 2's base ``gamma = theta1 + theta2 +
w1'(l1)``, ``b = l1 theta1' + w1(l1)'`` and ``nu = sum_j v_j delta_2j'`` (``v_j`` the first
moment of mode ``j`` of link 2 including the payload), the kinetic energy splits exactly into a
constant quadratic form and a configuration-dependent part

    2T = q'^T B0 q' + z^T S(q) z,    z = U^T q' = [omega1, gamma', b, nu],

where ``U`` is a constant ``N x 4`` matrix and the six non-zero entries of the symmetric 4 x 4
``S(q)`` depend on five scalars only: the tip deflection ``w1(l1)`` and slope-corrected elbow
angle ``psi = theta2 + w1'(l1)`` of link 1, the first moment ``W = sum_j v_j delta_2j`` and the
mass-weighted squared norms ``Q_i = delta_i^T M_i delta_i`` of both links.  Hence
``B(q) = B0 + U S(q) U^T`` (the production route, closed form in the style of De Luca &
Siciliano 1991) and ``h = U S'(q, q') z - dT/dq`` follows from the exact derivatives of those
five scalars: this is the Christoffel-symbol term ``C(q, q') q'`` without hand-written symbols.
:meth:`FlexibleArm.mass_matrix_quadrature` recomputes ``B`` from the position kinematics alone
(Gauss quadrature along each link, complex-step Jacobians) as an independent oracle.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import lapack

from tlfm_rs.plant import rk4
from tlfm_rs.plant.modes import _gauss, clamped_mass_modes

if TYPE_CHECKING:
    from tlfm_rs.params import PlantParams
    from tlfm_rs.plant.arm import FlexibleArm

__all__ = ["build", "terms"]


def build(arm: FlexibleArm, params: PlantParams) -> None:
    """Compute the modes and every configuration-independent block."""
    p = params
    n, N = arm._n, arm._N
    (M1, J1), (M2, J2) = p.tip_loads
    m1, m2 = p.link_masses
    modes1 = clamped_mass_modes(p.l1, p.EI1, p.rho1, M1, J1, n)
    modes2 = clamped_mass_modes(p.l2, p.EI2, p.rho2, M2, J2, n)
    arm._params = p
    arm._modes = (modes1, modes2)

    nq = 24 + 12 * n
    x1, w1 = _gauss(p.l1, nq)
    x2, w2 = _gauss(p.l2, nq)
    arm._quad = ((x1, w1), (x2, w2))
    phi1, phi2 = modes1.shape(x1), modes2.shape(x2)
    Phi1 = modes1.shape([p.l1])[:, 0]
    dPhi1 = modes1.shape([p.l1], 1)[:, 0]
    Phi2 = modes2.shape([p.l2])[:, 0]
    dPhi2 = modes2.shape([p.l2], 1)[:, 0]
    arm._Phi1, arm._dPhi1, arm._Phi2, arm._dPhi2 = Phi1, dPhi1, Phi2, dPhi2

    Mp, Jp = p.payload, p.payload_inertia
    # modal integrals of link 1 (its own mass only)
    Mphi1 = p.rho1 * (phi1 * w1) @ phi1.T
    u1 = p.rho1 * (phi1 @ (w1 * x1))
    # link 2 with the payload as a point mass at its tip (measure mu2)
    Mphi2 = p.rho2 * (phi2 * w2) @ phi2.T + Mp * np.outer(Phi2, Phi2)
    u2 = p.rho2 * (phi2 @ (w2 * x2)) + Mp * p.l2 * Phi2
    v2 = p.rho2 * (phi2 @ w2) + Mp * Phi2
    I1 = p.rho1 * p.l1**3 / 3.0
    m2mu = m2 + Mp
    s2 = p.rho2 * p.l2**2 / 2.0 + Mp * p.l2
    I2 = p.rho2 * p.l2**3 / 3.0 + Mp * p.l2**2
    m_r = p.m_h2 + m2mu
    arm._Mphi1, arm._Mphi2, arm._v2 = Mphi1, Mphi2, v2
    arm._consts = (m_r, s2)

    i1 = slice(2, 2 + n)
    i2 = slice(2 + n, 2 + 2 * n)
    arm._i1, arm._i2 = i1, i2

    def vec(theta1=0.0, theta2=0.0, d1=None, d2=None) -> np.ndarray:
        out = np.zeros(N)
        out[0], out[1] = theta1, theta2
        if d1 is not None:
            out[i1] = d1
        if d2 is not None:
            out[i2] = d2
        return out

    e1 = vec(1.0)
    g = vec(1.0, 1.0, d1=dPhi1)
    bvec = vec(p.l1, d1=Phi1)
    V2 = vec(d2=v2)
    U1 = vec(d1=u1)
    U2 = vec(d2=u2)
    gp = vec(1.0, 1.0, d1=dPhi1, d2=dPhi2)

    B0 = (p.J_h1 + I1) * np.outer(e1, e1)
    B0 += np.outer(e1, U1) + np.outer(U1, e1)
    B0[i1, i1] += Mphi1
    B0 += m_r * np.outer(bvec, bvec)
    e2 = vec(0.0, 1.0)
    if p.elbow_inertia == "absolute":
        B0 += (I2 + p.J_h2) * np.outer(g, g)
    else:  # reflected rotor inertia on the joint rate theta2'
        B0 += I2 * np.outer(g, g) + p.J_h2 * np.outer(e2, e2)
    B0 += np.outer(g, U2) + np.outer(U2, g)
    B0[i2, i2] += Mphi2
    B0 += Jp * np.outer(gp, gp)
    arm._B0 = B0
    U = np.column_stack([e1, g, bvec, V2])
    arm._U = U
    # B = B0 + sum_k S_k * (u_a u_b^T + u_b u_a^T)  (u_a u_a^T on the diagonal)
    pairs = ((0, 0), (1, 1), (0, 1), (1, 2), (2, 3), (0, 3))
    cols = []
    for a, b in pairs:
        blk = np.outer(U[:, a], U[:, b])
        if a != b:
            blk = blk + blk.T
        cols.append(blk.ravel())
    arm._Smap = np.column_stack(cols)  # (N*N, 6)
    arm._B0flat = B0.ravel().copy()

    # stiffness (by quadrature of the bending energy) and damping
    K = np.zeros((N, N))
    K[i1, i1] = p.EI1 * (modes1.shape(x1, 2) * w1) @ modes1.shape(x1, 2).T
    K[i2, i2] = p.EI2 * (modes2.shape(x2, 2) * w2) @ modes2.shape(x2, 2).T
    D = np.zeros((N, N))
    D[0, 0], D[1, 1] = p.hub_damping1, p.hub_damping2
    D[i1, i1] = np.diag(2.0 * p.damping_ratio * modes1.omega * m1)
    D[i2, i2] = np.diag(2.0 * p.damping_ratio * modes2.omega * m2)
    arm._K, arm._D = K, D

    # one matrix maps the state to every linear scalar the dynamics need, then -(K q + D q')
    z = np.zeros(2 * N)

    def srow(q_part=None, v_part=None) -> np.ndarray:
        out = z.copy()
        if q_part is not None:
            out[:N] = q_part
        if v_part is not None:
            out[N:] = v_part
        return out

    rows = [
        srow(q_part=vec(d1=Phi1)),  # 0 w1e = w1(l1)
        srow(q_part=vec(d2=v2)),  # 1 W
        srow(q_part=vec(0.0, 1.0, d1=dPhi1)),  # 2 psi
        srow(v_part=e1),  # 3 omega1
        srow(v_part=g),  # 4 gamma'
        srow(v_part=bvec),  # 5 b
        srow(v_part=V2),  # 6 nu
        srow(v_part=vec(d1=Phi1)),  # 7 eta = w1(l1)'
        srow(v_part=vec(0.0, 1.0, d1=dPhi1)),  # 8 psi'
    ]
    for j in range(n):  # y1 = Mphi1 delta1
        rows.append(srow(q_part=vec(d1=Mphi1[j])))
    for j in range(n):  # y2 = Mphi2 delta2
        rows.append(srow(q_part=vec(d2=Mphi2[j])))
    arm._n_lin = len(rows)
    lin = np.vstack(rows)
    kd = -np.hstack([K, D])
    arm._L = np.vstack([lin, kd])
    # generalised-force map: rhs = -(Kq + Dq') + R @ coef
    rcols = [vec(1.0), vec(0.0, 1.0)]
    rcols += [-U[:, k] for k in range(4)]
    rcols += [vec(d1=Phi1), vec(d2=v2), vec(0.0, 1.0, d1=dPhi1)]
    for j in range(n):
        rcols.append(np.eye(N)[2 + j])
    for j in range(n):
        rcols.append(np.eye(N)[2 + n + j])
    arm._R = np.column_stack(rcols)
    arm._lapack_posv = lapack.dposv
    arm._lengths = np.array([p.l1, p.l2])
    arm._rk4, arm._deriv_into = rk4.step_path(arm)
    # the read-outs of the current state as products with the state [q, q']:
    # tip deflections; tip angles; theta1, gamma, w1(l1), w2(l2) for the tip position
    z2 = np.zeros(N)
    arm._T_defl = np.vstack([np.r_[vec(d1=Phi1), z2], np.r_[vec(d2=Phi2), z2]])
    arm._T_tip = np.vstack(
        [np.r_[vec(1.0, d1=Phi1 / p.l1), z2], np.r_[vec(0.0, 1.0, d2=Phi2 / p.l2), z2]]
    )
    arm._T_pos = np.vstack([np.r_[vec(1.0), z2], np.r_[g, z2], arm._T_defl])


def terms(arm: FlexibleArm, x: np.ndarray, tau1: float, tau2: float) -> tuple[list, np.ndarray]:
    """Entries of S(q) and the right-hand side ``tau - h - Kq - Dq'`` for state ``x``."""
    n = arm._n
    out = arm._L @ x
    lin = out.tolist()
    xs = x.tolist()
    w1e, W, psi, om1, gam, b, nu, eta, psid = lin[:9]
    y1 = lin[9 : 9 + n]
    y2 = lin[9 + n : 9 + 2 * n]
    N = arm._N
    d1 = xs[2 : 2 + n]
    d2 = xs[2 + n : N]
    dd1 = xs[N + 2 : N + 2 + n]
    dd2 = xs[N + 2 + n : 2 * N]
    Q1 = Q2 = Q1d = Q2d = 0.0
    for j in range(n):
        Q1 += d1[j] * y1[j]
        Q2 += d2[j] * y2[j]
        Q1d += dd1[j] * y1[j]
        Q2d += dd2[j] * y2[j]
    Q1d *= 2.0
    Q2d *= 2.0
    m_r, s2 = arm._consts
    cp, sp = math.cos(psi), math.sin(psi)
    a = W * cp + s2 * sp  # d/dw1e of S01
    c12 = s2 * cp - W * sp  # S12 (= d a / d psi)
    d12 = s2 * sp + W * cp  # -dS12/dpsi
    S = [Q1 + m_r * w1e * w1e, Q2, w1e * a, c12, cp, w1e * sp]
    # time derivatives of S
    Sd00 = Q1d + 2.0 * m_r * w1e * eta
    Sd11 = Q2d
    Sd01 = eta * a + w1e * (nu * cp + c12 * psid)
    Sd12 = -d12 * psid - nu * sp
    Sd23 = -sp * psid
    Sd03 = eta * sp + w1e * cp * psid
    p0 = Sd00 * om1 + Sd01 * gam + Sd03 * nu
    p1 = Sd01 * om1 + Sd11 * gam + Sd12 * b
    p2 = Sd12 * gam + Sd23 * nu
    p3 = Sd03 * om1 + Sd23 * b
    # partial derivatives of T with respect to w1e, W, psi (Q1, Q2 enter through y1, y2)
    og = om1 * gam
    bg = b * gam
    Tw = m_r * w1e * om1 * om1 + a * og + sp * om1 * nu
    TW = w1e * cp * og - sp * bg
    Tpsi = w1e * c12 * og - d12 * bg - sp * b * nu + w1e * cp * om1 * nu
    om2 = om1 * om1
    gm2 = gam * gam
    coef = [tau1, tau2, p0, p1, p2, p3, Tw, TW, Tpsi]
    coef += [om2 * v for v in y1]
    coef += [gm2 * v for v in y2]
    rhs = out[arm._n_lin :] + arm._R @ np.array(coef)
    return S, rhs
