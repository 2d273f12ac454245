"""NARMAX structure selection (FROLS) and extended least squares for the noise terms.

The NARMAX method of Billings (Nonlinear System Identification, Wiley 2013, ch. 3), for one
MISO output at a time:

1. **Candidates** (:func:`candidate_terms`): every degree-≤2 monomial of the lagged outputs
   (levels ``y`` or increments ``dy``, as the model family needs), the lagged inputs ``u`` and,
   for the noise model, the lagged prediction errors ``e`` of this output, plus a constant.
2. **Forward regression with orthogonal least squares** (:func:`frols`): at each step every
   remaining candidate column is orthogonalised against the terms already chosen (modified
   Gram-Schmidt); the one with the largest *error-reduction ratio*
   ``ERR = (g² wᵀw) / (yᵀy)`` (the share of the target's energy it explains) is added.  A
   candidate whose orthogonal part is numerically zero (it is a linear combination of chosen
   terms, or a constant column) is dropped and named in ``dropped``.  The process terms are
   selected first; the model size is the one that minimises the chosen criterion (``"bic"``,
   ``"aic"`` or one-step error on a held-out ``"validation"`` tail).
3. **Noise terms and extended least squares** (:func:`extended_least_squares`): the residuals
   of the process model stand in for the unobserved ``e``; FROLS continues over the noise
   candidates with them (same criterion).  Then joint rounds: with the errors of the current
   model as ``e``, process and noise candidates are selected together (an ARX stage alone
   takes coloured noise for extra output lags), until the selected set repeats.  Each fit is
   extended least squares: LS with the recursive one-step errors of the last fit as the ``e``
   columns, repeated until the parameters settle (a pass whose noise model diverges on the
   record is not kept).  Online, the NAMPC kernel's RLS feeds its a-priori errors into the
   same ``e`` terms.

Term names follow the kernel's grammar (``"dy1[k-1]"``, ``"y1[k-1]*u1[k-2]"``,
``"u2[k-1]^2"``, ``"e1[k-1]"``, ``"1"``), so a result plugs into
:class:`tlfm_rs.NarmaxStructure`.  The regressors are built here in numpy, so no size limit of
the kernel applies to the candidate set; a test holds them to the kernel's regressors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.terms import parse_term

__all__ = [
    "CRITERIA",
    "FrolsResult",
    "candidate_terms",
    "extended_least_squares",
    "frols",
    "noise_residuals",
    "regressors",
]

#: Stopping criteria of :func:`frols`.
CRITERIA: tuple[str, ...] = ("bic", "aic", "validation")


#: An orthogonalised column whose squared norm falls below this share of its original squared
#: norm is numerically dependent on the chosen terms.
RANK_TOL = 1e-9


@dataclass
class FrolsResult:
    """The selected structure of one output and its fit.

    Attributes
    ----------
    terms : list of str
        Selected terms in selection order (process terms first, then noise terms).
    theta : numpy.ndarray
        Parameters of ``terms`` (extended least squares when there are noise terms).
    err : list of float
        Error-reduction ratio of each selected term when it was chosen (share of the target's
        energy, 0-1).
    criterion : str
        The stopping criterion.
    criterion_values : list of float
        The criterion after each selection step of the process terms (the model size is its
        minimiser); for ``"validation"`` the held-out one-step mean squared error.
    noise_criterion_values : list of float
        The same for the noise terms (empty without noise candidates).
    dropped : list of str
        Candidates dropped as linearly dependent on the selected terms (or as zero columns).
    n_candidates : int
        Size of the candidate set (process and noise terms).
    els_iterations : int
        Extended-least-squares passes until the parameters settled (0 without noise terms).
    residual_rms : float
        RMS of the final one-step residuals on the fitting data.
    """

    terms: list[str]
    theta: np.ndarray
    err: list[float]
    criterion: str
    criterion_values: list[float] = field(default_factory=list)
    noise_criterion_values: list[float] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    n_candidates: int = 0
    els_iterations: int = 0
    residual_rms: float = math.nan

    @property
    def noise_terms(self) -> list[str]:
        """The selected terms that hold a prediction error ``e``."""
        return [t for t in self.terms if _has_noise(t)]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (for ``IdentifiedModel.diagnostics``)."""
        return {
            "terms": list(self.terms),
            "err": [float(v) for v in self.err],
            "err_total": float(sum(self.err)),
            "criterion": self.criterion,
            "criterion_values": [float(v) for v in self.criterion_values],
            "noise_criterion_values": [float(v) for v in self.noise_criterion_values],
            "dropped": list(self.dropped),
            "n_candidates": int(self.n_candidates),
            "els_iterations": int(self.els_iterations),
            "residual_rms": float(self.residual_rms),
        }


# ----------------------------------------------------------------------------------------------
# Candidates and regressors
# ----------------------------------------------------------------------------------------------


def _has_noise(term: str) -> bool:
    return any(f.kind == "e" for f in parse_term(term))


def candidate_terms(
    output: int,
    *,
    n_outputs: int = 2,
    n_inputs: int = 2,
    target: str = "increment",
    ny: int = 2,
    nu: int = 2,
    ne: int = 0,
    degree: int = 2,
    cross: bool = True,
    constant: bool = True,
) -> tuple[list[str], list[str]]:
    """The candidate terms of one output: process terms and noise terms.

    Parameters
    ----------
    output : int
        0-based output the model predicts.
    n_outputs, n_inputs : int
        Channel counts.
    target : {"increment", "level"}
        Increment models use output increments ``dy`` as regressors, level models ``y``.
    ny, nu, ne : int
        Largest lag of the outputs, inputs and prediction errors (``ne = 0``: no noise terms).
    degree : {1, 2}
        Largest polynomial degree of a term.
    cross : bool
        Include the other outputs' lags (MIMO coupling); otherwise only the own output's.
    constant : bool
        Include the constant term ``"1"``.

    Returns
    -------
    (list of str, list of str)
        Process candidates (constant, linear, then degree-2 products in canonical order) and
        noise candidates (``e`` lags, then with ``degree = 2`` their products with the linear
        process terms and with each other).
    """
    for name, value, low in (("ny", ny, 0), ("nu", nu, 0), ("ne", ne, 0)):
        if int(value) != value or value < low:
            raise SettingError(f"{name} must be an integer >= {low}, got {value!r}")
    if degree not in (1, 2):
        raise SettingError(f"degree must be 1 or 2, got {degree!r}")
    if target not in ("increment", "level"):
        raise SettingError(f"target must be 'increment' or 'level', got {target!r}")
    if not 0 <= output < n_outputs:
        raise SettingError(f"output must be in 0..{n_outputs - 1}, got {output!r}")
    kind = "dy" if target == "increment" else "y"
    outs = range(n_outputs) if cross else [output]
    linear = [f"{kind}{j + 1}[k-{lag}]" for j in outs for lag in range(1, ny + 1)]
    linear += [f"u{j + 1}[k-{lag}]" for j in range(n_inputs) for lag in range(1, nu + 1)]
    noise_lin = [f"e{output + 1}[k-{lag}]" for lag in range(1, ne + 1)]
    process = (["1"] if constant else []) + list(linear)
    noise = list(noise_lin)
    if degree == 2:
        process += _products(linear, linear)
        noise += _products(noise_lin, linear) + _products(noise_lin, noise_lin)
    return process, noise


def _products(a: Sequence[str], b: Sequence[str]) -> list[str]:
    """Degree-2 products ``x*z`` (``x^2`` for a square) of ``a`` × ``b``, each pair once."""
    out: list[str] = []
    seen: set[tuple[str, str]] = set()
    for i, x in enumerate(a):
        for j, z in enumerate(b):
            if a is b and j < i:
                continue
            key = (x, z) if x <= z else (z, x)
            if key in seen:
                continue
            seen.add(key)
            out.append(f"{x}^2" if x == z else f"{x}*{z}")
    return out


def max_lag(terms: Sequence[str], target: str = "level") -> int:
    """History length the terms (and an increment target) need, samples."""
    lag = 1 if target == "increment" else 0
    for term in terms:
        for factor in parse_term(term):
            lag = max(lag, factor.reach)
    return lag


def regressors(
    terms: Sequence[str],
    y: np.ndarray,
    u: np.ndarray,
    e: np.ndarray | None = None,
    *,
    output: int,
    target: str = "level",
    start: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Regressor matrix and target of ``terms`` on a record, rows ``t = start .. N-1``.

    Parameters
    ----------
    terms : sequence of str
        Term names.
    y : numpy.ndarray, shape (N, n_outputs)
        Outputs.
    u : numpy.ndarray, shape (N, n_inputs)
        Inputs (``u[t]`` acts from sample t on; ``u[k-1]`` in a term is ``u[t-1]``).
    e : numpy.ndarray, shape (N, n_outputs), optional
        Prediction errors for the ``e`` terms (default zeros).
    output : int
        The output whose target is returned.
    target : {"level", "increment"}
        ``y[t, output]`` or ``y[t, output] - y[t-1, output]``.
    start : int, optional
        First row (default: the terms' :func:`max_lag`, the kernel's ``regressor_matrix``
        convention).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``phi`` of shape (N - start, len(terms)) and the target (N - start,).
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if y.ndim != 2 or u.ndim != 2 or y.shape[0] != u.shape[0]:
        raise ShapeError(f"y and u must be (N, channels) with the same N, got {y.shape}, {u.shape}")
    e = np.zeros_like(y) if e is None else np.asarray(e, dtype=float)
    if e.shape != y.shape:
        raise ShapeError(f"e must have the shape of y {y.shape}, got {e.shape}")
    n = y.shape[0]
    lag = max_lag(terms, target)
    start = lag if start is None else int(start)
    if start < lag or start > n:
        raise ShapeError(f"start must be in {lag}..{n}, got {start}")
    rows = np.arange(start, n)
    signals = {"y": y, "u": u, "e": e}
    phi = np.ones((rows.size, len(terms)))
    for c, term in enumerate(terms):
        for factor in parse_term(term):
            kind, ch, lag_, power = factor.kind, factor.channel, factor.lag, factor.power
            if kind == "dy":
                col = y[rows - lag_, ch] - y[rows - lag_ - 1, ch]
            else:
                sig = signals[kind]
                if ch >= sig.shape[1]:
                    raise SettingError(f"term {term!r}: channel {ch + 1} out of range")
                col = sig[rows - lag_, ch]
            phi[:, c] *= col**power
    tgt = y[rows, output] - (y[rows - 1, output] if target == "increment" else 0.0)
    return phi, tgt


# ----------------------------------------------------------------------------------------------
# Forward regression
# ----------------------------------------------------------------------------------------------


def _criterion(kind: str, mse: float, n: int, k: int) -> float:
    mse = max(mse, 1e-300)
    if kind == "aic":
        return n * math.log(mse) + 2.0 * k
    return n * math.log(mse) + k * math.log(n)  # bic


def _select(
    cols: np.ndarray,
    target: np.ndarray,
    names: Sequence[str],
    *,
    q_chosen: list[np.ndarray],
    max_terms: int,
    dropped: list[str],
) -> tuple[list[int], list[float]]:
    """Greedy ERR selection of up to ``max_terms`` columns of ``cols`` (modified Gram-Schmidt
    against the already chosen orthogonal columns ``q_chosen``, extended in place)."""
    w = cols.copy()
    for q in q_chosen:
        w -= np.outer(q, (q @ w) / (q @ q))
    norm0 = np.sum(cols * cols, axis=0)
    alive = np.ones(cols.shape[1], dtype=bool)
    yy = float(target @ target)
    chosen: list[int] = []
    errs: list[float] = []
    for _ in range(max_terms):
        ww = np.sum(w * w, axis=0)
        dependent = alive & (ww <= RANK_TOL * np.maximum(norm0, 1e-300))
        for dep in np.flatnonzero(dependent):
            dropped.append(names[int(dep)])
        alive &= ~dependent
        if not alive.any():
            break
        g = (target @ w) / np.where(alive, ww, 1.0)
        err = np.where(alive, g * g * ww / yy, -1.0)
        j = int(np.argmax(err))
        chosen.append(j)
        errs.append(float(err[j]))
        alive[j] = False
        q = w[:, j].copy()
        q_chosen.append(q)
        w -= np.outer(q, (q @ w) / (q @ q))
    return chosen, errs


def _ls(phi: np.ndarray, target: np.ndarray, ridge: float = 0.0) -> np.ndarray:
    if phi.shape[1] == 0:
        return np.zeros(0)
    if ridge > 0.0:
        scale = float(np.mean(np.sum(phi * phi, axis=0)))
        a = phi.T @ phi + ridge * scale * np.eye(phi.shape[1])
        return np.linalg.solve(a, phi.T @ target)
    return np.linalg.lstsq(phi, target, rcond=None)[0]


def noise_residuals(
    terms: Sequence[str],
    theta: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    *,
    output: int,
    target: str,
    start: int | None = None,
) -> np.ndarray:
    """One-step prediction errors of a model with ``e`` terms on a record, shape (N,).

    ``e(t) = target(t) - φ(t; e(t-1), e(t-2), …)ᵀθ``, computed recursively from ``t = start``
    (default the terms' max lag) with ``e = 0`` before: the errors the kernel's online
    predictor makes.  Without ``e`` terms these are the plain residuals.

    Raises
    ------
    SettingError
        If the errors diverge (an unstable noise model).
    """
    y = np.asarray(y, dtype=float)
    lag = max_lag(terms, target)
    start = lag if start is None else max(int(start), lag)
    theta = np.asarray(theta, dtype=float)
    noisy = [i for i, t in enumerate(terms) if _has_noise(t)]
    e = np.zeros_like(y)
    phi, tgt = regressors(terms, y, u, e, output=output, target=target, start=start)
    rest = [i for i in range(len(terms)) if i not in noisy]
    base = tgt - phi[:, rest] @ theta[rest]
    if not noisy:
        e[start:, output] = base
        return e[:, output]
    # each noise term: theta * (product of its non-e factors) * prod e(t - lag)^power
    mults, efactors = [], []
    for i in noisy:
        factors = parse_term(terms[i])
        others = "*".join(f.name for f in factors if f.kind != "e") or "1"
        col, _ = regressors([others], y, u, output=output, target=target, start=start)
        mults.append(theta[i] * col[:, 0])
        efactors.append([(f.channel, f.lag, f.power) for f in factors if f.kind == "e"])
    out = e[:, output]
    channels_ok = all(ch == output for fs in efactors for ch, _, _ in fs)
    if not channels_ok:
        raise SettingError("noise terms may only hold this output's own errors")
    bound = 1e6 * (1.0 + float(np.max(np.abs(base))))
    for r in range(base.size):
        t = r + start
        acc = base[r]
        for mult, fs in zip(mults, efactors):
            v = mult[r]
            for _, lag_, power in fs:
                v *= out[t - lag_] ** power
            acc -= v
        if not abs(acc) < bound:
            raise SettingError("the noise model is unstable: its prediction errors diverge")
        out[t] = acc
    return out


def extended_least_squares(
    terms: Sequence[str],
    y: np.ndarray,
    u: np.ndarray,
    *,
    output: int,
    target: str = "level",
    iterations: int = 30,
    tol: float = 1e-6,
    ridge: float = 0.0,
    start: int | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Extended least squares: LS with the last fit's residuals as the ``e`` columns, repeated
    until the parameters settle.

    Parameters
    ----------
    terms : sequence of str
        The model's terms (process and noise).
    y, u : numpy.ndarray
        Record, shapes (N, n_outputs) and (N, n_inputs).
    output : int
        Output the model predicts.
    target : {"level", "increment"}
    iterations : int
        Largest number of LS passes after the first (process-only residuals) one.
    tol : float
        Stop when ``max|Δθ| ≤ tol · max(1, max|θ|)``.
    ridge : float
        Tikhonov weight relative to the mean squared column norm.
    start : int, optional
        First row of the fit (default the terms' max lag).

    Returns
    -------
    (theta, residuals, passes)
        Parameters in term order, the final one-step residuals (N,), and the number of ELS
        passes kept (0 without noise terms).  A pass whose noise model makes the recursive
        errors diverge on the record is not kept and ends the iteration (the fit stays at the
        last stable parameters).
    """
    y = np.asarray(y, dtype=float)
    lag = max_lag(terms, target)
    start = lag if start is None else max(int(start), lag)
    e = np.zeros_like(y)
    phi, tgt = regressors(terms, y, u, e, output=output, target=target, start=start)
    noise_cols = np.array([_has_noise(t) for t in terms], dtype=bool)
    theta = np.zeros(len(terms))
    theta[~noise_cols] = _ls(phi[:, ~noise_cols], tgt, ridge)
    if not noise_cols.any():
        e[start:, output] = tgt - phi @ theta
        return theta, e[:, output], 0
    passes = 0
    for passes in range(1, iterations + 1):
        e[:, output] = noise_residuals(terms, theta, y, u, output=output, target=target,
                                       start=start)
        phi, tgt = regressors(terms, y, u, e, output=output, target=target, start=start)
        new = _ls(phi, tgt, ridge)
        try:
            noise_residuals(terms, new, y, u, output=output, target=target, start=start)
        except SettingError:
            # the new noise model's errors diverge on the record: keep the last stable fit
            passes -= 1
            break
        change = float(np.max(np.abs(new - theta)))
        theta = new
        if change <= tol * max(1.0, float(np.max(np.abs(theta)))):
            break
    resid = noise_residuals(terms, theta, y, u, output=output, target=target, start=start)
    return theta, resid, passes


def frols(
    y: np.ndarray,
    u: np.ndarray,
    *,
    output: int,
    candidates: Sequence[str],
    noise_candidates: Sequence[str] = (),
    target: str = "level",
    criterion: str = "bic",
    max_terms: int = 30,
    max_noise_terms: int = 10,
    holdout: float = 0.25,
    els_iterations: int = 30,
    tol: float = 1e-6,
    ridge: float = 0.0,
    keep: Sequence[str] = (),
    rounds: int = 3,
) -> FrolsResult:
    """Select and fit one output's NARMAX model by FROLS, then ELS for its noise terms.

    Parameters
    ----------
    y, u : numpy.ndarray
        Record, shapes (N, n_outputs) and (N, n_inputs).
    output : int
        Output the model predicts.
    candidates : sequence of str
        Process candidate terms (see :func:`candidate_terms`).
    noise_candidates : sequence of str
        Noise candidate terms (with ``e`` factors); selected after the process terms with the
        process model's residuals standing in for ``e``.
    target : {"level", "increment"}
    criterion : {"bic", "aic", "validation"}
        Model size: the minimiser of the Bayesian or Akaike information criterion on the
        fitting data, or the smallest model whose one-step mean squared error on the held-out
        tail is within two standard errors of the best (``min · (1 + 2 sqrt(2 / n))``).
    max_terms, max_noise_terms : int
        Largest number of process / noise terms tried.
    holdout : float
        Share of the record at its end held out for ``criterion="validation"`` (``0-1``); the
        final fit always uses the whole record.
    els_iterations, tol, ridge :
        See :func:`extended_least_squares`.
    keep : sequence of str
        Process terms that are always in the model (chosen first, in this order).
    rounds : int
        Joint rounds after the first pass: with the errors of the last model as ``e``, process
        and noise candidates are selected together and refitted by ELS, until the selected
        set repeats (at most ``rounds`` times).  An ARX stage alone mistakes coloured noise for
        extra output lags; the joint rounds let the noise terms take their place.

    Returns
    -------
    FrolsResult

    Raises
    ------
    SettingError
        On an unknown criterion, bad sizes or a record too short for the candidates.
    """
    if criterion not in CRITERIA:
        raise SettingError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    for name, value in (("max_terms", max_terms), ("max_noise_terms", max_noise_terms)):
        if int(value) != value or value < 0:
            raise SettingError(f"{name} must be an integer >= 0, got {value!r}")
    if not 0.0 < holdout < 1.0:
        raise SettingError(f"holdout must be in (0, 1), got {holdout!r}")
    cand = list(dict.fromkeys(candidates))
    noise = [t for t in dict.fromkeys(noise_candidates) if t not in cand]
    if any(_has_noise(t) for t in cand):
        raise SettingError("process candidates must not hold e terms (give them as "
                           "noise_candidates)")
    missing = [t for t in keep if t not in cand]
    if missing:
        raise SettingError(f"keep terms must be candidates, got {missing}")
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    lag = max_lag(cand + noise + ["1"], target)
    n = y.shape[0]
    n_fit = n - lag
    if n_fit <= 2 * max(1, len(keep)) or n_fit < 10:
        raise SettingError(f"record of {n} samples is too short for lag {lag}")
    phi, tgt = regressors(cand, y, u, output=output, target=target, start=lag)
    n_train = n_fit if criterion != "validation" else max(1, round((1.0 - holdout) * n_fit))
    dropped: list[str] = []
    q_chosen: list[np.ndarray] = []

    # ---- process terms ---------------------------------------------------------------------
    order: list[int] = []
    errs: list[float] = []
    forced = [cand.index(t) for t in keep]
    tr, tt = phi[:n_train], tgt[:n_train]
    yy = float(tt @ tt) or 1.0
    for j in forced:
        w = tr[:, j].copy()
        for q in q_chosen:
            w -= q * ((q @ w) / (q @ q))
        ww = float(w @ w)
        if ww <= RANK_TOL * max(float(tr[:, j] @ tr[:, j]), 1e-300):
            dropped.append(cand[j])
            continue
        q_chosen.append(w)
        order.append(j)
        errs.append(float((tt @ w) ** 2 / (ww * yy)))
    rest = [j for j in range(len(cand)) if j not in order and cand[j] not in dropped]
    picked, perr = _select(tr[:, rest], tt, [cand[j] for j in rest], q_chosen=q_chosen,
                           max_terms=max(0, int(max_terms) - len(order)), dropped=dropped)
    order += [rest[j] for j in picked]
    errs += perr
    values = _path(phi[:, order], tgt, n_train, criterion, ridge)
    n_kept = sum(1 for j in order if cand[j] in keep)
    best = _best_size(values, n_kept, criterion, n_fit - n_train)
    terms = [cand[j] for j in order[:best]]
    err = errs[:best]

    # ---- noise terms, with the process residuals as e ---------------------------------------
    noise_values: list[float] = []
    if noise and max_noise_terms > 0:
        theta_p = _ls(phi[:, order[:best]], tgt, ridge)
        e = np.zeros_like(y)
        e[lag:, output] = tgt - phi[:, order[:best]] @ theta_p
        nphi, _ = regressors(noise, y, u, e, output=output, target=target, start=lag)
        q_proc = list(q_chosen[:best])
        tr_n = nphi[:n_train]
        picked_n, nerr = _select(tr_n, tt, noise, q_chosen=q_proc,
                                 max_terms=int(max_noise_terms), dropped=dropped)
        if picked_n:
            full = np.column_stack([phi[:, order[:best]], nphi[:, picked_n]])
            noise_values = _path(full, tgt, n_train, criterion, ridge)[best:]
            base = _path(phi[:, order[:best]], tgt, n_train, criterion, ridge)[-1] if best else (
                math.inf)
            k = _best_size(noise_values, 0, criterion, n_fit - n_train)
            if k > 0 and noise_values[k - 1] < base:
                terms += [noise[j] for j in picked_n[:k]]
                err += nerr[:k]
    theta, resid, passes = extended_least_squares(
        terms, y, u, output=output, target=target, iterations=els_iterations, tol=tol,
        ridge=ridge, start=lag,
    )
    # ---- joint rounds: process and noise terms together, e = the last model's errors --------
    if noise and max_noise_terms > 0 and any(_has_noise(t) for t in terms):
        pool = cand + noise
        for _ in range(int(rounds)):
            e = np.zeros_like(y)
            e[:, output] = resid
            nphi, _ = regressors(noise, y, u, e, output=output, target=target, start=lag)
            allphi = np.column_stack([phi, nphi])
            q_round: list[np.ndarray] = []
            fixed = [pool.index(t) for t in keep if t not in dropped]
            for j in fixed:
                w = allphi[:n_train, j].copy()
                for q in q_round:
                    w -= q * ((q @ w) / (q @ q))
                q_round.append(w)
            others = [j for j in range(len(pool)) if j not in fixed and pool[j] not in dropped]
            sel, serr = _select(allphi[:n_train, others], tt, [pool[j] for j in others],
                                q_chosen=q_round, dropped=[],
                                max_terms=int(max_terms) + int(max_noise_terms) - len(fixed))
            path_order = fixed + [others[j] for j in sel]
            round_values = _path(allphi[:, path_order], tgt, n_train, criterion, ridge)
            k = _best_size(round_values, len(fixed), criterion, n_fit - n_train)
            new_terms = [pool[j] for j in path_order[:k]]
            if sorted(new_terms) == sorted(terms):
                break
            terms = new_terms
            err = ([errs[order.index(cand.index(t))] for t in keep if t in terms]
                   + serr[: k - len(fixed)])
            values = round_values
            theta, resid, passes = extended_least_squares(
                terms, y, u, output=output, target=target, iterations=els_iterations,
                tol=tol, ridge=ridge, start=lag,
            )
    rms = float(np.sqrt(np.mean(resid[lag:] ** 2))) if n > lag else math.nan
    return FrolsResult(
        terms=terms,
        theta=theta,
        err=err,
        criterion=criterion,
        criterion_values=[float(v) for v in values],
        noise_criterion_values=[float(v) for v in noise_values],
        dropped=list(dict.fromkeys(dropped)),
        n_candidates=len(cand) + len(noise),
        els_iterations=passes,
        residual_rms=rms,
    )


def _best_size(values: Sequence[float], n_min: int, criterion: str, n_val: int) -> int:
    """Model size chosen from the criterion path ``values[k-1]`` (size ``k``), at least
    ``n_min``: the minimiser of an information criterion, or for ``"validation"`` the smallest
    size whose held-out mean squared error is within two standard errors of the minimum
    (``min · (1 + 2 sqrt(2 / n_val))``, the spread of a mean of squared white residuals)."""
    if len(values) <= n_min:
        return n_min
    tail = np.asarray(values[n_min:], dtype=float)
    if criterion != "validation":
        return int(np.argmin(tail)) + n_min + 1
    bound = float(np.nanmin(tail)) * (1.0 + 2.0 * math.sqrt(2.0 / max(n_val, 1)))
    return int(np.flatnonzero(tail <= bound)[0]) + n_min + 1


def _path(phi: np.ndarray, tgt: np.ndarray, n_train: int, criterion: str,
          ridge: float) -> list[float]:
    """The criterion of the nested models with the first 1, 2, … columns of ``phi``."""
    out = []
    for k in range(1, phi.shape[1] + 1):
        theta = _ls(phi[:n_train, :k], tgt[:n_train], ridge)
        if criterion == "validation":
            res = tgt[n_train:] - phi[n_train:, :k] @ theta
            out.append(float(np.mean(res**2)) if res.size else math.nan)
        else:
            res = tgt[:n_train] - phi[:n_train, :k] @ theta
            out.append(_criterion(criterion, float(np.mean(res**2)), n_train, k))
    return out
