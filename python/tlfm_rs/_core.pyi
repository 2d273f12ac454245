"""Compiled core of tlfm-rs (Rust): NARMAX structures, RLS, the NAMPC step and controller.

Semantics: docs/core-spec.md. Histories are 2-D float arrays, rows = time (oldest first),
columns = channels. Errors are the classes of :mod:`tlfm_rs.errors`.
"""

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from typing_extensions import Self, TypeAlias

__version__: str
LIMITS: dict[str, int]
"""Upper limits on sizes, lags, powers, horizons and moves (docs/core-spec.md, "Limits")."""

_ArrayLike = npt.ArrayLike
_F64: TypeAlias = npt.NDArray[np.float64]
_PerChannel: TypeAlias = float | Sequence[float] | _F64

def _force_panic() -> None:
    """Test hook, not part of the API: panics inside Rust; the boundary raises InternalError."""

class NarmaxStructure:
    """One output's polynomial NARMAX model: a list of terms, its output and its target."""

    def __init__(
        self,
        terms: Sequence[str],
        *,
        output: int,
        n_outputs: int = 2,
        n_inputs: int = 2,
        target: str = "increment",
    ) -> None: ...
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
        """The paper's eq. (25) structure (level target)."""
    @staticmethod
    def polynomial(
        output: int,
        *,
        ny: int,
        nu: int,
        degree: int,
        n_outputs: int = 1,
        n_inputs: int = 1,
        target: str = "level",
    ) -> NarmaxStructure:
        """The full polynomial basis up to ``degree`` (as SysIdentPy's ``Polynomial``)."""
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
        """The increment form: target y(t) - y(t-1)."""
    @property
    def term_names(self) -> list[str]: ...
    @property
    def n_params(self) -> int: ...
    @property
    def max_lag(self) -> int: ...
    @property
    def output(self) -> int: ...
    @property
    def target(self) -> str: ...
    @property
    def n_outputs(self) -> int: ...
    @property
    def n_inputs(self) -> int: ...
    def regressor(self, y_hist: _ArrayLike, u_hist: _ArrayLike, e_hist: _ArrayLike) -> _F64:
        """phi(t) from histories ending at t-1 (same number of rows, >= max_lag)."""
    def regressor_matrix(
        self,
        y: _ArrayLike,
        u: _ArrayLike,
        e: _ArrayLike | None = None,
        *,
        start: int | None = None,
    ) -> tuple[_F64, _F64]:
        """Rows phi(t) and targets for t in start..N (default start = max_lag)."""
    def __getnewargs_ex__(self) -> tuple[tuple[list[str]], dict[str, object]]: ...
    def __hash__(self) -> int: ...
    def __copy__(self) -> Self: ...
    def __deepcopy__(self, memo: object = None) -> Self: ...
    def __eq__(self, other: object) -> bool: ...
    def __ne__(self, other: object) -> bool: ...

class NarmaxSystem:
    """One structure per output (structure i predicts output i)."""

    def __init__(self, structures: Sequence[NarmaxStructure]) -> None: ...
    @property
    def structures(self) -> list[NarmaxStructure]: ...
    @property
    def n_outputs(self) -> int: ...
    @property
    def n_inputs(self) -> int: ...
    @property
    def max_lag(self) -> int: ...
    @property
    def n_params(self) -> list[int]: ...
    def predict(
        self,
        thetas: Sequence[_ArrayLike],
        y_hist: _ArrayLike,
        u_hist: _ArrayLike,
        e_hist: _ArrayLike,
        u_future: _ArrayLike,
    ) -> _F64:
        """Predictions (Np, n_outputs) for u_future (Np, n_inputs); y/e end at k, u at k-1."""
    def predict_moves(
        self,
        thetas: Sequence[_ArrayLike],
        y_hist: _ArrayLike,
        u_hist: _ArrayLike,
        e_hist: _ArrayLike,
        du: _ArrayLike,
        *,
        horizon: int,
        blocks: Sequence[int] | None = None,
    ) -> tuple[_F64, _F64]:
        """Predictions (Np, n_outputs) and exact Jacobian (Np, n_outputs, n_inputs*Nc)."""

    def regressor_matrix(
        self, y: _ArrayLike, u: _ArrayLike, e: _ArrayLike | None = None
    ) -> list[tuple[_F64, _F64]]:
        """Per structure (phi, target) for t in max_lag..N (the system's max_lag)."""
    def __reduce__(self) -> tuple[type[NarmaxSystem], tuple[list[NarmaxStructure]]]: ...
    def __copy__(self) -> Self: ...
    def __deepcopy__(self, memo: object = None) -> Self: ...

class Rls:
    """Recursive least squares with forgetting, symmetric P and a trace bound."""

    def __init__(
        self,
        n_params: int,
        *,
        forgetting: float = 0.998,
        p0: float | _ArrayLike = 100.0,
        trace_max: float | None = None,
        theta0: _ArrayLike | None = None,
    ) -> None:
        """p0 defaults to 100 (P0 = p0 I); trace_max defaults to trace(P0) (inf: no bound)."""
    def update(self, phi: _ArrayLike, y: float, *, weight: float = 1.0) -> float:
        """One update (sample weight ``weight``, finite and > 0); returns the a-priori error.
        A rejected call changes nothing."""
    def predict(self, phi: _ArrayLike) -> float: ...
    @property
    def theta(self) -> _F64: ...
    @property
    def covariance(self) -> _F64: ...
    @staticmethod
    def from_factors(
        theta: _ArrayLike,
        u: _ArrayLike,
        d: _ArrayLike,
        *,
        forgetting: float,
        trace_max: float,
        n_updates: int = 0,
    ) -> Rls:
        """An estimator from its exact state (theta and the covariance factors)."""
    @property
    def factors(self) -> tuple[_F64, _F64]:
        """``(U, D)`` with ``covariance = U @ diag(D) @ U.T``, U unit upper triangular, D > 0."""
    @property
    def forgetting(self) -> float: ...
    @property
    def trace_max(self) -> float: ...
    @property
    def n_params(self) -> int: ...
    @property
    def n_updates(self) -> int: ...
    @staticmethod
    def _from_state(state: dict[str, object]) -> Rls:
        """Private: the object from the plain-value state of ``__reduce__`` (validated)."""
    def __reduce__(self) -> tuple[object, tuple[dict[str, object]]]: ...
    def __copy__(self) -> Self: ...
    def __deepcopy__(self, memo: object = None) -> Self: ...

def batch_least_squares(phi: _ArrayLike, y: _ArrayLike, *, ridge: float = 0.0) -> _F64:
    """Solve (Phi^T Phi + ridge I) theta = Phi^T y; min-norm least squares when ridge == 0."""

class NampcSolution:
    """Result of one NAMPC step."""

    @property
    def du(self) -> _F64:
        """Moves (n_inputs, Nc)."""
    @property
    def u(self) -> _F64:
        """u(k), the input after the first move (n_inputs,)."""
    @property
    def predicted(self) -> _F64:
        """Predictions at the final moves (Np, n_outputs)."""
    @property
    def cost(self) -> float: ...
    @property
    def status(self) -> str:
        """'optimal', 'constrained', 'iteration_limit', 'fallback' or 'outlier' (controller)."""
    @property
    def iterations(self) -> int: ...

class Nampc:
    """The NAMPC step: Gauss-Newton over blocked moves of all inputs, box-constrained QP."""

    def __init__(
        self,
        system: NarmaxSystem,
        *,
        horizon: int = 30,
        horizon_start: int = 1,
        moves: int = 3,
        blocks: Sequence[int] | None = None,
        q: _PerChannel = 1.0,
        r_u: _PerChannel = 0.3,
        r_du: _PerChannel = 0.0,
        u_min: _PerChannel | None = None,
        u_max: _PerChannel | None = None,
        du_max: _PerChannel | None = None,
        gn_iterations: int = 1,
    ) -> None:
        """Defaults: q = 1, r_u = 0.3, r_du = 0, no limits (per channel: float or sequence)."""
    def solve(
        self,
        thetas: Sequence[_ArrayLike],
        y_hist: _ArrayLike,
        u_hist: _ArrayLike,
        e_hist: _ArrayLike,
        reference: _ArrayLike,
    ) -> NampcSolution:
        """One step; y/e end at k, u at k-1; reference (Np, n_outputs) = r(k+1..k+Np)."""
    @property
    def system(self) -> NarmaxSystem: ...
    @property
    def horizon(self) -> int: ...
    @property
    def horizon_start(self) -> int: ...
    @property
    def moves(self) -> int: ...
    @property
    def blocks(self) -> list[int]: ...
    @property
    def q(self) -> list[float]: ...
    @property
    def r_u(self) -> list[float]: ...
    @property
    def r_du(self) -> list[float]: ...
    @property
    def u_min(self) -> list[float]: ...
    @property
    def u_max(self) -> list[float]: ...
    @property
    def du_max(self) -> list[float]: ...
    @property
    def gn_iterations(self) -> int: ...
    @staticmethod
    def _from_state(state: dict[str, object]) -> Nampc:
        """Private: the object from the plain-value state of ``__reduce__`` (validated)."""
    def __reduce__(self) -> tuple[object, tuple[dict[str, object]]]: ...
    def __copy__(self) -> Self: ...
    def __deepcopy__(self, memo: object = None) -> Self: ...

class NampcKernel:
    """The closed-loop NAMPC kernel: RLS and a NAMPC step every `decimation` ticks.

    `horizon`, `horizon_start` and `blocks` count model periods (`decimation` loop ticks);
    `q` weighs squared output errors (1/rad² for the arm), `r_u` and `r_du` squared inputs and
    moves (1/(N m)²); `u_min`, `u_max` are input limits (N m) and `du_max` the largest move per
    model period (N m); `forgetting`, `p0` and `trace_max` configure each output's RLS. The
    runtime docstring (`help(NampcKernel)`) gives every setting's range.
    """

    def __init__(
        self,
        structures: Sequence[NarmaxStructure],
        thetas: Sequence[_ArrayLike],
        *,
        horizon: int = 30,
        horizon_start: int = 1,
        moves: int = 3,
        blocks: Sequence[int] | None = None,
        q: _PerChannel = 1.0,
        r_u: _PerChannel = 0.3,
        r_du: _PerChannel = 0.0,
        u_min: _PerChannel | None = None,
        u_max: _PerChannel | None = None,
        du_max: _PerChannel | None = None,
        gn_iterations: int = 1,
        decimation: int = 10,
        forgetting: float = 0.998,
        p0: float | Sequence[float | _ArrayLike] = 100.0,
        trace_max: float | Sequence[float | None] | None = None,
        adapt: bool = True,
    ) -> None: ...
    def reset(self, y0: _ArrayLike, u0: _ArrayLike | None = None) -> None:
        """Fill the history with y0, u0 (default 0) and zero errors; counter = 0; hold u0."""
    def tick(self, y: _ArrayLike, reference: _ArrayLike) -> _F64:
        """One loop tick (the loop's dt, 1 ms in the study): the measured outputs y
        (n_outputs,), rad for the arm, and the reference at the next Np model steps
        (Np, n_outputs); returns the input to hold until the next tick, N m for the arm."""
    def prediction_errors(self, y: _ArrayLike) -> _F64:
        """A-priori one-step errors (n_outputs,) the next model step would compute for y."""
    def set_thetas(
        self,
        thetas: Sequence[_ArrayLike],
        *,
        p0: float | Sequence[float | _ArrayLike] | None = None,
    ) -> None: ...
    @property
    def thetas(self) -> list[_F64]: ...
    @property
    def covariances(self) -> list[_F64]: ...
    @property
    def last_solution(self) -> NampcSolution | None: ...
    @property
    def counter(self) -> int: ...
    @property
    def n_outliers(self) -> int:
        """Measurements rejected as outliers so far (per output and model step)."""
    @property
    def decimation(self) -> int: ...
    @property
    def horizon(self) -> int: ...
    @property
    def horizon_start(self) -> int: ...
    @property
    def moves(self) -> int: ...
    @property
    def held_input(self) -> _F64: ...
    @property
    def adapt(self) -> bool: ...
    @adapt.setter
    def adapt(self, value: bool) -> None: ...
    @property
    def update_weights(self) -> _F64:
        """Per model: the sample weight of its RLS updates (1: plain RLS)."""
    @update_weights.setter
    def update_weights(self, value: _ArrayLike) -> None: ...
    @property
    def n_outputs(self) -> int: ...
    @property
    def n_inputs(self) -> int: ...
    @property
    def system(self) -> NarmaxSystem: ...
    @staticmethod
    def _from_state(state: dict[str, object]) -> NampcKernel:
        """Private: the object from the plain-value state of ``__reduce__`` (validated)."""
    def __reduce__(self) -> tuple[object, tuple[dict[str, object]]]: ...
    def __copy__(self) -> Self: ...
    def __deepcopy__(self, memo: object = None) -> Self: ...
