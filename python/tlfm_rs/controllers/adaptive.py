"""The identified model as the adaptive baselines (STC and NAC) use it, and its online tracker.

:func:`model_view` reads an :class:`tlfm_rs.identification.IdentifiedModel` (or any object
with the same fields) into a :class:`ModelView` of compiled structures and parameters;
:class:`ModelTracker` keeps the histories at the model rate and adapts one Rust RLS per output.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

from tlfm_rs import _core
from tlfm_rs._validate import flag, real
from tlfm_rs.controllers._state import rls_from_state, rls_state
from tlfm_rs.errors import SettingError

__all__ = ["DEFAULT_BANDWIDTH_HZ", "Limits", "ModelTracker", "ModelView", "model_view"]

#: Common tuning target of the three controllers (docs/baselines.md): natural frequency of the
#: dominant closed-loop pole pair, Hz.  About a third of the arm's lowest flexible mode (3-5 Hz).
DEFAULT_BANDWIDTH_HZ = 1.0

Limits = Union[float, Sequence[float]]


# --------------------------------------------------------------------------------------------
# The identified model, seen from the baselines
# --------------------------------------------------------------------------------------------


@dataclass
class ModelView:
    """What the STC and NAC take from an identified model.

    Attributes
    ----------
    structures : list of tlfm_rs._core.NarmaxStructure
        One per output (tip angle), inputs = both joint torques.
    thetas : list of numpy.ndarray
        Parameters per output, in the structure's term order.
    decimation : int
        Model period in loop ticks.
    tick : float
        Loop tick the model was identified for, s.
    y_data, u_data : numpy.ndarray
        The identification record at the model period (rad, N m), shape ``(N, 2)``; may be
        empty.
    """

    structures: list[Any]
    thetas: list[np.ndarray]
    decimation: int
    tick: float
    y_data: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    u_data: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def n_outputs(self) -> int:
        """Number of modelled outputs."""
        return len(self.structures)

    @property
    def max_lag(self) -> int:
        """History length (model samples) every structure needs."""
        return max(int(s.max_lag) for s in self.structures)

    @property
    def period(self) -> float:
        """Model sample period, s."""
        return self.decimation * self.tick


def model_view(model: Any) -> ModelView:
    """Read an identified model (:class:`tlfm_rs.identification.IdentifiedModel`).

    Parameters
    ----------
    model : IdentifiedModel or ModelView
        Needs ``structures`` (term names per output; ``terms`` is also read), ``targets``, ``thetas``, ``decimation`` and
        ``tick`` (s); ``y_data`` / ``u_data`` are used when present.

    Raises
    ------
    SettingError
        If ``model`` is None or lacks one of these.
    """
    if model is None:
        raise SettingError(
            "STC/NAC need the identified model (model=...): see "
            "tlfm_rs.identification.identify_model"
        )
    if isinstance(model, ModelView):
        return model
    terms = getattr(model, "structures", None)
    if terms is None:
        terms = getattr(model, "terms", None)
    try:
        targets, thetas = model.targets, model.thetas
        decimation, tick = int(model.decimation), float(model.tick)
    except AttributeError as exc:
        raise SettingError(
            f"model must be an IdentifiedModel, got {type(model).__name__} ({exc})"
        ) from None
    if terms is None:
        raise SettingError(
            f"model must be an IdentifiedModel, got {type(model).__name__} (no term structures)"
        )
    terms = [list(getattr(t, "term_names", t)) for t in terms]
    n_out = len(terms)
    structures = [
        _core.NarmaxStructure(list(names), output=i, n_outputs=n_out, n_inputs=2, target=tgt)
        for i, (names, tgt) in enumerate(zip(terms, targets))
    ]
    th = [np.asarray(t, dtype=float).copy() for t in thetas]
    if len(th) != n_out or any(t.size != s.n_params for t, s in zip(th, structures)):
        raise SettingError("identified model: one theta per structure, one entry per term")
    if decimation < 1 or not (np.isfinite(tick) and tick > 0):
        raise SettingError("identified model: decimation >= 1 and tick > 0 required")
    y_data = np.asarray(getattr(model, "y_data", np.zeros((0, 2))), float).reshape(-1, 2)
    u_data = np.asarray(getattr(model, "u_data", np.zeros((0, 2))), float).reshape(-1, 2)
    return ModelView(structures, th, decimation, tick, y_data, u_data)


# --------------------------------------------------------------------------------------------
# Online model: histories at the model rate + one RLS per output
# --------------------------------------------------------------------------------------------


class ModelTracker:
    """Histories at the model rate and one Rust RLS per output, started from a model.

    Parameters
    ----------
    view : ModelView
        Structures and initial parameters.
    forgetting : float
        RLS forgetting factor ``λ`` in ``(0, 1]``.
    p0 : float
        Initial covariance ``P0 = p0·I`` (small: the offline fit is trusted).
    trace_max : float, optional
        Trace bound of ``P`` (default ``trace(P0)``).
    adapt : bool
        Run RLS (False: the model stays as identified).
    """

    def __init__(
        self,
        view: ModelView,
        *,
        forgetting: float = 0.998,
        p0: float = 1e-2,
        trace_max: float | None = None,
        adapt: bool = True,
    ) -> None:
        forgetting, p0 = real(forgetting, "forgetting"), real(p0, "p0")
        if not (0 < forgetting <= 1):
            raise SettingError(f"forgetting must be in (0, 1], got {forgetting!r}")
        if not (np.isfinite(p0) and p0 > 0):
            raise SettingError(f"p0 must be finite and > 0, got {p0!r}")
        self.view = view
        self.adapt = flag(adapt, "adapt")
        self.rls = [
            _core.Rls(
                s.n_params,
                forgetting=float(forgetting),
                p0=float(p0),
                trace_max=float(trace_max) if trace_max is not None else float(p0) * s.n_params,
                theta0=np.asarray(th, float),
            )
            for s, th in zip(view.structures, view.thetas)
        ]
        self.rejected = 0
        self.reset(np.zeros(view.n_outputs))

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["rls"] = [rls_state(r) for r in self.rls]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        state["rls"] = [rls_from_state(r) for r in state["rls"]]
        self.__dict__.update(state)

    @property
    def thetas(self) -> list[np.ndarray]:
        """Current (adapted) parameters per output."""
        return [np.asarray(r.theta, float) for r in self.rls]

    def reset(self, y0: np.ndarray, u0: np.ndarray | None = None) -> None:
        """Fill the histories with ``y0`` (rad), ``u0`` (N m, default 0) and zero errors."""
        n = self.view.max_lag + 1
        self.y_hist = np.tile(np.asarray(y0, float), (n, 1))
        self.u_hist = np.tile(np.zeros(2) if u0 is None else np.asarray(u0, float), (n, 1))
        self.e_hist = np.zeros((n, self.view.n_outputs))

    def measure(self, y: np.ndarray) -> np.ndarray:
        """Take the new sample ``y(t)`` (rad): RLS update, then push ``y(t)`` and the errors.

        Returns
        -------
        numpy.ndarray
            The a-priori one-step prediction errors (rad).
        """
        y = np.asarray(y, float)
        eps = np.zeros(self.view.n_outputs)
        for i, (s, r) in enumerate(zip(self.view.structures, self.rls)):
            phi = np.asarray(s.regressor(self.y_hist, self.u_hist, self.e_hist), float)
            target = y[i] - self.y_hist[-1, i] if s.target == "increment" else y[i]
            if self.adapt:
                try:
                    eps[i] = float(r.update(phi, float(target)))
                    continue
                except ValueError:
                    self.rejected += 1
            eps[i] = float(target - r.predict(phi))
        if not np.isfinite(eps).all():
            eps = np.zeros_like(eps)
        # new arrays (callers may keep the old histories), without vstack's per-call overhead
        self.y_hist = np.concatenate((self.y_hist[1:], y.reshape(1, -1)))
        self.e_hist = np.concatenate((self.e_hist[1:], eps.reshape(1, -1)))
        return eps

    def apply(self, u: np.ndarray) -> None:
        """Record the input ``u(t)`` (N m) chosen after :meth:`measure`."""
        self.u_hist = np.concatenate((self.u_hist[1:], np.asarray(u, float).reshape(1, -1)))
