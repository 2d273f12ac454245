"""A joint PD(+I) baseline on the measured tip angles.

Not one of the paper's controllers: it is the simplest honest loop that follows the
:class:`tlfm_rs.scenario.Controller` protocol, used by the tests, as a sanity baseline, and as the
weak centring loop that keeps the arm near its working point during identification experiments.

Per joint i, at tick k (``r`` from the preview, ``y`` the measured tip angle)::

    e      = r(k+1) − y(k)                                  (rad)
    ṙ      = (r(k+1) − r(k)) / dt                           (rad/s, from the previous preview)
    ẏ_f   += dt/(τ_f + dt) · ((y(k) − y(k−1))/dt − ẏ_f)      (filtered tip rate, rad/s)
    s     += e · dt                                         (only if ki ≠ 0)
    τ_i    = kp e + kd (ṙ − ẏ_f) + ki s                      (N m)

The derivative acts on the measured rate (no derivative kick) plus the reference rate; the
integrator is frozen while the runner would clip the output (simple anti-windup against the
``torque_limit`` given to the controller).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Union

import numpy as np

from tlfm_rs.controllers._checks import reset_arguments
from tlfm_rs.errors import SettingError, ShapeError

__all__ = ["DEFAULT_KD", "DEFAULT_KP", "PdController"]

#: Default proportional gains (N m/rad).  Joint 1 drives ~0.14 kg m² (hub, link 1 and the elbow
#: drive at its tip), joint 2 ~0.01 kg m²: about a 1 Hz rigid-body bandwidth on both joints, well
#: below the first flexible modes (3-5 Hz).
DEFAULT_KP: tuple[float, float] = (6.0, 0.6)
#: Default derivative gains (N m s/rad): light damping (ζ ≈ 0.3) of the rigid-body loop.  A gain
#: scan on the Quanser arm showed that about twice this on joint 2 destabilises link 2's first
#: mode at 0.157 kg through the non-collocated tip-angle feedback.
DEFAULT_KD: tuple[float, float] = (0.5, 0.04)

Gains = Union[float, Sequence[float]]


def _gain(value: Gains, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(2, float(arr))
    if arr.shape != (2,):
        raise SettingError(f"{name} must be a number or two numbers, got {value!r}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise SettingError(f"{name} must be finite and >= 0, got {value!r}")
    return arr


class PdController:
    """Decoupled joint PD(+I) on the measured tip angles.

    Parameters
    ----------
    kp : float or (2,) sequence
        Proportional gains, N m/rad.
    kd : float or (2,) sequence
        Derivative gains, N m s/rad.
    ki : float or (2,) sequence
        Integral gains, N m/(rad s) (default 0: plain PD).
    rate_filter_s : float
        Time constant of the first-order filter on the measured tip rate, s (``≥ 0``).
    torque_limit : float or (2,) sequence, optional
        Output clip (N m) used for integrator anti-windup; the runner clips independently.
    name : str
        Label in results.
    """

    preview = 1

    def __init__(
        self,
        kp: Gains = DEFAULT_KP,
        kd: Gains = DEFAULT_KD,
        ki: Gains = 0.0,
        *,
        rate_filter_s: float = 0.005,
        torque_limit: Gains | None = None,
        name: str = "pd",
    ) -> None:
        self.kp = _gain(kp, "kp")
        self.kd = _gain(kd, "kd")
        self.ki = _gain(ki, "ki")
        if not (np.isfinite(rate_filter_s) and rate_filter_s >= 0):
            raise SettingError(f"rate_filter_s must be finite and >= 0, got {rate_filter_s!r}")
        self.rate_filter_s = float(rate_filter_s)
        self.torque_limit = None if torque_limit is None else _gain(torque_limit, "torque_limit")
        if not isinstance(name, str) or not name:
            raise SettingError("name must be a non-empty string")
        self.name = name
        self._dt = 1e-3
        self._y_prev = np.zeros(2)
        self._r_prev: np.ndarray | None = None
        self._rate = np.zeros(2)
        self._integral = np.zeros(2)

    def __copy__(self) -> PdController:
        """An independent copy (as :func:`copy.deepcopy`): the run state is nested mutable
        data, and a shallow copy would share it with the original."""
        return copy.deepcopy(self)

    def reset(self, y0: np.ndarray, *, dt: float) -> None:
        """Start a run at measured tip angles ``y0`` (rad) with tick ``dt`` (s)."""
        y0, dt = reset_arguments(y0, dt)
        self._dt = float(dt)
        self._y_prev = y0.copy()
        self._r_prev = None
        self._rate = np.zeros(2)
        self._integral = np.zeros(2)

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Joint torques (N m) for tick ``k``; ``reference[0]`` is r at tick k+1 (rad)."""
        y = np.asarray(y, dtype=float)
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[0] < 1 or ref.shape[1] != 2:
            raise ShapeError(f"reference must have shape (>=1, 2), got {ref.shape}")
        r = ref[0]
        dt = self._dt
        r_rate = np.zeros(2) if self._r_prev is None else (r - self._r_prev) / dt
        alpha = dt / (self.rate_filter_s + dt)
        self._rate += alpha * ((y - self._y_prev) / dt - self._rate)
        e = r - y
        u = self.kp * e + self.kd * (r_rate - self._rate)
        if np.any(self.ki):
            candidate = self._integral + e * dt
            u_i = u + self.ki * candidate
            if self.torque_limit is None or np.all(np.abs(u_i) <= self.torque_limit):
                self._integral = candidate
            u = u + self.ki * self._integral
        self._y_prev = y.copy()
        self._r_prev = r.copy()
        return u
