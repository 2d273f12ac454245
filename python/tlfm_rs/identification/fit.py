"""The fit: structures, least-squares (or FROLS) estimation and held-out validation.

:func:`identify_model` runs the experiment of :mod:`tlfm_rs.identification.experiment` and
returns an :class:`~tlfm_rs.identification.model.IdentifiedModel`; the workflow is described
in :mod:`tlfm_rs.identification`.
"""

from __future__ import annotations

import copy
import functools
import math
from typing import Any

import numpy as np

from tlfm_rs._validate import integer, non_negative, positive, real
from tlfm_rs.backend import kernels
from tlfm_rs.errors import SettingError
from tlfm_rs.identification.experiment import (
    DEFAULT_PAYLOAD,
    SAMPLINGS,
    experiment_duration,
    run_experiment,
)
from tlfm_rs.identification.model import IdentifiedModel

__all__ = ["identify_model"]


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
    dt = positive(dt, "dt")
    decimation = integer(decimation, "decimation", 1)
    ny, nu = integer(ny, "ny", 1), integer(nu, "nu", 1)
    validation_horizon = integer(validation_horizon, "validation_horizon", 1)
    duration = experiment_duration(duration)
    holdout = real(holdout, "holdout")
    ridge = non_negative(ridge, "ridge")
    noise = real(noise, "noise")
    payload = (DEFAULT_PAYLOAD if payload_hint is None
               else non_negative(payload_hint, "payload_hint"))
    seed = integer(seed, "seed", 0)
    if dt > 0.1:
        raise SettingError(f"dt must be in (0, 0.1] s, got {dt!r}")
    if not 0.0 < holdout < 1.0:
        raise SettingError(f"holdout must be in (0, 1), got {holdout!r}")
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
