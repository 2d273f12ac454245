"""The paper's published values and scenarios (Pradhan & Subudhi 2014)."""

from __future__ import annotations

from typing import Any

#: Values the paper publishes (Pradhan & Subudhi 2014, Section V-C/D simulation, Section VI
#: experiment; tabulated in ``docs/model.md``, "Published results").  Keys: ``"simulation"`` /
#: ``"experiment"`` → payload (kg) → controller → metric, with the metric names of
#: :meth:`ScenarioResult.metrics`: ``max_tip_deflection_mm`` (link 2), ``max_link2_error_mm``
#: (link 2 tip) and ``max_torque_nm`` ([joint 1, joint 2]; the experiment section gives no torques).
PAPER_RESULTS: dict[str, dict[float, dict[str, dict[str, Any]]]] = {
    "simulation": {
        0.157: {
            "nampc": {"max_tip_deflection_mm": 0.01, "max_link2_error_mm": 0.08,
                      "max_torque_nm": [0.32, 0.32]},
            "stc": {"max_tip_deflection_mm": 0.09, "max_link2_error_mm": 0.21,
                    "max_torque_nm": [0.86, 0.9]},
            "nac": {"max_tip_deflection_mm": 0.12, "max_link2_error_mm": 0.6,
                    "max_torque_nm": [1.03, 1.29]},
        },
        0.457: {
            "nampc": {"max_tip_deflection_mm": 0.01, "max_link2_error_mm": 0.2,
                      "max_torque_nm": [0.4, 0.46]},
            "stc": {"max_tip_deflection_mm": 0.08, "max_link2_error_mm": 0.7,
                    "max_torque_nm": [1.05, 1.6]},
            "nac": {"max_tip_deflection_mm": 0.16, "max_link2_error_mm": 1.63,
                    "max_torque_nm": [1.26, 1.75]},
        },
    },
    "experiment": {
        0.157: {
            "nampc": {"max_tip_deflection_mm": 0.13, "max_link2_error_mm": 0.11},
            "stc": {"max_tip_deflection_mm": 0.32, "max_link2_error_mm": 0.25},
            "nac": {"max_tip_deflection_mm": 0.38, "max_link2_error_mm": 0.66},
        },
        0.457: {
            "nampc": {"max_tip_deflection_mm": 0.3, "max_link2_error_mm": 0.27},
            "stc": {"max_tip_deflection_mm": 0.45, "max_link2_error_mm": 1.0},
            "nac": {"max_tip_deflection_mm": 0.55, "max_link2_error_mm": 1.95},
        },
    },
}

#: The paper's simulation figure numbers per payload: link-2 deflection, link-2 tracking error,
#: joint-1 torque, joint-2 torque.
PAPER_FIGURES: dict[float, dict[str, int]] = {
    0.157: {"deflection": 14, "error": 15, "torque1": 16, "torque2": 17},
    0.457: {"deflection": 18, "error": 19, "torque1": 20, "torque2": 21},
}

#: The scenarios of ``tlfm-rs paper``: key -> keyword arguments of :func:`run_scenario`.
PAPER_SCENARIOS: dict[str, dict[str, Any]] = {
    "payload_0.157": {"payload": 0.157},
    "payload_0.457": {"payload": 0.457},
    "switch_0.157_to_0.457": {"payload": 0.157, "payload_switch": (4.0, 0.457)},
}

#: Length of the paper's runs, s; shorter studies scale switch times by ``duration / 8``.
PAPER_DURATION = 8.0
