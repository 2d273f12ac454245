"""Polynomial NARMAX structures (one output's terms and regressors), in plain numpy.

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

from tlfm_rs._validate import as_matrix, integer
from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.terms import Factor, Term, canonical_terms, parse_term, term_name

__all__ = ["NarmaxStructure"]

_TARGETS = ("level", "increment")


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
