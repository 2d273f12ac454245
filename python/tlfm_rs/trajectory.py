"""Joint reference trajectories: the paper's quintic point-to-point move (its eq. 62)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Union

import numpy as np

from tlfm_rs._validate import pair, positive
from tlfm_rs.errors import NonFiniteError, ShapeError

__all__ = ["paper_reference", "quintic_reference"]

ArrayLike = Union[np.ndarray, Sequence[float]]


def quintic_reference(
    t: float | ArrayLike,
    *,
    target: Sequence[float] | np.ndarray = (math.pi / 4, math.pi / 6),
    td: float = 4.0,
    start: Sequence[float] | np.ndarray = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's quintic point-to-point reference (its eq. 62) and its exact derivatives.

    ``θ_r(t) = θ0 + (6 s⁵ − 15 s⁴ + 10 s³)(θf − θ0)`` with ``s = clip(t/td, 0, 1)``: zero
    velocity and acceleration at both ends, constant ``θf`` after ``td``.

    Parameters
    ----------
    t : float or array_like
        Time(s) in s, a scalar or shape (N,).
    target : (2,) sequence of float
        Final angles ``θf`` in rad (paper: π/4, π/6).
    td : float
        Duration of the move in s, ``> 0`` (paper: 4 s).
    start : (2,) sequence of float
        Initial angles ``θ0`` in rad.

    Returns
    -------
    theta, theta_dot, theta_ddot : numpy.ndarray
        Each of shape ``(N, 2)`` (``N = 1`` for a scalar ``t``), in rad, rad/s and rad/s².

    Raises
    ------
    ShapeError
        If ``t`` is not a scalar or 1-D.
    NonFiniteError
        If ``t`` holds NaN or an infinity.
    SettingError
        If ``target`` or ``start`` is not two finite numbers, or ``td`` is not finite and > 0.
    """
    tt = np.atleast_1d(np.asarray(t, dtype=float))
    if tt.ndim != 1:
        raise ShapeError(f"t must be a scalar or a 1-D array, got shape {tt.shape}")
    if not np.all(np.isfinite(tt)):
        raise NonFiniteError(f"t holds a non-finite time at index {int(np.argmin(np.isfinite(tt)))}")
    th0 = pair(start, "start")
    thf = pair(target, "target")
    td = positive(td, "td")
    span = (thf - th0)[None, :]
    s = np.clip(tt / td, 0.0, 1.0)
    pos = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
    # d/dt and d²/dt² of the polynomial; exactly 0 where s is clipped to 0 or 1
    vel = 30.0 * (s * (1.0 - s)) ** 2 / td
    acc = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / td**2
    return th0[None, :] + pos[:, None] * span, vel[:, None] * span, acc[:, None] * span


def paper_reference(
    t: float | ArrayLike,
    *,
    target: Sequence[float] | np.ndarray = (math.pi / 4, math.pi / 6),
    td: float = 4.0,
    start: Sequence[float] | np.ndarray = (0.0, 0.0),
) -> np.ndarray:
    """The angles of :func:`quintic_reference` alone: the reference of the scenario runner.

    Parameters
    ----------
    t : float or array_like
        Time(s) in s, a scalar or shape (N,).
    target, td, start
        Final angles (rad), move duration (s) and initial angles (rad), as in
        :func:`quintic_reference`.

    Returns
    -------
    numpy.ndarray
        Reference tip angles ``θ_r(t)``, shape ``(N, 2)`` (``N = 1`` for a scalar ``t``), rad.

    Raises
    ------
    ShapeError, NonFiniteError, SettingError
        As :func:`quintic_reference`.
    """
    return quintic_reference(t, target=target, td=td, start=start)[0]
