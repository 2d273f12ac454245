"""The NAMPC step and the streaming controller, in plain numpy.

Readable twin of the Rust NAMPC kernel (see ``docs/core-spec.md``).

At model time k the controller chooses ``Nc`` input moves per input, ``dU`` (input-major,
``dU[j*Nc + m]``), that minimise

    J = sum_{j=1..Np} sum_o q_o (r_o(k+j) - yhat_o(k+j))^2
        + sum_{j,m} r_u_j u_j(k+s_m)^2 + sum_{j,m} r_du_j dU[j*Nc+m]^2

subject to ``|dU| <= du_max`` and ``u_min <= u(k+s_m) <= u_max``.  Each Gauss-Newton iteration
linearises the predictions at the current iterate, ``yhat ~ yhat^i + J^i (dU - dU^i)``, with the
exact Jacobian ``J^i``, and solves the resulting convex QP by a primal active-set method.  With
one iteration and no active constraint this is the paper's closed form (eqs. 36-44):

    dU = (K_Y^T Q K_Y + T^T R_u T + R_du)^-1 (K_Y^T Q (R - yhat_free) - T^T R_u u_prev).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Union

import numpy as np

from tlfm_rs._validate import as_matrix, as_vector, flag, integer, per_channel
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError
from tlfm_rs.reference.moves import check_moves, input_trajectory, move_sensitivity
from tlfm_rs.reference.narmax import NarmaxStructure, NarmaxSystem
from tlfm_rs.reference.qp import QpFailure, solve_qp
from tlfm_rs.reference.rls import Rls, check_weight

__all__ = ["Nampc", "NampcKernel", "NampcSolution"]

Weights = Union[float, Sequence[float]]
INF = float("inf")


class NampcSolution:
    """Result of one NAMPC step.

    Attributes
    ----------
    du : ndarray, shape (n_inputs, Nc)
        Optimal input moves (N m).
    u : ndarray, shape (n_inputs,)
        The input to apply now, ``u(k) = clip(u(k-1) + du[:, 0], u_min, u_max)`` (N m).
    predicted : ndarray, shape (Np, n_outputs)
        Predictions ``yhat(k+1) .. yhat(k+Np)`` at the final moves (rad).
    cost : float
        The cost J at the final moves, with the nonlinear predictions.
    status : str
        ``"optimal"``, ``"constrained"`` (a constraint is active), ``"iteration_limit"`` or
        ``"fallback"`` (non-finite predictions or QP failure: no move, the input is held).
    iterations : int
        Gauss-Newton iterations done.
    """

    __slots__ = ("cost", "du", "iterations", "predicted", "status", "u")

    def __init__(
        self,
        du: np.ndarray,
        u: np.ndarray,
        predicted: np.ndarray,
        cost: float,
        status: str,
        iterations: int,
    ) -> None:
        self.du = du
        self.u = u
        self.predicted = predicted
        self.cost = cost
        self.status = status
        self.iterations = iterations

    def __repr__(self) -> str:
        return (
            f"NampcSolution(u={self.u!r}, status={self.status!r}, cost={self.cost:.6g}, "
            f"iterations={self.iterations})"
        )


class Nampc:
    """Nonlinear adaptive MPC step on a NARMAX system (one MIMO problem for all inputs).

    Parameters
    ----------
    system : NarmaxSystem
        The prediction model.
    horizon : int
        Prediction horizon Np (model samples).
    horizon_start : int
        First costed step N1, ``1 <= N1 <= Np`` (model samples): the tracking errors of the
        steps before it carry no weight.
    moves : int
        Control horizon Nc <= Np (moves per input).
    blocks : list of int, optional
        Move-blocking lengths (Nc entries >= 1, sum <= Np); default all 1.
    q : float or sequence
        Output weights per output (1/rad^2), >= 0.
    r_u : float or sequence
        Input weights per input (1/(N m)^2), >= 0.
    r_du : float or sequence
        Move weights per input (1/(N m)^2), >= 0.
    u_min, u_max : float or sequence
        Input limits (N m), may be infinite; ``u_min <= u_max``.
    du_max : float or sequence
        Move limits (N m per move), > 0, may be infinite.
    gn_iterations : int
        Gauss-Newton iterations >= 1.

    Raises
    ------
    SettingError
        On any setting outside its range (e.g. Nc > Np).
    """

    def __init__(
        self,
        system: NarmaxSystem,
        *,
        horizon: int = 30,
        horizon_start: int | None = 1,
        moves: int = 3,
        blocks: Sequence[int] | None = None,
        q: Weights = (1.0, 1.0),
        r_u: Weights = (0.3, 0.3),
        r_du: Weights = (0.0, 0.0),
        u_min: Weights = (-INF, -INF),
        u_max: Weights = (INF, INF),
        du_max: Weights = (INF, INF),
        gn_iterations: int = 1,
    ) -> None:
        if not isinstance(system, NarmaxSystem):
            raise SettingError(f"system must be a NarmaxSystem, got {type(system)}")
        n_out, n_in = system.n_outputs, system.n_inputs
        horizon, starts = check_moves(horizon, moves, blocks)
        self._system = system
        self._horizon = horizon
        # None: the default, as the compiled Nampc reads it
        self._horizon_start = 1 if horizon_start is None else integer(
            horizon_start, "horizon_start", 1)
        if self._horizon_start > horizon:
            raise SettingError(
                f"horizon_start (N1) is {self._horizon_start}, expected <= horizon (Np) = {horizon}"
            )
        self._moves = int(moves)
        self._blocks = [1] * self._moves if blocks is None else [int(b) for b in blocks]
        self._starts = starts
        self._q = per_channel(q, "q", n_out, lower=0.0)
        self._r_u = per_channel(r_u, "r_u", n_in, lower=0.0)
        self._r_du = per_channel(r_du, "r_du", n_in, lower=0.0)
        self._u_min = per_channel(u_min, "u_min", n_in, allow_inf=True)
        self._u_max = per_channel(u_max, "u_max", n_in, allow_inf=True)
        self._du_max = per_channel(du_max, "du_max", n_in, lower=0.0, strict=True, allow_inf=True)
        if np.any(self._u_min == INF) or np.any(self._u_max == -INF):
            raise SettingError("u_min must be < inf and u_max > -inf")
        if np.any(self._u_min > self._u_max):
            raise SettingError(f"u_min {self._u_min} must not exceed u_max {self._u_max}")
        self._gn_iterations = integer(gn_iterations, "gn_iterations", 1)
        self._sens = move_sensitivity(n_in, starts, horizon)
        self._t = _move_matrix(n_in, self._moves)

    # -------------------------------------------------------------- properties
    @property
    def system(self) -> NarmaxSystem:
        """The prediction model."""
        return self._system

    @property
    def horizon(self) -> int:
        """Prediction horizon Np."""
        return self._horizon

    @property
    def horizon_start(self) -> int:
        """First costed step N1."""
        return self._horizon_start

    @property
    def moves(self) -> int:
        """Control horizon Nc."""
        return self._moves

    @property
    def blocks(self) -> list[int]:
        """Move-blocking lengths."""
        return list(self._blocks)

    @property
    def q(self) -> np.ndarray:
        """Output weights."""
        return self._q.copy()

    @property
    def r_u(self) -> np.ndarray:
        """Input weights."""
        return self._r_u.copy()

    @property
    def r_du(self) -> np.ndarray:
        """Move weights."""
        return self._r_du.copy()

    @property
    def u_min(self) -> np.ndarray:
        """Lower input limits (N m)."""
        return self._u_min.copy()

    @property
    def u_max(self) -> np.ndarray:
        """Upper input limits (N m)."""
        return self._u_max.copy()

    @property
    def du_max(self) -> np.ndarray:
        """Move limits (N m)."""
        return self._du_max.copy()

    @property
    def gn_iterations(self) -> int:
        """Gauss-Newton iterations per step."""
        return self._gn_iterations

    # -------------------------------------------------------------- the step
    def constraints(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constraint rows ``A dU <= b`` in the contract's order.

        For input j (outer) and move m (inner): ``dU <= du_max``, ``-dU <= du_max``,
        ``u <= u_max``, ``-u <= -u_min`` with ``u = u_prev + T dU``; infinite limits are skipped.
        """
        n_in, n_moves = self._system.n_inputs, self._moves
        rows, bounds = [], []
        for j in range(n_in):
            for m in range(n_moves):
                v = j * n_moves + m
                unit = np.zeros(n_in * n_moves)
                unit[v] = 1.0
                if np.isfinite(self._du_max[j]):
                    rows += [unit, -unit]
                    bounds += [self._du_max[j], self._du_max[j]]
                if np.isfinite(self._u_max[j]):
                    rows.append(self._t[v])
                    bounds.append(self._u_max[j] - u_prev[j])
                if np.isfinite(self._u_min[j]):
                    rows.append(-self._t[v])
                    bounds.append(u_prev[j] - self._u_min[j])
        a = np.array(rows).reshape(len(rows), n_in * n_moves)
        return a, np.array(bounds, dtype=float)

    def solve(
        self,
        thetas: Sequence[np.ndarray],
        y_hist: np.ndarray,
        u_hist: np.ndarray,
        e_hist: np.ndarray,
        reference: np.ndarray,
    ) -> NampcSolution:
        """One NAMPC step at time k.

        Parameters
        ----------
        thetas : list of ndarray
            Parameter vector of each structure.
        y_hist : ndarray, shape (L, n_outputs)
            Outputs (rad) ending at time k.
        u_hist : ndarray, shape (L, n_inputs)
            Inputs (N m) ending at k-1; ``u_hist[-1]`` must lie within ``[u_min, u_max]``.
        e_hist : ndarray, shape (L, n_outputs)
            A-priori errors (rad) ending at time k.
        reference : ndarray, shape (Np, n_outputs)
            ``r(k+1) .. r(k+Np)`` (rad).

        Returns
        -------
        NampcSolution
        """
        system = self._system
        thetas, y, u, e = system.check_inputs(thetas, y_hist, u_hist, e_hist)
        ref = as_matrix(reference, "reference", self._horizon, system.n_outputs)
        u_prev = u[-1]
        if np.any(u_prev < self._u_min) or np.any(u_prev > self._u_max):
            raise SettingError(
                f"u_hist[-1] = {u_prev} lies outside [u_min, u_max] = [{self._u_min}, {self._u_max}]"
            )
        n_in, n_moves = system.n_inputs, self._moves
        a, b = self.constraints(u_prev)
        q_all = np.tile(self._q, self._horizon)  # weight of row j*n_outputs + o
        q_all[: (self._horizon_start - 1) * system.n_outputs] = 0.0  # steps before N1
        r_u_all = np.repeat(self._r_u, n_moves)  # weight of decision j*Nc + m
        r_du_all = np.repeat(self._r_du, n_moves)
        u_rep = np.repeat(u_prev, n_moves)
        t = self._t

        x = np.zeros(n_in * n_moves)
        hit_limit, working = False, []
        for iteration in range(self._gn_iterations):
            yhat, jac = self._predict(thetas, y, u, e, x, jacobian=True)
            if jac is None or not (np.all(np.isfinite(yhat)) and np.all(np.isfinite(jac))):
                return self._fallback(thetas, y, u, e, ref, u_prev, iteration)
            k_y = jac.reshape(self._horizon * system.n_outputs, n_in * n_moves)
            residual = (ref - yhat).ravel() + k_y @ x  # R - yhat^i + J^i dU^i
            hessian = k_y.T @ (q_all[:, None] * k_y) + t.T @ (r_u_all[:, None] * t)
            hessian += np.diag(r_du_all)
            gradient = k_y.T @ (q_all * residual) - t.T @ (r_u_all * u_rep)
            try:
                result = solve_qp(hessian, gradient, a, b)
            except QpFailure:
                return self._fallback(thetas, y, u, e, ref, u_prev, iteration)
            x = result.x
            hit_limit = hit_limit or result.hit_limit
            working = result.working_set

        yhat, _ = self._predict(thetas, y, u, e, x, jacobian=False)
        if not np.all(np.isfinite(yhat)):
            return self._fallback(thetas, y, u, e, ref, u_prev, self._gn_iterations)
        if hit_limit:
            status = "iteration_limit"
        elif working:
            status = "constrained"
        else:
            status = "optimal"
        du = x.reshape(n_in, n_moves)
        u_now = np.clip(u_prev + du[:, 0], self._u_min, self._u_max)
        cost = self._cost(ref, yhat, u_rep + t @ x, x)
        return NampcSolution(du.copy(), u_now, yhat, cost, status, self._gn_iterations)

    # -------------------------------------------------------------- helpers
    def _predict(
        self,
        thetas: list[np.ndarray],
        y: np.ndarray,
        u: np.ndarray,
        e: np.ndarray,
        x: np.ndarray,
        *,
        jacobian: bool,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        du = x.reshape(self._system.n_inputs, self._moves)
        u_future = input_trajectory(u[-1], du, self._starts, self._horizon)
        sens = self._sens if jacobian else None
        return self._system._simulate(thetas, y, u, e, u_future, sens)

    def _cost(self, ref: np.ndarray, yhat: np.ndarray, u_moves: np.ndarray, x: np.ndarray) -> float:
        first = self._horizon_start - 1
        tracking = float(np.sum(self._q * (ref[first:] - yhat[first:]) ** 2))
        effort = float(np.sum(np.repeat(self._r_u, self._moves) * u_moves**2))
        moves = float(np.sum(np.repeat(self._r_du, self._moves) * x**2))
        return tracking + effort + moves

    def _fallback(
        self,
        thetas: list[np.ndarray],
        y: np.ndarray,
        u: np.ndarray,
        e: np.ndarray,
        ref: np.ndarray,
        u_prev: np.ndarray,
        iterations: int,
    ) -> NampcSolution:
        x = np.zeros(self._system.n_inputs * self._moves)
        yhat, _ = self._predict(thetas, y, u, e, x, jacobian=False)
        with np.errstate(all="ignore"):
            cost = self._cost(ref, yhat, np.repeat(u_prev, self._moves), x)
        du = x.reshape(self._system.n_inputs, self._moves)
        return NampcSolution(du, u_prev.copy(), yhat, cost, "fallback", iterations)


def _move_matrix(n_inputs: int, n_moves: int) -> np.ndarray:
    """Block lower-triangular T with ``u_moves = u_rep + T dU`` (ones on and below the diagonal)."""
    block = np.tril(np.ones((n_moves, n_moves)))
    return np.kron(np.eye(n_inputs), block)


class NampcKernel:
    """Streaming adaptive NAMPC: RLS identification + NAMPC step, called every 1 ms tick.

    Parameters
    ----------
    structures : list of NarmaxStructure
        One structure per output (``structures[i].output == i``).
    thetas : list of ndarray
        Initial parameter estimates (the RLS ``theta0``).
    horizon, horizon_start, moves, blocks, q, r_u, r_du, u_min, u_max, du_max, gn_iterations
        NAMPC settings, see :class:`Nampc`.
    decimation : int
        Model period in loop ticks (m >= 1): the model and the solver run every m-th tick and
        the input is held in between.
    forgetting, p0, trace_max
        RLS settings, see :class:`~tlfm_rs.reference.rls.Rls`.
    adapt : bool
        Update the models by RLS (otherwise only the a-priori errors are recorded).
    """

    def __init__(
        self,
        structures: Sequence[NarmaxStructure],
        thetas: Sequence[np.ndarray],
        *,
        horizon: int = 30,
        horizon_start: int | None = 1,
        moves: int = 3,
        blocks: Sequence[int] | None = None,
        q: Weights = (1.0, 1.0),
        r_u: Weights = (0.3, 0.3),
        r_du: Weights = (0.0, 0.0),
        u_min: Weights = (-INF, -INF),
        u_max: Weights = (INF, INF),
        du_max: Weights = (INF, INF),
        gn_iterations: int = 1,
        decimation: int = 10,
        forgetting: float = 0.998,
        p0: float | np.ndarray = 100.0,
        trace_max: float | None = None,
        adapt: bool = True,
    ) -> None:
        system = NarmaxSystem(structures)
        nampc = Nampc(
            system,
            horizon=horizon,
            horizon_start=horizon_start,
            moves=moves,
            blocks=blocks,
            q=q,
            r_u=r_u,
            r_du=r_du,
            u_min=u_min,
            u_max=u_max,
            du_max=du_max,
            gn_iterations=gn_iterations,
        )
        thetas = system._check_thetas(thetas)
        self._decimation = integer(decimation, "decimation", 1)
        self._rls = [
            Rls(s.n_params, forgetting=forgetting, p0=p0, trace_max=trace_max, theta0=th)
            for s, th in zip(system.structures, thetas)
        ]
        self._system = system
        self._nampc = nampc
        self._adapt = bool(adapt)
        self._update_weights = np.ones(system.n_outputs)
        self._rows = max(system.max_lag, 1)
        self._last: NampcSolution | None = None
        self.reset(np.zeros(system.n_outputs))

    # -------------------------------------------------------------- properties
    @property
    def thetas(self) -> list[np.ndarray]:
        """Current parameter estimates, one vector per output."""
        return [r.theta for r in self._rls]

    @property
    def covariances(self) -> list[np.ndarray]:
        """Current RLS covariances, one matrix per output."""
        return [r.covariance for r in self._rls]

    @property
    def adapt(self) -> bool:
        """Whether the models are updated online (settable, a bool)."""
        return self._adapt

    @adapt.setter
    def adapt(self, value: bool) -> None:
        self._adapt = flag(value, "adapt")

    @property
    def update_weights(self) -> np.ndarray:
        """Per model: the sample weight of its RLS updates (a copy; 1 is plain RLS)."""
        return self._update_weights.copy()

    @update_weights.setter
    def update_weights(self, weights: np.ndarray) -> None:
        w = as_vector(weights, "update_weights", self._system.n_outputs)
        self._update_weights = np.array([check_weight(v, f"update_weights[{i}]")
                                         for i, v in enumerate(w)])

    @property
    def last_solution(self) -> NampcSolution | None:
        """The most recent NAMPC solution (None before the first solve after a reset)."""
        return self._last

    @property
    def counter(self) -> int:
        """Ticks since the last reset."""
        return self._counter

    @property
    def decimation(self) -> int:
        """Model period in loop ticks."""
        return self._decimation

    @property
    def horizon(self) -> int:
        """Prediction horizon Np (model samples); ``reference`` has this many rows."""
        return self._nampc.horizon

    @property
    def horizon_start(self) -> int:
        """First costed step N1 (model samples)."""
        return self._nampc.horizon_start

    @property
    def held_input(self) -> np.ndarray:
        """The input currently applied (N m)."""
        return self._held.copy()

    @property
    def system(self) -> NarmaxSystem:
        """The prediction model."""
        return self._system

    @property
    def nampc(self) -> Nampc:
        """The NAMPC step settings."""
        return self._nampc

    # -------------------------------------------------------------- operation
    def set_thetas(
        self,
        thetas: Sequence[np.ndarray],
        *,
        p0: float | Sequence[float | np.ndarray] | None = None,
    ) -> None:
        """Replace every model's estimate and, with ``p0``, its covariance (one number for all,
        or one number or matrix per model); the histories are kept.

        Raises
        ------
        ShapeError, NonFiniteError, SettingError
            On a wrong-length or non-finite estimate or a bad ``p0``; nothing changes then.
        """
        thetas = self._system._check_thetas(thetas)
        trial = [copy.deepcopy(r) for r in self._rls]
        if p0 is not None:
            entries: list[float | np.ndarray] = (
                [float(p0)] * len(trial) if isinstance(p0, (int, float)) else list(p0)
            )
            if len(entries) != len(trial):
                raise ShapeError(
                    f"p0 has {len(entries)} entries, expected {len(trial)} (one per model)"
                )
            for i, (r, p) in enumerate(zip(trial, entries)):
                try:
                    r.set_covariance(p)
                except (SettingError, ShapeError, NonFiniteError) as exc:
                    raise type(exc)(f"model {i}: {exc}") from exc
        for r, t in zip(trial, thetas):
            r.set_theta(t)
        self._rls = trial

    def reset(self, y0: np.ndarray, u0: np.ndarray | None = None) -> None:
        """Fill the history with ``y = y0``, ``u = u0`` (default 0), ``e = 0``; zero the counter.

        The parameter estimates and covariances are kept.

        Raises
        ------
        SettingError
            If ``u0`` lies outside ``[u_min, u_max]``.
        """
        n_out, n_in = self._system.n_outputs, self._system.n_inputs
        y0 = as_vector(y0, "y0", n_out)
        u0 = np.zeros(n_in) if u0 is None else as_vector(u0, "u0", n_in)
        if np.any(u0 < self._nampc.u_min) or np.any(u0 > self._nampc.u_max):
            raise SettingError(f"u0 = {u0} lies outside [u_min, u_max]")
        self._y = np.tile(y0, (self._rows, 1))
        self._u = np.tile(u0, (self._rows, 1))
        self._e = np.zeros((self._rows, n_out))
        self._held = u0.copy()
        self._counter = 0
        self._last = None

    def tick(self, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """One 1 ms loop tick: returns the input to apply (n_inputs,), in N m.

        Parameters
        ----------
        y : ndarray, shape (n_outputs,)
            Measured tip angles (rad).
        reference : ndarray, shape (Np, n_outputs)
            ``r(k+1) .. r(k+Np)`` at the model period (rad).

        On ticks with ``counter % decimation == 0`` the models are updated with the new sample
        and the NAMPC step is solved; on the others the held input is returned.  The tick is
        atomic: if it raises, no state has changed.
        """
        y = as_vector(y, "y", self._system.n_outputs)
        reference = as_matrix(reference, "reference", self.horizon, self._system.n_outputs)
        if self._counter % self._decimation == 0:
            self._model_step(y, reference)
        self._counter += 1
        return self._held.copy()

    def prediction_errors(self, y: np.ndarray) -> np.ndarray:
        """A-priori one-step errors (n_outputs,), rad, the next model step would compute for ``y``.

        ``eps_i = target_i(y) - phi_i^T theta_i`` with ``phi_i`` from the history ending at the
        previous model step, ``target_i = y_i`` (level) or ``y_i - y_i(k-1)`` (increment) and
        the current estimates.  Changes no state.

        Raises
        ------
        ShapeError, NonFiniteError
            On a wrong-length or non-finite ``y``, or a non-finite error.
        """
        y = as_vector(y, "y", self._system.n_outputs)
        errors = np.zeros(self._system.n_outputs)
        for i, (s, rls) in enumerate(zip(self._system.structures, self._rls)):
            phi = s._phi(self._y, self._u, self._e)  # histories end at k-1
            target = y[i] - self._y[-1, i] if s.target == "increment" else y[i]
            errors[i] = target - rls.predict(phi)
            if not np.isfinite(errors[i]):
                raise NonFiniteError(f"model {i}: the a-priori error is not finite")
        return errors

    def _model_step(self, y: np.ndarray, reference: np.ndarray) -> None:
        # 1. identification on copies, committed only if every update is accepted
        rls_next = [copy.deepcopy(r) for r in self._rls]
        errors = np.zeros(self._system.n_outputs)
        for i, (s, rls) in enumerate(zip(self._system.structures, rls_next)):
            phi = s._phi(self._y, self._u, self._e)  # histories end at k-1
            target = y[i] - self._y[-1, i] if s.target == "increment" else y[i]
            if self._adapt:
                # raises, state untouched, if rejected
                errors[i] = rls.update(phi, target, weight=float(self._update_weights[i]))
            else:
                errors[i] = target - rls.predict(phi)
                if not np.isfinite(errors[i]):
                    raise NonFiniteError(f"model {i}: the a-priori error is not finite")
        # 2. push y(k), e(k)
        y_hist = np.vstack([self._y[1:], y])
        e_hist = np.vstack([self._e[1:], errors])
        # 3. NAMPC step with the updated estimates
        solution = self._nampc.solve([r.theta for r in rls_next], y_hist, self._u, e_hist, reference)
        self._rls = rls_next
        self._y, self._e = y_hist, e_hist
        self._u = np.vstack([self._u[1:], solution.u])
        self._held = solution.u.copy()
        self._last = solution
