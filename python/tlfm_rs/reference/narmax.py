"""NARMAX systems (one structure per output): multi-step prediction and its Jacobian, in plain numpy.

This module is the readable twin of the Rust NARMAX predictor (see ``docs/core-spec.md``); the
structures are in :mod:`tlfm_rs.reference.structure`, the move blocking in
:mod:`tlfm_rs.reference.moves`.  Histories are arrays with rows = time (oldest first) and
columns = channels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tlfm_rs._validate import as_matrix, as_vector
from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.reference.moves import check_moves, input_trajectory, move_sensitivity, move_starts
from tlfm_rs.reference.structure import NarmaxStructure
from tlfm_rs.terms import Factor

__all__ = ["Factor", "NarmaxStructure", "NarmaxSystem", "input_trajectory", "move_starts"]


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
        yhat, jac = self._simulate(thetas, y, u, e, u_future, sens)
        assert jac is not None  # with sensitivities the Jacobian is always propagated
        return yhat, jac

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
