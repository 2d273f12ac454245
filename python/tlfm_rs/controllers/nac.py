"""Nonlinear adaptive controller (NAC): extended-horizon inverse of the identified NARMAX models.

The regressor-based NAC of Pradhan & Subudhi 2014 chooses the torque by certainty equivalence:
the input that makes the adapted model's prediction meet the reference.  Its one-step form
(``ŷ(t+1) = r(t+1)``, solved for ``u(t)``) inverts the model's input polynomial and therefore
cancels its zeros; on this arm link 1's sampled tip-angle model has a zero outside the unit
circle (near −3 to −6), so the one-step inverse is unstable (``docs/model.md``).  This NAC is the
*extended-horizon* inverse instead (Ydstie 1984): at model tick ``t`` it chooses one torque
pair ``u(t)``, held over ``N`` model periods, such that the nonlinear MIMO prediction ``N``
steps ahead meets the reference::

    ŷ(t+N | u(t) = … = u(t+N−1)) = r(t+N)        (both links at once)

A constant input held over a long horizon does not invert the fast zeros: for a rigid double
integrator this law is a PD with ``ω_n = √2/(N T)`` and ``ζ = 1/√2``, so ``N`` follows from the
common bandwidth target (``N = round(√2 / (2π f_b T))``, docs/baselines.md).

The prediction is the identified polynomial NARMAX system (Rust
:class:`tlfm_rs._core.NarmaxSystem`), which is exact in its inputs' powers; the equation in
``Δu = u(t) − u(t−1)`` is solved by Newton's method with the exact Jacobian from
``predict_moves`` (one iteration for a model linear in ``u``), with a small Tikhonov (input-move)
weight ``ρ`` for a well-posed solve.  Both joints' torques are solved together (the MISO
models see both torques: the coupling is inverted, not ignored).  The models adapt online by
RLS (Rust :class:`tlfm_rs._core.Rls`), as in the STC; torques are clipped to the input limits.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from tlfm_rs import _core
from tlfm_rs._validate import integer, non_negative, per_channel, positive, reset_arguments
from tlfm_rs.controllers.adaptive import DEFAULT_BANDWIDTH_HZ, Limits, ModelTracker, model_view
from tlfm_rs.errors import ShapeError

__all__ = ["NacController", "horizon_for_bandwidth", "make_nac", "solve_inverse"]


def horizon_for_bandwidth(bandwidth_hz: float, period: float) -> int:
    """Extended horizon ``N`` (model periods) giving natural frequency ``bandwidth_hz``.

    For a double integrator under the held-input ``N``-step inverse, ``ω_n = √2/(N T)``.

    Parameters
    ----------
    bandwidth_hz : float
        Target natural frequency, Hz.
    period : float
        Model period ``T``, s.

    Returns
    -------
    int
        ``max(2, round(√2 / (2π·bandwidth_hz·T)))``.
    """
    bandwidth_hz = positive(bandwidth_hz, "bandwidth_hz")
    period = positive(period, "period")
    return max(2, round(math.sqrt(2.0) / (2 * math.pi * bandwidth_hz * period)))


def solve_inverse(
    system: Any,
    thetas: list[np.ndarray],
    y_hist: np.ndarray,
    u_hist: np.ndarray,
    e_hist: np.ndarray,
    target: np.ndarray,
    *,
    horizon: int,
    rho: float = 1e-3,
    iterations: int = 3,
    tol: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray]:
    """Held input move ``Δu`` whose ``horizon``-step prediction meets ``target``.

    Minimises ``‖target − ŷ(t+N)‖² + ρ̄ ‖Δu‖²`` with ``ρ̄ = ρ·trace(JᵀJ)/n_inputs`` by Newton
    (Gauss-Newton) steps on the exact polynomial predictions.

    Parameters
    ----------
    system : tlfm_rs._core.NarmaxSystem
        The model.
    thetas : list of numpy.ndarray
        Its parameters per output.
    y_hist, u_hist, e_hist : numpy.ndarray
        Histories as for ``NarmaxSystem.predict_moves``: ``y_hist``, ``e_hist`` end at ``y(t)``
        (rad), ``u_hist`` at ``u(t−1)`` (N m); equal row counts.
    target : numpy.ndarray
        ``r(t+N)``, rad, shape ``(n_outputs,)``.
    horizon : int
        ``N`` (model periods).
    rho : float
        Relative move weight (``≥ 0``).
    iterations : int
        Newton iterations (``≥ 1``).
    tol : float
        Stop when the step is below this (N m).

    Returns
    -------
    du : numpy.ndarray
        The move (N m), shape ``(n_inputs,)``: ``u(t) = u(t−1) + du``.
    predicted : numpy.ndarray
        ``ŷ(t+N)`` at ``du`` (rad).
    """
    n_in = int(system.n_inputs)
    du = np.zeros(n_in)
    eye = np.eye(n_in)
    target_arr = np.asarray(target, float)
    for _ in range(max(1, int(iterations))):
        pred, jac = system.predict_moves(
            thetas, y_hist, u_hist, e_hist, du.reshape(n_in, 1), horizon=horizon, blocks=[horizon]
        )
        pred_n = np.asarray(pred, float)[-1]
        j = np.asarray(jac, float)[-1]  # (n_outputs, n_inputs)
        if not (np.isfinite(pred_n).all() and np.isfinite(j).all()):
            return np.zeros(n_in), np.full(len(target), np.nan)
        jt = j.T
        jtj = jt @ j  # computed once: the same product for the weight and the Hessian
        reg = rho * float(np.trace(jtj)) / n_in
        h = jtj + reg * eye
        g = jt @ (target_arr - pred_n) - reg * du
        try:
            step = np.linalg.solve(h, g)
        except np.linalg.LinAlgError:
            break
        du = du + step
        if np.max(np.abs(step)) < tol:
            break
    pred, _ = system.predict_moves(
        thetas, y_hist, u_hist, e_hist, du.reshape(n_in, 1), horizon=horizon, blocks=[horizon]
    )
    return du, np.asarray(pred, float)[-1]


class NacController:
    """Extended-horizon certainty-equivalence inverse of the adapted NARMAX models.

    Parameters
    ----------
    model : IdentifiedModel or ModelView
        The identified model shared by the comparison.
    bandwidth_hz : float
        Common bandwidth target, Hz; sets ``horizon`` when that is None.
    horizon : int, optional
        Extended horizon ``N`` in model periods (default from ``bandwidth_hz``).
    rho : float
        Relative input-move weight of the solve (regularisation, ``≥ 0``).
    iterations : int
        Newton iterations per model tick.
    forgetting, p0, trace_max : float
        RLS settings (see :class:`tlfm_rs.controllers.adaptive.ModelTracker`).
    adapt : bool
        Adapt the models online.
    torque_limit : float or (2,) sequence
        Input limits, N m.
    name : str
        Label in results.
    """

    def __init__(
        self,
        model: Any,
        *,
        bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
        horizon: int | None = None,
        rho: float = 1e-3,
        iterations: int = 2,
        forgetting: float = 0.998,
        p0: float = 1e-2,
        trace_max: float | None = None,
        adapt: bool = True,
        torque_limit: Limits = 2.0,
        name: str = "nac",
    ) -> None:
        self.view = model_view(model)
        if horizon is None:
            horizon = horizon_for_bandwidth(bandwidth_hz, self.view.period)
        self.horizon = integer(horizon, "horizon", 1)
        self.rho = non_negative(rho, "rho")
        self.iterations = integer(iterations, "iterations", 1)
        self.torque_limit = per_channel(torque_limit, "torque_limit", 2, lower=0.0, strict=True)
        self.name = str(name)
        self._rls: dict[str, Any] = {"forgetting": forgetting, "p0": p0, "trace_max": trace_max,
                                     "adapt": adapt}
        self.system = _core.NarmaxSystem(self.view.structures)
        self.tracker = ModelTracker(self.view, **self._rls)
        self.preview = self.horizon * self.view.decimation
        self._u = np.zeros(2)
        self.fallbacks = 0

    def __copy__(self) -> NacController:
        """An independent copy (as :func:`copy.deepcopy`): the run state is nested mutable
        data, and a shallow copy would share it with the original."""
        return copy.deepcopy(self)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        del state["system"]  # stateless: rebuilt from the structures
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.system = _core.NarmaxSystem(self.view.structures)

    def reset(self, y0: np.ndarray, *, dt: float) -> None:
        """Start a run from tip angles ``y0`` (rad) with loop tick ``dt`` (s)."""
        y0, dt = reset_arguments(y0, dt, model_tick=self.view.tick)
        self.tracker = ModelTracker(self.view, **self._rls)
        self.tracker.reset(y0)
        self._u = np.zeros(2)
        self.fallbacks = 0

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Joint torques (N m) for tick ``k``: recomputed every model period, held between."""
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[0] < self.preview or ref.shape[1] != 2:
            raise ShapeError(f"reference must have shape (>={self.preview}, 2), got {ref.shape}")
        if k % self.view.decimation != 0:
            return self._u.copy()
        tr = self.tracker
        if k > 0:
            tr.measure(np.asarray(y, dtype=float))
        du, pred = solve_inverse(
            self.system,
            tr.thetas,
            tr.y_hist,
            tr.u_hist,
            tr.e_hist,
            ref[self.preview - 1],
            horizon=self.horizon,
            rho=self.rho,
            iterations=self.iterations,
        )
        if not np.isfinite(pred).all():
            self.fallbacks += 1
            du = np.zeros(2)
        # np.clip's own arithmetic, without its wrapper
        self._u = np.minimum(np.maximum(self._u + du, -self.torque_limit), self.torque_limit)
        tr.apply(self._u)
        return self._u.copy()


def make_nac(
    *, payload_hint: float | None = None, model: Any = None, **options: Any
) -> NacController:
    """Factory of the NAC (registry name ``"nac"``); needs the identified ``model``.

    ``payload_hint`` is not used: the NAC follows the payload through its online RLS.
    """
    return NacController(model, **options)



#: Settings ``tlfm_rs.tuning`` searches for ``nac``: ``(kind, low, high, scale, default)``.
#: The horizon (model periods) reaches the 0.5 s reference window every controller is offered.
SEARCH_SPACE: dict[str, tuple] = {
    "horizon": ("int", 3, 50, "log", 23),
    "rho": ("float", 1e-5, 1e-1, "log", 1e-3),
    "forgetting": ("float", 0.99, 1.0, "linear", 0.998),
    "p0": ("float", 1e-4, 1e2, "log", 1e-2),
}
