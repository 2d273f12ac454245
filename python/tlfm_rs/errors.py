"""Exception hierarchy of tlfm-rs.

Every error the library raises on purpose derives from :class:`TlfmError`, and each one also
derives from the Python built-in that describes it, so ``except ValueError`` keeps working for
callers who do not know this library.  The compiled core raises these same classes.
"""

from __future__ import annotations

__all__ = [
    "ArrayTypeError",
    "FileFormatError",
    "InternalError",
    "NonFiniteError",
    "OptionalDependencyError",
    "SettingError",
    "SettingTypeError",
    "ShapeError",
    "SolverError",
    "TlfmError",
]


class TlfmError(Exception):
    """Base class of every error raised by tlfm-rs."""


class ShapeError(TlfmError, ValueError):
    """An array has the wrong number of dimensions or the wrong length."""


class NonFiniteError(TlfmError, ValueError):
    """An input holds NaN or infinity."""


class SettingError(TlfmError, ValueError):
    """A setting is outside its admissible range (e.g. forgetting factor not in (0, 1])."""


class SolverError(TlfmError, RuntimeError):
    """A numerical routine could not produce a usable result."""


class ArrayTypeError(ShapeError, TypeError):
    """An array holds values of the wrong kind.

    Complex numbers, strings, datetimes, booleans or Python objects where real numbers are
    expected.  It is a :class:`ShapeError` and a ``TypeError``.
    """


class SettingTypeError(SettingError, TypeError):
    """A setting has the wrong type.

    For example a bool, float or string where an integer is expected, or a bool or complex number
    where a real number is expected.  It is a :class:`SettingError` and a ``TypeError``.
    """


class InternalError(TlfmError, RuntimeError):
    """A bug inside tlfm-rs: the compiled core caught one of its own panics.

    The call that raised it did not complete; an object it was called on may hold a partial
    update, so recreate or ``reset()`` it.  Please report the message.
    """


class OptionalDependencyError(TlfmError, ImportError):
    """A feature needs an optional package that is not installed (the message names the extra)."""


class FileFormatError(TlfmError, ValueError):
    """A file is not one tlfm-rs wrote, or is damaged (e.g. ``ScenarioResult.load`` of another
    ``.npz``)."""
