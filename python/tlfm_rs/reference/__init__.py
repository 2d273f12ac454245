"""Pure-numpy twins of the compiled kernels in :mod:`tlfm_rs._core`.

Same class names, signatures, semantics and exceptions as the Rust core, written for clarity
rather than speed: this package is the executable form of ``docs/core-spec.md`` and the oracle
of the property tests.

>>> from tlfm_rs.reference import NarmaxStructure
>>> NarmaxStructure.increment(0).term_names[:3]
['dy1[k-1]', 'dy1[k-2]', 'dy2[k-1]']
"""

from tlfm_rs.reference.nampc import Nampc, NampcKernel, NampcSolution
from tlfm_rs.reference.narmax import NarmaxStructure, NarmaxSystem
from tlfm_rs.reference.rls import Rls, batch_least_squares

__all__ = [
    "Nampc",
    "NampcKernel",
    "NampcSolution",
    "NarmaxStructure",
    "NarmaxSystem",
    "Rls",
    "batch_least_squares",
]
