"""Recursive least squares with forgetting (paper eqs. 26-28) and a batch least-squares fit.

Readable twin of the Rust RLS kernel (see ``docs/core-spec.md``).  One update, with forgetting
factor ``lam`` in (0, 1], is mathematically

    eps   = y - phi^T theta                      (a-priori error)
    g     = P phi / (lam + phi^T P phi)          (gain)
    theta = theta + g eps
    P     = (P - g (P phi)^T) / lam
    if trace(P) > trace_max:  P = P * trace_max / trace(P)      (wind-up guard)

but P is kept as ``U diag(D) U^T`` (U unit upper triangular, D > 0) and updated by Bierman's
UD measurement update with variance ``lam``:

    f = U^T phi,  v = D f,  alpha_0 = lam
    for j = 0..n-1:
        alpha_j = alpha_{j-1} + v_j f_j
        D_j     = D_j alpha_{j-1} / alpha_j
        mu      = -f_j / alpha_{j-1}
        for i < j:  U_ij <- U_ij + b_i mu;   b_i <- b_i + U_ij(old) v_j
        b_j = v_j
    gain = b / alpha_{n-1};   D <- D / lam  (then the trace guard scales D)

Every ``alpha_j >= alpha_{j-1} >= lam > 0``, so D stays positive and P symmetric positive
definite by construction, whatever the scaling of ``phi``: the update never subtracts two
covariances, which is what made the textbook form lose definiteness on badly scaled data.
Without excitation the ``1/lam`` division inflates P in the unexcited directions by ``lam^-k``;
the trace bound stops that while leaving the direction of P untouched.
"""

from __future__ import annotations

import math

import numpy as np

from tlfm_rs._validate import as_matrix, as_scalar, as_vector, integer, non_negative
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError

__all__ = ["Rls", "batch_least_squares"]


class Rls:
    """Recursive least-squares estimator of ``y = phi^T theta`` with exponential forgetting.

    Parameters
    ----------
    n_params : int
        Number of parameters (length of ``phi`` and ``theta``).
    forgetting : float
        Forgetting factor ``lam`` in (0, 1]; the memory is about ``1 / (1 - lam)`` samples.
    p0 : float or ndarray, shape (n_params, n_params)
        Initial covariance ``P0 = p0 I`` (scalar > 0) or a symmetric positive definite matrix
        (stored as ``(P0 + P0^T) / 2``).
    trace_max : float, optional
        Bound on ``trace(P)`` (default ``trace(P0)``); ``inf`` switches the guard off.
    theta0 : ndarray, shape (n_params,), optional
        Initial estimate (default 0).

    Raises
    ------
    SettingError
        On a non-positive ``n_params``, ``forgetting`` outside (0, 1], a bad ``p0`` or ``trace_max``.
    ShapeError, NonFiniteError
        On a wrong-length or non-finite ``theta0`` / ``p0`` matrix.
    """

    def __init__(
        self,
        n_params: int,
        *,
        forgetting: float = 0.998,
        p0: float | np.ndarray = 100.0,
        trace_max: float | None = None,
        theta0: np.ndarray | None = None,
    ) -> None:
        n = integer(n_params, "n_params", 1)
        lam = _check_forgetting(forgetting)
        covariance = _initial_covariance(p0, n)
        u, d = _ud_factorise(covariance)
        if trace_max is None:
            bound = float(np.sum(d * np.sum(u * u, axis=0)))
        else:
            try:
                bound = float(trace_max)
            except (TypeError, ValueError) as exc:
                raise SettingError("trace_max must be a positive number") from exc
            if math.isnan(bound) or bound <= 0.0:
                raise SettingError(f"trace_max must be > 0, got {trace_max}")
        theta = np.zeros(n) if theta0 is None else as_vector(theta0, "theta0", n)
        self._n = n
        self._lam = lam
        self._trace_max = bound
        self._theta = theta
        self._u = u
        self._d = d
        self._n_updates = 0

    @classmethod
    def from_factors(
        cls,
        theta: np.ndarray,
        u: np.ndarray,
        d: np.ndarray,
        *,
        forgetting: float,
        trace_max: float,
        n_updates: int = 0,
    ) -> Rls:
        """An estimator from its exact state (``theta`` and the factors read from ``factors``).

        Parameters
        ----------
        theta : ndarray, shape (n,)
            Parameter estimate.
        u : ndarray, shape (n, n)
            Unit upper triangular factor of ``P``.
        d : ndarray, shape (n,)
            Diagonal factor of ``P`` (all > 0).
        forgetting, trace_max : float
            As in the constructor.
        n_updates : int
            Update counter of the copy.

        Returns
        -------
        Rls
            An estimator whose next update equals the original's bit for bit.
        """
        theta = np.array(as_vector(theta, "theta"), dtype=float)
        n = theta.shape[0]
        u = np.array(as_matrix(u, "u", n, n), dtype=float)
        d = np.array(as_vector(d, "d", n), dtype=float)
        if not np.array_equal(np.triu(u), u) or not np.all(np.diag(u) == 1.0):
            raise SettingError("u must be unit upper triangular")
        if not np.all(d > 0.0):
            raise SettingError("d must be > 0")
        out = cls(n, forgetting=forgetting, p0=1.0, trace_max=trace_max, theta0=theta)
        out._u, out._d = u, d
        out._n_updates = int(n_updates)
        return out

    # -------------------------------------------------------------- properties
    @property
    def theta(self) -> np.ndarray:
        """Current estimate (copy), shape (n_params,)."""
        return self._theta.copy()

    @property
    def covariance(self) -> np.ndarray:
        """Current covariance ``P = U diag(D) U^T``, shape (n_params, n_params)."""
        p = (self._u * self._d) @ self._u.T
        return 0.5 * (p + p.T)

    @property
    def factors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(U, D)`` (copies): U unit upper triangular (n, n), D (n,) > 0, ``P = U diag(D) U^T``."""
        return self._u.copy(), self._d.copy()

    @property
    def forgetting(self) -> float:
        """Forgetting factor ``lam``."""
        return self._lam

    @property
    def trace_max(self) -> float:
        """Bound on ``trace(P)`` (``inf``: no bound)."""
        return self._trace_max

    @property
    def n_params(self) -> int:
        """Number of parameters."""
        return self._n

    @property
    def n_updates(self) -> int:
        """Number of accepted updates."""
        return self._n_updates

    def __repr__(self) -> str:
        return (
            f"Rls(n_params={self._n}, forgetting={self._lam}, trace_max={self._trace_max}, "
            f"n_updates={self._n_updates})"
        )

    # -------------------------------------------------------------- operations
    def set_theta(self, theta: np.ndarray) -> None:
        """Replace the estimate (shape (n_params,)); the covariance is kept."""
        self._theta = as_vector(theta, "theta", self._n).copy()

    def set_covariance(self, p0: float | np.ndarray) -> None:
        """Replace ``P`` by ``p0`` (validated as the constructor's ``p0``); the trace bound is kept."""
        self._u, self._d = _ud_factorise(_initial_covariance(p0, self._n))

    def predict(self, phi: np.ndarray) -> float:
        """Prediction ``phi^T theta`` for a regressor ``phi`` of shape (n_params,)."""
        phi = as_vector(phi, "phi", self._n)
        return float(phi @ self._theta)

    def update(self, phi: np.ndarray, y: float, *, weight: float = 1.0) -> float:
        """Process one sample and return the a-priori error ``eps = y - phi^T theta``.

        Parameters
        ----------
        phi : ndarray, shape (n_params,)
            Regressor.
        y : float
            Measured target (same unit as ``phi^T theta``).
        weight : float
            Sample weight (finite, > 0): the update of weighted least squares, with the
            measurement variance ``forgetting / weight``; 1 is the plain update.

        Returns
        -------
        float
            The a-priori prediction error.

        Raises
        ------
        SettingError
            On a weight that is not > 0, or so small that ``forgetting / weight`` overflows
            (nothing changes); a non-finite weight is a NonFiniteError.
        ShapeError, NonFiniteError
            On a wrong-length or non-finite ``phi`` / ``y``, or a non-finite result; in every case
            ``theta`` and ``P`` are left exactly as they were.
        """
        phi = as_vector(phi, "phi", self._n)
        y = as_scalar(y, "y")
        weight = check_weight(weight)
        lam, n = self._lam, self._n
        variance = lam / weight
        if not math.isfinite(variance):
            raise SettingError(f"weight is {weight}, too small for forgetting {lam}")
        u, d = self._u.copy(), self._d.copy()
        with np.errstate(all="ignore"):
            eps = y - phi @ self._theta
            f = u.T @ phi
            v = d * f
            b = np.zeros(n)
            alpha, inv_alpha = variance, 1.0 / variance
            for j in range(n):
                alpha_new = alpha + v[j] * f[j]
                inv_new = 1.0 / alpha_new
                d[j] = d[j] * (alpha * inv_new)
                mu = -f[j] * inv_alpha
                old = u[:j, j].copy()
                u[:j, j] = old + b[:j] * mu
                b[:j] = b[:j] + old * v[j]
                b[j] = v[j]
                alpha, inv_alpha = alpha_new, inv_new
            trace = float(np.sum(d * np.sum(u * u, axis=0))) / lam
            scale = self._trace_max / trace if trace > self._trace_max else 1.0
            d = d * (scale / lam)
            theta = self._theta + b * (eps / alpha)
        finite = (
            math.isfinite(eps)
            and math.isfinite(alpha)
            and math.isfinite(trace)
            and np.all(np.isfinite(theta))
            and np.all(np.isfinite(u))
            and np.all(np.isfinite(d))
        )
        if not finite:
            raise NonFiniteError("update: the result would overflow; the estimate is unchanged")
        self._theta = theta
        self._u = u
        self._d = np.maximum(d, np.finfo(float).tiny)
        self._n_updates += 1
        return float(eps)


def check_weight(weight: float, name: str = "weight") -> float:
    """A sample weight as a float: NonFiniteError unless finite, SettingError unless > 0."""
    w = as_scalar(weight, name)
    if w <= 0.0:
        raise SettingError(f"{name}: weight is {w}, expected a finite value > 0")
    return w


def _check_forgetting(forgetting: float) -> float:
    try:
        lam = float(forgetting)
    except (TypeError, ValueError) as exc:
        raise SettingError("forgetting must be a number in (0, 1]") from exc
    if not (0.0 < lam <= 1.0):
        raise SettingError(f"forgetting must be in (0, 1], got {forgetting}")
    return lam


def _initial_covariance(p0: float | np.ndarray, n: int) -> np.ndarray:
    if np.ndim(p0) == 0:
        try:
            scale = float(p0)
        except (TypeError, ValueError) as exc:
            raise SettingError("p0 must be a positive number or an SPD matrix") from exc
        if not math.isfinite(scale) or scale <= 0.0:
            raise SettingError(f"p0 must be positive and finite, got {p0}")
        return scale * np.eye(n)
    matrix = as_matrix(p0, "p0", n, n)
    scale = max(float(np.max(np.abs(matrix))), np.finfo(float).tiny)
    if np.max(np.abs(matrix - matrix.T)) > 1e-12 * scale:
        raise SettingError("p0 must be symmetric")
    matrix = 0.5 * (matrix + matrix.T)
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError as exc:
        raise SettingError("p0 must be positive definite") from exc
    return matrix


def _ud_factorise(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``P = U diag(D) U^T`` of a symmetric positive definite ``P`` (U unit upper triangular)."""
    n = p.shape[0]
    a = p.copy()
    u = np.eye(n)
    d = np.zeros(n)
    for j in range(n - 1, -1, -1):
        d[j] = a[j, j]
        if not (math.isfinite(d[j]) and d[j] > 0.0):
            raise SettingError("p0 must be positive definite")
        u[:j, j] = a[:j, j] / d[j]
        a[:j, :j] -= d[j] * np.outer(u[:j, j], u[:j, j])
    return u, d


def batch_least_squares(phi: np.ndarray, y: np.ndarray, *, ridge: float = 0.0) -> np.ndarray:
    """Least-squares fit of ``y ~ phi theta``.

    Solves ``(Phi^T Phi + ridge I) theta = Phi^T y``.  With ``ridge == 0`` this is the
    minimum-norm least-squares solution by SVD, singular values below
    ``max(N, n) * eps * s_max`` treated as zero.

    Parameters
    ----------
    phi : ndarray, shape (N, n)
        Stacked regressors (rows = samples).
    y : ndarray, shape (N,)
        Targets.
    ridge : float
        Tikhonov weight >= 0.

    Returns
    -------
    ndarray, shape (n,)
    """
    phi = as_matrix(phi, "phi")
    if phi.shape[0] < 1 or phi.shape[1] < 1:
        raise ShapeError(f"phi needs at least one row and one column, got {phi.shape}")
    y = as_vector(y, "y", phi.shape[0])
    ridge = non_negative(ridge, "ridge")
    if ridge == 0.0:
        theta, *_ = np.linalg.lstsq(phi, y, rcond=None)
        return theta
    normal = phi.T @ phi + ridge * np.eye(phi.shape[1])
    return np.linalg.solve(normal, phi.T @ y)
