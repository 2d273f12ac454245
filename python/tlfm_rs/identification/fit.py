"""Identification workflow: excitation experiment, offline least-squares fit, validation.

Every controller of a comparison starts from the same :class:`IdentifiedModel`, produced by
:func:`identify_model` (the default model provider of the commands, :mod:`tlfm_rs.provider`).
The workflow follows what a prototype of the design found to work (``docs/model.md``,
"Prototype findings"):

1. **Experiment.**  The plant runs at the loop tick (1 ms) with the input held over each
   *model period* of ``decimation`` ticks (zero-order hold).  The torque is the excitation plus
   a weak joint PD *centring loop* on the measured tip angles (also at the model period), so the
   arm does not drift away as it would fully open loop.  The excitation is the paper's
   bang-bang validation signal (:func:`tlfm_rs.experiments.bang_bang_torques`, 0.042 / 0.008 N m)
   for its first ``5 s``, followed by a random binary signal of the same amplitudes whose hold
   times are drawn from 2, 4, 8, 16 and 32 model periods (20-320 ms at 10 ms), independently
   per joint, from ``numpy.random.default_rng(seed)``.  The two joints switch independently, so
   the MISO models see both inputs apart.
2. **Sampling.**  The tip angles are sampled at the start of each model period
   (``sampling="point"``, the default) or averaged over the ``decimation`` loop ticks that end
   there (``sampling="mean"``, an anti-alias boxcar that cuts white measurement noise by
   ``sqrt(decimation)``; the NAMPC loop then feeds its model the same averages); the applied
   (total) torque of that period is the input sample.
3. **Fit.**  Each output gets a MISO polynomial NARMAX structure (default: the increment form
   with ``ny`` own and cross output increments and ``nu`` lags of both torques, ``ny = 8``,
   ``nu = 6``: enough order to carry the first flexible mode of each link at a 10 ms period);
   the first ``1 - holdout`` of the record is stacked with ``regressor_matrix`` and solved by
   ridge least squares (``batch_least_squares``).
4. **Validation** on the held-out tail: the one-step RMS error of each model and the RMS /
   max error of ``validation_horizon``-step free-run predictions (the NAMPC preview length)
   started every model period from measured histories and driven by the recorded inputs.

The payload of the experiment is ``payload_hint`` when given (a user who weighed the payload
identifies with it on the arm), else the paper's nominal 0.157 kg.  A later payload change is
left to the online RLS adaptation of each controller.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tlfm_rs._validate import integer, real
from tlfm_rs.backend import kernels
from tlfm_rs.controllers.pd import PdController
from tlfm_rs.errors import SettingError
from tlfm_rs.terms import linear_factor

__all__ = [
    "DEFAULT_PAYLOAD",
    "SAMPLINGS",
    "IdentifiedModel",
    "LinearPart",
    "excitation_signal",
    "identify_model",
    "run_experiment",
]

#: Payload (kg) of the identification experiment when no ``payload_hint`` is given.
DEFAULT_PAYLOAD = 0.157

#: Torque amplitudes of the excitation (N m), joint 1 and joint 2: the paper's bang-bang values.
EXCITATION_AMPLITUDE: tuple[float, float] = (0.042, 0.008)

#: Centring loop gains at the model period: about 1/6 of the PD baseline's stiffness, so the
#: arm wanders a few degrees but never drifts off (N m/rad and N m s/rad).
CENTRING_KP: tuple[float, float] = (1.0, 0.1)
CENTRING_KD: tuple[float, float] = (0.1, 0.01)

#: Ways of sampling the 1 ms tip angles at the model period (see :func:`run_experiment`).
SAMPLINGS: tuple[str, ...] = ("point", "mean")

_HOLD_CHOICES = (2, 4, 8, 16, 32)
_BANG_BANG_SPAN = 5.0  # s of the paper's bang-bang signal at the start of the record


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


# ----------------------------------------------------------------------------------------------
# Experiment
# ----------------------------------------------------------------------------------------------


def excitation_signal(
    n: int,
    model_period: float,
    *,
    seed: int = 0,
    amplitude: tuple[float, float] = EXCITATION_AMPLITUDE,
) -> np.ndarray:
    """Excitation torques (N m) per model period: bang-bang first, then random binary switching.

    Parameters
    ----------
    n : int
        Number of model periods.
    model_period : float
        Model period (s).
    seed : int
        Seed of :func:`numpy.random.default_rng` for the random binary part.
    amplitude : (float, float)
        Torque amplitude of joint 1 and joint 2 (N m).

    Returns
    -------
    numpy.ndarray, shape (n, 2)
    """
    from tlfm_rs.experiments import bang_bang_torques

    t = np.arange(n) * model_period
    out = np.asarray(bang_bang_torques(t, amplitude), dtype=float).reshape(n, 2)
    rng = np.random.default_rng(seed)
    first = min(n, math.ceil(_BANG_BANG_SPAN / model_period - 1e-9))
    for j in range(2):
        i, sign = first, 1.0
        while i < n:
            hold = int(rng.choice(_HOLD_CHOICES))
            out[i : i + hold, j] = sign * amplitude[j]
            if rng.random() < 0.7:
                sign = -sign
            i += hold
    return out


def run_experiment(
    *,
    payload: float = DEFAULT_PAYLOAD,
    duration: float = 20.0,
    dt: float = 1e-3,
    decimation: int = 10,
    seed: int = 0,
    amplitude: tuple[float, float] = EXCITATION_AMPLITUDE,
    centring_kp: tuple[float, float] = CENTRING_KP,
    centring_kd: tuple[float, float] = CENTRING_KD,
    params: Any = None,
    sampling: str = "point",
    noise: float = 0.0,
    noise_seed: int = 0,
    sensors: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the identification experiment on the plant and sample it at the model period.

    Parameters
    ----------
    payload : float
        Payload on the arm (kg).
    duration : float
        Length of the record (s).
    dt : float
        Plant / loop tick (s).
    decimation : int
        Model period in ticks; the torque is held over each period.
    seed : int
        Seed of the random binary excitation.
    amplitude : (float, float)
        Excitation amplitudes (N m).
    centring_kp, centring_kd : (float, float)
        Gains of the PD centring loop on the tip angles (N m/rad, N m s/rad), at the model period.
    params : PlantParams, optional
        Plant parameters (default the Quanser 2DSFL); ``payload`` wins over its payload.
    sampling : {"point", "mean"}
        ``"point"``: ``y[t]`` is the tip angle measured at the first tick of period ``t``;
        ``"mean"``: the average of the ``decimation`` 1 ms measurements ending there (ticks
        ``t·m - m + 1 .. t·m``, the start value standing in before tick 0).
    noise : float
        Shorthand for ``sensors=Sensors(noise=noise, seed=noise_seed)``: standard deviation
        (rad) of Gaussian noise on the measured tip angles, ``≥ 0``; default noise-free.
    noise_seed : int
        Shorthand: seed of the noise generator.
    sensors : Sensors, optional
        The sensor model of the measured tip angles (the samples and the centring loop see
        only measurements); its ``"identification"`` noise stream is used
        (:meth:`tlfm_rs.Sensors.generator`).  Not together with ``noise`` / ``noise_seed``.

    Returns
    -------
    y : numpy.ndarray, shape (N, 2)
        Measured tip angles of each model period (rad), sampled as ``sampling`` says.
    u : numpy.ndarray, shape (N, 2)
        Total torque applied over each period (N m).
    """
    from tlfm_rs.params import PlantParams
    from tlfm_rs.plant import FlexibleArm

    if sampling not in SAMPLINGS:
        raise SettingError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
    from tlfm_rs.sensors import resolve

    meter = resolve(sensors, noise, noise_seed, where="run_experiment")
    base = PlantParams.quanser_2dsfl(payload=payload) if params is None else params
    if params is not None:
        base = base.with_payload(payload)
    arm = FlexibleArm(base)
    rng = meter.generator("identification")

    def measure() -> np.ndarray:
        return meter.measure(arm.tip_angles(), rng)

    model_period = decimation * dt
    n = math.ceil(duration / model_period - 1e-9)
    excitation = excitation_signal(n, model_period, seed=seed, amplitude=amplitude)
    centring = PdController(centring_kp, centring_kd, rate_filter_s=0.0, name="centring")
    y = np.empty((n, 2))
    u = np.empty((n, 2))
    y0 = measure()
    centring.reset(y0, dt=model_period)
    hold = np.zeros((1, 2))
    window = np.tile(y0, (decimation, 1))  # the last `decimation` measurements, oldest first
    for t in range(n):
        y_now = y0 if t == 0 else measure()
        if sampling == "mean":
            window[-1] = y_now
            y[t] = window.mean(axis=0)
        else:
            y[t] = y_now
        u[t] = excitation[t] + centring.step(t, y[t], hold)
        for i in range(decimation):
            arm.step(u[t], dt)
            if sampling == "mean" and i < decimation - 1:
                window[i] = measure()
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise SettingError("the identification experiment diverged (non-finite samples)")
    return y, u


# ----------------------------------------------------------------------------------------------
# Fit
# ----------------------------------------------------------------------------------------------


def _structure_names(structure: str, ny: int, nu: int) -> tuple[list[list[str]], list[str]]:
    module = kernels()
    if structure == "increment":
        made = [module.NarmaxStructure.increment(i, ny=ny, nu=nu) for i in range(2)]
    elif structure == "increment-nonlinear":
        made = [module.NarmaxStructure.increment(i, ny=ny, nu=nu, nonlinear=True) for i in range(2)]
    elif structure == "paper":
        made = [module.NarmaxStructure.paper(i, ny=ny, nu=nu, ne=0) for i in range(2)]
    else:
        raise SettingError(
            "structure must be 'increment', 'increment-nonlinear' or 'paper', "
            f"got {structure!r}"
        )
    return [list(s.term_names) for s in made], [str(s.target) for s in made]


def _validate(
    model: IdentifiedModel, y: np.ndarray, u: np.ndarray, horizon: int
) -> dict[str, Any]:
    """One-step and ``horizon``-step free-run errors of ``model`` on the record ``y``, ``u``."""
    from tlfm_rs.frols import noise_residuals

    module = kernels()
    structures = model._structures(module)
    system = module.NarmaxSystem(structures)
    thetas = [np.asarray(t, dtype=float) for t in model.thetas]
    lag = int(system.max_lag)
    # the one-step errors the online predictor makes (they feed the e terms, if any)
    unstable = False
    try:
        e = np.column_stack([
            noise_residuals(names, theta, y, u, output=i, target=target, start=lag)
            for i, (names, theta, target) in enumerate(
                zip(model.structures, thetas, model.targets))
        ])
    except SettingError:
        unstable = True  # the noise model diverges on the held-out record
        e = np.zeros_like(y)
    if unstable:
        one_step = [math.inf] * len(structures)
    else:
        one_step = [float(np.sqrt(np.mean(e[lag:, i] ** 2))) for i in range(len(structures))]
    errors = []
    for k in range(lag, y.shape[0] - horizon):
        yhat = system.predict(
            thetas, y[k - lag + 1 : k + 1], u[k - lag : k], e[k - lag + 1 : k + 1],
            u[k : k + horizon]
        )
        errors.append(np.asarray(yhat) - y[k + 1 : k + 1 + horizon])
    err = np.asarray(errors)
    if err.size:
        free_rms = np.sqrt(np.mean(err**2, axis=(0, 1)))
        free_max = np.max(np.abs(err), axis=(0, 1))
    else:
        free_rms = free_max = np.full(2, np.nan)
    return {
        "one_step_rms_mrad": [1e3 * v for v in one_step],
        "free_run_rms_mrad": [float(1e3 * v) for v in free_rms],
        "free_run_max_mrad": [float(1e3 * v) for v in free_max],
        "validation_horizon": int(horizon),
        "noise_model_unstable": unstable,
    }


@functools.lru_cache(maxsize=32)
def _identify_cached(
    payload: float,
    seed: int,
    dt: float,
    decimation: int,
    structure: str,
    ny: int,
    nu: int,
    duration: float,
    holdout: float,
    ridge: float,
    validation_horizon: int,
    sampling: str = "point",
    sensors: Any = None,
    method: str = "ls",
    ne: int = 0,
    criterion: str = "bic",
    max_terms: int = 40,
) -> IdentifiedModel:
    module = kernels()
    y, u = run_experiment(
        payload=payload,
        duration=duration,
        dt=dt,
        decimation=decimation,
        seed=seed,
        sampling=sampling,
        sensors=sensors,
    )
    terms, targets = _structure_names(structure, ny, nu)
    frols_diag: list[dict[str, Any]] = []
    els_passes: list[int] = []
    n = y.shape[0]
    n_train = round((1.0 - holdout) * n)
    model = IdentifiedModel(
        structures=terms,
        targets=targets,
        thetas=[],
        decimation=decimation,
        tick=dt,
        model_period=decimation * dt,
        payload=payload,
        seed=seed,
        family=structure,
        y_data=y,
        u_data=u,
        sampling=sampling,
        sensors=sensors,
    )
    if method == "frols":
        terms, frols_diag = _select_structures(
            y[:n_train], u[:n_train], targets, ny=ny, nu=nu, ne=ne, criterion=criterion,
            max_terms=max_terms, ridge=ridge,
        )
        model.structures = terms
    elif ne > 0:
        model.structures = [
            list(names) + [f"e{i + 1}[k-{lag}]" for lag in range(1, ne + 1)]
            for i, names in enumerate(terms)
        ]
    structures = model._structures(module)
    lag = max(int(s.max_lag) for s in structures)
    if n_train <= lag + 1 or n - n_train <= lag + validation_horizon:
        raise SettingError(
            f"duration {duration} s is too short for a fit with holdout {holdout} "
            f"at a {model.model_period} s model period"
        )
    thetas = []
    for i, s in enumerate(structures):
        if method == "ls" and ne == 0:
            phi, target = s.regressor_matrix(y[:n_train], u[:n_train])
            phi = np.asarray(phi)
            # ridge relative to the regressor scale, so it acts alike on every structure
            scale = float(np.mean(np.sum(phi * phi, axis=0))) if phi.size else 1.0
            thetas.append(np.asarray(module.batch_least_squares(phi, target,
                                                                ridge=ridge * scale)))
        else:
            from tlfm_rs.frols import extended_least_squares

            theta, _, passes = extended_least_squares(
                model.structures[i], y[:n_train], u[:n_train], output=i,
                target=model.targets[i], ridge=ridge, start=lag,
            )
            thetas.append(theta)
            els_passes.append(passes)
    model.thetas = thetas
    diag = _validate(model, y[n_train - lag :], u[n_train - lag :], validation_horizon)
    diag["n_train"] = n_train
    diag["n_validation"] = n - n_train
    diag["ridge"] = ridge
    diag["method"] = method
    if els_passes:
        diag["els_iterations"] = els_passes
    if frols_diag:
        diag["frols"] = frols_diag
    model.diagnostics = diag
    return model


def _select_structures(
    y: np.ndarray, u: np.ndarray, targets: list[str], *, ny: int, nu: int, ne: int,
    criterion: str, max_terms: int, ridge: float,
) -> tuple[list[list[str]], list[dict[str, Any]]]:
    """FROLS per output over degree-2 candidates of the family's output kind (``dy`` for
    increment models, ``y`` for level models), both inputs and ``ne`` own-error lags."""
    from tlfm_rs.frols import candidate_terms, frols

    terms, diags = [], []
    for i, target in enumerate(targets):
        process, noise = candidate_terms(i, n_outputs=y.shape[1], n_inputs=u.shape[1],
                                         target=target, ny=ny, nu=nu, ne=ne)
        result = frols(y, u, output=i, candidates=process, noise_candidates=noise,
                       target=target, criterion=criterion, max_terms=max_terms, ridge=ridge)
        terms.append(list(result.terms))
        diags.append(result.to_dict())
    return terms, diags


def identify_model(
    *,
    payload_hint: float | None = None,
    seed: int = 0,
    dt: float = 1e-3,
    decimation: int = 10,
    structure: str = "increment",
    ny: int = 8,
    nu: int = 6,
    duration: float = 20.0,
    holdout: float = 0.25,
    ridge: float = 1e-9,
    validation_horizon: int = 30,
    sampling: str = "point",
    noise: float = 0.0,
    sensors: Any = None,
    method: str = "ls",
    ne: int = 0,
    criterion: str = "bic",
    max_terms: int = 40,
) -> IdentifiedModel:
    """Identify MISO NARMAX models of the arm from an excitation experiment.

    Deterministic in its arguments and cached (each call returns a fresh deep copy).

    Parameters
    ----------
    payload_hint : float, optional
        Payload on the arm during the experiment (kg); default :data:`DEFAULT_PAYLOAD`.
    seed : int
        Seed of the random binary part of the excitation (``≥ 0``).
    dt : float
        Loop / plant tick (s).
    decimation : int
        Model period in ticks (``≥ 1``); the model period is ``decimation * dt``.
    structure : {"increment", "increment-nonlinear", "paper"}
        Structure family of each output's model: the increment form (docs/model.md), the same with
        the input-nonlinear terms, or the paper's eq. (25) level form (without noise terms).
    ny, nu : int
        Output and input orders of the structure (lags).
    duration : float
        Length of the experiment (s).
    holdout : float
        Fraction of the record at its end kept for validation (``0 < holdout < 1``).
    ridge : float
        Tikhonov weight relative to the mean squared regressor column norm (``≥ 0``).
    validation_horizon : int
        Free-run prediction length of the validation (model periods).
    sampling : {"point", "mean"}
        How the tip angles are sampled at the model period (see :func:`run_experiment`):
        ``"mean"`` averages the 1 ms measurements over each period, the anti-alias sampling of
        the NAMPC loop's ``filter="mean"``.  Stored in ``IdentifiedModel.sampling``.
    noise : float
        Shorthand for ``sensors=Sensors(noise=noise, seed=seed)``: standard deviation (rad) of
        Gaussian noise on the experiment's tip-angle measurements; default noise-free.
    sensors : Sensors, optional
        The sensor model of the experiment (the scenario's sensors: a rig identifies through
        the sensors it is controlled with); see :class:`tlfm_rs.Sensors`.  Stored in
        ``IdentifiedModel.sensors``.  Not together with a non-zero ``noise``.
    method : {"ls", "els", "frols"}
        ``"ls"``: the fixed ``structure`` fitted by least squares (with ``ne`` noise terms:
        by extended least squares); ``"els"``: the same structure plus ``ne`` own-error lags
        ``e_i[k-1..ne]``, fitted by extended least squares; ``"frols"``: the NARMAX method of
        :mod:`tlfm_rs.frols`, structure selection by FROLS over the degree-2 candidates of
        the family's output kind (``dy`` for increment families), both inputs (lags up to
        ``ny``, ``nu``) and ``ne`` noise lags, stopped by ``criterion``, then extended least
        squares.  The selected terms, their ERR and the criterion path go into
        ``diagnostics["frols"]`` (one entry per output).
    ne : int
        Noise (prediction-error) lags (``≥ 0``).
    criterion : {"bic", "aic", "validation"}
        FROLS stopping criterion (``method="frols"``), on the fitting part of the record.
    max_terms : int
        Largest number of process terms FROLS tries per output.

    Returns
    -------
    IdentifiedModel

    Raises
    ------
    SettingError
        On an argument out of range or a record too short for the fit.
    """
    payload_hint = None if payload_hint is None else real(payload_hint, "payload_hint")
    seed = integer(seed, "seed")
    dt = real(dt, "dt")
    decimation = integer(decimation, "decimation")
    ny, nu = integer(ny, "ny"), integer(nu, "nu")
    validation_horizon = integer(validation_horizon, "validation_horizon")
    duration = real(duration, "duration")
    holdout = real(holdout, "holdout")
    ridge = real(ridge, "ridge")
    noise = real(noise, "noise")
    payload = DEFAULT_PAYLOAD if payload_hint is None else payload_hint
    if not (math.isfinite(payload) and payload >= 0.0):
        raise SettingError(f"payload_hint must be finite and >= 0, got {payload_hint!r}")
    if int(seed) != seed or seed < 0:
        raise SettingError(f"seed must be an integer >= 0, got {seed!r}")
    if not (math.isfinite(dt) and 0.0 < dt <= 0.1):
        raise SettingError(f"dt must be in (0, 0.1] s, got {dt!r}")
    if int(decimation) != decimation or decimation < 1:
        raise SettingError(f"decimation must be an integer >= 1, got {decimation!r}")
    for name, value in (("ny", ny), ("nu", nu), ("validation_horizon", validation_horizon)):
        if int(value) != value or value < 1:
            raise SettingError(f"{name} must be an integer >= 1, got {value!r}")
    if not (math.isfinite(duration) and duration > 0.0):
        raise SettingError(f"duration must be > 0 s, got {duration!r}")
    if not 0.0 < holdout < 1.0:
        raise SettingError(f"holdout must be in (0, 1), got {holdout!r}")
    if not (math.isfinite(ridge) and ridge >= 0.0):
        raise SettingError(f"ridge must be finite and >= 0, got {ridge!r}")
    if sampling not in SAMPLINGS:
        raise SettingError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
    if method not in ("ls", "els", "frols"):
        raise SettingError(f"method must be 'ls', 'els' or 'frols', got {method!r}")
    for name, value, low in (("ne", ne, 0), ("max_terms", max_terms, 1)):
        if isinstance(value, bool) or int(value) != value or value < low:
            raise SettingError(f"{name} must be an integer >= {low}, got {value!r}")
    if method == "els" and ne < 1:
        raise SettingError("method 'els' needs ne >= 1 noise lags")
    from tlfm_rs.frols import CRITERIA
    from tlfm_rs.sensors import Sensors, resolve

    if criterion not in CRITERIA:
        raise SettingError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if sensors is None:
        meter = Sensors.from_noise(noise, int(seed))
    else:
        meter = resolve(sensors, noise, 0, where="identify_model")
    model = _identify_cached(
        payload,
        int(seed),
        float(dt),
        int(decimation),
        str(structure),
        int(ny),
        int(nu),
        float(duration),
        float(holdout),
        float(ridge),
        int(validation_horizon),
        str(sampling),
        meter,
        str(method),
        int(ne),
        str(criterion),
        int(max_terms),
    )
    return copy.deepcopy(model)
