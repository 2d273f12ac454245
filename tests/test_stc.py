"""Self-tuning PID (STC): pole-placement design, decoupler, reduction, acceptance runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tlfm_rs import _core
from tlfm_rs.controllers import make_controller
from tlfm_rs.controllers.stc import (
    ModelView,
    StcController,
    decoupler,
    design_polynomial,
    reduced_model,
    stc_design,
)
from tlfm_rs.diophantine import DELTA, pid_gains, poly_add, poly_mul
from tlfm_rs.errors import SettingError, SolverError
from tlfm_rs.scenario import run_scenario


def test_design_polynomial_places_dominant_pair_and_no_pole_at_zero() -> None:
    period, f, zeta = 0.01, 1.0, 0.8
    p = design_polynomial(4, period=period, bandwidth_hz=f, damping=zeta, extra_pole_factor=1.5)
    assert p[0] == 1.0 and p.size == 5
    # roots of z^4 + p1 z^3 + ... are the poles
    poles = np.roots(p)
    w = 2 * math.pi * f
    s = np.roots([1.0, 2 * zeta * w, w * w])
    for z in np.exp(s * period):
        assert np.min(np.abs(poles - z)) < 1e-6
    assert np.min(np.abs(poles)) > 0.5  # nothing near deadbeat
    assert np.all(np.abs(poles) < 1.0)


@pytest.mark.parametrize("alpha,b1,b2", [(0.6, 1e-3, 2e-3), (0.95, -2e-4, 1.2e-3), (0.3, 5e-4, 5e-4)])
def test_stc_design_achieves_the_closed_loop_polynomial(alpha: float, b1: float, b2: float) -> None:
    # the reduced model of a link: A = Δ(1 − α z⁻¹), B = b1 z⁻¹ + b2 z⁻² (b1 < 0: NMP zero)
    a = poly_mul(DELTA, [1.0, -alpha])
    b = np.array([0.0, b1, b2])
    p = design_polynomial(4, period=0.01, bandwidth_hz=1.0, damping=0.8, extra_pole_factor=1.5)
    x, y = stc_design(a, b, p)
    assert x.size == 2 and y.size == 3 and x[0] == pytest.approx(1.0)
    closed = poly_add(poly_mul(poly_mul(DELTA, a), x), poly_mul(b, y))
    np.testing.assert_allclose(closed[: p.size], p, atol=1e-9)
    np.testing.assert_allclose(closed[p.size :], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.sort_complex(np.roots(closed[: p.size])), np.sort_complex(np.roots(p)), atol=1e-6)
    # Y is the PID polynomial L(z⁻¹) of eq. 48
    gains = pid_gains(y, t=0.01, v=1.0)
    np.testing.assert_allclose(gains.polynomial(), y, rtol=1e-9, atol=1e-12)
    assert gains.k > 0 and gains.t_i > 0 and gains.t_d > 0


def test_stc_design_rejects_a_plant_without_dc_gain() -> None:
    a = poly_mul(DELTA, [1.0, -0.5])
    with pytest.raises(SolverError):
        stc_design(a, [0.0, 1e-3, -1e-3], design_polynomial(4, period=0.01))


def test_decoupler_diagonalises_the_gain_matrix() -> None:
    g = np.array([[8.5e-4, -1.4e-3], [-1.3e-3, 1.2e-2]])
    d = decoupler(g)
    gd = g @ d
    np.testing.assert_allclose(gd, np.diag(np.diag(g)), atol=1e-15)
    with pytest.raises(SolverError):
        decoupler(np.array([[1.0, 2.0], [0.5, 1.0]]))


def test_reduced_model_recovers_a_known_reduced_system() -> None:
    rng = np.random.default_rng(3)
    n = 600
    u = np.repeat(rng.choice([-1.0, 1.0], size=(n // 5, 2)), 5, axis=0) * [0.04, 0.008]
    truth = [np.array([0.7, 2e-4, 6e-4, -3e-4, -9e-4]), np.array([0.5, -4e-4, -8e-4, 2e-3, 9e-3])]
    y = np.zeros((n, 2))
    for t in range(2, n):
        for i in range(2):
            th = truth[i]
            dy = th[0] * (y[t - 1, i] - y[t - 2, i]) + th[1] * u[t - 1, 0] + th[2] * u[t - 2, 0]
            dy += th[3] * u[t - 1, 1] + th[4] * u[t - 2, 1]
            y[t, i] = y[t - 1, i] + dy
    s = [_core.NarmaxStructure(["dy1[k-1]"], output=i, n_outputs=2, n_inputs=2) for i in (0,)]
    view = ModelView(s * 2, [np.zeros(1), np.zeros(1)], 10, 1e-3, y, u)
    red = reduced_model(view)
    for th, want in zip(red.thetas, truth):
        np.testing.assert_allclose(th, want, rtol=1e-6, atol=1e-10)


def test_factory_needs_a_model() -> None:
    with pytest.raises(SettingError):
        make_controller("stc", model=None)


SCENARIOS = [
    pytest.param(0.157, None, id="0.157kg"),
    pytest.param(0.457, None, id="0.457kg"),
    pytest.param(0.157, (4.0, 0.457), id="switch"),
]


@pytest.mark.parametrize("payload,switch", SCENARIOS)
def test_stc_acceptance(payload: float, switch: tuple[float, float] | None) -> None:
    from tlfm_rs.identification import identify_model

    model = identify_model(payload_hint=payload)
    controller = make_controller("stc", payload_hint=payload, model=model)
    assert isinstance(controller, StcController)
    m = run_scenario(controller, payload=payload, payload_switch=switch).metrics()
    assert m["stable"]
    assert max(m["final_tracking_error_mrad"]) < 5.0
    assert max(m["max_tracking_error_mrad"]) < 50.0
    assert controller.gains[0] is not None and controller.gains[0].k > 0
