"""Argument checks shared by the controllers' ``reset`` methods."""

from __future__ import annotations

import math

import numpy as np

from tlfm_rs.errors import SettingError, ShapeError

__all__ = ["reset_arguments"]


def reset_arguments(
    y0: np.ndarray, dt: float, *, model_tick: float | None = None
) -> tuple[np.ndarray, float]:
    """Validate the arguments of ``Controller.reset``.

    Parameters
    ----------
    y0 : array_like, shape (2,)
        Measured tip angles at the start of the run, rad.
    dt : float
        Loop tick of the run, s.
    model_tick : float, optional
        Loop tick the controller's model was identified at, s; when given, ``dt`` must equal it.

    Returns
    -------
    (numpy.ndarray, float)
        ``y0`` as a float array and ``dt`` as a float.

    Raises
    ------
    ShapeError
        If ``y0`` does not have shape (2,).
    SettingError
        If ``dt`` is not finite and positive, or differs from ``model_tick``.
    """
    y = np.asarray(y0, dtype=float)
    if y.shape != (2,):
        raise ShapeError(f"y0 must have shape (2,), got {y.shape}")
    if not (math.isfinite(dt) and dt > 0):
        raise SettingError(f"dt must be finite and > 0, got {dt!r}")
    if model_tick is not None and not math.isclose(dt, model_tick, rel_tol=1e-9):
        raise SettingError(
            f"the model was identified at a {model_tick} s tick, the run uses {dt} s; "
            "identify the model with the run's dt"
        )
    return y, float(dt)
