"""Polynomial Diophantine (Bezout) equations in the backward-shift operator, and STC PID tuning.

Polynomials are 1-D coefficient arrays in ascending powers of the backward shift ``z⁻¹``:
``p = [p0, p1, p2]`` stands for ``p0 + p1 z⁻¹ + p2 z⁻²``.  A pure delay ``z^-d`` is
``[0]*d + [1]``.  The *nominal degree* of a polynomial is the index of its last non-zero
coefficient (trailing zeros are dropped; leading zeros are kept, they are delays).

Main entry points
-----------------
:func:`solve_diophantine`
    The general equation ``A X + B Y = C`` through its Sylvester system, returning the
    unique minimal-degree solution.
:class:`FixedDegreeDiophantine`
    The same solve for polynomials of fixed nominal degrees, with the Sylvester matrix
    preallocated: for controllers that redesign every sample (the STC).  Its results are
    bit-for-bit those of :func:`solve_diophantine`.
:func:`stc_diophantine`
    The self-tuning controller's form ``P = Δ A E + z^-d F`` with ``Δ = 1 − z⁻¹``
    (Pradhan & Subudhi 2014, eqs. 54-55, written out in ``docs/model.md``, "Controllers").
:func:`pid_gains` / :func:`pid_polynomial`
    The map between ``F`` (scaled by ``v = E(1) B(1) + λ``) and the discrete PID gains
    ``K``, ``T_I``, ``T_D`` of eqs. 46-48 and 59-61.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Union

import numpy as np

from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError, SolverError

__all__ = [
    "DELTA",
    "FixedDegreeDiophantine",
    "PidGains",
    "pid_gains",
    "pid_polynomial",
    "poly_add",
    "poly_mul",
    "poly_trim",
    "solve_diophantine",
    "stc_diophantine",
]

ArrayLike = Union[Sequence[float], np.ndarray]

#: The difference operator ``Δ = 1 − z⁻¹``.
DELTA = np.array([1.0, -1.0])

# Relative bound on the Sylvester matrix's reciprocal condition number below which A and B are
# declared to share a factor (numerically).
_RCOND_TOL = 1e-10


def _as_poly(p: ArrayLike, name: str) -> np.ndarray:
    """Validate a coefficient array and drop its trailing zeros (at least one coefficient)."""
    arr = np.asarray(p, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1 or arr.size == 0:
        raise ShapeError(f"{name} must be a non-empty 1-D coefficient array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name} holds NaN or infinity")
    return poly_trim(arr)


def poly_trim(p: ArrayLike) -> np.ndarray:
    """Drop trailing (highest-power) zero coefficients, keeping at least one coefficient.

    Parameters
    ----------
    p : array_like
        Coefficients in ascending powers of ``z⁻¹``.

    Returns
    -------
    numpy.ndarray
        The same polynomial with ``p[-1] != 0`` (or ``[0.0]`` for the zero polynomial).
    """
    arr = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(arr)
    if nz.size == 0:
        return np.zeros(1)
    return arr[: nz[-1] + 1].copy()


def poly_mul(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Product of two polynomials in ``z⁻¹`` (a convolution of the coefficient arrays)."""
    return np.convolve(np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float)))


def poly_add(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Sum of two polynomials in ``z⁻¹`` (the shorter one is zero-padded)."""
    a = np.atleast_1d(np.asarray(a, float))
    b = np.atleast_1d(np.asarray(b, float))
    n = max(a.size, b.size)
    out = np.zeros(n)
    out[: a.size] += a
    out[: b.size] += b
    return out


def _conv_matrix(p: np.ndarray, n_cols: int, n_rows: int) -> np.ndarray:
    """Matrix M (n_rows × n_cols) with ``M @ x = conv(p, x)`` padded/truncated to n_rows."""
    m = np.zeros((n_rows, n_cols))
    for j in range(n_cols):
        m[j : j + p.size, j] = p
    return m


def solve_diophantine(
    a: ArrayLike,
    b: ArrayLike,
    c: ArrayLike,
    *,
    minimal: Literal["x", "y"] = "x",
) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``A(z⁻¹) X(z⁻¹) + B(z⁻¹) Y(z⁻¹) = C(z⁻¹)`` for the minimal-degree solution.

    With ``na = deg A``, ``nb = deg B``, ``nc = deg C`` (nominal degrees, see the module doc),
    the solution is unique once one unknown's degree is bounded:

    * ``minimal="x"`` (default, the predictive-control convention: ``B`` is the delay
      ``z^-d`` and ``X`` the ``E`` polynomial): ``deg X ≤ nb − 1`` and
      ``deg Y ≤ max(na − 1, nc − nb)``.
    * ``minimal="y"``: ``deg Y ≤ na − 1`` and ``deg X ≤ max(nb − 1, nc − na)``.

    In both cases the unknown coefficients satisfy a square Sylvester (convolution) system,
    which is non-singular exactly when ``A`` and ``B`` are coprime.

    Parameters
    ----------
    a, b, c : array_like
        Coefficients in ascending powers of ``z⁻¹``.  ``a`` and ``b`` must not be zero and at
        least one of them must have positive degree.
    minimal : {"x", "y"}
        Which unknown gets the degree bound below the other polynomial's degree.

    Returns
    -------
    x, y : numpy.ndarray
        Coefficient arrays of lengths ``deg X + 1`` and ``deg Y + 1`` (trailing zeros kept, so
        the lengths always equal the degree bounds above plus one).

    Raises
    ------
    SolverError
        If ``A`` and ``B`` share a common factor (the Sylvester matrix is singular), for
        example both vanish at ``z⁻¹ = 0`` or both contain ``Δ``.
    ShapeError, NonFiniteError, SettingError
        On malformed input.
    """
    if minimal not in ("x", "y"):
        raise SettingError(f"minimal must be 'x' or 'y', got {minimal!r}")
    if minimal == "y":
        y, x = solve_diophantine(b, a, c, minimal="x")
        return x, y
    pa = _as_poly(a, "a")
    pb = _as_poly(b, "b")
    pc = _as_poly(c, "c")
    if not np.any(pa) or not np.any(pb):
        raise SolverError("a and b must both be non-zero polynomials")
    na, nb, nc = pa.size - 1, pb.size - 1, pc.size - 1
    if na == 0 and nb == 0:
        raise SolverError(
            "a and b are both constants: the minimal-degree solution is not unique"
        )
    if nb == 0:
        # deg X ≤ -1 means X = 0; then B Y = C with B a non-zero constant.
        return np.zeros(0), pc / pb[0]
    nx = nb - 1
    ny = max(na - 1, nc - nb)
    n_rows = max(na + nx, nb + ny, nc) + 1
    sylvester = np.hstack(
        [_conv_matrix(pa, nx + 1, n_rows), _conv_matrix(pb, ny + 1, n_rows)]
    )
    rhs = np.zeros(n_rows)
    rhs[: pc.size] = pc
    if sylvester.shape[0] != sylvester.shape[1]:  # pragma: no cover - guaranteed by the degrees
        raise SolverError(f"internal error: Sylvester matrix is {sylvester.shape}")
    sv = np.linalg.svd(sylvester, compute_uv=False)
    if sv[-1] <= _RCOND_TOL * sv[0]:
        raise SolverError(
            "a and b have a common factor (Sylvester matrix singular, "
            f"rcond={sv[-1] / sv[0]:.1e}); the Diophantine equation has no unique solution"
        )
    sol = np.linalg.solve(sylvester, rhs)
    return sol[: nx + 1], sol[nx + 1 :]


class FixedDegreeDiophantine:
    """:func:`solve_diophantine` for fixed nominal degrees, with a preallocated Sylvester matrix.

    A controller that redesigns every sample solves the same-sized equation ``A X + B Y = C``
    each time.  This object builds the Sylvester matrix's zero pattern once and only writes
    the coefficients per call; the singularity test (singular values) and the solve are the
    same LAPACK calls on the same matrix as in :func:`solve_diophantine`, so the results are
    identical to the last bit.  Inputs whose nominal degrees differ from the configured ones
    (a vanishing leading coefficient, extra trailing zeros) or that hold NaN/infinity are
    passed on to :func:`solve_diophantine`, so :meth:`solve` always returns (or raises)
    exactly what ``solve_diophantine(a, b, c, minimal=minimal)`` would.

    Parameters
    ----------
    na, nb, nc : int
        Nominal degrees of ``A``, ``B`` and ``C`` (``≥ 0``).
    minimal : {"x", "y"}
        As in :func:`solve_diophantine`.

    Examples
    --------
    >>> solver = FixedDegreeDiophantine(1, 1, 0)
    >>> x, y = solver.solve([1.0, 1.0], [1.0, -1.0], [2.0])
    >>> x.tolist(), y.tolist()
    ([1.0], [1.0])
    """

    def __init__(self, na: int, nb: int, nc: int, *, minimal: Literal["x", "y"] = "x") -> None:
        for nm, v in (("na", na), ("nb", nb), ("nc", nc)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise SettingError(f"{nm} must be an integer >= 0, got {v!r}")
        if minimal not in ("x", "y"):
            raise SettingError(f"minimal must be 'x' or 'y', got {minimal!r}")
        self.na, self.nb, self.nc = int(na), int(nb), int(nc)
        self.minimal = minimal
        # Sylvester system of the "x" form: first operand p (nx + 1 columns), second q.
        n_p, n_q = (self.nb, self.na) if minimal == "y" else (self.na, self.nb)
        self._n_p, self._n_q = n_p, n_q
        # Degenerate shapes (a constant second operand) are left to solve_diophantine.
        self._fast = n_q > 0
        nx = max(n_q - 1, 0)
        ny = max(n_p - 1, self.nc - n_q)
        self._nx, self._ny = nx, ny
        self._n_rows = max(n_p + nx, n_q + ny, self.nc) + 1
        # stacked Sylvester matrices and right-hand sides per batch size, zero pattern kept
        self._stacks: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def solve(self, a: ArrayLike, b: ArrayLike, c: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Solve ``A X + B Y = C``; same result and errors as :func:`solve_diophantine`.

        Parameters
        ----------
        a, b, c : array_like
            Coefficients in ascending powers of ``z⁻¹``; the fast path needs exactly
            ``na + 1``, ``nb + 1`` and ``nc + 1`` finite coefficients with non-zero last ones.

        Returns
        -------
        x, y : numpy.ndarray
            As :func:`solve_diophantine`.

        Raises
        ------
        SolverError
            If ``A`` and ``B`` share a common factor.
        ShapeError, NonFiniteError, SettingError
            On malformed input (from :func:`solve_diophantine`).
        """
        return self.solve_many([a], [b], [c])[0]

    def solve_many(
        self, a: Sequence[ArrayLike], b: Sequence[ArrayLike], c: Sequence[ArrayLike]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Solve several equations ``A_k X_k + B_k Y_k = C_k`` of the configured degrees.

        One stacked singular-value and one stacked LAPACK solve for all of them (each
        matrix's result is the same as its own call's); equivalent to
        ``[solve_diophantine(a_k, b_k, c_k, minimal=minimal) for k ...]``, including the
        error raised for the first failing equation.

        Parameters
        ----------
        a, b, c : sequence of array_like
            The equations' coefficient arrays, one per equation (equal lengths).

        Returns
        -------
        list of (numpy.ndarray, numpy.ndarray)
            ``(x_k, y_k)`` per equation.

        Raises
        ------
        SolverError, ShapeError, NonFiniteError, SettingError
            As :func:`solve_diophantine` for the first equation that fails.
        """
        if not (len(a) == len(b) == len(c)):
            raise ShapeError("a, b and c must hold one coefficient array per equation each")
        coeffs = [
            (self._coeffs(ak, self.na), self._coeffs(bk, self.nb), self._coeffs(ck, self.nc))
            for ak, bk, ck in zip(a, b, c)
        ]
        if not self._fast or any(None in row for row in coeffs):
            return [
                solve_diophantine(ak, bk, ck, minimal=self.minimal) for ak, bk, ck in zip(a, b, c)
            ]
        n = len(coeffs)
        if n == 0:
            return []
        if n not in self._stacks:
            size = self._n_rows
            self._stacks[n] = (np.zeros((n, size, size)), np.zeros((n, size, 1)))
        m, rhs = self._stacks[n]
        nx1 = self._nx + 1
        n_p1, n_q1, nc1 = self._n_p + 1, self._n_q + 1, self.nc + 1
        for k, (pa, pb, pc) in enumerate(coeffs):
            p, q = (pb, pa) if self.minimal == "y" else (pa, pb)
            mk = m[k]
            for j in range(nx1):
                mk[j : j + n_p1, j] = p
            for j in range(self._ny + 1):
                mk[j : j + n_q1, nx1 + j] = q
            rhs[k, :nc1, 0] = pc
        sv = np.linalg.svd(m, compute_uv=False)
        for k in range(n):
            if sv[k, -1] <= _RCOND_TOL * sv[k, 0]:
                raise SolverError(
                    "a and b have a common factor (Sylvester matrix singular, "
                    f"rcond={sv[k, -1] / sv[k, 0]:.1e}); the Diophantine equation has no unique "
                    "solution"
                )
        sol = np.linalg.solve(m, rhs)[..., 0]
        out = []
        for k in range(n):
            first, second = sol[k, :nx1], sol[k, nx1:]
            out.append((second, first) if self.minimal == "y" else (first, second))
        return out

    @staticmethod
    def _coeffs(p: ArrayLike, degree: int) -> list[float] | None:
        """``p`` as floats when it has exactly ``degree + 1`` finite entries, last non-zero."""
        if isinstance(p, np.ndarray):
            if p.ndim != 1 or p.dtype.kind not in "fiu":
                return None
            vals = p.tolist()
        else:
            try:
                vals = [float(v) for v in p]
            except (TypeError, ValueError):
                return None
        if len(vals) != degree + 1 or vals[-1] == 0.0 or not all(map(math.isfinite, vals)):
            return None
        return vals


def stc_diophantine(
    a: ArrayLike, p: ArrayLike, *, d: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the STC design equation ``P = Δ A E + z^-d F`` (``Δ = 1 − z⁻¹``).

    Parameters
    ----------
    a : array_like
        The model's output polynomial ``A(z⁻¹) = 1 + a1 z⁻¹ + … + a_na z^-na`` (paper eq. 45).
    p : array_like
        The desired closed-loop (characteristic / weighting) polynomial ``P(z⁻¹)``; in the
        paper ``Q(z⁻¹) = 1 + q1 z⁻¹ + q2 z⁻²`` (eq. 52).
    d : int
        Input delay in samples, ``d ≥ 1``.

    Returns
    -------
    e : numpy.ndarray
        ``E(z⁻¹)``, ``d`` coefficients (degree ``d − 1``).  For a monic ``P`` and ``d = 1``,
        ``E = 1``.
    f : numpy.ndarray
        ``F(z⁻¹)``, ``max(na, deg P − d) + 1`` coefficients; for ``na = 2`` and ``deg P ≤ 3``
        with ``d = 1`` these are ``f0, f1, f2`` of eq. 55.

    Raises
    ------
    SettingError
        If ``d`` is not an integer ≥ 1.
    """
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1:
        raise SettingError(f"d must be an integer >= 1, got {d!r}")
    pa = _as_poly(a, "a")
    delay = np.zeros(int(d) + 1)
    delay[-1] = 1.0
    return solve_diophantine(poly_mul(DELTA, pa), delay, p, minimal="x")


@dataclass(frozen=True)
class PidGains:
    """Discrete PID gains of the paper's eq. 46 (velocity form ``Δu(k) = L(z⁻¹) e(k)``).

    Attributes
    ----------
    k : float
        Proportional gain ``K`` (N m per rad of error).
    t_i : float
        Integral time ``T_I`` in s (``inf`` when ``F(1) = 0``: no integral action).
    t_d : float
        Derivative time ``T_D`` in s.
    t : float
        Sample period ``T`` in s.
    """

    k: float
    t_i: float
    t_d: float
    t: float

    def polynomial(self) -> np.ndarray:
        """``L(z⁻¹) = l0 + l1 z⁻¹ + l2 z⁻²`` of eq. 48, see :func:`pid_polynomial`."""
        return pid_polynomial(self.k, self.t_i, self.t_d, self.t)


def pid_polynomial(k: float, t_i: float, t_d: float, t: float) -> np.ndarray:
    """Velocity-form PID polynomial of eq. 48.

    ``L(z⁻¹) = K(1 + T/T_I + T_D/T) − K(1 + 2 T_D/T) z⁻¹ + K (T_D/T) z⁻²``.

    Parameters
    ----------
    k : float
        Proportional gain.
    t_i : float
        Integral time in s (``inf`` for none).
    t_d : float
        Derivative time in s.
    t : float
        Sample period in s, ``> 0``.

    Returns
    -------
    numpy.ndarray
        ``[l0, l1, l2]``.
    """
    if not (np.isfinite(t) and t > 0):
        raise SettingError(f"t (sample period, s) must be finite and > 0, got {t!r}")
    integral = 0.0 if np.isinf(t_i) else t / t_i
    return np.array([k * (1 + integral + t_d / t), -k * (1 + 2 * t_d / t), k * t_d / t])


def pid_gains(
    f: ArrayLike,
    *,
    t: float,
    e: ArrayLike = (1.0,),
    b: ArrayLike = (1.0,),
    lam: float = 0.0,
    v: float | None = None,
) -> PidGains:
    """PID gains from ``F = f0 + f1 z⁻¹ + f2 z⁻²`` (paper eqs. 58-61).

    ``L(z⁻¹) = F(z⁻¹)/v`` with ``v = E(1) B(1) + λ`` and then
    ``K = −(f1 + 2 f2)/v``, ``T_I = −(f1 + 2 f2)/(f0 + f1 + f2) · T``,
    ``T_D = −f2/(f1 + 2 f2) · T``.

    Parameters
    ----------
    f : array_like
        ``[f0, f1, f2]`` (a shorter array is zero-padded; a longer one must have zeros beyond
        ``f2``, since a PID cannot represent it).
    t : float
        Sample period ``T`` in s.
    e, b : array_like
        ``E(z⁻¹)`` and the model's input polynomial ``B(z⁻¹)``; only their values at ``z = 1``
        (coefficient sums) enter ``v``.
    lam : float
        Input weighting ``λ`` of the cost (eq. 51).
    v : float, optional
        Give ``v`` directly instead of ``e``, ``b``, ``lam``.

    Returns
    -------
    PidGains
        ``pid_gains(f, ...).polynomial()`` equals ``f / v``.

    Raises
    ------
    SolverError
        If ``v = 0`` or ``f1 + 2 f2 = 0`` (the PID form cannot represent ``F/v``).
    """
    ff = np.atleast_1d(np.asarray(f, dtype=float))
    if ff.ndim != 1 or ff.size == 0:
        raise ShapeError(f"f must be a non-empty 1-D array, got shape {ff.shape}")
    if not np.all(np.isfinite(ff)):
        raise NonFiniteError("f holds NaN or infinity")
    if ff.size > 3:
        if np.any(ff[3:] != 0):
            raise ShapeError(f"a PID has 3 coefficients; f has degree {poly_trim(ff).size - 1}")
        ff = ff[:3]
    f0, f1, f2 = np.concatenate([ff, np.zeros(3 - ff.size)])
    if not (np.isfinite(t) and t > 0):
        raise SettingError(f"t (sample period, s) must be finite and > 0, got {t!r}")
    if v is None:
        v = float(np.sum(np.asarray(e, float)) * np.sum(np.asarray(b, float)) + lam)
    if not np.isfinite(v) or v == 0.0:
        raise SolverError(f"v = E(1) B(1) + lambda must be finite and non-zero, got {v!r}")
    s = f1 + 2 * f2
    if s == 0.0:
        raise SolverError("f1 + 2 f2 = 0: zero proportional gain, F/v is not a PID polynomial")
    k = -s / v
    f_sum = f0 + f1 + f2
    t_i = float("inf") if f_sum == 0.0 else -s / f_sum * t
    t_d = -f2 / s * t
    return PidGains(k=float(k), t_i=float(t_i), t_d=float(t_d), t=float(t))
