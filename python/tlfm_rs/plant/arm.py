"""Assumed-modes model of a planar two-link flexible manipulator (the simulated plant).

Generalised coordinates ``q = [theta1, theta2, delta_11 .. delta_1n, delta_21 .. delta_2n]``:
joint angles (rad) and modal coordinates (m, since the mode shapes are dimensionless in the
normalisation used here).  Link ``i`` bends as ``w_i(x, t) = sum_j phi_ij(x) delta_ij(t)`` in a
frame clamped to its hub; the frame of link 2 is rotated by the tip slope of link 1.  The
equations of motion (horizontal plane, no gravity) are

    B(q) q'' + h(q, q') + K q + D q' = [tau1, tau2, 0, ..., 0]^T.

Mode shapes are clamped-mass eigenfunctions (tip mass and rotary inertia) normalised with the
tip loads included, so that ``K = diag(0, 0, omega_ij^2 m_i)``.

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
from collections.abc import Sequence
from typing import Any, Callable, Union

import numpy as np
from scipy.linalg import lapack

from tlfm_rs._validate import integer, real
from tlfm_rs.errors import (
    NonFiniteError,
    SettingError,
    ShapeError,
    TlfmError,
)
from tlfm_rs.params import PlantParams
from tlfm_rs.plant import complex_step, linear, rk4
from tlfm_rs.plant.modes import ClampedMassModes, _gauss, clamped_mass_modes
from tlfm_rs.plant.statics import DeflectionFloor, solve_quasi_static

#: Largest payload (kg) the plant model accepts, in :class:`FlexibleArm` and
#: :meth:`FlexibleArm.set_payload`: about 20 times the Quanser rig's heavy 0.457 kg payload,
#: far beyond the small-deflection regime the assumed-modes model describes.
MAX_PAYLOAD_KG = 10.0

__all__ = [
    "MAX_PAYLOAD_KG",
    "DeflectionFloor",
    "FlexibleArm",
    "quasi_static_deflection",
]

ArrayLike = Union[np.ndarray, Sequence[float]]


# ====================================================================== the plant
class FlexibleArm:
    """Two-link flexible manipulator by the assumed-modes method, integrated with fixed-step RK4.

    Parameters
    ----------
    params : PlantParams, optional
        Physical parameters; default :meth:`PlantParams.quanser_2dsfl` (0.157 kg payload).
    modes_per_link : int
        Number ``n`` of clamped-mass modes per link (1..6); the state has ``N = 2 + 2n``
        generalised coordinates.

    Notes
    -----
    Link 1 is clamped to hub 1 (inertia ``J_h1``).  Its tip carries the elbow drive (point
    mass ``m_h2``) whose frame turns with the tip slope of link 1; link 2 is clamped to it and
    carries the payload (``Mp``, ``Jp``) at its tip.  The elbow inertia ``J_h2`` turns with the
    joint rate ``theta2'`` (geared drive, reflected rotor) or with link 2's base (direct-drive
    hub), see :attr:`PlantParams.elbow_inertia`.  Deflections are small
    (no foreshortening), but the kinematics are otherwise exact: the rotation by
    ``theta2 + w1'(l1)`` is not linearised and the quadratic deflection terms of the kinetic
    energy are kept.  Structural damping is modal, ``D = diag(b1, b2, 2 zeta omega_ij m_i)``.
    """

    def __init__(self, params: PlantParams | None = None, modes_per_link: int = 2) -> None:
        if params is None:
            params = PlantParams.quanser_2dsfl()
        if not isinstance(params, PlantParams):
            raise SettingError(f"params must be a PlantParams, got {type(params).__name__}")
        n = int(modes_per_link)
        if n != modes_per_link or not 1 <= n <= 6:
            raise SettingError(f"modes_per_link must be an integer in 1..6, got {modes_per_link}")
        self._n = n
        self._N = 2 + 2 * n
        self.__dict__.update(self._checked_build(params))
        self._x = np.zeros(2 * self._N)
        self._t = 0.0

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_lapack_posv", None)  # a LAPACK routine: looked up again on unpickling
        state.pop("_rk4", None)  # the step path's closures: made again on unpickling
        state.pop("_deriv_into", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lapack_posv = lapack.dposv
        if "_T_pos" not in state:  # pickled before the read-outs had their own maps
            self.__dict__.update(self._checked_build(self._params))
        self._rk4, self._deriv_into = rk4.step_path(self)

    # ------------------------------------------------------------------ construction
    def _checked_build(self, params: PlantParams) -> dict:
        """Build every block for ``params`` on a scratch object and return its attributes.

        Nothing of ``self`` changes, so a failure leaves the arm as it was.

        Raises
        ------
        SettingError
            If the payload is outside ``0 .. MAX_PAYLOAD_KG`` kg, or the parameters give a
            model that cannot be computed or is not finite (e.g. a 1e300 m link).
        """
        if not params.payload <= MAX_PAYLOAD_KG:
            raise SettingError(
                f"payload {params.payload:g} kg is outside the supported range "
                f"0-{MAX_PAYLOAD_KG:g} kg"
            )
        scratch = object.__new__(type(self))
        scratch._n, scratch._N = self._n, self._N
        try:
            with np.errstate(all="ignore"):
                scratch._build(params)
        except TlfmError:
            raise
        except (ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
            raise SettingError(
                f"the plant model cannot be computed from these PlantParams "
                f"({type(exc).__name__}: {exc}); a length, rigidity, density, mass or inertia "
                "is far outside the physical range"
            ) from None
        for name, value in scratch.__dict__.items():
            if (
                isinstance(value, np.ndarray)
                and value.dtype.kind == "f"
                and not np.all(np.isfinite(value))
            ):
                raise SettingError(
                    f"the plant model is not finite for these PlantParams ({name} holds NaN "
                    "or infinity); a length, rigidity, density, mass or inertia is far "
                    "outside the physical range"
                )
        return scratch.__dict__

    def _build(self, params: PlantParams) -> None:
        """Compute the modes and every configuration-independent block."""
        p = params
        n, N = self._n, self._N
        (M1, J1), (M2, J2) = p.tip_loads
        m1, m2 = p.link_masses
        modes1 = clamped_mass_modes(p.l1, p.EI1, p.rho1, M1, J1, n)
        modes2 = clamped_mass_modes(p.l2, p.EI2, p.rho2, M2, J2, n)
        self._params = p
        self._modes = (modes1, modes2)

        nq = 24 + 12 * n
        x1, w1 = _gauss(p.l1, nq)
        x2, w2 = _gauss(p.l2, nq)
        self._quad = ((x1, w1), (x2, w2))
        phi1, phi2 = modes1.shape(x1), modes2.shape(x2)
        Phi1 = modes1.shape([p.l1])[:, 0]
        dPhi1 = modes1.shape([p.l1], 1)[:, 0]
        Phi2 = modes2.shape([p.l2])[:, 0]
        dPhi2 = modes2.shape([p.l2], 1)[:, 0]
        self._Phi1, self._dPhi1, self._Phi2, self._dPhi2 = Phi1, dPhi1, Phi2, dPhi2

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
        self._Mphi1, self._Mphi2, self._v2 = Mphi1, Mphi2, v2
        self._consts = (m_r, s2)

        i1 = slice(2, 2 + n)
        i2 = slice(2 + n, 2 + 2 * n)
        self._i1, self._i2 = i1, i2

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
        self._B0 = B0
        U = np.column_stack([e1, g, bvec, V2])
        self._U = U
        # B = B0 + sum_k S_k * (u_a u_b^T + u_b u_a^T)  (u_a u_a^T on the diagonal)
        pairs = ((0, 0), (1, 1), (0, 1), (1, 2), (2, 3), (0, 3))
        cols = []
        for a, b in pairs:
            blk = np.outer(U[:, a], U[:, b])
            if a != b:
                blk = blk + blk.T
            cols.append(blk.ravel())
        self._Smap = np.column_stack(cols)  # (N*N, 6)
        self._B0flat = B0.ravel().copy()

        # stiffness (by quadrature of the bending energy) and damping
        K = np.zeros((N, N))
        K[i1, i1] = p.EI1 * (modes1.shape(x1, 2) * w1) @ modes1.shape(x1, 2).T
        K[i2, i2] = p.EI2 * (modes2.shape(x2, 2) * w2) @ modes2.shape(x2, 2).T
        D = np.zeros((N, N))
        D[0, 0], D[1, 1] = p.hub_damping1, p.hub_damping2
        D[i1, i1] = np.diag(2.0 * p.damping_ratio * modes1.omega * m1)
        D[i2, i2] = np.diag(2.0 * p.damping_ratio * modes2.omega * m2)
        self._K, self._D = K, D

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
        self._n_lin = len(rows)
        lin = np.vstack(rows)
        kd = -np.hstack([K, D])
        self._L = np.vstack([lin, kd])
        # generalised-force map: rhs = -(Kq + Dq') + R @ coef
        rcols = [vec(1.0), vec(0.0, 1.0)]
        rcols += [-U[:, k] for k in range(4)]
        rcols += [vec(d1=Phi1), vec(d2=v2), vec(0.0, 1.0, d1=dPhi1)]
        for j in range(n):
            rcols.append(np.eye(N)[2 + j])
        for j in range(n):
            rcols.append(np.eye(N)[2 + n + j])
        self._R = np.column_stack(rcols)
        self._lapack_posv = lapack.dposv
        self._lengths = np.array([p.l1, p.l2])
        self._rk4, self._deriv_into = rk4.step_path(self)
        # the read-outs of the current state as products with the state [q, q']:
        # tip deflections; tip angles; theta1, gamma, w1(l1), w2(l2) for the tip position
        z2 = np.zeros(N)
        self._T_defl = np.vstack([np.r_[vec(d1=Phi1), z2], np.r_[vec(d2=Phi2), z2]])
        self._T_tip = np.vstack(
            [np.r_[vec(1.0, d1=Phi1 / p.l1), z2], np.r_[vec(0.0, 1.0, d2=Phi2 / p.l2), z2]]
        )
        self._T_pos = np.vstack([np.r_[vec(1.0), z2], np.r_[g, z2], self._T_defl])

    # ------------------------------------------------------------------ core evaluation
    def _terms(self, x: np.ndarray, tau1: float, tau2: float) -> tuple[list, np.ndarray]:
        """Entries of S(q) and the right-hand side ``tau - h - Kq - Dq'`` for state ``x``."""
        n = self._n
        out = self._L @ x
        lin = out.tolist()
        xs = x.tolist()
        w1e, W, psi, om1, gam, b, nu, eta, psid = lin[:9]
        y1 = lin[9 : 9 + n]
        y2 = lin[9 + n : 9 + 2 * n]
        N = self._N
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
        m_r, s2 = self._consts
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
        rhs = out[self._n_lin :] + self._R @ np.array(coef)
        return S, rhs

    def _mass(self, S: list) -> np.ndarray:
        N = self._N
        return (self._B0flat + self._Smap @ np.array(S)).reshape(N, N)

    def _deriv(self, x: np.ndarray, tau1: float, tau2: float) -> np.ndarray:
        """State derivative ``[q', q'']`` (RK4 right-hand side; the reference form)."""
        S, rhs = self._terms(x, tau1, tau2)
        B = self._mass(S)
        _, qdd, info = self._lapack_posv(B, rhs)
        if info != 0:
            # B(q) is positive definite for every finite q of sane size (it is a kinetic
            # energy), so this only happens once the integration has diverged.
            raise NonFiniteError(
                f"plant integration diverged (mass matrix lost positive definiteness, LAPACK "
                f"dposv info={info}); is the step above max_stable_step()?"
            )
        return np.concatenate((x[self._N :], qdd))

    # ------------------------------------------------------------------ helpers
    def _state_from(self, q: ArrayLike | None, qdot: ArrayLike | None) -> np.ndarray:
        N = self._N
        x = np.zeros(2 * N)
        for part, arr, name in ((0, q, "q"), (1, qdot, "qdot")):
            if arr is None:
                continue
            a = np.asarray(arr, dtype=float)
            if a.shape != (N,):
                raise ShapeError(f"{name} must have shape ({N},), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise NonFiniteError(f"{name} holds NaN or infinity")
            x[part * N : (part + 1) * N] = a
        return x

    def _check_q(self, q: ArrayLike, name: str = "q") -> np.ndarray:
        a = np.asarray(q, dtype=float)
        if a.shape != (self._N,):
            raise ShapeError(f"{name} must have shape ({self._N},), got {a.shape}")
        return a

    # ------------------------------------------------------------------ model quantities
    @property
    def params(self) -> PlantParams:
        """Current physical parameters."""
        return self._params

    @property
    def modes_per_link(self) -> int:
        """Number of modes per link."""
        return self._n

    @property
    def n_coords(self) -> int:
        """Number ``N = 2 + 2n`` of generalised coordinates."""
        return self._N

    @property
    def modes(self) -> tuple[ClampedMassModes, ClampedMassModes]:
        """Clamped-mass modes of link 1 and link 2 (for the current payload)."""
        return self._modes

    def clamped_mass_frequencies(self) -> np.ndarray:
        """Clamped-mass natural frequencies (Hz), shape (2, modes_per_link)."""
        return np.vstack([m.frequencies_hz for m in self._modes])

    def natural_frequencies(self, q: ArrayLike | None = None) -> np.ndarray:
        """Frequencies (Hz) of the undamped arm linearised at ``q`` with both joints free.

        Eigenvalues of ``B(q)^-1 K``, ascending, without the two rigid-body zeros; shape (2n,).
        The largest sets the RK4 step limit (see :meth:`max_stable_step`).  Default: current q.
        """
        qq = self._x[: self._N] if q is None else self._check_q(q)
        lam = np.linalg.eigvals(np.linalg.solve(self.mass_matrix(qq), self._K)).real
        return np.sqrt(np.sort(np.clip(lam, 0.0, None))[2:]) / (2.0 * math.pi)

    def max_stable_step(self, q: ArrayLike | None = None) -> float:
        """Largest RK4 step (s) that keeps the stiffest free mode stable: ``2.83 / omega_max``.

        RK4's stability interval on the imaginary axis is ``|omega h| < 2 sqrt(2)``; steps near
        the limit damp that mode numerically, so stay well below it (or use ``substeps``).
        """
        return 2.0 * math.sqrt(2.0) / (2.0 * math.pi * float(self.natural_frequencies(q)[-1]))

    @property
    def K(self) -> np.ndarray:
        """Stiffness matrix (N/m on the modal coordinates), shape (N, N)."""
        return self._K.copy()

    @property
    def D(self) -> np.ndarray:
        """Damping matrix (N s/m modal, N m s/rad at the joints), shape (N, N)."""
        return self._D.copy()

    def mass_matrix(self, q: ArrayLike) -> np.ndarray:
        """Inertia matrix ``B(q)`` (closed form), shape (N, N), SI units."""
        x = np.concatenate((self._check_q(q), np.zeros(self._N)))
        S, _ = self._terms(x, 0.0, 0.0)
        return self._mass(S)

    B = mass_matrix

    def h(self, q: ArrayLike, qdot: ArrayLike) -> np.ndarray:
        """Centrifugal and Coriolis forces ``h(q, q') = C(q, q') q'``, shape (N,)."""
        x = np.concatenate((self._check_q(q), self._check_q(qdot, "qdot")))
        _, rhs = self._terms(x, 0.0, 0.0)
        return -(rhs + self._K @ x[: self._N] + self._D @ x[self._N :])

    def generalized_acceleration(
        self, q: ArrayLike, qdot: ArrayLike, tau: ArrayLike = (0.0, 0.0)
    ) -> np.ndarray:
        """``q''`` from the equations of motion at ``(q, q')`` under joint torques ``tau`` (N m)."""
        x = np.concatenate((self._check_q(q), self._check_q(qdot, "qdot")))
        t1, t2 = (float(v) for v in np.asarray(tau, dtype=float).reshape(2))
        return self._deriv(x, t1, t2)[self._N :]

    def linearize(
        self,
        q: ArrayLike | None = None,
        qdot: ArrayLike | None = None,
        tau: ArrayLike | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Continuous-time linearisation ``(A, B, C, D)`` at ``(q, q', tau)``: see
        :func:`tlfm_rs.plant.linear.linearize`."""
        return linear.linearize(self, q, qdot, tau)

    def to_statespace(
        self,
        q: ArrayLike | None = None,
        qdot: ArrayLike | None = None,
        tau: ArrayLike | None = None,
    ) -> Any:
        """:meth:`linearize` as a ``control.StateSpace``: see
        :func:`tlfm_rs.plant.linear.to_statespace` (needs the ``control`` extra)."""
        return linear.to_statespace(self, q, qdot, tau)

    def mass_matrix_derivatives(self, q: ArrayLike) -> np.ndarray:
        """``dB/dq_k`` by complex step, shape (N, N, N): see
        :func:`tlfm_rs.plant.complex_step.mass_matrix_derivatives`."""
        return complex_step.mass_matrix_derivatives(self, q)

    def coriolis_matrix(self, q: ArrayLike, qdot: ArrayLike) -> np.ndarray:
        """Coriolis matrix from the Christoffel symbols of ``B``, shape (N, N): see
        :func:`tlfm_rs.plant.complex_step.coriolis_matrix`."""
        return complex_step.coriolis_matrix(self, q, qdot)

    def mass_matrix_quadrature(self, q: ArrayLike) -> np.ndarray:
        """``B(q)`` by quadrature of the kinetic energy (test oracle): see
        :func:`tlfm_rs.plant.complex_step.mass_matrix_quadrature`."""
        return complex_step.mass_matrix_quadrature(self, q)

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> np.ndarray:
        """State ``[q, q']``, shape (2N,) (a copy)."""
        return self._x.copy()

    @property
    def q(self) -> np.ndarray:
        """Generalised coordinates (rad, m), shape (N,)."""
        return self._x[: self._N].copy()

    @property
    def qdot(self) -> np.ndarray:
        """Generalised velocities (rad/s, m/s), shape (N,)."""
        return self._x[self._N :].copy()

    @property
    def time(self) -> float:
        """Simulated time (s) since the last reset."""
        return self._t

    def reset(self, q: ArrayLike | None = None, qdot: ArrayLike | None = None) -> None:
        """Set the state (default rest at the origin) and the time to zero."""
        self._x = self._state_from(q, qdot)
        self._t = 0.0

    def set_state(self, q: ArrayLike, qdot: ArrayLike | None = None) -> None:
        """Set ``q`` and ``q'`` without touching the time."""
        self._x = self._state_from(q, qdot)

    def energy(self) -> float:
        """Kinetic plus elastic energy of the current state (J)."""
        q, qd = self._x[: self._N], self._x[self._N :]
        B = self.mass_matrix(q)
        return float(0.5 * qd @ B @ qd + 0.5 * q @ self._K @ q)

    def power_loss(self) -> float:
        """Power dissipated by damping, ``q'^T D q'`` (W)."""
        qd = self._x[self._N :]
        return float(qd @ self._D @ qd)

    # ------------------------------------------------------------------ integration
    def step(self, tau: ArrayLike, dt: float, substeps: int = 1) -> np.ndarray:
        """Advance by ``dt`` seconds under joint torques ``tau`` held constant (zero-order hold).

        Parameters
        ----------
        tau : array_like
            Joint torques (N m), shape (2,).
        dt : float
            Step (s), > 0.
        substeps : int
            Number of equal RK4 sub-steps inside ``dt``.

        Returns
        -------
        numpy.ndarray
            The new state ``[q, q']`` (a view of the internal state: do not modify).

        Notes
        -----
        Each arm (and each copy) steps on its own preallocated buffers
        (:mod:`tlfm_rs.plant.rk4`), so one arm must not be stepped from two threads at once.
        """
        if isinstance(tau, np.ndarray) and tau.shape == (2,):
            t1, t2 = tau.tolist()
        else:
            tt = np.asarray(tau, dtype=float)
            if tt.shape != (2,):
                raise ShapeError(f"tau must have shape (2,), got {tt.shape}")
            t1, t2 = tt.tolist()
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise NonFiniteError("tau holds NaN or infinity")
        if dt.__class__ is not float:
            dt = real(dt, "dt")
        if not dt > 0.0 or not math.isfinite(dt):
            raise SettingError(f"dt must be a positive finite number, got {dt}")
        if substeps.__class__ is not int:
            substeps = integer(substeps, "substeps", 1)
        if substeps < 1:
            raise SettingError(f"substeps must be >= 1, got {substeps}")
        x = self._rk4(self._x, t1, t2, dt / substeps, substeps)
        if not math.isfinite(x.dot(x)):
            raise NonFiniteError("the plant state became non-finite (step too large?)")
        self._x = x
        self._t += dt
        return x

    def _rk4_reference(
        self, x: np.ndarray, t1: float, t2: float, h: float, substeps: int
    ) -> np.ndarray:
        """The step path's RK4 (:func:`tlfm_rs.plant.rk4.step_path`) written plainly on
        :meth:`_deriv` (the reference for the tests)."""
        f = self._deriv
        for _ in range(substeps):
            k1 = f(x, t1, t2)
            k2 = f(x + (0.5 * h) * k1, t1, t2)
            k3 = f(x + (0.5 * h) * k2, t1, t2)
            k4 = f(x + h * k3, t1, t2)
            x = x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        return x

    def simulate(
        self,
        torque: Callable[[float, np.ndarray], ArrayLike],
        duration: float,
        dt: float = 1e-3,
        substeps: int = 1,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run from the current state under ``torque(t, state)`` (N m, shape (2,)).

        Returns ``(t, states, torques)`` of shapes (K+1,), (K+1, 2N), (K, 2); the torque is
        evaluated at the start of each step and held over it.
        """
        steps = round(duration / dt)
        ts = self._t + dt * np.arange(steps + 1)
        states = np.empty((steps + 1, 2 * self._N))
        taus = np.empty((steps, 2))
        states[0] = self._x
        for k in range(steps):
            tau = np.asarray(torque(self._t, self._x), dtype=float)
            taus[k] = tau
            states[k + 1] = self.step(tau, dt, substeps)
        return ts, states, taus

    # ------------------------------------------------------------------ read-outs
    def tip_deflections(self, state: np.ndarray | None = None) -> np.ndarray:
        """Tip deflections ``d_i(l_i)`` of link 1 and link 2 (m), shape (2,).

        With ``state`` of shape (..., 2N) (or (..., N)) the read-out is vectorised over the
        leading axes.
        """
        if state is None:  # the current state: one product (a loop calls this every tick)
            return self._T_defl.dot(self._x)
        x = np.asarray(state, dtype=float)
        d1 = x[..., self._i1] @ self._Phi1
        d2 = x[..., self._i2] @ self._Phi2
        if x.ndim == 1:
            return np.array([d1, d2])
        return np.stack([d1, d2], axis=-1)

    def tip_angles(self, state: np.ndarray | None = None) -> np.ndarray:
        """Tip angles ``y_i = theta_i + d_i(l_i)/l_i`` (rad), shape (2,) (or (..., 2))."""
        if state is None:
            return self._T_tip.dot(self._x)
        x = np.asarray(state, dtype=float)
        return x[..., 0:2] + self.tip_deflections(x) / self._lengths

    def joint_angles(self, state: np.ndarray | None = None) -> np.ndarray:
        """Joint angles ``theta_i`` (rad), shape (2,) (or (..., 2))."""
        x = self._x if state is None else np.asarray(state, dtype=float)
        return x[..., 0:2].copy()

    def tip_position(self, state: np.ndarray | None = None) -> np.ndarray:
        """Cartesian position (m) of the end effector (link 2's tip), shape (2,) (or (..., 2))."""
        p = self._params
        if state is None:
            th1, gam, w1e, w2e = self._T_pos.dot(self._x).tolist()
            c1, s1, cg, sg = math.cos(th1), math.sin(th1), math.cos(gam), math.sin(gam)
            return np.array(
                [c1 * p.l1 - s1 * w1e + cg * p.l2 - sg * w2e,
                 s1 * p.l1 + c1 * w1e + sg * p.l2 + cg * w2e]
            )  # fmt: skip
        x = np.asarray(state, dtype=float)
        q = x[..., : self._N]
        w1e = q[..., self._i1] @ self._Phi1
        w2e = q[..., self._i2] @ self._Phi2
        th1 = q[..., 0]
        gam = th1 + q[..., 1] + q[..., self._i1] @ self._dPhi1
        c1, s1, cg, sg = np.cos(th1), np.sin(th1), np.cos(gam), np.sin(gam)
        px = c1 * p.l1 - s1 * w1e + cg * p.l2 - sg * w2e
        py = s1 * p.l1 + c1 * w1e + sg * p.l2 + cg * w2e
        if x.ndim == 1:
            return np.array([px, py])
        return np.stack([px, py], axis=-1)

    # ------------------------------------------------------------------ payload change
    def _reexpression(self, old: ClampedMassModes, new: ClampedMassModes) -> np.ndarray:
        """Matrix ``T`` with ``w_new = phi_new^T (T delta)`` closest to ``w_old = phi_old^T delta``.

        Mass-weighted least squares along the link subject to equal tip deflection and (for two
        or more modes) equal tip slope; with two modes the constraints fix ``T`` entirely.
        """
        n = self._n
        x, w = _gauss(old.length, 24 + 12 * n)
        a_new, a_old = new.shape(x), old.shape(x)
        G = (a_new * w) @ a_new.T  # normal matrix
        Rm = (a_new * w) @ a_old.T
        rows = 1 if n == 1 else 2
        Cn = np.vstack([new.shape([new.length], k)[:, 0] for k in range(rows)])
        Co = np.vstack([old.shape([old.length], k)[:, 0] for k in range(rows)])
        kkt = np.block([[G, Cn.T], [Cn, np.zeros((rows, rows))]])
        rhs = np.vstack([Rm, Co])
        return np.linalg.solve(kkt, rhs)[:n]

    def set_payload(self, kg: float, *, reexpress: bool = True, inertia: float | None = None):
        """Change the payload mass (kg) in the middle of a run, keeping the motion continuous.

        The clamped-mass modes of both links depend on the payload and are recomputed.  Joint
        angles and joint velocities are kept.  With ``reexpress=True`` (default) the modal
        coordinates and velocities are re-expressed in the new modes so that the physical
        deflection fields ``w_i(x)`` and ``w_i'(x)`` keep their tip values (deflection and slope:
        exact for two modes per link, so every read-out is continuous) and are otherwise the
        mass-weighted least-squares fit; with ``reexpress=False`` the numbers ``delta`` and
        ``delta'`` are kept as they are (the read-outs then jump).  The payload inertia follows
        :meth:`PlantParams.with_payload` unless ``inertia`` (kg m^2) is given.  The
        instantaneous change of kinetic energy is that of a parameter switch (no impact model).

        The change is atomic: the new model is computed and checked first, and on any error the
        arm (parameters, modes, state) is left exactly as it was.

        Raises
        ------
        SettingError
            If ``kg`` is not a real number in ``0 .. MAX_PAYLOAD_KG`` (10 kg), ``inertia`` is
            negative or not finite, or the new model cannot be computed.
        """
        kg = real(kg, "payload")
        if not 0.0 <= kg <= MAX_PAYLOAD_KG:
            raise SettingError(
                f"payload {kg:g} kg is outside the supported range 0-{MAX_PAYLOAD_KG:g} kg"
            )
        new_params = self._params.with_payload(kg, inertia=inertia)
        built = self._checked_build(new_params)
        x = self._x.copy()
        if reexpress:
            N, i1, i2 = self._N, built["_i1"], built["_i2"]
            new_modes = built["_modes"]
            try:
                with np.errstate(all="ignore"):
                    T1 = self._reexpression(self._modes[0], new_modes[0])
                    T2 = self._reexpression(self._modes[1], new_modes[1])
            except np.linalg.LinAlgError as exc:
                raise SettingError(
                    f"payload {kg:g} kg: the state cannot be re-expressed in the new modes ({exc})"
                ) from None
            for off in (0, N):
                x[off + i1.start : off + i1.stop] = T1 @ x[off + i1.start : off + i1.stop]
                x[off + i2.start : off + i2.stop] = T2 @ x[off + i2.start : off + i2.stop]
            if not np.all(np.isfinite(x)):
                raise SettingError(
                    f"payload {kg:g} kg: the re-expressed state is not finite"
                )
        self.__dict__.update(built)
        self._x = x

    # ------------------------------------------------------------------ deflection floor
    def quasi_static_deflection(
        self,
        t: ArrayLike | None = None,
        theta_r: ArrayLike | None = None,
        theta_r_dot: ArrayLike | None = None,
        theta_r_ddot: ArrayLike | None = None,
    ) -> DeflectionFloor:
        """Deflection that merely following a joint reference forces (quasi-static): see
        :func:`tlfm_rs.plant.statics.solve_quasi_static` (method, parameters and defaults)."""
        return solve_quasi_static(self, t, theta_r, theta_r_dot, theta_r_ddot)

    def deflection_floor(
        self, t: ArrayLike | None = None, theta_r: ArrayLike | None = None
    ) -> float:
        """Maximum quasi-static link-2 tip deflection (m) forced by following ``theta_r``.

        See :meth:`quasi_static_deflection`; defaults to the paper's reference.
        """
        return self.quasi_static_deflection(t, theta_r).max_link2


def quasi_static_deflection(
    t: ArrayLike | None = None,
    theta_r: ArrayLike | None = None,
    params: PlantParams | None = None,
    modes_per_link: int = 2,
) -> DeflectionFloor:
    """Function form of :meth:`FlexibleArm.quasi_static_deflection` for a parameter set."""
    return FlexibleArm(params, modes_per_link).quasi_static_deflection(t, theta_r)
