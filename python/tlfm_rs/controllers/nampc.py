"""NAMPC: nonlinear adaptive MPC on the identified NARMAX models, as a scenario controller.

:class:`NampcController` wraps the streaming kernel ``NampcKernel`` (the Rust core's
:class:`tlfm_rs._core.NampcKernel`, or with ``backend="reference"`` the numpy twin
:class:`tlfm_rs.reference.NampcKernel`, same API and semantics, ``docs/core-spec.md``) in
the :class:`tlfm_rs.scenario.Controller` protocol of the runner:

- the kernel runs the RLS update and the Gauss-Newton / active-set NAMPC step every
  ``decimation`` ticks (the model period of the identified model) and holds the torque in
  between (zero-order hold, as in the identification experiment);
- the runner's 1 ms preview ``reference[i] = r(t_{k+1+i})`` is subsampled at the model rate:
  the reference of model step ``j + 1`` is ``reference[(j + 1) * decimation - 1]``, so
  ``preview = horizon * decimation`` ticks;
- every :meth:`NampcController.reset` rebuilds the kernel from the identified parameters, so
  each run starts from the same model and adapts its own copy online;
- measurement noise: an RLS dead zone (on by default; its band the larger of the sensors' share,
  from an online noise estimate and the estimated quantisation step, and the identified
  model's own held-out one-step error),
  optional anti-alias averaging of the 1 ms samples over each model period
  (``filter="mean"``, on a model identified with ``sampling="mean"``);
- :func:`make_nampc` (the registry factory) builds the loop on the model it is given and on
  nothing else: it never runs the plant or identifies a model itself.

See ``docs/nampc.md`` for the contract, the method, the settings and measured results.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, Union

import numpy as np

from tlfm_rs._validate import flag, integer, non_negative, per_channel, real, reset_arguments
from tlfm_rs.backend import kernels
from tlfm_rs.controllers import IDENTIFICATION_RECORD_S
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError
from tlfm_rs.terms import parse_term

__all__ = [
    "DEFAULT_SETTINGS",
    "MODEL_OPTIONS",
    "NampcController",
    "make_nampc",
]

Weights = Union[float, Sequence[float]]

#: Identification settings of NAMPC's model (keyword arguments of
#: :func:`tlfm_rs.identification.identify_model`, registered in
#: :data:`tlfm_rs.controllers.MODEL_OPTIONS`): a 20 ms model period fed with 20-tick averages of
#: the 1 ms measurements (anti-alias boxcar: white noise / sqrt(20) per sample, quantisation
#: steps averaged into finer levels) and the comparisons' 80 s experiment
#: (:data:`tlfm_rs.controllers.IDENTIFICATION_RECORD_S`: 4000 samples; under sensor noise the
#: model is what limits the loop, docs/nampc.md, "Identification"); the linear increment
#: structure fitted by least squares (docs/nampc.md, "Structure").
MODEL_OPTIONS: dict[str, Any] = {"decimation": 20, "sampling": "mean",
                                 "duration": IDENTIFICATION_RECORD_S}

#: :class:`NampcController` constructor defaults: one setting for every scenario (noise-free, noisy,
#: quantised, payload changes), on the :data:`MODEL_OPTIONS` model.  ``horizon = None``
#: (:data:`HORIZON_S` = 0.3 s, 15 model periods at 20 ms), a move weight ``r_du = 0.3`` and a light torque weight ``r_u = 1e-4``
#: (the move weight is what keeps sensor noise out of the torque), RLS ``p0 = 1000`` and a dead
#: zone of 6 standard deviations of the a-priori error's noise band (the sensors' share or the
#: model's own held-out error, whichever is larger; so the estimates do not chase noise).
#: See ``docs/nampc.md``, "Settings".
DEFAULT_SETTINGS: dict[str, Any] = {
    "horizon": None,
    "horizon_start": 1,
    "moves": 5,
    "blocks": None,
    "q": (1.0, 1.0),
    "r_u": (1e-4, 1e-4),
    "r_du": (0.3, 0.3),
    "u_min": (-2.0, -2.0),
    "u_max": (2.0, 2.0),
    "du_max": (math.inf, math.inf),
    "gn_iterations": 1,
    "forgetting": 0.998,
    "p0": 1000.0,
    "trace_max": None,
    "adapt": True,
    "dead_zone": 6.0,
    "persist": 1,
    "huber": math.inf,
    "noise_std": None,
    "resolution": None,
}

#: Default preview of the prediction horizon, s (``horizon=None``).
HORIZON_S = 0.3

#: Forgetting time of the online measurement-noise estimate, loop ticks.
NOISE_WINDOW = 1000

#: Longest wait, loop ticks after the first measured angle changed, for the other to change
#: before the dead zone stops waiting for it (an angle held still under a quantised sensor
#: never changes; its resolution then counts as 0).
UNSEEN_WAIT = 1000



class NampcController:
    """Adaptive NAMPC on identified NARMAX models, following the runner's Controller protocol.

    Parameters
    ----------
    model : IdentifiedModel
        The identified models (structures, parameters, model period, ``sampling``); a deep copy
        is kept.
    horizon : int, optional
        Prediction horizon Np in model periods (``horizon * model.model_period`` s of preview); default
        None: :data:`HORIZON_S` of preview at the model's period (15 periods at 20 ms).
    horizon_start : int
        First costed step N1 of the horizon, model periods (``1 ≤ N1 ≤ horizon``; GPC's
        minimum costing horizon): the predicted tracking errors of the steps before it carry
        no weight, so the moves are not spent on the first model periods, where the arm's
        fast (flexible) response dominates and a model identified at another payload is
        least right.  ``1`` costs every step.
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
        only gently.
    trace_max : float, optional
        RLS covariance trace bound (default ``trace(P0)``).
    adapt : bool
        Adapt the models online by RLS.
    dead_zone : float
        RLS dead zone, in standard deviations of each model's a-priori error band (``≥ 0``):
        the larger of the measurement noise's share of the error and the identified model's
        one-step RMS error on its held-out record (``model.diagnostics["one_step_rms_mrad"]``,
        the error it makes on the arm it was identified on).  The RLS update of a model step
        is skipped when
        ``|eps_i| ≤ dead_zone · sigma_eps_i`` for both outputs ``i`` (the kernel's RLS updates
        both models or neither), so the estimates do not chase noise.
        The noise share follows from the noise level (``noise_std`` or its online estimate),
        the quantisation step (``resolution`` or its estimate) and the identified model's
        linear noise gain; noise-free the held-out error sets the band, and updates run when
        the arm departs from the identified model (a payload change), not on the residual
        the model always leaves.  ``0`` updates on every sample.
    persist : int
        Model steps in a row whose a-priori error must leave the dead zone's band before the
        RLS updates (``≥ 1``; ``1``: every step outside the band updates).  A sensor-noise
        spike leaves the band for one step; a payload change keeps the errors outside it for
        many, so ``persist = 2`` skips the spikes at the cost of the first step of a change.
        Only with a dead zone (``dead_zone > 0``).
    huber : float
        Bound on one sample's influence on the RLS update, in the same standard deviations
        of each model's band (``> 0``; default ``inf``: no bound, plain RLS): an update whose
        a-priori error ``|eps_i|`` exceeds ``huber · sigma_eps_i`` enters with the Huber weight
        ``huber · sigma_eps_i / |eps_i|`` (weighted least squares: the step and the covariance
        reduction both shrink), so a large error, such as a heavy payload change in the middle
        of a fast move, moves the estimate at a bounded rate instead of in proportion to the
        error.  ``huber = dead_zone`` counts an error in full up to the band's edge
        (docs/nampc.md, "Known limits", measures it).
    noise_std : float or (2,) sequence, optional
        Standard deviation of the tip-angle measurement noise (rad, ``≥ 0``; a number is both
        links').  Default None: estimated
        online from the second differences of the 1 ms measurements
        (``var(y_k - 2 y_{k-1} + y_{k-2}) = 6 sigma²`` for white noise, forgotten over
        :data:`NOISE_WINDOW` ticks).
    resolution : float or (2,) sequence, optional
        Quantisation step of the tip-angle measurements (rad, ``≥ 0``; ``0``: none; a number
        is both links', as for :class:`tlfm_rs.Sensors`).  Default None: estimated online as
        the smallest nonzero change between two consecutive 1 ms measurements of each tip
        angle since the reset (an upper bound of the step, equal to it once the angle has moved
        by a single step, as a quantised angle does leaving rest; negligible for a continuous
        sensor on an arm that starts at rest).  Its share of the dead zone is the uniform rounding error
        ``resolution² / 12`` per sample, not divided by the averaging of ``filter="mean"``
        (a slowly moving angle keeps the same rounding error over a whole model period).
    filter : {"point", "mean"}, optional
        How the 1 ms measurements become model samples; must match ``model.sampling`` (the
        default follows it).  ``"point"``: the tick of the model step; ``"mean"``: the average
        of the ``decimation`` ticks ending there (anti-alias boxcar), with the reference
        averaged over the same windows so the loop tracks the averaged reference.
    backend : {"auto", "core", "reference"}
        Kernel implementation, see :func:`tlfm_rs.backend.kernels`.
    name : str
        Label in results.
    """

    def __init__(
        self,
        model: Any,
        *,
        horizon: int | None = DEFAULT_SETTINGS["horizon"],
        horizon_start: int = DEFAULT_SETTINGS["horizon_start"],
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
        dead_zone: float = DEFAULT_SETTINGS["dead_zone"],
        persist: int = DEFAULT_SETTINGS["persist"],
        huber: float = DEFAULT_SETTINGS["huber"],
        noise_std: Weights | None = DEFAULT_SETTINGS["noise_std"],
        resolution: Weights | None = DEFAULT_SETTINGS["resolution"],
        filter: str | None = None,
        backend: str = "auto",
        name: str = "nampc",
    ) -> None:
        _check_model(model)
        if not isinstance(name, str) or not name:
            raise SettingError("name must be a non-empty string")
        self.name = name
        self.model = copy.deepcopy(model)
        self.decimation = int(self.model.decimation)
        sampling = str(getattr(self.model, "sampling", "point"))
        if filter is None:
            filter = sampling
        if filter not in ("point", "mean"):
            raise SettingError(f"filter must be 'point' or 'mean', got {filter!r}")
        if filter != sampling:
            raise SettingError(
                f"filter {filter!r} needs a model identified with sampling={filter!r}, "
                f"the model was sampled {sampling!r} (identify it with sampling={filter!r})"
            )
        self.filter = filter
        dead_zone = non_negative(dead_zone, "dead_zone")
        huber = real(huber, "huber", finite=False)
        if math.isnan(huber) or huber <= 0.0:
            raise SettingError(f"huber must be > 0 (inf: no bound), got {huber!r}")
        if noise_std is not None:
            noise_std = _two(noise_std, "noise_std", sensor=True)
        if resolution is not None:
            resolution = _two(resolution, "resolution", sensor=True)
        self._module = kernels(backend)
        self.backend = "core" if self._module.__name__.endswith("_core") else "reference"
        self.settings: dict[str, Any] = {
            "horizon": (max(1, round(HORIZON_S / (self.decimation * float(self.model.tick))))
                        if horizon is None else integer(horizon, "horizon", 1)),
            "horizon_start": integer(horizon_start, "horizon_start", 1),
            "moves": integer(moves, "moves", 1),
            "blocks": None if blocks is None else _blocks(blocks),
            "q": _two(q, "q"),
            "r_u": _two(r_u, "r_u"),
            "r_du": _two(r_du, "r_du"),
            "u_min": _two(u_min, "u_min"),
            "u_max": _two(u_max, "u_max"),
            "du_max": _two(du_max, "du_max"),
            "gn_iterations": integer(gn_iterations, "gn_iterations", 1),
        }
        self.rls_settings: dict[str, Any] = {
            "forgetting": real(forgetting, "forgetting"),
            "p0": real(p0, "p0"),
            "trace_max": None if trace_max is None else real(trace_max, "trace_max",
                                                             finite=False),
            "adapt": flag(adapt, "adapt"),
        }
        self.noise_settings: dict[str, Any] = {
            "dead_zone": dead_zone, "persist": integer(persist, "persist", 1), "huber": huber,
            "noise_std": noise_std,
            "resolution": resolution,
        }
        self.preview = self.settings["horizon"] * self.decimation
        self._dt = float(self.model.tick)
        self._index = (np.arange(1, self.settings["horizon"] + 1) * self.decimation) - 1
        self._structures = self.model._structures(self._module)
        # quantisation error: not averaged out (a slow angle keeps its rounding error)
        self._quant_gains = _noise_gains(self.model)
        self._gains = self._quant_gains
        if self.filter == "mean":
            # white noise averaged over the period: sigma / sqrt(m) per model sample
            self._gains = self._gains / self.decimation
        # the model's own one-step error on its held-out record (rad², per output): the
        # dead zone's band is never narrower (errors the identified model makes anyway)
        one_step = getattr(self.model, "diagnostics", {}).get("one_step_rms_mrad")
        floor = np.zeros(2) if one_step is None else np.asarray(one_step, dtype=float)
        if floor.shape != (2,) or not np.all(np.isfinite(floor)):
            # no usable held-out error (e.g. an unstable noise model): no floor, rather than
            # an infinite band that would stop the adaptation for the whole run
            floor = np.zeros(2)
        self._model_floor = (1e-3 * floor) ** 2
        # the same three as plain floats for the dead zone of every model step
        self._band_terms = (tuple(map(tuple, self._gains.tolist())),
                            tuple(map(tuple, self._quant_gains.tolist())),
                            tuple(self._model_floor.tolist()))
        self._kernel = self._build()  # validates every setting now, not at the first tick
        self._start(np.zeros(2))

    def __copy__(self) -> NampcController:
        """An independent copy (as :func:`copy.deepcopy`): the run state is nested mutable
        data, and a shallow copy would share it with the original."""
        return copy.deepcopy(self)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_module"] = self.backend  # a module: looked up again on unpickling
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        state["_module"] = kernels(state["backend"])
        self.__dict__.update(state)

    def _build(self) -> Any:
        kwargs = dict(self.settings)
        kwargs.update(self.rls_settings)
        if kwargs["trace_max"] is None:
            del kwargs["trace_max"]
        return self._module.NampcKernel(
            self._structures,
            [np.asarray(t, dtype=float) for t in self.model.thetas],
            decimation=self.decimation,
            **kwargs,
        )

    def _start(self, y0: np.ndarray) -> None:
        """Fresh filter and noise-estimate state at measurement ``y0`` (rad); the model
        histories live in the kernel."""
        # ring buffer of the last `decimation` measurements (filter="mean")
        self._window = np.tile(y0, (self.decimation, 1))
        self._slot = 0
        # noise estimate on plain floats: this runs every 1 ms tick
        a, b = (float(v) for v in y0)
        self._last2 = [a, b, a, b]  # y1(t-2), y2(t-2), y1(t-1), y2(t-1)
        self._noise_ms = [0.0, 0.0]
        self._noise_n = 0
        self._step = [math.inf, math.inf]  # smallest nonzero 1 ms change per tip angle, rad
        self._first_change: int | None = None  # tick of the first change of either angle
        self._r_model = np.zeros((self.settings["horizon"], 2))  # passed on hold ticks
        self._counter = 0
        self._weights = (1.0, 1.0)  # the kernel's update weights (a fresh kernel: 1, 1)
        self._outside = 0  # model steps in a row with an error outside the dead zone's band
        self.updates = 0  # model steps with an RLS update since the reset
        self.skipped = 0  # ... and without one (inside the dead zone, or not yet `persist` steps)

    # ------------------------------------------------------------------ protocol
    def reset(self, y0: np.ndarray, *, dt: float) -> None:
        """Start a run at measured tip angles ``y0`` (rad) with loop tick ``dt`` (s).

        Rebuilds the kernel from the identified parameters (a fresh adaptive copy per run) and
        restarts the noise estimate.

        Raises
        ------
        SettingError
            If ``dt`` differs from the tick the model was identified at.
        """
        y0, dt = reset_arguments(y0, dt, model_tick=self.model.tick)
        self._dt = float(dt)
        self._kernel = self._build()
        self._kernel.reset(y0)
        self._start(y0)

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Joint torques (N m) for tick ``k`` from the tip angles ``y`` (rad) and the preview.

        Parameters
        ----------
        k : int
            Tick index (unused: the loop counts its own ticks since the reset).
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
        y = np.asarray(y, dtype=float)
        if y.shape != (2,):
            raise ShapeError(f"y must have shape (2,), got {y.shape}")
        y1, y2 = y.tolist()
        if not (math.isfinite(y1) and math.isfinite(y2)):
            raise NonFiniteError(f"y holds a non-finite value: {y!r}")
        self._track_noise(y1, y2)
        m = self.decimation
        if self.filter == "mean":
            self._window[self._slot] = y
            self._slot = (self._slot + 1) % m
        if self._counter % m != 0:
            # hold tick: the kernel returns the held torque; it only checks the reference
            self._counter += 1
            return np.asarray(self._kernel.tick(y, self._r_model))
        if self.filter == "mean":
            sample = self._window.mean(axis=0)
            # the averaged measurement of model step j + 1 covers reference[j*m : (j+1)*m]
            r_model = ref[: self.preview].reshape(-1, m, 2).mean(axis=1)
        else:
            sample = y
            r_model = ref[self._index]
        if self.rls_settings["adapt"]:
            # the a-priori errors the kernel's RLS update of this model step will compute
            self._gate(np.asarray(self._kernel.prediction_errors(sample)))
        u = np.asarray(self._kernel.tick(sample, r_model))
        self._r_model = r_model
        self._counter += 1
        return u

    # ------------------------------------------------------------------ noise handling
    def _track_noise(self, y1: float, y2: float) -> None:
        """Update the online estimate of the measurement-noise variance (rad²) from the second
        difference of the 1 ms samples ``y1``, ``y2`` (rad)."""
        p1, p2, q1, q2 = self._last2
        d1 = y1 - 2.0 * q1 + p1
        d2 = y2 - 2.0 * q2 + p2
        self._last2 = [q1, q2, y1, y2]
        if self._counter >= 1:
            c1, c2 = abs(y1 - q1), abs(y2 - q2)
            step = self._step
            if 0.0 < c1 < step[0]:
                step[0] = c1
            if 0.0 < c2 < step[1]:
                step[1] = c2
            if (c1 > 0.0 or c2 > 0.0) and self._first_change is None:
                self._first_change = self._counter
        if self._counter < 2:
            return
        self._noise_n += 1
        w = max(1.0 / self._noise_n, 1.0 / NOISE_WINDOW)
        ms = self._noise_ms
        self._noise_ms = [ms[0] + w * (d1 * d1 - ms[0]), ms[1] + w * (d2 * d2 - ms[1])]

    @property
    def noise_estimate(self) -> np.ndarray:
        """Measurement-noise standard deviation per tip angle (rad) the dead zone uses."""
        if self.noise_settings["noise_std"] is not None:
            return np.array(self.noise_settings["noise_std"])
        return np.sqrt(np.asarray(self._noise_ms) / 6.0)

    @property
    def resolution_estimate(self) -> np.ndarray:
        """Quantisation step per tip angle (rad) the dead zone uses (0 before the first
        change of a measurement)."""
        if self.noise_settings["resolution"] is not None:
            return np.array(self.noise_settings["resolution"])
        return np.asarray([0.0 if math.isinf(v) else v for v in self._step])

    def _gate(self, errors: np.ndarray) -> None:
        """Dead zone and Huber weights of this model step's RLS update.

        The update runs only if some output's a-priori error leaves its noise band
        ``dead_zone · sigma_eps_i`` (and, with the resolution estimated online, once both
        measured angles have changed since the reset or :data:`UNSEEN_WAIT` ticks have passed
        since the first did); each model's update then has the weight
        ``min(1, huber · sigma_eps_i / |eps_i|)``."""
        dead_zone = self.noise_settings["dead_zone"]
        bound = self.noise_settings["huber"]
        adapt = True
        weights = (1.0, 1.0)
        if dead_zone > 0.0 or bound < math.inf:
            sigmas = self._band_sigmas()
            e1, e2 = errors.tolist()
            if dead_zone > 0.0:
                opened = (abs(e1) > dead_zone * sigmas[0]
                          or abs(e2) > dead_zone * sigmas[1])
                # a tip angle that has not changed since the reset says nothing yet about its
                # sensor's resolution (a quantised angle sits on one level until the arm has
                # moved a step): no update on that record, for at most UNSEEN_WAIT ticks after
                # the other angle changed (past that, it is held still: its resolution counts 0)
                first = self._first_change
                unseen = (self.noise_settings["resolution"] is None
                          and math.isinf(max(self._step))
                          and (first is None or self._counter - first < UNSEEN_WAIT))
                self._outside = self._outside + 1 if opened else 0
                persisted = self._outside >= self.noise_settings["persist"]
                adapt = not unseen and persisted
                self._kernel.adapt = adapt
            if adapt and bound < math.inf:
                # Huber: an error beyond bound * sigma counts as one of that size
                c1, c2 = bound * sigmas[0], bound * sigmas[1]
                weights = (c1 / abs(e1) if 0.0 < c1 < abs(e1) else 1.0,
                           c2 / abs(e2) if 0.0 < c2 < abs(e2) else 1.0)
        if adapt:
            if weights != self._weights:
                self._kernel.update_weights = weights
                self._weights = weights
            self.updates += 1
        else:
            self.skipped += 1

    def _band_sigmas(self) -> tuple[float, float]:
        """Per output ``i``, the standard deviation of its a-priori error band (rad): the square
        root of the larger of ``sum_j G_ij sigma_j^2 + sum_j G'_ij step_j^2 / 12`` and the
        model's floor (on Python floats: this runs every model step)."""
        gains, quant_gains, floor = self._band_terms
        if self.noise_settings["noise_std"] is not None:
            s1, s2 = self.noise_settings["noise_std"]
        else:
            s1, s2 = math.sqrt(self._noise_ms[0] / 6.0), math.sqrt(self._noise_ms[1] / 6.0)
        if self.noise_settings["resolution"] is not None:
            r1, r2 = self.noise_settings["resolution"]
        else:
            r1, r2 = (0.0 if math.isinf(v) else v for v in self._step)
        n1, n2, q1, q2 = s1 * s1, s2 * s2, r1 * r1 / 12.0, r2 * r2 / 12.0
        out = []
        for i in range(2):
            (g1, g2), (h1, h2) = gains[i], quant_gains[i]
            out.append(math.sqrt(max(g1 * n1 + g2 * n2 + (h1 * q1 + h2 * q2), floor[i])))
        return out[0], out[1]

    # ------------------------------------------------------------------ inspection
    @property
    def kernel(self) -> Any:
        """The underlying ``NampcKernel`` (thetas, covariances, last solution)."""
        return self._kernel

    @property
    def thetas(self) -> list[np.ndarray]:
        """Current (adapted) model parameters."""
        return [np.asarray(t) for t in self._kernel.thetas]


def _blocks(blocks: Any) -> list[int]:
    """Move-blocking lengths: a sequence of integers >= 1 (model periods)."""
    if isinstance(blocks, (str, bytes)) or not isinstance(blocks, Sequence):
        raise SettingError(f"blocks must be a sequence of integers >= 1, got {blocks!r}")
    return [integer(b, f"blocks[{i}]", 1) for i, b in enumerate(blocks)]


def _two(value: Weights, name: str, *, sensor: bool = False) -> tuple[float, float]:
    """A per-joint setting (a number is broadcast) as two floats; infinities pass to the kernel.
    ``sensor``: a per-link sensor figure, finite and ``≥ 0``."""
    arr = (per_channel(value, name, 2, lower=0.0) if sensor
           else per_channel(value, name, 2, allow_inf=True))
    return (float(arr[0]), float(arr[1]))


def _check_model(model: Any) -> None:
    """Raise SettingError naming ``model`` unless it looks like an IdentifiedModel."""
    for attr in ("structures", "targets", "thetas", "decimation", "tick"):
        if not hasattr(model, attr):
            raise SettingError(
                f"model must be an IdentifiedModel (missing {attr!r}), got "
                f"{type(model).__name__}; get one from tlfm_rs.identification.identify_model"
            )


def make_nampc(
    *,
    payload_hint: float | None = None,
    model: Any = None,
    **options: Any,
) -> NampcController:
    """Registry factory of :class:`NampcController`: the loop on the given identified model.

    It never runs the plant or identifies anything: the model it gets is the only thing it
    knows about the arm.

    Parameters
    ----------
    payload_hint : float, optional
        Payload the scenario starts with (kg); not used (the model was identified with it).
    model : IdentifiedModel
        The identified model of the comparison (from
        :func:`tlfm_rs.identification.identify_model` under the scenario's sensors).
    **options
        :class:`NampcController` settings over :data:`DEFAULT_SETTINGS`.

    Raises
    ------
    SettingError
        If ``model`` is None or a setting is out of range.
    """
    if model is None:
        raise SettingError(
            "NAMPC needs the identified model (model=...): see "
            "tlfm_rs.identification.identify_model"
        )
    _check_model(model)
    return NampcController(model, **options)



def _noise_gains(model: Any) -> np.ndarray:
    """Noise gains ``G[i, j]``: variance of model ``i``'s a-priori error per unit variance of
    white noise on measured output ``j`` (linear terms, identified parameters).

    The error ``eps_i = target_i - phi_i^T theta_i`` is linear in the measurement noise
    ``n_j(k - d)`` through the target and every ``y`` / ``dy`` term; the gain is the sum of the
    squared coefficients.  Terms with powers or products (nonlinear) are left out.
    """
    n_out = int(getattr(model, "n_outputs", 2))
    n_in = int(getattr(model, "n_inputs", 2))
    gains = np.zeros((n_out, n_out))
    for i, (names, target) in enumerate(zip(model.structures, model.targets)):
        terms = [parse_term(n, n_out, n_in) for n in names]
        lags = 2 + max((t[0].lag for t in terms if len(t) == 1), default=0)
        w = np.zeros((n_out, lags + 1))
        w[i, 0] += 1.0
        if target == "increment":
            w[i, 1] -= 1.0
        for term, value in zip(terms, np.asarray(model.thetas[i], dtype=float)):
            if len(term) != 1 or term[0].power != 1:
                continue
            kind, channel, lag = term[0].kind, term[0].channel, term[0].lag
            if kind == "dy":
                w[channel, lag] -= value
                w[channel, lag + 1] += value
            elif kind == "y":
                w[channel, lag] -= value
        gains[i] = np.sum(w * w, axis=1)
    return gains


#: Settings ``tlfm_rs.tuning`` searches for ``nampc``: ``(kind, low, high, scale, default)``.
#: The horizon is in model periods of the default 20 ms model: 5-25 = 0.1-0.5 s, the 0.5 s
#: reference window every controller is offered (default :data:`HORIZON_S` = 15 periods).
#: The move weight is searched per joint (joint 2 drives the light link whose deflection a
#: mismatched model excites; docs/nampc.md, "RLS dead zone").
SEARCH_SPACE: dict[str, tuple] = {
    "horizon": ("int", 5, 25, "linear", 15),
    "moves": ("int", 1, 8, "linear", DEFAULT_SETTINGS["moves"]),
    "q[0]": ("float", 0.1, 10.0, "log", DEFAULT_SETTINGS["q"][0]),
    "q[1]": ("float", 0.1, 10.0, "log", DEFAULT_SETTINGS["q"][1]),
    "r_u": ("float", 1e-6, 1e-2, "log", DEFAULT_SETTINGS["r_u"][0]),
    "r_du[0]": ("float", 1e-3, 10.0, "log", DEFAULT_SETTINGS["r_du"][0]),
    "r_du[1]": ("float", 1e-3, 10.0, "log", DEFAULT_SETTINGS["r_du"][1]),
    "p0": ("float", 10.0, 1e5, "log", DEFAULT_SETTINGS["p0"]),
    "forgetting": ("float", 0.99, 1.0, "linear", DEFAULT_SETTINGS["forgetting"]),
    "dead_zone": ("float", 0.0, 12.0, "linear", DEFAULT_SETTINGS["dead_zone"]),
    # beyond the horizon (a short one) the controller rejects the pair: the trial scores
    # the failure penalty
    "horizon_start": ("int", 1, 13, "linear", DEFAULT_SETTINGS["horizon_start"]),
}
