"""Which implementation of the kernels runs: the compiled core or its numpy twin.

The package always has the compiled core (``import tlfm_rs`` loads :mod:`tlfm_rs._core`), so
``"auto"`` means the core; ``"reference"`` selects the pure-numpy twins of
:mod:`tlfm_rs.reference`, which read like the equations and are what the property tests hold
the core to.  Both modules provide the same classes under the same names.
"""

from __future__ import annotations

from types import ModuleType

from tlfm_rs import _core, reference
from tlfm_rs.errors import SettingError

__all__ = ["BACKENDS", "kernels"]

#: Accepted values of every ``backend=`` setting.
BACKENDS: tuple[str, ...] = ("auto", "core", "reference")


def kernels(backend: str = "auto") -> ModuleType:
    """The module whose kernels (``NarmaxStructure``, ``NarmaxSystem``, ``Rls``, ...) run.

    Parameters
    ----------
    backend : {"auto", "core", "reference"}
        ``"auto"`` and ``"core"``: :mod:`tlfm_rs._core`; ``"reference"``: :mod:`tlfm_rs.reference`.

    Raises
    ------
    SettingError
        If ``backend`` is not one of :data:`BACKENDS`.
    """
    if backend in ("auto", "core"):
        return _core
    if backend == "reference":
        return reference
    raise SettingError(f"backend must be 'auto', 'core' or 'reference', got {backend!r}")
