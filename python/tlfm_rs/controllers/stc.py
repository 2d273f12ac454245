"""Self-tuning PID controller (STC) from the identified model, with online RLS.

The baseline of Pradhan & Subudhi 2014, section IV-B (eqs. 45-61), engineered so that it works
on the flexible arm (``docs/model.md``; ``docs/baselines.md`` lists every departure from the paper).
Everything runs at the identified model's period (``decimation`` loop ticks; the torque is held
in between).

**Model.**  The paper's STC needs, per link ``i``, a second-order ``A_i(z⁻¹)`` and a short
``B_i(z⁻¹)`` (eq. 45).  The shared identified model has higher orders, so the STC *reduces* it:
it fits, to the identification record the model carries (``y_data``, ``u_data``), the MISO
model of the same increment family with one lagged increment and two lags of both torques::

    Δy_i(t) = α_i Δy_i(t−1) + Σ_j (β_ij1 u_j(t−1) + β_ij2 u_j(t−2))

i.e. ``A_i = Δ(1 − α_i z⁻¹)`` (the paper's second-order ``A``) and ``B_ij = β_ij1 z⁻¹ + β_ij2 z⁻²``.
Both models are then adapted online by RLS (Rust :class:`tlfm_rs._core.Rls`, forgetting
``λ``, small initial covariance, trace bound).

**Decoupling (MIMO-aware).**  The arm is strongly coupled: joint 2's torque moves link 1's tip
about as much as joint 1's own torque.  A static decoupler ``D = B(1)⁻¹ diag B(1)`` built from
the adapted low-frequency (acceleration) gain matrix ``B(1) = [B_ij(1)]`` maps the two PID
outputs ``v`` to torques ``u = D v``; each loop then sees its own acceleration gain only, and
the other joint's remaining (dynamic) coupling is a disturbance the integral action rejects.
The loop of link ``i`` is designed on ``B_i,eff = Σ_j B_ij D_ji``.

**Design (every model tick).**  Solve the pole-placement Diophantine equation

    ``Δ A_i X_i + B_i,eff Y_i = P_i``  (``Δ = 1 − z⁻¹``; Sylvester system of the fixed degrees,
    preallocated, both links in one stacked solve: :meth:`StcController.design`)

with ``deg Y_i = 2`` — the PID polynomial ``L(z⁻¹)`` of eq. 48, converted to ``K``, ``T_I``,
``T_D`` by :func:`tlfm_rs.diophantine.pid_gains` (``v = 1``) — and ``X_i = 1 + x1 z⁻¹``, a
first-order filter on the PID increment.  ``P_i`` (:func:`design_polynomial`) has a dominant pair
of natural frequency ``bandwidth_hz`` and damping ``damping`` and its other poles real at
``exp(−α ω T)``: no pole at ``z = 0`` (the paper's ``E = 1`` minimum-variance choice is
deadbeat and unstable on this arm).  ``B``'s zeros (the sampled non-minimum-phase zero of the
tip-angle output) are not cancelled.

**Control law** (velocity form; the reference enters the integral path fully and the
proportional and derivative paths with the weights ``b`` = ``setpoint_weight`` and
``c`` = ``derivative_weight``)::

    X_i Δv_i(t) = Y_i(1)·r_i(t+1) + b·K_i·Δr_i(t+1) + c·y_i2·Δ²r_i(t+1) − Y_i(z⁻¹) y_i(t)
    u(t) = sat(u_fb(t−1) + D Δv(t) + u_ff(t)),    u_fb(t) = u(t) − u_ff(t)

with ``K_i = −(y_i1 + 2 y_i2)`` the proportional coefficient of ``Y_i`` and ``u_ff`` the
model-based feedforward of the reference (``feedforward_gain``; zero by default).  ``r(t+1)``
(from the preview) makes up for the model's one-sample input delay.  Saturating the accumulated
torque makes the velocity form its own anti-windup.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from tlfm_rs import _core
from tlfm_rs._validate import (
    fraction,
    integer,
    non_negative,
    per_channel,
    positive,
    reset_arguments,
)
from tlfm_rs.controllers.adaptive import (
    DEFAULT_BANDWIDTH_HZ,
    Limits,
    ModelTracker,
    ModelView,
    model_view,
)
from tlfm_rs.diophantine import (
    DELTA,
    FixedDegreeDiophantine,
    PidGains,
    pid_gains,
    poly_mul,
    solve_diophantine,
)
from tlfm_rs.errors import SettingError, ShapeError, SolverError

__all__ = [
    "DEFAULT_DAMPING",
    "DEFAULT_EXTRA_POLE_FACTOR",
    "StcController",
    "decoupler",
    "design_polynomial",
    "make_stc",
    "reduced_model",
    "stc_design",
]

#: Damping ratio of the dominant closed-loop pole pair.
DEFAULT_DAMPING = 0.8
#: The STC's other two closed-loop poles sit at ``exp(−1.2 ω T)``.  Faster ones ask for more
#: derivative gain: at 1.5 ω link 2's first mode rings (0.99 mm at 0.157 kg), at 2-3 ω it
#: diverges (docs/baselines.md).
DEFAULT_EXTRA_POLE_FACTOR = 1.2

def reduced_model(view: ModelView) -> ModelView:
    """The STC's low-order MISO models, fitted to the identification record of ``view``.

    Per output ``i``: increment target, terms ``dy_i[k-1]``, ``u1[k-1]``, ``u1[k-2]``,
    ``u2[k-1]``, ``u2[k-2]`` (the paper's second-order ``A`` and two-tap ``B`` per torque), by
    batch least squares on ``view.y_data`` / ``view.u_data``.

    Raises
    ------
    SettingError
        If the model carries no identification record long enough for the fit.
    """
    n_out = view.n_outputs
    structures, thetas = [], []
    for i in range(n_out):
        names = [f"dy{i + 1}[k-1]"] + [f"u{j + 1}[k-{b}]" for j in range(2) for b in (1, 2)]
        s = _core.NarmaxStructure(names, output=i, n_outputs=n_out, n_inputs=2, target="increment")
        if view.y_data.shape[0] < 10 * s.n_params:
            raise SettingError("the identified model carries no identification record to reduce")
        phi, target = s.regressor_matrix(view.y_data, view.u_data)
        thetas.append(np.asarray(_core.batch_least_squares(phi, target), float))
        structures.append(s)
    return ModelView(structures, thetas, view.decimation, view.tick, view.y_data, view.u_data)


def _reduced_polys(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A = Δ(1 − α z⁻¹)`` and ``B`` rows ``[0, β_j1, β_j2]`` of a reduced model's theta."""
    alpha = float(theta[0])
    a = poly_mul(DELTA, [1.0, -alpha])
    b = np.zeros((2, 3))
    b[0, 1:], b[1, 1:] = theta[1:3], theta[3:5]
    return a, b


def decoupler(b_gain: np.ndarray) -> np.ndarray:
    """Static decoupler ``D = G⁻¹ diag(G)`` of a 2×2 low-frequency gain matrix ``G``.

    ``G D = diag(G)``: loop ``i``'s virtual input drives only output ``i`` at low frequency.

    Raises
    ------
    SolverError
        If ``G`` is (numerically) singular or a diagonal entry is not positive.
    """
    g = np.asarray(b_gain, float)
    if g.shape != (2, 2) or not np.isfinite(g).all():
        raise SolverError("gain matrix must be a finite 2x2 array")
    det = float(np.linalg.det(g))
    g11, g22 = float(g[0, 0]), float(g[1, 1])
    if g11 <= 0 or g22 <= 0 or abs(det) < 1e-6 * abs(g11 * g22) or det <= 0:
        raise SolverError("gain matrix not decouplable (singular or wrong-signed)")
    return np.linalg.solve(g, np.array([[g11, 0.0], [0.0, g22]]))


# --------------------------------------------------------------------------------------------
# Pole placement
# --------------------------------------------------------------------------------------------


def design_polynomial(
    degree: int,
    *,
    period: float,
    bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
    damping: float = DEFAULT_DAMPING,
    extra_pole_factor: float = 3.0,
) -> np.ndarray:
    """Desired closed-loop characteristic polynomial ``P(z⁻¹)`` (monic).

    A dominant pair from ``s² + 2ζω s + ω²`` (``ω = 2π·bandwidth_hz``) mapped by ``z = exp(sT)``,
    and ``degree − 2`` real poles at ``exp(−extra_pole_factor·ω·T)``: no pole at ``z = 0`` for
    any finite bandwidth, so no deadbeat behaviour.

    Parameters
    ----------
    degree : int
        Degree of ``P`` (``≥ 2``).
    period : float
        Controller sample period ``T``, s.
    bandwidth_hz : float
        Natural frequency of the dominant pair, Hz.
    damping : float
        Its damping ratio ``ζ > 0`` (``ζ ≥ 1``: two real poles).
    extra_pole_factor : float
        Speed of the other (real) poles relative to ``ω``.

    Returns
    -------
    numpy.ndarray
        ``[1, p1, …, p_degree]``.
    """
    degree = integer(degree, "degree", 2)
    period = positive(period, "period")
    bandwidth_hz = positive(bandwidth_hz, "bandwidth_hz")
    damping = positive(damping, "damping")
    extra_pole_factor = positive(extra_pole_factor, "extra_pole_factor")
    w = 2 * math.pi * bandwidth_hz
    s = np.roots([1.0, 2 * damping * w, w * w])
    poles = list(np.exp(s * period))
    poles += [math.exp(-extra_pole_factor * w * period)] * (int(degree) - 2)
    return np.real(np.poly(poles))


def stc_design(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Controller polynomials of the self-tuning PID from ``Δ A X + B Y = P``.

    Parameters
    ----------
    a : array_like
        ``A(z⁻¹)`` of the link (level form, monic).
    b : array_like
        ``B(z⁻¹)`` of its (decoupled) input, ``b[0] = 0``, rad/(N m).
    p : array_like
        Desired characteristic polynomial, degree ``≤ deg ΔA + deg B − 1``.

    Returns
    -------
    x : numpy.ndarray
        ``X(z⁻¹)`` (``deg X = max(deg B − 1, deg P − deg ΔA)``; monic for a monic ``P`` and
        ``b[0] = 0``).
    y : numpy.ndarray
        ``Y(z⁻¹)``, N m/rad, ``deg Y = deg ΔA − 1``; the law is ``X Δu = T r − Y y``.

    Raises
    ------
    SolverError
        If ``ΔA`` and ``B`` share a factor (e.g. ``B(1) = 0``).
    """
    return solve_diophantine(poly_mul(DELTA, a), b, p, minimal="y")


def _limits(value: Limits, name: str) -> np.ndarray:
    return per_channel(value, name, 2, lower=0.0, strict=True)


# --------------------------------------------------------------------------------------------
# The controller
# --------------------------------------------------------------------------------------------


class StcController:
    """Decoupled self-tuning PID per link from the adapted reduced models (module docstring).

    Parameters
    ----------
    model : IdentifiedModel or ModelView
        The identified model shared by the comparison (its record is reduced, see
        :func:`reduced_model`).
    bandwidth_hz : float or (2,) sequence
        Dominant closed-loop natural frequency per link, Hz (the common tuning target).
    damping : float
        Dominant closed-loop damping ratio.
    extra_pole_factor : float
        The other closed-loop poles sit at ``exp(−extra_pole_factor·ω·T)``.
    setpoint_weight : float
        ``b`` in ``[0, 1]``: share of the reference in the proportional path.
    derivative_weight : float
        ``c`` in ``[0, 1]``: share of the reference in the derivative path.  Default 1, the
        paper's eq. 46 (the PID acts on the error): the paper's reference is a smooth quintic,
        so there is no kick, and the reference's rate and acceleration drive the loop ahead of
        the error.  0 keeps the reference out of the derivative path (no derivative kick on a
        step reference; docs/baselines.md).
    decouple : bool
        Use the static decoupler ``D`` (False: ``D = I``, fully decentralised).
    forgetting, p0, trace_max : float
        RLS settings, see :class:`ModelTracker`.
    adapt : bool
        Adapt the models and redesign online (False: fixed design from the identified model).
    feedforward_gain : float
        Scale ``g ≥ 0`` of the model-based feedforward of the reference from the preview
        (:meth:`_feedforward`; 0 = the PID alone).
    torque_limit : float or (2,) sequence
        Input limits, N m.
    name : str
        Label in results.
    """

    def __init__(
        self,
        model: Any,
        *,
        bandwidth_hz: Limits = DEFAULT_BANDWIDTH_HZ,
        damping: float = DEFAULT_DAMPING,
        extra_pole_factor: float = DEFAULT_EXTRA_POLE_FACTOR,
        setpoint_weight: float = 1.0,
        derivative_weight: float = 1.0,
        decouple: bool = True,
        forgetting: float = 0.998,
        p0: float = 1e-2,
        trace_max: float | None = None,
        adapt: bool = True,
        feedforward_gain: float = 0.0,
        torque_limit: Limits = 2.0,
        name: str = "stc",
    ) -> None:
        self.view = reduced_model(model_view(model))
        self.feedforward_gain = non_negative(feedforward_gain, "feedforward_gain")
        self.bandwidth_hz = _limits(bandwidth_hz, "bandwidth_hz")
        self.damping = positive(damping, "damping")
        self.extra_pole_factor = positive(extra_pole_factor, "extra_pole_factor")
        self.setpoint_weight = fraction(setpoint_weight, "setpoint_weight")
        self.derivative_weight = fraction(derivative_weight, "derivative_weight")
        self.decouple = bool(decouple)
        self.torque_limit = _limits(torque_limit, "torque_limit")
        self.name = str(name)
        self._rls: dict[str, Any] = {"forgetting": forgetting, "p0": p0, "trace_max": trace_max,
                                     "adapt": adapt}
        self.tracker = ModelTracker(self.view, **self._rls)
        # r(t+1) for the PID and r(t+2) for the model-based feedforward
        self.preview = 2 * self.view.decimation
        # per-tick design for the reduced models' degrees: ΔA 3, B 2, P 4 (module docstring)
        self._dioph = FixedDegreeDiophantine(3, 2, 4, minimal="y")
        self._p_cache: dict[tuple[float, float, float, float], np.ndarray] = {}
        self._start(np.zeros(2))

    def _start(self, y0: np.ndarray) -> None:
        self._y = np.tile(np.asarray(y0, float), (3, 1))  # y(t-2), y(t-1), y(t)
        self._r = np.tile(np.asarray(y0, float), (3, 1))  # r(t-1), r(t), r(t+1)
        self._dv = np.zeros((2, 2))  # Δv(t-2), Δv(t-1)
        self._u = np.zeros(2)
        self._u_fb = np.zeros(2)  # the PID's share of u (u minus the feedforward)
        self.d = np.eye(2)
        self._x = [np.ones(2), np.ones(2)]
        self._yp = [np.zeros(3), np.zeros(3)]
        self._law = self._law_coefficients()
        self.design_failures = 0

    @property
    def gains(self) -> list[PidGains | None]:
        """PID gains ``K``, ``T_I``, ``T_D`` of each link's current design (eq. 48, ``v = 1``).

        Computed on access from the design's ``Y`` polynomial; None for a link whose ``Y`` is
        not a PID polynomial (or before the first design).
        """
        out: list[PidGains | None] = []
        for yp in self._yp:
            try:
                out.append(pid_gains(yp, t=self.view.period, v=1.0))
            except SolverError:
                out.append(None)
        return out

    def __copy__(self) -> StcController:
        """An independent copy (as :func:`copy.deepcopy`): the run state is nested mutable
        data, and a shallow copy would share it with the original."""
        return copy.deepcopy(self)

    def reset(self, y0: np.ndarray, *, dt: float) -> None:
        """Start a run from tip angles ``y0`` (rad) with loop tick ``dt`` (s)."""
        y0, dt = reset_arguments(y0, dt, model_tick=self.view.tick)
        self.tracker = ModelTracker(self.view, **self._rls)
        self.tracker.reset(y0)
        self._start(y0)
        if not self._redesign():
            raise SolverError("STC: no stabilising design from the identified model")

    def _design_polynomial(self, i: int) -> np.ndarray:
        """``P`` of link ``i`` (:func:`design_polynomial`), cached on the current settings."""
        key = (
            float(self.view.period),
            float(self.bandwidth_hz[i]),
            self.damping,
            self.extra_pole_factor,
        )
        p = self._p_cache.get(key)
        if p is None:
            p = design_polynomial(
                4,
                period=key[0],
                bandwidth_hz=key[1],
                damping=key[2],
                extra_pole_factor=key[3],
            )
            self._p_cache[key] = p
        return p

    def design(
        self, thetas: Sequence[np.ndarray]
    ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """Decoupler and per-link ``(X, Y)`` (normalised to ``X(0) = 1``) from reduced thetas.

        The arithmetic of :func:`_reduced_polys`, :func:`decoupler`, :func:`design_polynomial`
        and :func:`stc_design` for the reduced models' fixed degrees, written out on floats
        with a preallocated Sylvester matrix (:class:`~tlfm_rs.diophantine.FixedDegreeDiophantine`)
        and a cached ``P``: every operation whose rounding could differ is the same numpy /
        LAPACK call as in the general path, so the design is the same to the last bit (tests
        compare the two).

        Parameters
        ----------
        thetas : sequence of numpy.ndarray
            Per link ``[α, β_11, β_12, β_21, β_22]`` (:func:`reduced_model`'s term order).

        Returns
        -------
        d : numpy.ndarray
            The decoupler (identity when ``decouple`` is off), shape ``(2, 2)``.
        designs : list of (numpy.ndarray, numpy.ndarray)
            ``(X, Y)`` per link, ``X = [1, x1]``-sized and ``Y`` of 3 coefficients.

        Raises
        ------
        SolverError
            If a model pole leaves the unit circle, the gains are not decouplable, a decoupled
            gain is not positive or the Diophantine equation has no usable solution.
        """
        ths = [np.asarray(th, float).tolist() for th in thetas]
        if not all(-1.0 < th[0] < 1.0 for th in ths):
            raise SolverError("reduced model pole outside the unit circle")
        # B_ij(1) of the rows [0, β_j1, β_j2]: 0 + (β_j1 + β_j2), as numpy's sum
        b_gain = np.array([[th[1] + th[2], th[3] + th[4]] for th in ths])
        d = decoupler(b_gain) if self.decouple else np.eye(2)
        (d00, d01), (d10, d11) = d.tolist()
        delta_as, b_effs = [], []
        for i, th in enumerate(ths):
            alpha = th[0]
            di0, di1 = (d00, d10) if i == 0 else (d01, d11)
            b_eff = [0.0 * di0 + 0.0 * di1, th[1] * di0 + th[3] * di1, th[2] * di0 + th[4] * di1]
            if not b_eff[0] + (b_eff[1] + b_eff[2]) > 0:
                raise SolverError("decoupled gain not positive")
            # ΔA = Δ·Δ(1 − α z⁻¹): the two convolutions, every product exact (factors ±1)
            t1 = -alpha - 1.0
            delta_a = [1.0, t1 - 1.0, alpha - t1, -alpha]
            if not all(map(math.isfinite, b_eff)):  # the general path's NonFiniteError, in order
                self._dioph.solve(delta_a, b_eff, self._design_polynomial(i))
            delta_as.append(delta_a)
            b_effs.append(b_eff)
        # both links' Diophantine equations in one stacked solve (any failure is a SolverError,
        # so the order of the checks does not change the outcome)
        solutions = self._dioph.solve_many(
            delta_as, b_effs, [self._design_polynomial(i) for i in range(len(ths))]
        )
        designs = []
        for x_arr, yp_arr in solutions:
            x, yp = x_arr.tolist(), yp_arr.tolist()
            if not all(map(math.isfinite, x + yp)) or abs(x[0]) < 1e-9:
                raise SolverError("non-finite design")
            # α = 0 drops a degree of ΔA: pad to the PID's three and X's ≤ 3 coefficients
            if len(yp) > 3 or len(x) > 3:
                raise SolverError("design outside the PID form")
            yp += [0.0] * (3 - len(yp))
            x0 = x[0]
            designs.append((np.array([v / x0 for v in x]), np.array([v / x0 for v in yp])))
        return d, designs

    def _redesign(self) -> bool:
        """Decoupler and PID design from the current models; keep the old ones on failure."""
        try:
            d, designs = self.design(self.tracker.thetas)
        except SolverError:
            self.design_failures += 1
            return False
        self.d = d
        for i, (x, yp) in enumerate(designs):
            self._x[i], self._yp[i] = x, yp
        self._law = self._law_coefficients()
        return True

    def _law_coefficients(self) -> list[tuple[float, float, float]]:
        """Per link ``(Y(1), K, y2)`` of the current design, as the control law uses them."""
        out = []
        for yp in self._yp:
            kp = -(yp[1] + 2 * yp[2])  # the Δ coefficient of Y: the proportional gain K
            out.append((float(yp.sum()), float(kp), float(yp[2])))
        return out

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Joint torques (N m) for tick ``k``: recomputed every model period, held between."""
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[0] < self.preview or ref.shape[1] != 2:
            raise ShapeError(f"reference must have shape (>={self.preview}, 2), got {ref.shape}")
        if k % self.view.decimation != 0:
            return self._u.copy()
        y = np.asarray(y, dtype=float)
        if k > 0:
            self.tracker.measure(y)
            if self.tracker.adapt:
                self._redesign()
        # shift the private histories in place (same layout, hence the same dot products)
        self._y[:-1] = self._y[1:]
        self._y[-1] = y
        self._r[:-1] = self._r[1:]
        self._r[-1] = ref[self.view.decimation - 1]
        dv = np.empty(2)
        for i in range(2):
            x, yp = self._x[i], self._yp[i]
            y_sum, kp, y2 = self._law[i]
            r2, r1, r0 = self._r[:, i].tolist()  # r(t-1), r(t), r(t+1)
            yi = self._y[::-1, i]  # y(t), y(t-1), y(t-2)
            drive = (
                y_sum * r0
                + self.setpoint_weight * kp * (r0 - r1)
                + self.derivative_weight * y2 * (r0 - 2 * r1 + r2)
            )
            if x.size == 2:  # the usual first-order X: a single product
                x_term = float(x[1]) * float(self._dv[1, i])
            else:
                x_term = float(x[1:] @ self._dv[::-1, i][: x.size - 1])
            dv[i] = drive - float(yp @ yi) - x_term
        u_ff = self._feedforward(ref) if self.feedforward_gain > 0.0 else np.zeros(2)
        # np.clip's own arithmetic, without its wrapper
        u = np.minimum(np.maximum(self._u_fb + self.d @ dv + u_ff, -self.torque_limit),
                       self.torque_limit)
        u_fb = u - u_ff
        applied = np.linalg.solve(self.d, u_fb - self._u_fb)
        self._dv[0] = self._dv[1]
        self._dv[1] = applied
        self._u = u
        self._u_fb = u_fb
        self.tracker.apply(u)
        return u.copy()

    def _feedforward(self, ref: np.ndarray) -> np.ndarray:
        """Model-based feedforward (N m) of the reference from the adapted reduced models.

        The reduced model ``Δy(t+1) = α Δy(t) + B1 u(t) + B2 u(t−1)`` (per link ``α``, MISO
        ``B``) held at a constant torque gives ``Δy(t+1) − α Δy(t) = B(1) u``, ``B(1) = B1 + B2``
        (the adapted low-frequency gain matrix).  The feedforward asks that of the reference,
        centred on the two model periods ``u(t)`` acts on::

            u_ff = g · B(1)⁻¹ · ½ [(Δr(t+1) + Δr(t+2)) − α (Δr(t) + Δr(t+1))]

        with ``r(t+1), r(t+2)`` from the preview.  Not the exact inverse (it would cancel link
        1's zero outside the unit circle); zero when ``B(1)`` is singular.
        """
        m = self.view.decimation
        r_m1, r_0, r_1 = self._r[0], self._r[1], self._r[2]
        r_2 = ref[2 * m - 1]
        d0, d1, d2 = r_0 - r_m1, r_1 - r_0, r_2 - r_1
        ths = self.tracker.thetas
        alpha = np.array([float(th[0]) for th in ths])
        b_gain = np.array([[th[1] + th[2], th[3] + th[4]] for th in ths], dtype=float)
        w = 0.5 * ((d1 + d2) - alpha * (d0 + d1))
        try:
            u_ff = np.linalg.solve(b_gain, w)
        except np.linalg.LinAlgError:
            return np.zeros(2)
        if not np.all(np.isfinite(u_ff)):
            return np.zeros(2)
        return self.feedforward_gain * u_ff


def make_stc(
    *, payload_hint: float | None = None, model: Any = None, **options: Any
) -> StcController:
    """Factory of the self-tuning PID (registry name ``"stc"``); needs the identified ``model``.

    ``payload_hint`` is not used: the STC follows the payload through its online RLS.
    """
    return StcController(model, **options)



#: Settings ``tlfm_rs.tuning`` searches for ``stc``: ``(kind, low, high, scale, default)``.
SEARCH_SPACE: dict[str, tuple] = {
    "bandwidth_hz": ("float", 0.3, 2.5, "log", DEFAULT_BANDWIDTH_HZ),
    "damping": ("float", 0.5, 1.5, "linear", DEFAULT_DAMPING),
    "extra_pole_factor": ("float", 0.8, 3.0, "log", DEFAULT_EXTRA_POLE_FACTOR),
    "derivative_weight": ("float", 0.0, 1.0, "linear", 1.0),
    "forgetting": ("float", 0.99, 1.0, "linear", 0.998),
    "feedforward_gain": ("float", 0.0, 1.5, "linear", 0.0),
}
