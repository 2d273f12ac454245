"""NAMPC: nonlinear adaptive MPC on the identified NARMAX models, as a scenario controller.

:class:`NampcLoop` wraps the streaming kernel ``NampcController`` (the Rust core's
:class:`tlfm_rs._core.NampcController` when the extension provides it, else the numpy twin
:class:`tlfm_rs.reference.NampcController`, same API and semantics, ``docs/core-spec.md``) in
the :class:`tlfm_rs.scenario.Controller` protocol of the runner:

- the kernel runs the RLS update and the Gauss-Newton / active-set NAMPC step every
  ``decimation`` ticks (the model period of the identified model) and holds the torque in
  between (zero-order hold, as in the identification experiment);
- the runner's 1 ms preview ``reference[i] = r(t_{k+1+i})`` is subsampled at the model rate:
  the reference of model step ``j + 1`` is ``reference[(j + 1) * decimation - 1]``, so
  ``preview = horizon * decimation`` ticks;
- every :meth:`NampcLoop.reset` rebuilds the kernel from the identified parameters, so each run
  starts from the same model and adapts its own copy online.

See ``docs/nampc.md`` for the settings, the tuning procedure and measured results.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, Union

import numpy as np

from tlfm_rs.errors import SettingError, ShapeError

__all__ = ["DEFAULT_SETTINGS", "NampcLoop", "kernel_module", "make_nampc"]

Weights = Union[float, Sequence[float]]

#: Default NAMPC settings (see ``docs/nampc.md`` for how they were tuned).
DEFAULT_SETTINGS: dict[str, Any] = {
    "horizon": 30,
    "moves": 5,
    "blocks": None,
    "q": (1.0, 1.0),
    "r_u": (1e-3, 1e-3),
    "r_du": (0.0, 0.0),
    "u_min": (-2.0, -2.0),
    "u_max": (2.0, 2.0),
    "du_max": (math.inf, math.inf),
    "gn_iterations": 1,
    "forgetting": 0.998,
    "p0": 100.0,
    "trace_max": None,
    "adapt": True,
}


def kernel_module(backend: str = "auto") -> Any:
    """The module whose ``NampcController`` runs the loop.

    Parameters
    ----------
    backend : {"auto", "core", "reference"}
        ``"auto"`` takes :mod:`tlfm_rs._core` when it provides ``NampcController`` and falls
        back to :mod:`tlfm_rs.reference`; the others force one.
    """
    if backend not in ("auto", "core", "reference"):
        raise SettingError(f"backend must be 'auto', 'core' or 'reference', got {backend!r}")
    if backend in ("auto", "core"):
        try:
            from tlfm_rs import _core

            if hasattr(_core, "NampcController"):
                return _core
        except ImportError:  # pragma: no cover - source checkout without the extension
            pass
        if backend == "core":
            raise SettingError("the compiled core does not provide NampcController")
    from tlfm_rs import reference

    return reference


class NampcLoop:
    """Adaptive NAMPC on identified NARMAX models, following the runner's Controller protocol.

    Parameters
    ----------
    model : IdentifiedModel
        The identified models (structures, parameters, model period); a deep copy is kept.
    horizon : int
        Prediction horizon Np in model periods (``horizon * model.dt`` s of preview).
    moves : int
        Control horizon Nc (moves per joint).
    blocks : sequence of int, optional
        Move-blocking lengths (Nc entries, sum ≤ Np), model periods; default all 1.
    q : float or (2,) sequence
        Tracking weights per link, 1/rad².
    r_u : float or (2,) sequence
        Torque weights per joint, 1/(N m)².
    r_du : float or (2,) sequence
        Move weights per joint, 1/(N m)².
    u_min, u_max : float or (2,) sequence
        Torque limits, N m (the runner clips at ±2 N m by default).
    du_max : float or (2,) sequence
        Largest torque change per move (N m per model period); ``inf`` drops the limit.
    gn_iterations : int
        Gauss-Newton iterations per step (≥ 1).
    forgetting : float
        RLS forgetting factor λ.
    p0 : float
        Initial RLS covariance ``p0 · I``.  The regressors are small numbers (increments of
        ~1e-3 rad, torques of ~0.05 N m), so ``p0 = 100`` still moves the identified parameters
        only gently; with noisy measurements use ``adapt=False`` or a tiny ``p0``.
    trace_max : float, optional
        RLS covariance trace bound (default ``trace(P0)``).
    adapt : bool
        Adapt the models online by RLS.
    backend : {"auto", "core", "reference"}
        Kernel implementation, see :func:`kernel_module`.
    name : str
        Label in results.
    """

    def __init__(
        self,
        model: Any,
        *,
        horizon: int = DEFAULT_SETTINGS["horizon"],
        moves: int = DEFAULT_SETTINGS["moves"],
        blocks: Sequence[int] | None = DEFAULT_SETTINGS["blocks"],
        q: Weights = DEFAULT_SETTINGS["q"],
        r_u: Weights = DEFAULT_SETTINGS["r_u"],
        r_du: Weights = DEFAULT_SETTINGS["r_du"],
        u_min: Weights = DEFAULT_SETTINGS["u_min"],
        u_max: Weights = DEFAULT_SETTINGS["u_max"],
        du_max: Weights = DEFAULT_SETTINGS["du_max"],
        gn_iterations: int = DEFAULT_SETTINGS["gn_iterations"],
        forgetting: float = DEFAULT_SETTINGS["forgetting"],
        p0: float = DEFAULT_SETTINGS["p0"],
        trace_max: float | None = DEFAULT_SETTINGS["trace_max"],
        adapt: bool = DEFAULT_SETTINGS["adapt"],
        backend: str = "auto",
        name: str = "nampc",
    ) -> None:
        for attr in ("structures", "targets", "thetas", "decimation", "tick"):
            if not hasattr(model, attr):
                raise SettingError(
                    f"model must be an IdentifiedModel (missing {attr!r}); "
                    "get one from tlfm_rs.identification.identify_model"
                )
        if not isinstance(name, str) or not name:
            raise SettingError("name must be a non-empty string")
        self.name = name
        self.model = copy.deepcopy(model)
        self.decimation = int(self.model.decimation)
        self._module = kernel_module(backend)
        self.backend = "core" if self._module.__name__.endswith("_core") else "reference"
        self.settings: dict[str, Any] = {
            "horizon": int(horizon),
            "moves": int(moves),
            "blocks": None if blocks is None else [int(b) for b in blocks],
            "q": _pair(q, "q"),
            "r_u": _pair(r_u, "r_u"),
            "r_du": _pair(r_du, "r_du"),
            "u_min": _pair(u_min, "u_min"),
            "u_max": _pair(u_max, "u_max"),
            "du_max": _pair(du_max, "du_max"),
            "gn_iterations": int(gn_iterations),
        }
        self.rls_settings: dict[str, Any] = {
            "forgetting": float(forgetting),
            "p0": float(p0),
            "trace_max": None if trace_max is None else float(trace_max),
            "adapt": bool(adapt),
        }
        self.preview = self.settings["horizon"] * self.decimation
        self._dt = float(self.model.tick)
        self._index = (np.arange(1, self.settings["horizon"] + 1) * self.decimation) - 1
        self._kernel = self._build()  # validates every setting now, not at the first tick

    def _build(self) -> Any:
        structures = self.model._structures(self._module)
        kwargs = dict(self.settings)
        kwargs.update(self.rls_settings)
        if kwargs["trace_max"] is None:
            del kwargs["trace_max"]
        return self._module.NampcController(
            structures,
            [np.asarray(t, dtype=float) for t in self.model.thetas],
            decimation=self.decimation,
            **kwargs,
        )

    # ------------------------------------------------------------------ protocol
    def reset(self, y0: np.ndarray, *, dt: float) -> None:
        """Start a run at measured tip angles ``y0`` (rad) with loop tick ``dt`` (s).

        Rebuilds the kernel from the identified parameters (a fresh adaptive copy per run).

        Raises
        ------
        SettingError
            If ``dt`` differs from the tick the model was identified at.
        """
        y0 = np.asarray(y0, dtype=float)
        if y0.shape != (2,):
            raise ShapeError(f"y0 must have shape (2,), got {y0.shape}")
        if not (math.isfinite(dt) and dt > 0):
            raise SettingError(f"dt must be finite and > 0, got {dt!r}")
        if not math.isclose(dt, self.model.tick, rel_tol=1e-9):
            raise SettingError(
                f"the model was identified at a {self.model.tick} s tick, the run uses {dt} s; "
                "identify the model with the run's dt"
            )
        self._dt = float(dt)
        self._kernel = self._build()
        self._kernel.reset(y0)

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Joint torques (N m) for tick ``k`` from the tip angles ``y`` (rad) and the preview.

        Parameters
        ----------
        k : int
            Tick index (unused: the kernel counts its own ticks since the reset).
        y : numpy.ndarray, shape (2,)
            Measured tip angles, rad.
        reference : numpy.ndarray, shape (preview, 2)
            ``reference[i] = r(t_{k+1+i})``, rad.
        """
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[0] < self.preview or ref.shape[1] != 2:
            raise ShapeError(
                f"reference must have shape ({self.preview}, 2), got {ref.shape}"
            )
        return np.asarray(self._kernel.tick(np.asarray(y, dtype=float), ref[self._index]))

    # ------------------------------------------------------------------ inspection
    @property
    def kernel(self) -> Any:
        """The underlying ``NampcController`` (thetas, covariances, last solution)."""
        return self._kernel

    @property
    def thetas(self) -> list[np.ndarray]:
        """Current (adapted) model parameters."""
        return [np.asarray(t) for t in self._kernel.thetas]


def _pair(value: Weights, name: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(2, float(arr))
    if arr.shape != (2,):
        raise SettingError(f"{name} must be a number or two numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]))


def make_nampc(*, payload_hint: float | None = None, model: Any = None, **options: Any) -> NampcLoop:
    """Registry factory of :class:`NampcLoop`.

    Parameters
    ----------
    payload_hint : float, optional
        Payload the scenario starts with (kg); only used to identify a model when ``model`` is
        None (by :func:`tlfm_rs.identification.identify_model`).
    model : IdentifiedModel, optional
        The shared identified model of the comparison.
    **options
        :class:`NampcLoop` settings; ``seed`` and ``dt`` are used for the identification when
        ``model`` is None.
    """
    if model is None:
        from tlfm_rs.identification import identify_model

        seed = int(options.pop("seed", 0))
        dt = float(options.pop("dt", 1e-3))
        model = identify_model(payload_hint=payload_hint, seed=seed, dt=dt)
    return NampcLoop(model, **options)
