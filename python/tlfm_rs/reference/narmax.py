"""Polynomial NARMAX structures and multi-step prediction, in plain numpy.

This module is the readable twin of the Rust NARMAX kernel (see ``docs/core-spec.md``).

A *factor* is a lagged signal raised to a power, ``signal(t - lag) ** power``; a *term* is a
product of factors (the empty product is the constant ``1``); a *structure* is a list of terms
that predicts one output, either its level ``y_o(t)`` or its increment ``y_o(t) - y_o(t-1)``:

    target_o(t) = phi(t)^T theta + e_o(t),    phi(t) = [term_1(t), ..., term_n(t)].

Signals (1-based channel numbers in names, 0-based in the API):

==========  ==============================  =====
kind        value at time t                 unit
==========  ==============================  =====
``y``       output y_i(t)                   rad
``dy``      increment y_i(t) - y_i(t-1)     rad
``u``       input u_j(t)                    N m
``e``       a-priori error e_i(t) of model  rad
==========  ==============================  =====

Histories are arrays with rows = time (oldest first) and columns = channels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tlfm_rs._validate import as_matrix, as_vector, integer
from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.terms import Factor, Term, canonical_terms, parse_term, term_name

__all__ = ["Factor", "NarmaxStructure", "NarmaxSystem", "input_trajectory", "move_starts"]

_TARGETS = ("level", "increment")


def move_starts(blocks: Sequence[int]) -> list[int]:
    """Start step of each move: ``s_0 = 0``, ``s_m = sum(blocks[:m])``."""
    starts, step = [], 0
    for length in blocks:
        starts.append(step)
        step += int(length)
    return starts


def input_trajectory(
    u_prev: np.ndarray, du: np.ndarray, starts: Sequence[int], horizon: int
) -> np.ndarray:
    """Future inputs ``u(k+s)``, s = 0..horizon-1, from moves ``du`` (n_inputs, Nc).

    ``u_j(k+s) = u_j(k-1) + sum_{m : s_m <= s} du[j, m]``; the input is held after the last move.
    """
    u = np.empty((horizon, u_prev.shape[0]))
    level = u_prev.astype(float).copy()
    m = 0
    for s in range(horizon):
        while m < len(starts) and starts[m] == s:
            level = level + du[:, m]
            m += 1
        u[s] = level
    return u


class NarmaxStructure:
    """A polynomial NARMAX model structure for one output.

    Parameters
    ----------
    terms : list of str
        Term names such as ``"y1[k-1]"``, ``"dy2[k-1]*u1[k-2]^2"`` or ``"1"`` (see module doc).
    output : int
        0-based index of the output this structure predicts.
    n_outputs, n_inputs : int
        Number of output (tip angle, rad) and input (torque, N m) channels of the system.
    target : {"increment", "level"}
        ``"level"`` predicts ``y_o(t)``; ``"increment"`` predicts ``y_o(t) - y_o(t-1)``.

    Raises
    ------
    SettingError
        On an empty term list, an unparsable term, a bad channel or an unknown target.
    """

    def __init__(
        self,
        terms: Sequence[str],
        *,
        output: int,
        n_outputs: int = 2,
        n_inputs: int = 2,
        target: str = "increment",
    ) -> None:
        n_outputs = integer(n_outputs, "n_outputs", 1)
        n_inputs = integer(n_inputs, "n_inputs", 1)
        output = integer(output, "output", minimum=0)
        if output >= n_outputs:
            raise SettingError(f"output must be < n_outputs = {n_outputs}, got {output}")
        if target not in _TARGETS:
            raise SettingError(f"target must be one of {_TARGETS}, got {target!r}")
        if isinstance(terms, str):
            raise SettingError("terms must be a list of term names, not one string")
        parsed = [parse_term(t, n_outputs, n_inputs) for t in terms]
        if not parsed:
            raise SettingError("terms must hold at least one term")
        parsed = canonical_terms(parsed, list(terms))
        self._terms: list[Term] = parsed
        self._output = output
        self._n_outputs = n_outputs
        self._n_inputs = n_inputs
        self._target = target

    # ----------------------------------------------------------------- presets
    @staticmethod
    def paper(
        output: int,
        *,
        ny: int = 2,
        nu: int = 2,
        ne: int = 1,
        n_outputs: int = 2,
        n_inputs: int = 2,
    ) -> NarmaxStructure:
        """The paper's eq. (25) structure, level target, all inputs.

        Order: ``y[k-a]``, ``y[k-a]^2`` (a = 1..ny); per input j and b = 1..nu: ``uj[k-b]``,
        ``uj[k-b]^2``; per input j, a, b: ``y*uj``, ``y^2*uj``, ``y*uj^2``, ``y^2*uj^2``;
        ``e[k-c]`` (c = 1..ne).  ``y`` and ``e`` are the model's own output.
        """
        o = output + 1
        names: list[str] = []
        for a in range(1, ny + 1):
            names += [f"y{o}[k-{a}]", f"y{o}[k-{a}]^2"]
        for j in range(1, n_inputs + 1):
            for b in range(1, nu + 1):
                names += [f"u{j}[k-{b}]", f"u{j}[k-{b}]^2"]
        for j in range(1, n_inputs + 1):
            for a in range(1, ny + 1):
                for b in range(1, nu + 1):
                    y, u = f"y{o}[k-{a}]", f"u{j}[k-{b}]"
                    names += [f"{y}*{u}", f"{y}^2*{u}", f"{y}*{u}^2", f"{y}^2*{u}^2"]
        names += [f"e{o}[k-{c}]" for c in range(1, ne + 1)]
        return NarmaxStructure(
            names, output=output, n_outputs=n_outputs, n_inputs=n_inputs, target="level"
        )

    @staticmethod
    def increment(
        output: int,
        *,
        ny: int = 2,
        nu: int = 2,
        ne: int = 0,
        nonlinear: bool = False,
        cross: bool = True,
        n_outputs: int = 2,
        n_inputs: int = 2,
    ) -> NarmaxStructure:
        """The increment form (``docs/model.md``): target ``y_o(t) - y_o(t-1)``.

        Order: ``dy[k-a]`` (a = 1..ny); if ``cross``: ``dy_other[k-a]`` (a outer, other outputs
        inner); ``uj[k-b]`` (j outer, b = 1..nu inner); if ``nonlinear``: per input j
        ``dy[k-1]*uj[k-1]``, ``uj[k-1]^2``; ``e[k-c]`` (c = 1..ne).
        """
        o = output + 1
        names = [f"dy{o}[k-{a}]" for a in range(1, ny + 1)]
        if cross:
            for a in range(1, ny + 1):
                names += [f"dy{i}[k-{a}]" for i in range(1, n_outputs + 1) if i != o]
        for j in range(1, n_inputs + 1):
            names += [f"u{j}[k-{b}]" for b in range(1, nu + 1)]
        if nonlinear:
            for j in range(1, n_inputs + 1):
                names += [f"dy{o}[k-1]*u{j}[k-1]", f"u{j}[k-1]^2"]
        names += [f"e{o}[k-{c}]" for c in range(1, ne + 1)]
        return NarmaxStructure(
            names, output=output, n_outputs=n_outputs, n_inputs=n_inputs, target="increment"
        )

    # -------------------------------------------------------------- properties
    @property
    def term_names(self) -> list[str]:
        """Canonical names of the terms, in regressor order."""
        return [term_name(t) for t in self._terms]

    @property
    def terms(self) -> list[Term]:
        """The parsed terms (tuples of :class:`Factor`)."""
        return list(self._terms)

    @property
    def n_params(self) -> int:
        """Number of terms = length of the regressor and of theta."""
        return len(self._terms)

    @property
    def max_lag(self) -> int:
        """History rows the regressor needs (largest reach; at least 1 for an increment target)."""
        reach = max((f.reach for term in self._terms for f in term), default=0)
        return max(reach, 1) if self._target == "increment" else reach

    @property
    def output(self) -> int:
        """0-based output index predicted by this structure."""
        return self._output

    @property
    def target(self) -> str:
        """``"level"`` or ``"increment"``."""
        return self._target

    @property
    def n_outputs(self) -> int:
        """Number of output channels of the system."""
        return self._n_outputs

    @property
    def n_inputs(self) -> int:
        """Number of input channels of the system."""
        return self._n_inputs

    def __repr__(self) -> str:
        return (
            f"NarmaxStructure({self.term_names!r}, output={self._output}, "
            f"n_outputs={self._n_outputs}, n_inputs={self._n_inputs}, target={self._target!r})"
        )

    # -------------------------------------------------------------- regressor
    def regressor(self, y_hist: np.ndarray, u_hist: np.ndarray, e_hist: np.ndarray) -> np.ndarray:
        """Regressor ``phi(t)`` from histories that all end at time ``t - 1``.

        Parameters
        ----------
        y_hist : ndarray, shape (rows, n_outputs)
            Outputs (rad), oldest first; row ``-L`` is time ``t - L``.
        u_hist : ndarray, shape (rows, n_inputs)
            Inputs (N m), same rows.
        e_hist : ndarray, shape (rows, n_outputs)
            Past a-priori prediction errors (rad), same rows.

        Returns
        -------
        ndarray, shape (n_params,)

        Raises
        ------
        ShapeError
            On wrong shapes, unequal rows or fewer than ``max_lag`` rows.
        NonFiniteError
            On NaN or infinity in a history.
        """
        y = as_matrix(y_hist, "y_hist", cols=self._n_outputs)
        u = as_matrix(u_hist, "u_hist", cols=self._n_inputs)
        e = as_matrix(e_hist, "e_hist", cols=self._n_outputs)
        if not y.shape[0] == u.shape[0] == e.shape[0]:
            raise ShapeError(
                f"y_hist, u_hist and e_hist must have the same rows, got "
                f"{y.shape[0]}, {u.shape[0]}, {e.shape[0]}"
            )
        if y.shape[0] < self.max_lag:
            raise ShapeError(f"histories need at least max_lag = {self.max_lag} rows, got {y.shape[0]}")
        return self._phi(y, u, e)

    def regressor_matrix(
        self,
        y: np.ndarray,
        u: np.ndarray,
        e: np.ndarray | None = None,
        *,
        start: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Stacked regressors and targets of a recorded run (this structure alone).

        Parameters
        ----------
        y : ndarray, shape (N, n_outputs)
            Outputs (rad), row t = time t.
        u : ndarray, shape (N, n_inputs)
            Inputs (N m), ``u[t]`` = u(t).
        e : ndarray, shape (N, n_outputs), optional
            Prediction errors (rad); zeros if omitted.
        start : int, optional
            First time index (default ``max_lag``; smaller is a ``SettingError``).

        Returns
        -------
        phi : ndarray, shape (N - start, n_params)
            Rows ``phi(t)``, t = start..N-1.
        target : ndarray, shape (N - start,)
            ``y_o(t)`` (level) or ``y_o(t) - y_o(t-1)`` (increment).
        """
        y = as_matrix(y, "y", cols=self._n_outputs)
        n = y.shape[0]
        u = as_matrix(u, "u", rows=n, cols=self._n_inputs)
        e = np.zeros_like(y) if e is None else as_matrix(e, "e", rows=n, cols=self._n_outputs)
        if start is None:
            start = self.max_lag
        start = integer(start, "start", minimum=0)
        if start < self.max_lag:
            raise SettingError(f"start must be >= max_lag = {self.max_lag}, got {start}")
        times = range(start, n)
        phi = np.array([self._phi(y[:t], u[:t], e[:t]) for t in times]).reshape(len(times), -1)
        o = self._output
        level = y[start:, o]
        if self._target == "increment":
            target = level - y[start - 1 : n - 1, o] if start < n else level
        else:
            target = level
        return phi.reshape(len(times), self.n_params), target.copy()

    def _phi(self, y: np.ndarray, u: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Regressor from windows whose last rows are time t-1 (lengths may differ)."""
        with np.errstate(all="ignore"):  # overflow gives inf, as in the compiled core
            return np.array([_term_value(term, y, u, e) for term in self._terms], dtype=float)

    def _phi_and_jacobian(
        self,
        y: np.ndarray,
        u: np.ndarray,
        e: np.ndarray,
        dy: np.ndarray,
        du: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Regressor and its derivative (n_params, n_dec) given signal derivatives.

        ``dy`` (rows, n_outputs, n_dec) and ``du`` (rows, n_inputs, n_dec) are the derivatives of
        the windows ``y`` and ``u`` with respect to the decision vector; errors do not depend on it.
        """
        values, derivs = [], []
        for term in self._terms:
            value, deriv = _term_value_and_derivative(term, y, u, e, dy, du)
            values.append(value)
            derivs.append(deriv)
        return np.array(values), np.array(derivs).reshape(len(values), dy.shape[2])


def _signal(factor: Factor, y: np.ndarray, u: np.ndarray, e: np.ndarray) -> np.float64:
    """Value of the factor's base signal at ``t - lag``; windows end at ``t - 1``."""
    c, lag = factor.channel, factor.lag
    if factor.kind == "y":
        return y[-lag, c]
    if factor.kind == "dy":
        return y[-lag, c] - y[-lag - 1, c]
    if factor.kind == "u":
        return u[-lag, c]
    return e[-lag, c]


def _signal_derivative(factor: Factor, dy: np.ndarray, du: np.ndarray) -> np.ndarray | None:
    """Derivative of the base signal w.r.t. the decision vector (None for errors)."""
    c, lag = factor.channel, factor.lag
    if factor.kind == "y":
        return dy[-lag, c]
    if factor.kind == "dy":
        return dy[-lag, c] - dy[-lag - 1, c]
    if factor.kind == "u":
        return du[-lag, c]
    return None


def _term_value(term: Term, y: np.ndarray, u: np.ndarray, e: np.ndarray) -> float:
    value = 1.0
    for factor in term:
        value *= _signal(factor, y, u, e) ** factor.power
    return value


def _term_value_and_derivative(
    term: Term,
    y: np.ndarray,
    u: np.ndarray,
    e: np.ndarray,
    dy: np.ndarray,
    du: np.ndarray,
) -> tuple[float, np.ndarray]:
    """Product rule: d(prod f_i) = sum_i f_i' prod_{l != i} f_l, f_i = s_i^p_i."""
    bases = [_signal(f, y, u, e) for f in term]
    powers = [f.power for f in term]
    values = [b**p for b, p in zip(bases, powers)]
    deriv = np.zeros(dy.shape[2])
    for i, factor in enumerate(term):
        dbase = _signal_derivative(factor, dy, du)
        if dbase is None:
            continue
        p = powers[i]
        dfactor = p * bases[i] ** (p - 1) * dbase if p > 1 else dbase
        others = 1.0
        for other, v in enumerate(values):
            if other != i:
                others *= v
        deriv = deriv + others * dfactor
    value = 1.0
    for v in values:
        value *= v
    return value, deriv


class NarmaxSystem:
    """One NARMAX structure per output: multi-step prediction and its Jacobian.

    Parameters
    ----------
    structures : list of NarmaxStructure
        ``structures[i]`` predicts output ``i``; all share ``n_outputs`` and ``n_inputs``.
    """

    def __init__(self, structures: Sequence[NarmaxStructure]) -> None:
        structures = list(structures)
        if not structures:
            raise SettingError("structures must not be empty")
        for s in structures:
            if not isinstance(s, NarmaxStructure):
                raise SettingError(f"structures must be NarmaxStructure objects, got {type(s)}")
        n_outputs, n_inputs = structures[0].n_outputs, structures[0].n_inputs
        if len(structures) != n_outputs:
            raise SettingError(
                f"structures must hold one structure per output ({n_outputs}), got {len(structures)}"
            )
        for i, s in enumerate(structures):
            if s.output != i:
                raise SettingError(f"structures[{i}] predicts output {s.output}, expected {i}")
            if (s.n_outputs, s.n_inputs) != (n_outputs, n_inputs):
                raise SettingError(f"structures[{i}] has other n_outputs/n_inputs than structures[0]")
        self._structures = structures
        self._n_outputs = n_outputs
        self._n_inputs = n_inputs

    @property
    def structures(self) -> list[NarmaxStructure]:
        """The structures, one per output."""
        return list(self._structures)

    @property
    def n_outputs(self) -> int:
        """Number of outputs (tip angles)."""
        return self._n_outputs

    @property
    def n_inputs(self) -> int:
        """Number of inputs (joint torques)."""
        return self._n_inputs

    @property
    def max_lag(self) -> int:
        """History rows needed: the largest ``max_lag`` of the structures."""
        return max(s.max_lag for s in self._structures)

    @property
    def n_params(self) -> list[int]:
        """Number of parameters of each structure."""
        return [s.n_params for s in self._structures]

    def __repr__(self) -> str:
        return f"NarmaxSystem({self._structures!r})"

    # ------------------------------------------------------------- validation
    def _check_thetas(self, thetas: Sequence[np.ndarray]) -> list[np.ndarray]:
        if isinstance(thetas, np.ndarray) and thetas.ndim == 1:
            raise ShapeError("thetas must be a sequence of one parameter vector per output")
        thetas = list(thetas)
        if len(thetas) != self._n_outputs:
            raise ShapeError(f"thetas must hold {self._n_outputs} vectors, got {len(thetas)}")
        return [
            as_vector(th, f"thetas[{i}]", s.n_params)
            for i, (th, s) in enumerate(zip(thetas, self._structures))
        ]

    def _check_histories(
        self, y_hist: np.ndarray, u_hist: np.ndarray, e_hist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        y = as_matrix(y_hist, "y_hist", cols=self._n_outputs)
        u = as_matrix(u_hist, "u_hist", cols=self._n_inputs)
        e = as_matrix(e_hist, "e_hist", cols=self._n_outputs)
        if not y.shape[0] == u.shape[0] == e.shape[0]:
            raise ShapeError(
                f"y_hist, u_hist and e_hist must have the same rows, got "
                f"{y.shape[0]}, {u.shape[0]}, {e.shape[0]}"
            )
        need = max(self.max_lag, 1)
        if y.shape[0] < need:
            raise ShapeError(f"histories need at least {need} rows, got {y.shape[0]}")
        return y, u, e

    def check_inputs(
        self,
        thetas: Sequence[np.ndarray],
        y_hist: np.ndarray,
        u_hist: np.ndarray,
        e_hist: np.ndarray,
    ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """Validate and convert thetas and the three histories (see :meth:`predict`)."""
        return (self._check_thetas(thetas), *self._check_histories(y_hist, u_hist, e_hist))

    # -------------------------------------------------------------- prediction
    def predict(
        self,
        thetas: Sequence[np.ndarray],
        y_hist: np.ndarray,
        u_hist: np.ndarray,
        e_hist: np.ndarray,
        u_future: np.ndarray,
    ) -> np.ndarray:
        """Free-run prediction ``yhat(k+1) .. yhat(k+Np)`` for given future inputs.

        Parameters
        ----------
        thetas : list of ndarray
            Parameter vector of each structure.
        y_hist : ndarray, shape (L, n_outputs)
            Measured outputs (rad) ending at time k.
        u_hist : ndarray, shape (L, n_inputs)
            Applied inputs (N m) ending at time k-1.
        e_hist : ndarray, shape (L, n_outputs)
            A-priori errors (rad) ending at time k; future errors are taken as 0.
        u_future : ndarray, shape (Np, n_inputs)
            ``u(k) .. u(k+Np-1)`` (N m).

        Returns
        -------
        ndarray, shape (Np, n_outputs)
            ``yhat[j] = yhat(k+j+1)`` (rad).
        """
        thetas, y, u, e = self.check_inputs(thetas, y_hist, u_hist, e_hist)
        u_future = as_matrix(u_future, "u_future", cols=self._n_inputs)
        if u_future.shape[0] < 1:
            raise ShapeError("u_future needs at least one row")
        yhat, _ = self._simulate(thetas, y, u, e, u_future, None)
        return yhat

    def predict_moves(
        self,
        thetas: Sequence[np.ndarray],
        y_hist: np.ndarray,
        u_hist: np.ndarray,
        e_hist: np.ndarray,
        du: np.ndarray,
        *,
        horizon: int,
        blocks: Sequence[int] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predictions for input moves ``du`` and their exact Jacobian.

        Parameters
        ----------
        thetas, y_hist, u_hist, e_hist
            As in :meth:`predict`; ``u_hist[-1]`` is the previous input ``u(k-1)``.
        du : ndarray, shape (n_inputs, Nc)
            Input moves (N m); ``du[j, m]`` is decision ``dU[j*Nc + m]``.
        horizon : int
            Prediction horizon Np >= Nc.
        blocks : list of int, optional
            Nc block lengths >= 1 with sum <= Np (default all 1).

        Returns
        -------
        yhat : ndarray, shape (Np, n_outputs)
            Predictions (rad).
        jac : ndarray, shape (Np, n_outputs, n_inputs * Nc)
            ``jac[j, o, v] = d yhat_o(k+j+1) / d dU[v]`` (rad / N m), by forward-mode propagation.
        """
        thetas, y, u, e = self.check_inputs(thetas, y_hist, u_hist, e_hist)
        du = as_matrix(du, "du", rows=self._n_inputs)
        n_moves = du.shape[1]
        horizon, starts = check_moves(horizon, n_moves, blocks)
        u_future = input_trajectory(u[-1], du, starts, horizon)
        sens = move_sensitivity(self._n_inputs, starts, horizon)
        return self._simulate(thetas, y, u, e, u_future, sens)

    def _simulate(
        self,
        thetas: list[np.ndarray],
        y_hist: np.ndarray,
        u_hist: np.ndarray,
        e_hist: np.ndarray,
        u_future: np.ndarray,
        u_sens: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Recursive prediction; with ``u_sens`` (Np, n_inputs, n_dec) also the Jacobian.

        Buffers: ``ybuf[r]`` = y(k-L+1+r) (measured, then predicted), ``ubuf[r]`` = u(k-L+r)
        (applied, then future), ``ebuf[r]`` = e(k-L+1+r) (past errors, then 0).  The regressor of
        step j (time t = k+j+1) reads windows ending at t-1.
        """
        n_steps = u_future.shape[0]
        rows = y_hist.shape[0]
        ybuf = np.vstack([y_hist, np.zeros((n_steps, self._n_outputs))])
        ubuf = np.vstack([u_hist, u_future])
        ebuf = np.vstack([e_hist, np.zeros((n_steps, self._n_outputs))])
        n_dec = 0 if u_sens is None else u_sens.shape[2]
        dybuf = np.zeros((rows + n_steps, self._n_outputs, n_dec))
        dubuf = np.zeros((rows + n_steps, self._n_inputs, n_dec))
        if u_sens is not None:
            dubuf[rows:] = u_sens
        with np.errstate(all="ignore"):
            for j in range(n_steps):
                now = rows + j  # ybuf row of time t = k+j+1
                y_win, e_win = ybuf[:now], ebuf[:now]
                u_win = ubuf[: now + 1]  # u ends at t-1 = k+j, one row later in ubuf
                for s, theta in zip(self._structures, thetas):
                    o = s.output
                    if u_sens is None:
                        increment, d_increment = s._phi(y_win, u_win, e_win) @ theta, None
                    else:
                        phi, dphi = s._phi_and_jacobian(
                            y_win, u_win, e_win, dybuf[:now], dubuf[: now + 1]
                        )
                        increment, d_increment = phi @ theta, theta @ dphi
                    if s.target == "increment":
                        ybuf[now, o] = ybuf[now - 1, o] + increment
                        if d_increment is not None:
                            dybuf[now, o] = dybuf[now - 1, o] + d_increment
                    else:
                        ybuf[now, o] = increment
                        if d_increment is not None:
                            dybuf[now, o] = d_increment
        yhat = ybuf[rows:].copy()
        jac = None if u_sens is None else dybuf[rows:].copy()
        return yhat, jac

    # -------------------------------------------------------------- offline fit
    def regressor_matrix(
        self, y: np.ndarray, u: np.ndarray, e: np.ndarray | None = None
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Stacked regressors and targets of a recorded run, for an offline fit.

        Parameters
        ----------
        y : ndarray, shape (N, n_outputs)
            Outputs (rad), row t = time t.
        u : ndarray, shape (N, n_inputs)
            Inputs (N m), ``u[t]`` = u(t).
        e : ndarray, shape (N, n_outputs), optional
            Prediction errors (rad); zeros if omitted.

        Returns
        -------
        list of (Phi_i, target_i)
            Per structure: ``Phi_i`` (N-L, n_params_i) with rows ``phi_i(t)``, t = L..N-1
            (L = ``max_lag``), and ``target_i`` (N-L,) the level or increment at t.
        """
        y = as_matrix(y, "y", cols=self._n_outputs)
        u = as_matrix(u, "u", rows=y.shape[0], cols=self._n_inputs)
        e = (
            np.zeros_like(y)
            if e is None
            else as_matrix(e, "e", rows=y.shape[0], cols=self._n_outputs)
        )
        n, lag = y.shape[0], self.max_lag
        if n <= lag:
            raise ShapeError(f"y needs more than max_lag = {lag} rows, got {n}")
        result = []
        for s in self._structures:
            phi = np.array([s._phi(y[:t], u[:t], e[:t]) for t in range(lag, n)])
            level = y[lag:, s.output]
            target = level - y[lag - 1 : n - 1, s.output] if s.target == "increment" else level
            result.append((phi.reshape(n - lag, s.n_params), target.copy()))
        return result


def check_moves(
    horizon: int, n_moves: int, blocks: Sequence[int] | None
) -> tuple[int, list[int]]:
    """Validate horizon / moves / blocks; return the horizon and the move start steps."""
    horizon = integer(horizon, "horizon", 1)
    n_moves = integer(n_moves, "moves", 1)
    if n_moves > horizon:
        raise SettingError(f"moves (Nc = {n_moves}) must not exceed horizon (Np = {horizon})")
    if blocks is None:
        blocks = [1] * n_moves
    blocks = [integer(b, "blocks entries", 1) for b in blocks]
    if len(blocks) != n_moves:
        raise SettingError(f"blocks must hold Nc = {n_moves} lengths, got {len(blocks)}")
    if sum(blocks) > horizon:
        raise SettingError(f"sum(blocks) = {sum(blocks)} exceeds horizon = {horizon}")
    return horizon, move_starts(blocks)


def move_sensitivity(n_inputs: int, starts: Sequence[int], horizon: int) -> np.ndarray:
    """``d u_j(k+s) / d dU[v]`` as an array (horizon, n_inputs, n_inputs * Nc) of 0/1."""
    n_moves = len(starts)
    sens = np.zeros((horizon, n_inputs, n_inputs * n_moves))
    for j in range(n_inputs):
        for m, start in enumerate(starts):
            sens[start:, j, j * n_moves + m] = 1.0
    return sens
