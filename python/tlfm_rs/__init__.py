"""tlfm-rs: adaptive control of two-link flexible manipulators.

The per-tick kernels (NARMAX regressors, recursive least squares, the NAMPC step) are compiled
Rust in :mod:`tlfm_rs._core`; their pure-numpy twins live in :mod:`tlfm_rs.reference`.  The plant,
the baseline controllers, the scenario runner and the report are Python.

Names are imported on first use so that ``import tlfm_rs`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

from tlfm_rs._core import __version__
from tlfm_rs.errors import (
    ArrayTypeError,
    FileFormatError,
    InternalError,
    NonFiniteError,
    OptionalDependencyError,
    SettingError,
    SettingTypeError,
    ShapeError,
    SolverError,
    TlfmError,
)

# public name -> module that defines it
_LAZY = {
    # compiled core
    "NarmaxStructure": "tlfm_rs._core",
    "NarmaxSystem": "tlfm_rs._core",
    "Rls": "tlfm_rs._core",
    "batch_least_squares": "tlfm_rs._core",
    "Nampc": "tlfm_rs._core",
    "NampcSolution": "tlfm_rs._core",
    "NampcKernel": "tlfm_rs._core",
    # plant
    "PlantParams": "tlfm_rs.params",
    "FlexibleArm": "tlfm_rs.plant",
    # study
    "run_scenario": "tlfm_rs.scenario",
    "Controller": "tlfm_rs.scenario",
    "ScenarioResult": "tlfm_rs.scenario",
    "paper_reference": "tlfm_rs.trajectory",
    "Sensors": "tlfm_rs.sensors",
}

__all__ = [
    "ArrayTypeError",
    "Controller",
    "FileFormatError",
    "FlexibleArm",
    "InternalError",
    "Nampc",
    "NampcKernel",
    "NampcSolution",
    "NarmaxStructure",
    "NarmaxSystem",
    "NonFiniteError",
    "OptionalDependencyError",
    "PlantParams",
    "Rls",
    "ScenarioResult",
    "Sensors",
    "SettingError",
    "SettingTypeError",
    "ShapeError",
    "SolverError",
    "TlfmError",
    "__version__",
    "batch_least_squares",
    "paper_reference",
    "run_scenario",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'tlfm_rs' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
