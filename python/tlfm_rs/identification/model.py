"""The identified model: term structures, fitted parameters and the record they came from."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tlfm_rs.backend import kernels
from tlfm_rs.errors import SettingError
from tlfm_rs.terms import linear_factor

__all__ = ["IdentifiedModel", "LinearPart"]


@dataclass
class LinearPart:
    """Linear terms of one identified model, as polynomials in the backward shift ``z⁻¹``.

    For an increment-form model
    ``Δy_i(t) = Σ α_a Δy_i(t-a) + Σ_j Σ_a γ_ja Δy_j(t-a) + Σ_j Σ_b β_jb u_j(t-b) + (nonlinear)``
    this is ``A(z⁻¹) y_i = Σ_j B_j(z⁻¹) u_j + Σ_{j≠i} C_j(z⁻¹) Δy_j`` with
    ``A = (1 - z⁻¹)(1 - Σ α_a z⁻ᵃ)``.  For a level-form model ``A = 1 - Σ α_a z⁻ᵃ`` and ``C``
    multiplies the other outputs' levels.

    Attributes
    ----------
    a : numpy.ndarray
        ``A`` coefficients of ``z⁰, z⁻¹, …`` (``a[0] = 1``), level form of the own output.
    a_increment : numpy.ndarray or None
        ``1 - Σ α_a z⁻ᵃ`` (the polynomial acting on ``Δy_i``), None for a level-form model.
    b : numpy.ndarray
        Shape (n_inputs, nb + 1): ``b[j, d]`` multiplies ``u_j(t-d)`` (``b[:, 0] = 0``), rad/(N m).
    c : numpy.ndarray
        Shape (n_outputs, nc + 1): ``c[j, d]`` multiplies ``Δy_j(t-d)`` (increment form) or
        ``y_j(t-d)`` (level form) of the other outputs; row ``i`` is zero.
    other_terms : list of str
        Names of the terms left out (nonlinear, constant, prediction-error terms).
    """

    a: np.ndarray
    a_increment: np.ndarray | None
    b: np.ndarray
    c: np.ndarray
    other_terms: list[str] = field(default_factory=list)


@dataclass
class IdentifiedModel:
    """An identified MISO NARMAX model per output, with the data and diagnostics of its fit.

    Plain data (term names, arrays, numbers) so it deep-copies and pickles; the kernel objects
    are rebuilt on demand with :meth:`structures_core` / :meth:`structures_reference`.

    Attributes
    ----------
    structures : list of list of str
        Term names of the structure of each output (``structures[i]`` predicts output ``i``).
    targets : list of str
        ``"increment"`` or ``"level"`` per output.
    thetas : list of numpy.ndarray
        Fitted parameters, one vector per output, in term order.
    decimation : int
        Model period in loop ticks.
    tick : float
        Loop tick (s) of the experiment (the scenario's ``dt``).
    model_period : float
        Model period ``decimation * tick`` (s).
    payload : float
        Payload on the arm during the experiment (kg).
    seed : int
        Seed of the random part of the excitation.
    family : str
        Structure family (``"increment"``, ``"increment-nonlinear"`` or ``"paper"``).
    diagnostics : dict
        ``one_step_rms_mrad`` (per output), ``free_run_rms_mrad``, ``free_run_max_mrad``
        (``validation_horizon``-step predictions, per output), ``validation_horizon`` (model
        periods), ``n_train``, ``n_validation`` (samples) on the held-out tail.
    y_data : numpy.ndarray
        Sampled tip angles of the experiment (rad), shape (N, 2), one row per model period.
    u_data : numpy.ndarray
        Applied torques (N m), shape (N, 2); ``u_data[t]`` is held from sample t to t+1.
    n_outputs, n_inputs : int
        Channel counts (2 and 2 for the arm).
    sampling : str
        How ``y_data`` was sampled from the 1 ms tip angles: ``"point"`` (the tick that starts
        each model period) or ``"mean"`` (the average of the ``decimation`` ticks ending
        there); a loop must feed the model the same kind of sample.
    sensors : Sensors or None
        The sensor model the experiment measured through (:class:`tlfm_rs.Sensors`).
    """

    structures: list[list[str]]
    targets: list[str]
    thetas: list[np.ndarray]
    decimation: int
    tick: float
    model_period: float
    payload: float
    seed: int = 0
    family: str = "increment"
    diagnostics: dict[str, Any] = field(default_factory=dict)
    y_data: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    u_data: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    n_outputs: int = 2
    n_inputs: int = 2
    sampling: str = "point"
    sensors: Any = None

    # ------------------------------------------------------------------ kernels
    def _structures(self, module: Any) -> list[Any]:
        return [
            module.NarmaxStructure(
                list(names),
                output=i,
                n_outputs=self.n_outputs,
                n_inputs=self.n_inputs,
                target=target,
            )
            for i, (names, target) in enumerate(zip(self.structures, self.targets))
        ]

    def structures_core(self) -> list[Any]:
        """The structures as :class:`tlfm_rs._core.NarmaxStructure` objects (Rust)."""
        return self._structures(kernels("core"))

    def structures_reference(self) -> list[Any]:
        """The structures as :class:`tlfm_rs.reference.NarmaxStructure` objects (numpy)."""
        return self._structures(kernels("reference"))

    def system(self, *, backend: str = "auto") -> Any:
        """A ``NarmaxSystem`` of the structures on ``backend`` (see :func:`tlfm_rs.backend.kernels`)."""
        module = kernels(backend)
        return module.NarmaxSystem(self._structures(module))

    @property
    def max_lag(self) -> int:
        """History length (model periods) the structures need."""
        return int(self.system().max_lag)

    def copy(self) -> IdentifiedModel:
        """A deep copy (each controller adapts its own)."""
        return copy.deepcopy(self)

    # ------------------------------------------------------------------ analysis
    def linear_part(self, i: int) -> LinearPart:
        """Linear terms of output ``i``'s model as ``z⁻¹`` polynomials (see :class:`LinearPart`).

        Parameters
        ----------
        i : int
            0-based output index.

        Returns
        -------
        LinearPart
        """
        if not 0 <= int(i) < self.n_outputs:
            raise SettingError(f"output index must be in 0..{self.n_outputs - 1}, got {i!r}")
        i = int(i)
        own: dict[int, float] = {}
        b_terms: dict[tuple[int, int], float] = {}
        c_terms: dict[tuple[int, int], float] = {}
        other: list[str] = []
        increment = self.targets[i] == "increment"
        own_kind = "dy" if increment else "y"
        for name, value in zip(self.structures[i], np.asarray(self.thetas[i], dtype=float)):
            factor = linear_factor(name, self.n_outputs, self.n_inputs)
            if factor is None:
                other.append(name)
                continue
            kind, channel, lag = factor.kind, factor.channel, factor.lag
            if kind == "u":
                b_terms[(channel, lag)] = b_terms.get((channel, lag), 0.0) + value
            elif kind == own_kind and channel == i:
                own[lag] = own.get(lag, 0.0) + value
            elif kind == own_kind:
                c_terms[(channel, lag)] = c_terms.get((channel, lag), 0.0) + value
            else:
                other.append(name)
        na = max(own, default=0)
        poly = np.zeros(na + 1)
        poly[0] = 1.0
        for lag, value in own.items():
            poly[lag] -= value
        nb = max((lag for _, lag in b_terms), default=0)
        b = np.zeros((self.n_inputs, nb + 1))
        for (j, lag), value in b_terms.items():
            b[j, lag] = value
        nc = max((lag for _, lag in c_terms), default=0)
        c = np.zeros((self.n_outputs, nc + 1))
        for (j, lag), value in c_terms.items():
            c[j, lag] = value
        if increment:
            return LinearPart(np.convolve(poly, [1.0, -1.0]), poly, b, c, other)
        return LinearPart(poly, None, b, c, other)

    def free_run(self, y_hist: np.ndarray, u_hist: np.ndarray, u_future: np.ndarray) -> np.ndarray:
        """Free-run prediction of the tip angles (rad) for given future torques (N m).

        Parameters
        ----------
        y_hist : numpy.ndarray, shape (L, 2)
            Measured tip angles ending at time k (``L = max_lag``), rad.
        u_hist : numpy.ndarray, shape (L, 2)
            Applied torques ending at time k-1, N m.
        u_future : numpy.ndarray, shape (Np, 2)
            Torques ``u(k) .. u(k+Np-1)``, N m.

        Returns
        -------
        numpy.ndarray, shape (Np, 2)
            ``yhat(k+1) .. yhat(k+Np)``, rad.
        """
        y_hist = np.asarray(y_hist, dtype=float)
        return np.asarray(
            self.system().predict(
                [np.asarray(t, dtype=float) for t in self.thetas],
                y_hist,
                np.asarray(u_hist, dtype=float),
                np.zeros_like(y_hist),
                np.asarray(u_future, dtype=float),
            )
        )
