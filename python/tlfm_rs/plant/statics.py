"""Quasi-static deflection: the link bending that merely following a joint reference forces.

With the joints constrained to a reference, the flexible rows of the arm's equations of motion
are solved at each instant for the modal coordinates with the elastic rates neglected; see
:func:`solve_quasi_static`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tlfm_rs.errors import ShapeError
from tlfm_rs.trajectory import quintic_reference

if TYPE_CHECKING:
    from tlfm_rs.plant.arm import ArrayLike, FlexibleArm

__all__ = ["DeflectionFloor", "solve_quasi_static"]


@dataclass(frozen=True)
class DeflectionFloor:
    """Quasi-static deflection forced by following a joint reference.

    Attributes
    ----------
    t : numpy.ndarray
        Times (s), shape (N,).
    delta : numpy.ndarray
        Quasi-static modal coordinates (m), shape (N, 2 n).
    tip_deflection : numpy.ndarray
        Tip deflections ``d_i(l_i)`` of both links (m), shape (N, 2).
    max_link1, max_link2 : float
        Maximum absolute tip deflection of link 1 and link 2 (m).
    """

    t: np.ndarray
    delta: np.ndarray
    tip_deflection: np.ndarray
    max_link1: float
    max_link2: float


def solve_quasi_static(
    arm: FlexibleArm,
    t: ArrayLike | None = None,
    theta_r: ArrayLike | None = None,
    theta_r_dot: ArrayLike | None = None,
    theta_r_ddot: ArrayLike | None = None,
) -> DeflectionFloor:
    """Deflection that merely following a joint reference forces (quasi-static).

    With the joints constrained to the reference, the flexible rows of the equations of
    motion are solved at each instant for the modal coordinates with the elastic rates
    neglected (``delta' = delta'' = 0``):
    ``K_f delta = -(B_f0(theta_r, delta) theta_r'' + h_f(theta_r, delta, theta_r', 0))``
    (inertial and centrifugal loads), by fixed-point iteration in ``delta``.  This is the
    first term of the singular-perturbation expansion in ``(reference bandwidth / mode
    frequency)^2``; the free vibration a controller may also excite is excluded, so it is a
    floor for a controller that makes the joints follow the reference, not a prediction.

    Parameters
    ----------
    arm : FlexibleArm
        The plant (its parameters and modes; its state is not used or changed).
    t : array_like, optional
        Times (s), shape (M,); default the paper's 8 s run at 1 ms.
    theta_r : array_like, optional
        Joint reference (rad), shape (M, 2); default the paper's quintic
        (:func:`quintic_reference`, exact derivatives).
    theta_r_dot, theta_r_ddot : array_like, optional
        Its derivatives (rad/s, rad/s^2), shape (M, 2); by finite differences if not given.

    Returns
    -------
    DeflectionFloor
    """
    if t is None:
        t = np.arange(8001) * 1e-3
    tt = np.atleast_1d(np.asarray(t, dtype=float))
    if theta_r is None:
        th, thd, thdd = quintic_reference(tt)
    else:
        th = np.asarray(theta_r, dtype=float)
        if th.shape != (tt.size, 2):
            raise ShapeError(f"theta_r must have shape ({tt.size}, 2), got {th.shape}")
        if theta_r_dot is None:
            thd = np.gradient(th, tt, axis=0, edge_order=2)
        else:
            thd = np.asarray(theta_r_dot, dtype=float)
        if theta_r_ddot is None:
            thdd = np.gradient(thd, tt, axis=0, edge_order=2)
        else:
            thdd = np.asarray(theta_r_ddot, dtype=float)
        for name, arr in (("theta_r_dot", thd), ("theta_r_ddot", thdd)):
            if arr.shape != (tt.size, 2):
                raise ShapeError(f"{name} must have shape ({tt.size}, 2), got {arr.shape}")
    N, n = arm._N, arm._n
    f = slice(2, N)
    Kf = arm._K[f, f]
    Kf_inv = np.linalg.inv(Kf)
    M = tt.size
    delta = np.zeros((M, 2 * n))
    zeros = np.zeros(2 * n)
    dk = zeros
    for k in range(M):
        # warm start from the previous instant
        for _it in range(50):
            x = np.concatenate((th[k], dk, thd[k], zeros))
            S, rhs = arm._terms(x, 0.0, 0.0)
            B = arm._mass(S)
            # rhs = -(h + K q) here; flexible load = B_f0 theta'' + h_f
            load = B[f, :2] @ thdd[k] - rhs[f] - Kf @ dk
            nxt = -(Kf_inv @ load)
            done = np.max(np.abs(nxt - dk)) <= 1e-16 + 1e-12 * np.max(np.abs(nxt))
            dk = nxt
            if done:
                break
        delta[k] = dk
    tip = np.stack([delta[:, :n] @ arm._Phi1, delta[:, n:] @ arm._Phi2], axis=-1)
    return DeflectionFloor(
        tt, delta, tip, float(np.max(np.abs(tip[:, 0]))), float(np.max(np.abs(tip[:, 1])))
    )
