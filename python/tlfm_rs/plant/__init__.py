"""The simulated plant: a planar two-link flexible manipulator by the assumed-modes method."""

from __future__ import annotations

from tlfm_rs.plant.arm import (
    MAX_PAYLOAD_KG,
    DeflectionFloor,
    FlexibleArm,
    quasi_static_deflection,
)
from tlfm_rs.plant.modes import (
    ClampedMassModes,
    clamped_mass_modes,
    frequency_determinant,
    frequency_equation,
)
from tlfm_rs.trajectory import quintic_reference

__all__ = [
    "MAX_PAYLOAD_KG",
    "ClampedMassModes",
    "DeflectionFloor",
    "FlexibleArm",
    "clamped_mass_modes",
    "frequency_determinant",
    "frequency_equation",
    "quasi_static_deflection",
    "quintic_reference",
]
