"""Constraints that always hold and a controller tick that survives an outlier."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from small_kernel import TH, S
from tlfm_rs import _core


def _boxes_hold(sol, u_prev, u_min, u_max, du_max, tol=1e-12):
    du = np.asarray(sol.du)
    levels = u_prev[:, None] + np.cumsum(du, axis=1)
    assert np.all(np.abs(du) <= du_max[:, None] + tol), (sol.status, du)
    assert np.all(levels <= u_max[:, None] + tol), (sol.status, levels)
    assert np.all(levels >= u_min[:, None] - tol), (sol.status, levels)
    assert np.all(np.abs(sol.u - u_prev) <= du_max + tol)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    moves=st.integers(1, 4),
    gn=st.integers(1, 4),
    ref_scale=st.sampled_from([1e-3, 0.3, 3.0]),
)
def test_every_solution_satisfies_every_box(seed, moves, gn, ref_scale):
    rng = np.random.default_rng(seed)
    structures = [S.increment(o, nonlinear=True) for o in range(2)]
    thetas = [0.6 * rng.uniform(-1, 1, size=s.n_params) for s in structures]
    u_min = -0.05 - rng.uniform(0, 1, size=2)
    u_max = 0.05 + rng.uniform(0, 1, size=2)
    du_max = 1e-3 + 0.05 * rng.uniform(0, 1, size=2)
    mpc = _core.Nampc(
        _core.NarmaxSystem(structures),
        horizon=15,
        moves=moves,
        u_min=u_min,
        u_max=u_max,
        du_max=du_max,
        r_u=1e-3,
        gn_iterations=gn,
    )
    u_prev = u_min + (u_max - u_min) * rng.uniform(0, 1, size=2)
    y = 0.1 * rng.uniform(-1, 1, size=(3, 2))
    u = 0.1 * rng.uniform(-1, 1, size=(3, 2))
    u[-1] = u_prev
    ref = ref_scale * rng.uniform(-1, 1, size=(15, 2))
    sol = mpc.solve(thetas, y, u, np.zeros((3, 2)), ref)
    _boxes_hold(sol, u_prev, u_min, u_max, du_max)


def test_du_max_holds_on_the_study_model():
    """The issue's setting: du_max = 0.001, 3 Gauss-Newton iterations, decimation 1."""
    from tlfm_rs import FlexibleArm, NampcKernel, PlantParams, paper_reference
    from tlfm_rs.identification import identify_model

    model = identify_model(payload_hint=0.157)
    structures = [S(t, output=i) for i, t in enumerate(model.structures)]
    n = 1200
    ref = paper_reference(np.arange(0.0, (n + 40) * 1e-2, 1e-2))
    ctrl = NampcKernel(
        structures,
        model.thetas,
        horizon=30,
        moves=3,
        r_u=(1e-3, 1e-3),
        u_min=(-2.0, -2.0),
        u_max=(2.0, 2.0),
        du_max=0.001,
        gn_iterations=3,
        decimation=1,
    )
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=0.157))
    ctrl.reset(arm.tip_angles())
    prev = np.zeros(2)
    constrained = 0
    for k in range(n):
        tau = ctrl.tick(arm.tip_angles(), ref[k + 1 : k + 31]).copy()
        sol = ctrl.last_solution
        assert np.all(np.abs(tau - prev) <= 0.001 * (1 + 1e-12)), (k, sol.status, tau - prev)
        assert np.all(np.abs(sol.du) <= 0.001 + 1e-12), (k, sol.status)
        constrained += sol.status != "optimal"
        prev = tau
        for _ in range(10):
            arm.step(tau, 1e-3)
    assert constrained > 50  # the limit is active: the test exercises it


def _controller(**kw):
    return _core.NampcKernel(
        [S.increment(0), S.increment(1)], TH, u_min=(-1.0, -1.0), u_max=(1.0, 1.0), **kw
    )


@pytest.mark.parametrize("glitch", [[1e200, 0.0], [0.0, -1e7], [np.finfo(float).max, 0.0]])
def test_an_absurd_sample_is_rejected_and_the_controller_recovers(glitch):
    ref = np.tile([0.3, -0.2], (30, 1))
    clean, hit = _controller(decimation=1), _controller(decimation=1)
    y = np.zeros(2)
    for _ in range(20):
        clean.tick(y, ref)
        hit.tick(y, ref)
    thetas = [t.copy() for t in hit.thetas]
    u = hit.tick(np.array(glitch), ref)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
    assert hit.last_solution.status == "outlier"
    assert hit.n_outliers >= 1
    ch = int(np.argmax(np.abs(glitch)))
    assert np.array_equal(hit.thetas[ch], thetas[ch])  # the outlier is not fed to its RLS
    clean.tick(y, ref)
    # the next valid samples are accepted without reset, and the loop runs on normally
    for _ in range(40):
        ua, ub = hit.tick(y, ref), clean.tick(y, ref)
        assert hit.last_solution.status != "outlier"
        assert np.all(np.isfinite(ua))
    assert np.allclose(ua, ub, atol=0.05)


def test_a_glitch_is_detected_against_the_running_error_scale():
    ref = np.zeros((30, 2))
    c = _controller(decimation=1)
    for k in range(50):
        c.tick(np.array([1e-4 * np.sin(0.1 * k), 0.0]), ref)
    assert c.n_outliers == 0
    c.tick(np.array([50.0, 0.0]), ref)  # physical range, absurd error
    assert c.last_solution.status == "outlier"
    c.tick(np.array([1e-4, 0.0]), ref)
    assert c.last_solution.status != "outlier"


def test_outlier_statistics_survive_pickle():
    import pickle

    ref = np.zeros((30, 2))
    c = _controller(decimation=1)
    for k in range(30):
        c.tick(np.array([1e-4 * np.sin(0.1 * k), 0.0]), ref)
    c.tick(np.array([1e200, 0.0]), ref)
    twin = pickle.loads(pickle.dumps(c))
    assert twin.n_outliers == c.n_outliers == 1
    assert twin.last_solution.status == "outlier"
    for y in ([50.0, 0.0], [1e-4, 0.0], [2e-4, 0.0]):
        assert np.array_equal(c.tick(np.array(y), ref), twin.tick(np.array(y), ref))
        assert c.last_solution.status == twin.last_solution.status
