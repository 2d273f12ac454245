"""The small two-output kernel the binding tests share: increment-preset structures (8
parameters per output) with fixed, stable parameters, and a NAMPC controller on them."""

from __future__ import annotations

import numpy as np
from tlfm_rs import _core

S = _core.NarmaxStructure
TH = [
    np.array([0.5, -0.1, 0.02, 0.0, 0.3, 0.1, 0.05, 0.0]),
    np.array([0.4, -0.1, 0.01, 0.0, 0.05, 0.0, 0.4, 0.1]),
]


def structures() -> list:
    """The increment preset for both outputs."""
    return [S.increment(0), S.increment(1)]


def controller(**kw) -> _core.NampcKernel:
    """A controller on :func:`structures` with :data:`TH`, torque box +-1 N m by default."""
    kw.setdefault("u_min", (-1.0, -1.0))
    kw.setdefault("u_max", (1.0, 1.0))
    return _core.NampcKernel(structures(), TH, **kw)
