"""Linear models of the arm about an operating point: ``(A, B, C, D)`` and a python-control
``StateSpace`` (the methods :meth:`FlexibleArm.linearize` and :meth:`FlexibleArm.to_statespace`
call these)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from tlfm_rs.errors import NonFiniteError, OptionalDependencyError, ShapeError

if TYPE_CHECKING:
    from tlfm_rs.plant.arm import ArrayLike, FlexibleArm


def linearize(
    arm: FlexibleArm,
    q: ArrayLike | None = None,
    qdot: ArrayLike | None = None,
    tau: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time linearisation ``(A, B, C, D)`` of the arm at ``(q, q', tau)``.

    State ``x = [q, q']`` (shape ``(2N,)``: joint angles in rad, modal coordinates in m,
    then their rates), input the joint torques ``tau`` (N m), output the tip angles
    ``y = [theta_i + d_i/l_i]`` (rad)::

        dx/dt ≈ f(x0, tau0) + A (x − x0) + B (tau − tau0),   y = C x + D tau

    Parameters
    ----------
    q : (N,) array_like, optional
        Configuration, rad and m (default: the arm's current ``q``).
    qdot : (N,) array_like, optional
        Generalised velocities, rad/s and m/s (default: the arm's current ``q'``).
    tau : (2,) array_like, optional
        Joint torques, N m (default: zero).

    Returns
    -------
    A : numpy.ndarray
        ``(2N, 2N)``, ``[[0, I], [∂q''/∂q, ∂q''/∂q']]``, 1/s and 1/s².
    B : numpy.ndarray
        ``(2N, 2)``, ``[[0], [B(q)⁻¹ E]]`` with ``E = [I2; 0]`` mapping the torques onto
        the joint rows.
    C : numpy.ndarray
        ``(2, 2N)``, the (exactly linear) tip-angle read-out of :meth:`tip_angles`.
    D : numpy.ndarray
        ``(2, 2)`` zeros (no direct feed-through).

    Notes
    -----
    With ``q'' = B(q)⁻¹ r``, ``r = E tau − h(q, q') − K q − D q'``:

    * ``∂q''/∂q'  = −B⁻¹ (∂h/∂q' + D)``, where ``∂h/∂q' = 2 C(q, q')`` (the Christoffel
      matrix of :meth:`coriolis_matrix`; ``h`` is quadratic in ``q'``);
    * ``∂q''/∂q_k = −B⁻¹ ((∂B/∂q_k) q''0 + ∂h/∂q_k + K e_k)``, with ``∂B/∂q_k`` by
      complex step (:meth:`mass_matrix_derivatives`) and ``q''0`` the acceleration at the
      point.

    At rest (``q' = 0``) both velocity terms vanish, so everything is analytic:
    ``A = [[0, I], [−B⁻¹ (K + [(∂B/∂q_k) q''0]_k), −B⁻¹ D]]``.  The equilibria of the
    horizontal arm are ``q' = 0``, ``tau = 0``, zero deflection and any joint angles; there
    ``q''0 = 0`` and ``A = [[0, I], [−B⁻¹ K, −B⁻¹ D]]``, whose undamped frequencies are
    :meth:`natural_frequencies` (both joints free).  A nonzero torque (or deflection) at
    rest is not an equilibrium: the arm accelerates, and the ``(∂B/∂q) q''0`` term carries
    the torque's effect.  Only when ``q' ≠ 0`` is ``∂h/∂q`` (second derivatives of ``B``)
    taken by central differences of :meth:`h` (relative step 1e-6).

    Raises
    ------
    ShapeError
        If ``q``, ``qdot`` or ``tau`` has the wrong length.
    NonFiniteError
        If any of them holds NaN or infinity.
    """
    N = arm._N
    q0 = arm._x[:N].copy() if q is None else arm._state_from(q, None)[:N]
    qd0 = arm._x[N:].copy() if qdot is None else arm._state_from(None, qdot)[N:]
    if tau is None:
        tau0 = np.zeros(2)
    else:
        tau0 = np.asarray(tau, dtype=float)
        if tau0.shape != (2,):
            raise ShapeError(f"tau must have shape (2,), got {tau0.shape}")
        if not np.all(np.isfinite(tau0)):
            raise NonFiniteError("tau holds NaN or infinity")
    Bq = arm.mass_matrix(q0)
    qdd0 = arm.generalized_acceleration(q0, qd0, tau0)
    dB = arm.mass_matrix_derivatives(q0)  # [k, i, j]
    stiff = arm._K + np.einsum("kij,j->ik", dB, qdd0)
    damp = arm._D.copy()
    if np.any(qd0 != 0.0):
        damp += 2.0 * arm.coriolis_matrix(q0, qd0)
        for k in range(N):
            step = 1e-6 * max(1.0, abs(q0[k]))
            qp, qm = q0.copy(), q0.copy()
            qp[k] += step
            qm[k] -= step
            stiff[:, k] += (arm.h(qp, qd0) - arm.h(qm, qd0)) / (2.0 * step)
    E = np.zeros((N, 2))
    E[0, 0] = E[1, 1] = 1.0
    sol = np.linalg.solve(Bq, np.hstack((stiff, damp, E)))
    A = np.zeros((2 * N, 2 * N))
    A[:N, N:] = np.eye(N)
    A[N:, :N] = -sol[:, :N]
    A[N:, N:] = -sol[:, N : 2 * N]
    Bm = np.zeros((2 * N, 2))
    Bm[N:] = sol[:, 2 * N :]
    C = np.zeros((2, 2 * N))
    C[:, :N] = arm.tip_angles(np.eye(N)).T
    return A, Bm, C, np.zeros((2, 2))

def to_statespace(
    arm: FlexibleArm,
    q: ArrayLike | None = None,
    qdot: ArrayLike | None = None,
    tau: ArrayLike | None = None,
) -> Any:
    """The linearisation of :func:`linearize` as a ``control.StateSpace`` (python-control).

    Inputs are named ``tau1``, ``tau2`` (N m), outputs ``y1``, ``y2`` (tip angles, rad),
    states ``theta1, theta2, delta11, …, dtheta1, …``.  Arguments as in :func:`linearize`.

    Raises
    ------
    OptionalDependencyError
        (an :class:`ImportError`) if python-control is not installed; install the optional
        extra with ``pip install "tlfm-rs[control]"``.
    """
    try:
        import control
    except ImportError:
        raise OptionalDependencyError(
            "FlexibleArm.to_statespace needs python-control, which is not installed: "
            'pip install "tlfm-rs[control]" (or pip install control)'
        ) from None
    A, Bm, C, D = linearize(arm, q, qdot, tau)
    n = arm._n
    coords = ["theta1", "theta2"]
    coords += [f"delta1{j + 1}" for j in range(n)] + [f"delta2{j + 1}" for j in range(n)]
    states = coords + [f"d{c}" for c in coords]
    return control.ss(A, Bm, C, D, inputs=["tau1", "tau2"], outputs=["y1", "y2"],
                      states=states, name="FlexibleArm")

