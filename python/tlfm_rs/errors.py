"""Exception hierarchy of tlfm-rs.

Every error the library raises on purpose derives from :class:`TlfmError`, and each one also
derives from the Python built-in that describes it, so ``except ValueError`` keeps working for
callers who do not know this library.  The compiled core raises these same classes.
"""

from __future__ import annotations

__all__ = [
    "NonFiniteError",
    "SettingError",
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
