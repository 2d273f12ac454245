"""A small primal active-set QP solver (Nocedal & Wright, Algorithm 16.3).

Solves ``min 1/2 x^T H x - g^T x`` subject to ``A x <= b`` for a positive definite ``H``,
started at the feasible point ``x = 0`` (so ``b >= 0`` is required) with an empty working set.
The tolerances and tie rules are part of the contract in ``docs/core-spec.md``, so that this
twin and the Rust solver walk the same sequence of working sets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["QpFailure", "QpResult", "solve_qp"]

TOL = 1e-12


class QpFailure(Exception):
    """H is not positive definite, a working-set system is singular, or numbers went non-finite."""


@dataclass
class QpResult:
    """Result of :func:`solve_qp`.

    Attributes
    ----------
    x : ndarray
        The final (feasible) point.
    working_set : list of int
        Constraint indices in the final working set, ascending.
    hit_limit : bool
        True if the iteration limit stopped the solver before optimality.
    iterations : int
        Number of equality-constrained subproblems solved.
    """

    x: np.ndarray
    working_set: list[int]
    hit_limit: bool
    iterations: int


def solve_qp(h: np.ndarray, g: np.ndarray, a: np.ndarray, b: np.ndarray) -> QpResult:
    """Minimise ``1/2 x^T h x - g^T x`` subject to ``a x <= b`` from ``x = 0``.

    Each iteration solves the KKT system of the working set W,
    ``[[H, A_W^T], [A_W, 0]] [p; mu] = [g - H x; 0]``, then either

    * (``p`` is zero: ``max|p| <= 1e-12 max(1, max|x|)``) stops if every multiplier is
      ``>= -1e-12 (1 + max|mu|)``, else drops the most negative one (ties: lowest index); or
    * steps ``x <- x + alpha p`` with ``alpha = min(1, r_min)``, where ``r_min`` is the smallest
      ratio ``max(b_i - a_i^T x, 0) / a_i^T p`` over constraints outside W with
      ``a_i^T p > 1e-12 max|p|`` whose row is not in the span of the working-set rows, adding that
      constraint (ties: lowest index) if ``r_min < 1``.  (A row in that span has ``a_i^T p = 0``
      exactly; only rounding can make it look blocking, and adding it would make the working-set
      system singular: this happens when a move at ``du_max`` lands exactly on ``u_max``.)

    Stops after ``10 (n + n_constraints)`` iterations at the latest.

    Raises
    ------
    QpFailure
        If ``h`` is not positive definite, a KKT system is singular or a number is non-finite.
    """
    n = h.shape[0]
    n_con = a.shape[0]
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(g))):
        raise QpFailure("non-finite QP data")
    try:
        np.linalg.cholesky(h)
    except np.linalg.LinAlgError as exc:
        raise QpFailure("H is not positive definite") from exc

    x = np.zeros(n)
    working: list[int] = []
    limit = 10 * (n + n_con)
    for iteration in range(1, limit + 1):
        p, mu = _kkt_step(h, g, a, working, x)
        if np.max(np.abs(p), initial=0.0) <= TOL * max(1.0, np.max(np.abs(x), initial=0.0)):
            if not working:
                return QpResult(x, [], False, iteration)
            threshold = -TOL * (1.0 + np.max(np.abs(mu)))
            # most negative multiplier, ties to the lowest constraint index
            drop = min(range(len(working)), key=lambda w: (mu[w], working[w]))
            if mu[drop] >= threshold:
                return QpResult(x, sorted(working), False, iteration)
            del working[drop]
            continue
        ap = a @ p
        block_tol = TOL * np.max(np.abs(p))
        best_ratio, blocking = np.inf, -1
        for i in range(n_con):
            if i in working or ap[i] <= block_tol:
                continue
            if working and _in_span(a[i], a[working]):
                continue  # exactly a_i^T p = 0: a row dependent on W never blocks
            ratio = max(b[i] - a[i] @ x, 0.0) / ap[i]
            if ratio < best_ratio:  # strict: ties stay with the lowest index
                best_ratio, blocking = ratio, i
        if best_ratio < 1.0:
            x = x + best_ratio * p
            working.append(blocking)
        else:
            x = x + p
        if not np.all(np.isfinite(x)):
            raise QpFailure("non-finite iterate")
    return QpResult(x, sorted(working), True, limit)


def _in_span(row: np.ndarray, rows: np.ndarray) -> bool:
    """True if ``row`` is a linear combination of ``rows`` (constraint rows hold 0 and +-1)."""
    coef, *_ = np.linalg.lstsq(rows.T, row, rcond=None)
    return bool(np.max(np.abs(rows.T @ coef - row)) <= 1e-9)


def _kkt_step(
    h: np.ndarray, g: np.ndarray, a: np.ndarray, working: list[int], x: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Step ``p`` and multipliers ``mu`` of the equality-constrained subproblem on W."""
    n, k = h.shape[0], len(working)
    a_w = a[working].reshape(k, n)
    kkt = np.zeros((n + k, n + k))
    kkt[:n, :n] = h
    kkt[:n, n:] = a_w.T
    kkt[n:, :n] = a_w
    rhs = np.concatenate([g - h @ x, np.zeros(k)])
    try:
        solution = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError as exc:
        raise QpFailure("singular working-set system") from exc
    if not np.all(np.isfinite(solution)):
        raise QpFailure("non-finite step")
    return solution[:n], solution[n:]
