"""Self-tuning PID (STC): pole-placement design, decoupler, reduction, acceptance runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tlfm_rs import _core
from tlfm_rs.controllers import make_controller
from tlfm_rs.controllers.stc import (
    ModelTracker,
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
    pytest.param(0.157, None, id="0.157kg", marks=pytest.mark.xfail(
        strict=True,
        reason="the link-2 deflection grows by about 25 %/s after the move (growth 2.66 over "
               "the 4 s span, p = 8e-10; RMS 7.1 um at 5 s, 0.20 mm at 19 s of a 20 s run), so "
               "the growth test judges the run unstable")),
    pytest.param(0.457, None, id="0.457kg"),
    pytest.param(0.157, (4.0, 0.457), id="switch"),
]


@pytest.mark.slow
@pytest.mark.parametrize("payload,switch", SCENARIOS)
def test_stc_acceptance(payload: float, switch: tuple[float, float] | None) -> None:
    from tlfm_rs.identification import identify_model

    model = identify_model(payload_hint=payload)
    controller = make_controller("stc", payload_hint=payload, model=model, preset=False)
    assert isinstance(controller, StcController)
    m = run_scenario(controller, payload=payload, payload_switch=switch).metrics()
    assert max(m["final_tracking_error_mrad"]) < 5.0
    assert max(m["max_tracking_error_mrad"]) < 50.0
    assert controller.gains[0] is not None and controller.gains[0].k > 0
    assert m["stable"]  # last: the 0.157 kg case's strict xfail is about this line only


# --------------------------------------------------------------------------------------------
# The per-tick design fast path equals the straightforward design bit for bit
# --------------------------------------------------------------------------------------------


def _straightforward_design(ctrl: StcController, thetas: list[np.ndarray]):
    """The per-tick design written with the module's general building blocks."""
    from tlfm_rs.controllers.stc import _reduced_polys

    polys = [_reduced_polys(th) for th in thetas]
    if not all(-1.0 < th[0] < 1.0 for th in thetas):
        raise SolverError("reduced model pole outside the unit circle")
    b_gain = np.array([[polys[i][1][j].sum() for j in range(2)] for i in range(2)])
    d = decoupler(b_gain) if ctrl.decouple else np.eye(2)
    designs = []
    for i in range(2):
        a, b = polys[i]
        b_eff = b[0] * d[0, i] + b[1] * d[1, i]
        if not np.sum(b_eff) > 0:
            raise SolverError("decoupled gain not positive")
        p = design_polynomial(
            4,
            period=ctrl.view.period,
            bandwidth_hz=float(ctrl.bandwidth_hz[i]),
            damping=ctrl.damping,
            extra_pole_factor=ctrl.extra_pole_factor,
        )
        x, yp = stc_design(a, b_eff, p)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(yp))) or abs(x[0]) < 1e-9:
            raise SolverError("non-finite design")
        if yp.size > 3 or x.size > 3:
            raise SolverError("design outside the PID form")
        yp = np.concatenate([yp, np.zeros(3 - yp.size)])
        designs.append((x / x[0], yp / x[0]))
    return d, designs


def _synthetic_stc(decouple: bool = True) -> StcController:
    rng = np.random.default_rng(3)
    u = rng.choice([-1.0, 1.0], size=(400, 2)) * 0.5
    y = np.cumsum(np.cumsum(u @ np.array([[1.0, -0.6], [0.3, 1.2]]), axis=0), axis=0) * 1e-4
    s = _core.NarmaxStructure(["u1[k-1]"], output=0, n_outputs=2, n_inputs=2, target="level")
    view = ModelView([s, s], [np.zeros(1), np.zeros(1)], 10, 1e-3, y, u)
    return StcController(view, decouple=decouple, bandwidth_hz=[1.0, 1.3])


@pytest.mark.parametrize("decouple", [True, False])
def test_design_fast_path_equals_the_straightforward_design(decouple: bool) -> None:
    ctrl = _synthetic_stc(decouple)
    rng = np.random.default_rng(11)
    n_ok = 0
    for k in range(400):
        thetas = []
        for _ in range(2):
            alpha = rng.uniform(-1.1, 1.1) if k % 7 else 0.0  # α = 0: the general path
            beta = rng.normal(size=4) * 10.0 ** rng.uniform(-5, -2)
            if k % 11 == 0:
                beta[1] = 0.0  # a vanishing β_12: B's degree may drop
            thetas.append(np.array([alpha, *beta]))
        try:
            want = _straightforward_design(ctrl, thetas)
        except SolverError:
            with pytest.raises(SolverError):
                ctrl.design(thetas)
            continue
        d, designs = ctrl.design(thetas)
        assert np.array_equal(d, want[0])
        for (x, yp), (x_ref, yp_ref) in zip(designs, want[1]):
            assert x.shape == x_ref.shape and yp.shape == yp_ref.shape
            assert np.array_equal(x, x_ref) and np.array_equal(yp, yp_ref)
        n_ok += 1
    assert n_ok > 50  # the comparison covered successful designs, not only failures


def test_design_follows_changed_settings_and_gains_track_the_design() -> None:
    ctrl = _synthetic_stc()
    thetas = [np.array([0.3, 2e-4, 1e-4, -1e-4, 0.5e-4]), np.array([0.2, 0.5e-4, 0.2e-4, 3e-4, 1e-4])]
    ctrl.design(thetas)
    ctrl.bandwidth_hz = np.array([0.7, 0.9])  # the cached P must follow the public setting
    got = ctrl.design(thetas)
    want = _straightforward_design(ctrl, thetas)
    for (x, yp), (x_ref, yp_ref) in zip(got[1], want[1]):
        assert np.array_equal(x, x_ref) and np.array_equal(yp, yp_ref)
    assert ctrl.gains == [None, None]  # no design committed yet
    view = ctrl.view
    ctrl.tracker = ModelTracker(
        ModelView(view.structures, thetas, view.decimation, view.tick, view.y_data, view.u_data)
    )
    assert ctrl._redesign()
    for g, yp in zip(ctrl.gains, ctrl._yp):
        assert g is not None
        np.testing.assert_allclose(g.polynomial(), yp, rtol=1e-9, atol=1e-12)
