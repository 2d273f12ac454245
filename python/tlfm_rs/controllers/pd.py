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

:class:`PdffController` (registry name ``pdff``) is the practitioner's version: the same PD plus
the rigid-body inverse dynamics of the reference, computed from the preview through the nominal
plant parameters (no measured state enters the feedforward).

:func:`closed_loop_poles` linearises the PD loop on the assumed-modes plant about a resting
target (numerical Jacobian of the plant's equations of motion) and returns the eigenvalues: the
check that a gain setting is stable before it is run.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, Union

import numpy as np

from tlfm_rs._validate import non_negative, per_channel, positive, reset_arguments
from tlfm_rs.errors import SettingError, ShapeError

__all__ = [
    "DEFAULT_KD",
    "DEFAULT_KP",
    "DEFAULT_RATE_FILTER_S",
    "PDFF_SEARCH_SPACE",
    "PD_SEARCH_SPACE",
    "PdController",
    "PdffController",
    "closed_loop_poles",
    "design_check",
    "rigid_inverse_dynamics",
]

#: Default proportional gains (N m/rad).  Joint 1 drives ~0.14 kg m² (hub, link 1 and the elbow
#: drive at its tip), joint 2 ~0.01 kg m²: about a 1 Hz rigid-body bandwidth on both joints, well
#: below the first flexible modes (3-5 Hz).
DEFAULT_KP: tuple[float, float] = (6.0, 0.6)
#: Default derivative gains (N m s/rad).  With the tip-angle (non-collocated) feedback the rate
#: path excites link 2's first mode: kd = (0.5, 0.04) with a 5 ms rate filter leaves a 9.5 Hz
#: mode with damping ratio -0.004 at 0.157 kg, a slowly growing oscillation
#: (:func:`closed_loop_poles`).
DEFAULT_KD: tuple[float, float] = (0.3, 0.04)
#: Default time constant of the rate filter, s: 20 ms rolls the derivative off below link 2's
#: first mode; with the default gains every closed-loop eigenvalue, linearised about the paper's
#: target, has a real part below -0.15 1/s at 0, 0.157 and 1.0 kg (:func:`closed_loop_poles`).
DEFAULT_RATE_FILTER_S = 0.02

Gains = Union[float, Sequence[float]]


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
        rate_filter_s: float = DEFAULT_RATE_FILTER_S,
        torque_limit: Gains | None = None,
        name: str = "pd",
    ) -> None:
        self.kp = per_channel(kp, "kp", 2, lower=0.0)
        self.kd = per_channel(kd, "kd", 2, lower=0.0)
        self.ki = per_channel(ki, "ki", 2, lower=0.0)
        self.rate_filter_s = non_negative(rate_filter_s, "rate_filter_s")
        self.torque_limit = None if torque_limit is None else per_channel(torque_limit, "torque_limit", 2, lower=0.0)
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


def rigid_inverse_dynamics(
    params: object, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
) -> np.ndarray:
    """Joint torques (N m) of the rigid two-link arm of ``params`` at ``(q, q̇, q̈)``.

    The links are straight uniform rods (mass ``ρ_i l_i``), link 1 carries the elbow drive
    (``m_h2``, ``J_h2``) at its tip, link 2 the payload (``Mp``, ``Jp``); no gravity (horizontal
    plane).  With ``a = J_h1 + ρ1 l1³/3 + (m_h2 + ρ2 l2 + Mp) l1²``,
    ``b = ρ2 l2³/3 + Mp l2² + Jp``, ``c = (ρ2 l2/2 + Mp) l1 l2``::

        B = [[a + b + 2c cos q2 (+J_h2), b + c cos q2 (+J_h2)], [·, b + J_h2]]
        h = c sin q2 [−(2 q̇1 q̇2 + q̇2²), q̇1²]
        τ = B q̈ + h + diag(hub_damping) q̇

    (``+J_h2`` when ``params.elbow_inertia == "absolute"``: the elbow hub turns with link 2).

    Parameters
    ----------
    params : PlantParams
        Nominal parameters.
    q, qd, qdd : (2,) array_like
        Joint angles (rad), rates (rad/s) and accelerations (rad/s²).

    Returns
    -------
    numpy.ndarray
        Shape ``(2,)``.
    """
    p: Any = params
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    qdd = np.asarray(qdd, dtype=float)
    m1, m2 = p.rho1 * p.l1, p.rho2 * p.l2
    a = p.J_h1 + m1 * p.l1**2 / 3 + (p.m_h2 + m2 + p.payload) * p.l1**2
    b = m2 * p.l2**2 / 3 + p.payload * p.l2**2 + p.payload_inertia
    c = (m2 / 2 + p.payload) * p.l1 * p.l2
    absolute = p.elbow_inertia == "absolute"
    jh = p.J_h2 if absolute else 0.0
    cos2, sin2 = math.cos(q[1]), math.sin(q[1])
    b11 = a + b + 2 * c * cos2 + jh
    b12 = b + c * cos2 + jh
    b22 = b + p.J_h2
    h1 = -c * sin2 * (2 * qd[0] * qd[1] + qd[1] ** 2)
    h2 = c * sin2 * qd[0] ** 2
    return np.array([
        b11 * qdd[0] + b12 * qdd[1] + h1 + p.hub_damping1 * qd[0],
        b12 * qdd[0] + b22 * qdd[1] + h2 + p.hub_damping2 * qd[1],
    ])


class PdffController(PdController):
    """Tip-angle PD plus rigid inverse-dynamics feedforward of the reference (``pdff``).

    ``τ = τ_PD + g·τ_ff(r, ṙ, r̈)`` with ``τ_ff`` the rigid two-link arm's inverse dynamics
    (:func:`rigid_inverse_dynamics`) from nominal parameters (``params``, default the Quanser
    data sheet at ``payload``, the payload a user weighed).  ``r, ṙ, r̈`` at tick ``k+2`` come
    from the preview by central differences: ``r(k+2)``, ``(r(k+3) − r(k+1)) / 2dt`` and
    ``(r(k+3) − 2 r(k+2) + r(k+1)) / dt²``.  Nothing measured enters the feedforward.

    Parameters
    ----------
    params : PlantParams, optional
        Nominal plant parameters (default ``PlantParams.quanser_2dsfl(payload=payload)``).
    payload : float
        Payload (kg) of the nominal model when ``params`` is None.
    feedforward_gain : float
        ``g``, scale of the feedforward torque (``≥ 0``; 1 is the full inverse dynamics).
    kp, kd, ki, rate_filter_s, torque_limit :
        As for :class:`PdController`.
    name : str
        Label in results.
    """

    preview = 3

    def __init__(
        self,
        kp: Gains = DEFAULT_KP,
        kd: Gains = DEFAULT_KD,
        ki: Gains = 0.0,
        *,
        params: object | None = None,
        payload: float = 0.157,
        feedforward_gain: float = 1.0,
        rate_filter_s: float = DEFAULT_RATE_FILTER_S,
        torque_limit: Gains | None = None,
        name: str = "pdff",
    ) -> None:
        super().__init__(kp, kd, ki, rate_filter_s=rate_filter_s, torque_limit=torque_limit,
                         name=name)
        from tlfm_rs.params import PlantParams

        if not (np.isfinite(feedforward_gain) and feedforward_gain >= 0):
            raise SettingError(
                f"feedforward_gain must be finite and >= 0, got {feedforward_gain!r}")
        self.feedforward_gain = float(feedforward_gain)
        if params is None:
            if isinstance(payload, bool) or not (np.isfinite(payload) and payload >= 0):
                raise SettingError(f"payload must be finite and >= 0, got {payload!r}")
            params = PlantParams.quanser_2dsfl(payload=float(payload))
        elif not isinstance(params, PlantParams):
            raise SettingError(f"params must be a PlantParams, got {type(params).__name__}")
        self.params = params

    def feedforward(self, r: np.ndarray, r_rate: np.ndarray, r_acc: np.ndarray) -> np.ndarray:
        """Rigid inverse dynamics (N m) at tip angles ``r`` (rad), rates (rad/s), accelerations."""
        return rigid_inverse_dynamics(self.params, r, r_rate, r_acc)

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """PD torque plus the feedforward of the preview (N m); ``reference`` ≥ 3 rows."""
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[0] < 3 or ref.shape[1] != 2:
            raise ShapeError(f"reference must have shape (>=3, 2), got {ref.shape}")
        u = super().step(k, y, ref)
        if self.feedforward_gain == 0.0:
            return u
        dt = self._dt
        r_rate = (ref[2] - ref[0]) / (2 * dt)
        r_acc = (ref[2] - 2 * ref[1] + ref[0]) / (dt * dt)
        return u + self.feedforward_gain * self.feedforward(ref[1], r_rate, r_acc)


def closed_loop_poles(
    kp: Gains = DEFAULT_KP,
    kd: Gains = DEFAULT_KD,
    *,
    rate_filter_s: float = DEFAULT_RATE_FILTER_S,
    payload: float = 0.157,
    target: Sequence[float] = (np.pi / 4, np.pi / 6),
    params: object | None = None,
    modes_per_link: int = 2,
) -> np.ndarray:
    """Eigenvalues (1/s) of the PD loop on the plant, linearised about a resting ``target``.

    State: the plant's ``[q, q̇]`` and the two filtered tip rates.  The plant's Jacobians come
    from :meth:`tlfm_rs.plant.FlexibleArm.linearize`; the loop is the
    continuous-time PD ``τ = kp (r − y) − kd ẏ_f``, ``τ_f ẏ_f' = ẏ − ẏ_f`` with ``y`` the tip
    angles (the feedforward of :class:`PdffController` is zero at rest and does not change the
    linearisation).

    Parameters
    ----------
    kp, kd : float or (2,) sequence
        Gains as for :class:`PdController`.
    rate_filter_s : float
        Rate filter time constant, s (``> 0``).
    payload : float
        Payload of the plant, kg (ignored when ``params`` is given).
    target : (2,) sequence of float
        Joint angles of the resting point, rad (no deflection at rest).
    params : PlantParams, optional
        Plant parameters (default the Quanser data sheet at ``payload``).
    modes_per_link : int
        Assumed modes per link.

    Returns
    -------
    numpy.ndarray
        Complex eigenvalues, shape ``(2·n_coords + 2,)``; the loop is stable when every real
        part is negative.
    """
    from tlfm_rs.params import PlantParams
    from tlfm_rs.plant import FlexibleArm

    rate_filter_s = positive(rate_filter_s, "rate_filter_s")
    kp_m = np.diag(per_channel(kp, "kp", 2, lower=0.0))
    kd_m = np.diag(per_channel(kd, "kd", 2, lower=0.0))
    if params is None:
        params = PlantParams.quanser_2dsfl(payload=float(payload))
    arm = FlexibleArm(params, modes_per_link=modes_per_link)  # type: ignore[arg-type]
    n = arm.n_coords
    q0 = np.zeros(n)
    q0[:2] = np.asarray(target, dtype=float)
    a_x, b_x, c_full, _ = arm.linearize(q0, np.zeros(n), np.zeros(2))
    c = c_full[:, :n]
    a = np.zeros((2 * n + 2, 2 * n + 2))
    a[: 2 * n, : 2 * n] = a_x - b_x @ kp_m @ np.hstack([c, np.zeros((2, n))])
    a[: 2 * n, 2 * n :] = -b_x @ kd_m
    a[2 * n :, n : 2 * n] = c / rate_filter_s
    a[2 * n :, 2 * n :] = -np.eye(2) / rate_filter_s
    return np.linalg.eigvals(a)


#: Settings ``tlfm_rs.tuning`` searches for ``pd``: ``(kind, low, high, scale, default)``;
#: ``"kp[i]"`` is joint ``i``'s gain.
PD_SEARCH_SPACE: dict[str, tuple] = {
    "kp[0]": ("float", 1.0, 40.0, "log", DEFAULT_KP[0]),
    "kp[1]": ("float", 0.1, 4.0, "log", DEFAULT_KP[1]),
    "kd[0]": ("float", 0.02, 2.0, "log", DEFAULT_KD[0]),
    "kd[1]": ("float", 0.002, 0.2, "log", DEFAULT_KD[1]),
    "rate_filter_s": ("float", 0.002, 0.05, "log", DEFAULT_RATE_FILTER_S),
}
#: Settings searched for ``pdff``: the PD's and the feedforward's scale.
PDFF_SEARCH_SPACE: dict[str, tuple] = {
    **PD_SEARCH_SPACE,
    "feedforward_gain": ("float", 0.5, 1.5, "linear", 1.0),
}

#: Payloads (kg) at which :func:`design_check` requires a stable linearised loop: the range the
#: arm is built for, empty to 1 kg, in steps of 0.1 kg (none is a payload of the report).  The
#: ends alone do not cover it: a gain set stable at 0 and 1 kg can be unstable at 0.1-0.2 kg.
STABILITY_CHECK_PAYLOADS = tuple(round(0.1 * i, 1) for i in range(11))


#: Resting point (rad) of :func:`design_check`: the tuning scenarios' target.
STABILITY_CHECK_TARGET = (0.6, 0.3)


def design_check(options: dict) -> bool:
    """True when the PD loop of ``options`` is stable linearised about
    :data:`STABILITY_CHECK_TARGET` at :data:`STABILITY_CHECK_PAYLOADS` (every eigenvalue's real part
    < 0; :func:`closed_loop_poles`).

    The practitioner's check before running a gain setting; ``tlfm_rs.tuning`` applies it to
    every PD and PD+FF trial.
    """
    kp = options.get("kp", DEFAULT_KP)
    kd = options.get("kd", DEFAULT_KD)
    tf = options.get("rate_filter_s", DEFAULT_RATE_FILTER_S)
    for kg in STABILITY_CHECK_PAYLOADS:
        poles = closed_loop_poles(kp, kd, rate_filter_s=tf, payload=kg,
                                  target=STABILITY_CHECK_TARGET)
        if not np.max(poles.real) < 0.0:
            return False
    return True
