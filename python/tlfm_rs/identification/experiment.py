"""The identification experiment: excitation under a weak centring loop, sampled at the model period."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tlfm_rs._validate import positive
from tlfm_rs.controllers.pd import PdController
from tlfm_rs.errors import SettingError

__all__ = [
    "CENTRING_KD",
    "CENTRING_KP",
    "DEFAULT_PAYLOAD",
    "EXCITATION_AMPLITUDE",
    "SAMPLINGS",
    "excitation_signal",
    "run_experiment",
]

#: Payload (kg) of the identification experiment when no ``payload_hint`` is given.
DEFAULT_PAYLOAD = 0.157
#: Longest identification experiment, s (as :data:`tlfm_rs.scenario.MAX_DURATION_S` for a run).
MAX_EXPERIMENT_S = 600.0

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


def experiment_duration(duration: Any) -> float:
    """``duration`` (s) of an identification experiment, checked: finite, ``> 0`` and at most
    :data:`MAX_EXPERIMENT_S`."""
    duration = positive(duration, "duration")
    if duration > MAX_EXPERIMENT_S:
        raise SettingError(f"duration must be at most {MAX_EXPERIMENT_S:g} s, got {duration!r}")
    return duration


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
    duration = experiment_duration(duration)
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
