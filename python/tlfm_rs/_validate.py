"""Strict checks of scalar settings shared by the Python classes.

A setting is a real number only if it *is* one: ``int``, ``float`` or a numpy real scalar.
Strings (``'1'``), booleans, complex numbers and ``None`` are rejected with a
:class:`~tlfm_rs.errors.SettingError` that names the setting, instead of being converted.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from tlfm_rs.errors import SettingError

__all__ = ["integer", "real"]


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
