"""Argument checks shared by the whole package: one module, one argument order ``(value, name, ...)``.

Every public entry point converts and validates its arguments with these helpers *before* it
touches any state, so a rejected call leaves the object as it was, and every message names the
offending argument.

* Settings (:func:`real`, :func:`integer`, :func:`positive`, :func:`non_negative`,
  :func:`pair`, :func:`per_channel`) raise :class:`~tlfm_rs.errors.SettingError`.  A setting
  is a real number only if it *is* one: ``int``, ``float`` or a numpy real scalar; strings
  (``'1'``), booleans, complex numbers and ``None`` are rejected instead of being converted.
* Arrays and run-time numbers (:func:`as_vector`, :func:`as_matrix`, :func:`as_scalar`) raise
  :class:`~tlfm_rs.errors.ShapeError` or :class:`~tlfm_rs.errors.NonFiniteError`, the errors
  the compiled core raises for the same inputs (the numpy twins in :mod:`tlfm_rs.reference`
  use them).
* :func:`reset_arguments` checks the arguments of every controller's ``reset``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

from tlfm_rs.errors import NonFiniteError, SettingError, SettingTypeError, ShapeError

__all__ = [
    "as_matrix",
    "as_scalar",
    "as_vector",
    "flag",
    "fraction",
    "integer",
    "non_negative",
    "pair",
    "per_channel",
    "positive",
    "real",
    "reset_arguments",
]


def real(value: Any, name: str, *, finite: bool = True) -> float:
    """``value`` as a float, if it is a real number (not a bool or a string).

    Parameters
    ----------
    value : object
        The setting.
    name : str
        Its name, used in the error message.
    finite : bool
        Also reject NaN and infinities.

    Raises
    ------
    SettingError
        If ``value`` is not a real number, or (``finite``) not finite.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SettingError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise SettingError(f"{name} must be a real number, got {value!r}") from None
    if finite and not math.isfinite(v):
        raise SettingError(f"{name} must be finite, got {value!r}")
    return v


def integer(value: Any, name: str, minimum: int | None = None) -> int:
    """``value`` as an int, if it is an integer (``int`` or numpy integer, not a bool).

    Raises
    ------
    SettingError
        If ``value`` is not an integer or is below ``minimum``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SettingError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise SettingError(f"{name} must be >= {minimum}, got {value!r}")
    return v


def flag(value: Any, name: str) -> bool:
    """``value`` as a bool, if it is one (``bool`` or numpy bool; not 0/1, a string or None).

    Raises
    ------
    SettingTypeError
        If ``value`` is not a bool.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise SettingTypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def positive(value: Any, name: str) -> float:
    """``value`` as a finite float ``> 0`` (see :func:`real`)."""
    v = real(value, name)
    if v <= 0:
        raise SettingError(f"{name} must be > 0, got {value!r}")
    return v


def non_negative(value: Any, name: str) -> float:
    """``value`` as a finite float ``>= 0`` (see :func:`real`)."""
    v = real(value, name)
    if v < 0:
        raise SettingError(f"{name} must be >= 0, got {value!r}")
    return v


def fraction(value: Any, name: str) -> float:
    """``value`` as a float in ``[0, 1]`` (see :func:`real`)."""
    v = real(value, name)
    if not 0.0 <= v <= 1.0:
        raise SettingError(f"{name} must be in [0, 1], got {value!r}")
    return v


def pair(value: Any, name: str) -> np.ndarray:
    """``value`` as a float array of exactly two finite numbers."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SettingError(f"{name} must be two numbers, got {value!r}") from None
    if arr.shape != (2,):
        raise SettingError(f"{name} must be two numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise SettingError(f"{name} must be finite, got {value!r}")
    return arr


def _require_finite(array: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(array)):
        raise NonFiniteError(f"{name} holds NaN or infinity")


def as_vector(value: Any, name: str, length: int | None = None, *, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a fresh 1-D float array, checking its length and finiteness."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a 1-D array of numbers") from exc
    if array.ndim != 1:
        raise ShapeError(f"{name} must be 1-D, got shape {array.shape}")
    if length is not None and array.shape[0] != length:
        raise ShapeError(f"{name} must have length {length}, got {array.shape[0]}")
    if finite:
        _require_finite(array, name)
    return array


def as_matrix(
    value: Any,
    name: str,
    rows: int | None = None,
    cols: int | None = None,
    *,
    finite: bool = True,
) -> np.ndarray:
    """Return ``value`` as a fresh 2-D float array, checking its shape and finiteness."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a 2-D array of numbers") from exc
    if array.ndim != 2:
        raise ShapeError(f"{name} must be 2-D, got shape {array.shape}")
    if rows is not None and array.shape[0] != rows:
        raise ShapeError(f"{name} must have {rows} rows, got {array.shape[0]}")
    if cols is not None and array.shape[1] != cols:
        raise ShapeError(f"{name} must have {cols} columns, got {array.shape[1]}")
    if finite:
        _require_finite(array, name)
    return array


def as_scalar(value: Any, name: str) -> float:
    """Return ``value`` as a finite Python float."""
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a real number") from exc
    if not math.isfinite(number):
        raise NonFiniteError(f"{name} must be finite, got {number}")
    return number


def per_channel(
    value: float | Sequence[float],
    name: str,
    length: int,
    *,
    lower: float | None = None,
    strict: bool = False,
    allow_inf: bool = False,
) -> np.ndarray:
    """Return a per-channel setting (a scalar is broadcast) as a float array of ``length``.

    ``lower`` bounds the values from below (``>`` if ``strict``, else ``>=``); ``allow_inf``
    admits +-infinity (used for limits), NaN is never admitted.
    """
    entries = value if isinstance(value, (list, tuple)) else [value]
    if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in entries) or (
            isinstance(value, np.ndarray) and value.dtype.kind not in "iuf"):
        raise SettingError(f"{name} must be a number or a sequence of {length} numbers, "
                           f"got {value!r}")
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SettingError(f"{name} must be a number or a sequence of {length} numbers, "
                           f"got {value!r}") from exc
    if array.ndim == 0:
        array = np.full(length, float(array))
    if array.ndim != 1 or array.shape[0] != length:
        raise SettingError(f"{name} must have {length} entries, got shape {array.shape}")
    if np.any(np.isnan(array)) or (not allow_inf and not np.all(np.isfinite(array))):
        raise SettingError(f"{name} must be {'non-NaN' if allow_inf else 'finite'}: {array}")
    if lower is not None:
        bad = array <= lower if strict else array < lower
        if np.any(bad):
            relation = ">" if strict else ">="
            raise SettingError(f"{name} must be {relation} {lower}: {array}")
    return array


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
