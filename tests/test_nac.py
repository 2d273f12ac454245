"""NAC: extended-horizon inverse of the NARMAX model, horizon rule, acceptance runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tlfm_rs import _core
from tlfm_rs.controllers import make_controller
from tlfm_rs.controllers.nac import NacController, horizon_for_bandwidth, solve_inverse
from tlfm_rs.errors import SettingError
from tlfm_rs.scenario import run_scenario

TERMS = [
    ["dy1[k-1]", "dy2[k-1]", "u1[k-1]", "u1[k-2]", "u2[k-1]", "u2[k-2]"],
    ["dy2[k-1]", "dy1[k-1]", "u1[k-1]", "u1[k-2]", "u2[k-1]", "u2[k-2]"],
]
THETAS = [
    np.array([0.8, 0.05, -1e-4, 9e-4, -3e-4, -1e-3]),
    np.array([0.7, -0.1, -4e-4, -9e-4, 1e-3, 1.1e-2]),
]


def _system(terms: list[list[str]]) -> _core.NarmaxSystem:
    return _core.NarmaxSystem(
        [_core.NarmaxStructure(t, output=i, n_outputs=2, n_inputs=2) for i, t in enumerate(terms)]
    )


def _histories(rng: np.random.Generator, rows: int = 4) -> tuple[np.ndarray, ...]:
    y = np.cumsum(rng.normal(0.0, 1e-3, size=(rows, 2)), axis=0)
    u = rng.normal(0.0, 0.05, size=(rows, 2))
    return y, u, np.zeros((rows, 2))


@pytest.mark.parametrize("horizon", [1, 5, 23])
def test_inverse_makes_the_linear_model_hit_its_target(horizon: int) -> None:
    rng = np.random.default_rng(horizon)
    system = _system(TERMS)
    y, u, e = _histories(rng)
    target = y[-1] + np.array([0.02, -0.01])
    du, pred = solve_inverse(
        system, THETAS, y, u, e, target, horizon=horizon, rho=0.0, iterations=1
    )
    np.testing.assert_allclose(pred, target, atol=1e-9)  # the prediction at the solved du
    # and independently: hold u(t-1) + du over the horizon and predict
    u_future = np.tile(u[-1] + du, (horizon, 1))
    check = np.asarray(system.predict(THETAS, y, u, e, u_future))[-1]
    np.testing.assert_allclose(check, target, atol=1e-9)


def test_inverse_solves_the_polynomial_in_u_by_newton() -> None:
    terms = [t + ["u1[k-1]^2", "dy1[k-1]*u1[k-1]"] for t in TERMS]
    thetas = [np.concatenate([THETAS[0], [3e-3, 0.02]]), np.concatenate([THETAS[1], [0.0, 0.0]])]
    system = _system(terms)
    rng = np.random.default_rng(7)
    y, u, e = _histories(rng)
    target = y[-1] + np.array([0.01, 0.015])
    _, pred1 = solve_inverse(system, thetas, y, u, e, target, horizon=10, rho=0.0, iterations=1)
    _, pred = solve_inverse(system, thetas, y, u, e, target, horizon=10, rho=0.0, iterations=8)
    assert np.max(np.abs(pred1 - target)) > 1e-9  # one linearised step is not exact here
    np.testing.assert_allclose(pred, target, atol=1e-10)


def test_move_weight_shrinks_the_move() -> None:
    system = _system(TERMS)
    y, u, e = _histories(np.random.default_rng(1))
    target = y[-1] + 0.05
    du0, _ = solve_inverse(system, THETAS, y, u, e, target, horizon=10, rho=0.0)
    du1, _ = solve_inverse(system, THETAS, y, u, e, target, horizon=10, rho=1.0)
    assert np.linalg.norm(du1) < np.linalg.norm(du0)


def test_horizon_rule() -> None:
    # ω_n = √2 / (N T) for the held-input inverse of a double integrator
    assert horizon_for_bandwidth(1.0, 0.01) == round(math.sqrt(2) / (2 * math.pi * 0.01))
    assert horizon_for_bandwidth(100.0, 0.01) == 2
    with pytest.raises(SettingError):
        horizon_for_bandwidth(0.0, 0.01)


def test_factory_needs_a_model() -> None:
    with pytest.raises(SettingError):
        make_controller("nac", model=None)


SCENARIOS = [
    pytest.param(0.157, None, id="0.157kg"),
    pytest.param(0.457, None, id="0.457kg"),
    pytest.param(0.157, (4.0, 0.457), id="switch"),
]


@pytest.mark.slow
@pytest.mark.parametrize("payload,switch", SCENARIOS)
def test_nac_acceptance(payload: float, switch: tuple[float, float] | None) -> None:
    from tlfm_rs.identification import identify_model

    model = identify_model(payload_hint=payload)
    controller = make_controller("nac", payload_hint=payload, model=model)
    assert isinstance(controller, NacController)
    m = run_scenario(controller, payload=payload, payload_switch=switch).metrics()
    assert m["stable"]
    assert max(m["final_tracking_error_mrad"]) < 5.0
    assert max(m["max_tracking_error_mrad"]) < 50.0
    assert controller.fallbacks == 0
