"""Closed-loop scenarios: the controller protocol, the runner and its results."""

from __future__ import annotations

from tlfm_rs.scenario.result import (
    GROWTH_ALPHA,
    GROWTH_LIMIT,
    GROWTH_MIN_SAMPLES,
    GROWTH_STARTS,
    GROWTH_WINDOWS,
    SATURATION_FRACTION,
    SETTLING_FRACTION,
    SETTLING_HOLD_S,
    STABLE_ERROR_RAD,
    TORQUE_LIMIT_NM,
    GrowthTest,
    ScenarioResult,
    growth_ratio,
    growth_test,
    rigid_tip_position,
)
from tlfm_rs.scenario.runner import (
    DIVERGENCE_DEFLECTION,
    DIVERGENCE_RAD,
    MAX_DURATION_S,
    REFERENCE_PREVIEW_S,
    Controller,
    Plant,
    run_scenario,
)
from tlfm_rs.trajectory import paper_reference

__all__ = [
    "DIVERGENCE_DEFLECTION",
    "DIVERGENCE_RAD",
    "GROWTH_ALPHA",
    "GROWTH_LIMIT",
    "GROWTH_MIN_SAMPLES",
    "GROWTH_STARTS",
    "GROWTH_WINDOWS",
    "MAX_DURATION_S",
    "REFERENCE_PREVIEW_S",
    "SATURATION_FRACTION",
    "SETTLING_FRACTION",
    "SETTLING_HOLD_S",
    "STABLE_ERROR_RAD",
    "TORQUE_LIMIT_NM",
    "Controller",
    "GrowthTest",
    "Plant",
    "ScenarioResult",
    "growth_ratio",
    "growth_test",
    "paper_reference",
    "rigid_tip_position",
    "run_scenario",
]
