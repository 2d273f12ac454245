"""Argument checks shared by the reference classes.

Every public entry point converts and validates its arguments with these helpers *before* it
touches any state, so a rejected call leaves the object exactly as it was.  Error messages name
the offending argument.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError

__all__ = [
    "as_matrix",
    "as_scalar",
    "as_vector",
    "per_channel",
    "positive_int",
]


def _require_finite(name: str, array: np.ndarray) -> None:
    if not np.all(np.isfinite(array)):
        raise NonFiniteError(f"{name} holds NaN or infinity")


def as_vector(name: str, value: Any, length: int | None = None, *, finite: bool = True) -> np.ndarray:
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
        _require_finite(name, array)
    return array


def as_matrix(
    name: str,
    value: Any,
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
        _require_finite(name, array)
    return array


def as_scalar(name: str, value: Any) -> float:
    """Return ``value`` as a finite Python float."""
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a real number") from exc
    if not math.isfinite(number):
        raise NonFiniteError(f"{name} must be finite, got {number}")
    return number


def per_channel(
    name: str,
    value: float | Sequence[float],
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
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SettingError(f"{name} must be a number or a sequence of {length} numbers") from exc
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


def positive_int(name: str, value: Any, *, minimum: int = 1) -> int:
    """Return ``value`` as an int ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise SettingError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise SettingError(f"{name} must be >= {minimum}, got {value}")
    return int(value)
