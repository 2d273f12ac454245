"""Joint reference trajectories: the paper's quintic point-to-point move (its eq. 62)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Union

import numpy as np

from tlfm_rs._validate import pair, positive
from tlfm_rs.errors import ShapeError

__all__ = ["paper_reference", "quintic_reference"]

ArrayLike = Union[np.ndarray, Sequence[float]]


def paper_reference(
    t: float | Sequence[float] | np.ndarray,
    *,
    target: Sequence[float] = (math.pi / 4, math.pi / 6),
    td: float = 4.0,
    start: Sequence[float] = (0.0, 0.0),
) -> np.ndarray:
    """Quintic point-to-point reference of the paper (eq. 62), per joint.

    ``θ_r(t) = θ0 + (6 s⁵ − 15 s⁴ + 10 s³)(θf − θ0)`` with ``s = clip(t/td, 0, 1)``: zero
    velocity and acceleration at both ends, constant ``θf`` after ``td``.

    Parameters
    ----------
    t : float or array_like
        Time(s) in s.
    target : (2,) sequence of float
        Final tip angles ``θf`` in rad (paper: π/4, π/6).
    td : float
        Duration of the move in s, ``> 0`` (paper: 4 s).
    start : (2,) sequence of float
        Initial tip angles ``θ0`` in rad.

    Returns
    -------
    numpy.ndarray
        Shape ``(N, 2)`` reference tip angles in rad (``N = 1`` for a scalar ``t``).
    """
    tt = np.atleast_1d(np.asarray(t, dtype=float))
    if tt.ndim != 1:
        raise ShapeError(f"t must be a scalar or a 1-D array, got shape {tt.shape}")
    th0 = pair(start, "start")
    thf = pair(target, "target")
    td = positive(td, "td")
    s = np.clip(tt / td, 0.0, 1.0)
    shape = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
    return th0[None, :] + shape[:, None] * (thf - th0)[None, :]


def quintic_reference(
    t: ArrayLike,
    theta_f: Sequence[float] = (math.pi / 4.0, math.pi / 6.0),
    t_d: float = 4.0,
    theta_0: Sequence[float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's joint reference (its eq. 62) and its exact derivatives.

    ``theta_r = theta_0 + (6 s^5 - 15 s^4 + 10 s^3)(theta_f - theta_0)``, ``s = min(t/t_d, 1)``.

    Parameters
    ----------
    t : array_like
        Times (s), shape (N,).
    theta_f, theta_0 : sequence of 2 floats
        Final and initial joint angles (rad).
    t_d : float
        Duration of the move (s).

    Returns
    -------
    theta, theta_dot, theta_ddot : numpy.ndarray
        Each of shape (N, 2), in rad, rad/s and rad/s^2.
    """
    tt = np.atleast_1d(np.asarray(t, dtype=float))
    s = np.clip(tt / t_d, 0.0, 1.0)
    moving = (tt >= 0.0) & (tt < t_d)
    span = np.asarray(theta_f, dtype=float) - np.asarray(theta_0, dtype=float)
    pos = 6 * s**5 - 15 * s**4 + 10 * s**3
    vel = np.where(moving, (30 * s**4 - 60 * s**3 + 30 * s**2) / t_d, 0.0)
    acc = np.where(moving, (120 * s**3 - 180 * s**2 + 60 * s) / t_d**2, 0.0)
    theta = np.asarray(theta_0, dtype=float) + pos[:, None] * span
    return theta, vel[:, None] * span, acc[:, None] * span
