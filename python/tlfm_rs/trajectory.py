"""Joint reference trajectories: the paper's quintic point-to-point move (its eq. 62)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Union

import numpy as np

__all__ = ["quintic_reference"]

ArrayLike = Union[np.ndarray, Sequence[float]]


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
