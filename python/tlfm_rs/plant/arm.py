"""Assumed-modes model of a planar two-link flexible manipulator (the simulated plant).

Generalised coordinates ``q = [theta1, theta2, delta_11 .. delta_1n, delta_21 .. delta_2n]``:
joint angles (rad) and modal coordinates (m, since the mode shapes are dimensionless in the
normalisation used here).  Link ``i`` bends as ``w_i(x, t) = sum_j phi_ij(x) delta_ij(t)`` in a
frame clamped to its hub; the frame of link 2 is rotated by the tip slope of link 1.  The
equations of motion (horizontal plane, no gravity) are

    B(q) q'' + h(q, q') + K q + D q' = [tau1, tau2, 0, ..., 0]^T.

Mode shapes are clamped-mass eigenfunctions (tip mass and rotary inertia) normalised with the
tip loads included, so that ``K = diag(0, 0, omega_ij^2 m_i)``.

The closed-form blocks of ``B(q)`` and ``h(q, q')`` are built in :mod:`tlfm_rs.plant.dynamics`
(its docstring derives them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Callable, Union

import numpy as np
from scipy.linalg import lapack

from tlfm_rs._validate import as_vector, integer, real
from tlfm_rs.errors import (
    NonFiniteError,
    SettingError,
    ShapeError,
    TlfmError,
)
from tlfm_rs.params import PlantParams
from tlfm_rs.plant import complex_step, dynamics, linear, rk4
from tlfm_rs.plant.modes import ClampedMassModes, _gauss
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

    # The blocks of one payload, set by :func:`tlfm_rs.plant.dynamics.build` (see there).
    _params: PlantParams
    _modes: tuple[ClampedMassModes, ClampedMassModes]
    _quad: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    _Phi1: np.ndarray  # link 1's mode shapes at its tip, (n,)
    _dPhi1: np.ndarray  # and their slopes, (n,)
    _Phi2: np.ndarray
    _dPhi2: np.ndarray
    _Mphi1: np.ndarray  # modal mass matrices, (n, n)
    _Mphi2: np.ndarray
    _v2: np.ndarray  # first moments of link 2's modes with the payload, (n,)
    _consts: tuple[float, float]  # (m_r, s2)
    _i1: slice  # the modal coordinates of link 1 in q
    _i2: slice
    _B0: np.ndarray  # constant part of B(q), (N, N)
    _U: np.ndarray  # (N, 4)
    _Smap: np.ndarray  # (N*N, 6): vec B = B0flat + Smap @ S
    _B0flat: np.ndarray
    _K: np.ndarray
    _D: np.ndarray
    _n_lin: int  # rows of _L that give the linear scalars of the dynamics
    _L: np.ndarray  # [lin; -(K q + D q')] = _L @ x
    _R: np.ndarray  # generalised-force map of the coefficients
    _lapack_posv: Any
    _lengths: np.ndarray
    _rk4: Callable[[np.ndarray, float, float, float, int], np.ndarray]
    _deriv_into: Callable[[np.ndarray, float, float, np.ndarray], None]
    _T_defl: np.ndarray  # read-outs as products with the state: tip deflections
    _T_tip: np.ndarray  # tip angles
    _T_pos: np.ndarray  # theta1, gamma, w1(l1), w2(l2) for the tip position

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
        if "_T_pos" not in state:  # a pickle without the read-out maps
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
        """Compute the modes and every configuration-independent block
        (:func:`tlfm_rs.plant.dynamics.build`)."""
        dynamics.build(self, params)

    # ------------------------------------------------------------------ core evaluation
    def _terms(self, x: np.ndarray, tau1: float, tau2: float) -> tuple[list, np.ndarray]:
        """Entries of S(q) and the right-hand side ``tau - h - Kq - Dq'`` for state ``x``
        (:func:`tlfm_rs.plant.dynamics.terms`)."""
        return dynamics.terms(self, x, tau1, tau2)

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
        """``q`` as a fresh finite float vector of the N generalised coordinates."""
        return as_vector(q, name, self._N)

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

        Parameters
        ----------
        q : (N,) array_like, optional
            Generalised coordinates (rad for the joints, m for the modal coordinates);
            default the current state's.

        Returns
        -------
        numpy.ndarray, shape (2n,)
            Square roots of the eigenvalues of ``B(q)^-1 K`` over 2π, Hz, ascending, without
            the two rigid-body zeros.  The largest sets the RK4 step limit
            (:meth:`max_stable_step`).
        """
        qq = self._x[: self._N] if q is None else self._check_q(q)
        lam = np.linalg.eigvals(np.linalg.solve(self.mass_matrix(qq), self._K)).real
        return np.sqrt(np.sort(np.clip(lam, 0.0, None))[2:]) / (2.0 * math.pi)

    def max_stable_step(self, q: ArrayLike | None = None) -> float:
        """Largest RK4 step (s) that keeps the stiffest free mode stable: ``2.83 / omega_max``.

        RK4's stability interval on the imaginary axis is ``|omega h| < 2 sqrt(2)``; steps near
        the limit damp that mode numerically, so stay well below it (or use ``substeps``).

        Parameters
        ----------
        q : (N,) array_like, optional
            Configuration at which the frequencies are taken; default the current state's.

        Returns
        -------
        float
            ``2 sqrt(2) / omega_max``, s, with ``omega_max`` the highest free-arm frequency
            (rad/s) of :meth:`natural_frequencies`.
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
        """Inertia matrix ``B(q)`` (closed form).

        Parameters
        ----------
        q : (N,) array_like
            Generalised coordinates (rad for the joints, m for the modal coordinates).

        Returns
        -------
        numpy.ndarray, shape (N, N)
            ``B(q)``, symmetric positive definite, SI units (kg m² on the joint rows).

        Raises
        ------
        ShapeError, NonFiniteError
            If ``q`` is not N finite numbers.
        """
        x = np.concatenate((self._check_q(q), np.zeros(self._N)))
        S, _ = self._terms(x, 0.0, 0.0)
        return self._mass(S)

    B = mass_matrix

    def h(self, q: ArrayLike, qdot: ArrayLike) -> np.ndarray:
        """Centrifugal and Coriolis forces ``h(q, q') = C(q, q') q'``.

        Parameters
        ----------
        q, qdot : (N,) array_like
            Generalised coordinates and their rates (rad, m; rad/s, m/s).

        Returns
        -------
        numpy.ndarray, shape (N,)
            ``h`` (N m on the joint rows, N on the modal rows).

        Raises
        ------
        ShapeError, NonFiniteError
            If ``q`` or ``qdot`` is not N finite numbers.
        """
        x = np.concatenate((self._check_q(q), self._check_q(qdot, "qdot")))
        _, rhs = self._terms(x, 0.0, 0.0)
        return -(rhs + self._K @ x[: self._N] + self._D @ x[self._N :])

    def generalized_acceleration(
        self, q: ArrayLike, qdot: ArrayLike, tau: ArrayLike = (0.0, 0.0)
    ) -> np.ndarray:
        """``q''`` from the equations of motion at ``(q, q')`` under joint torques ``tau``.

        Parameters
        ----------
        q, qdot : (N,) array_like
            Generalised coordinates and their rates (rad, m; rad/s, m/s).
        tau : (2,) array_like
            Joint torques, N m.

        Returns
        -------
        numpy.ndarray, shape (N,)
            ``B(q)^-1 (tau - h - K q - D q')`` (rad/s², m/s²).

        Raises
        ------
        ShapeError, NonFiniteError
            If an argument has the wrong length or is not finite.
        """
        x = np.concatenate((self._check_q(q), self._check_q(qdot, "qdot")))
        t1, t2 = as_vector(tau, "tau", 2).tolist()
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
