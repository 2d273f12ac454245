"""Shared test configuration and fixtures.

Hypothesis draws fresh random examples on every local run, so a property can find new
counterexamples over time. Under CI (the ``CI`` environment variable set) it runs derandomized:
the same examples on every run, so a landing is judged on a reproducible set.

Fixtures:

``model``
    The model identified at 0.157 kg with the default settings (10 ms period, point samples,
    20 s record), a fresh copy per test (``identify_model`` caches the fit).
``fake_result``
    A factory ``fake_result(name, scale, *, stable=True, **scenario) -> ScenarioResult`` of a
    synthetic 1 s record whose errors, torques and deflections scale with ``scale``, for tests
    of reports and tables that need no simulation.

Markers: ``slow`` (registered in ``pyproject.toml``) marks the tests that take more than a few
seconds; ``python -m pytest -q -m "not slow"`` is the quick suite.
"""

from __future__ import annotations

import os
from typing import Any, Callable

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture
def model() -> Any:
    """The identified model at 0.157 kg, default settings (a fresh copy)."""
    from tlfm_rs.identification import identify_model

    return identify_model(payload_hint=0.157)


def _fake_result(name: str, scale: float, *, stable: bool = True, **scenario: Any) -> Any:
    from tlfm_rs.scenario import ScenarioResult

    t = np.arange(101) * 0.01
    ref = np.column_stack([np.sin(t), np.cos(t)])
    tip = ref - scale * 1e-3 * np.column_stack([np.sin(5 * t), np.cos(3 * t)])
    if not stable:
        tip[50:] += 1.0  # |e| > 0.5 rad: unstable by the metrics' definition
    return ScenarioResult(
        t=t, tip_angle=tip, reference=ref, torque=0.1 * scale * np.ones((101, 2)),
        tip_deflection=scale * 1e-4 * np.column_stack([np.zeros(101), np.sin(9 * t)]),
        controller=name, scenario={"payload": 0.157, "payload_switch": None, **scenario},
        step_time_ns=np.full(101, 1000),
    )


@pytest.fixture
def fake_result() -> Callable[..., Any]:
    """Factory of synthetic ScenarioResults (see the module docstring)."""
    return _fake_result


#: Every key of ``ScenarioResult.metrics()`` (tests of the CLI and the runner check the set).
METRIC_KEYS = {
    "max_cartesian_error_mm",
    "rms_cartesian_error_mm",
    "max_link2_error_mm",
    "torque_at_limit_fraction",
    "settled",
    "growth_ratio",
    "growth_p",
    "max_tip_deflection_mm",
    "max_tracking_error_mm",
    "max_tracking_error_mrad",
    "rms_tracking_error_mrad",
    "final_tracking_error_mrad",
    "max_torque_nm",
    "deflection_settling_s",
    "controller_step_us",
    "stable",
    "unstable_because",
}
