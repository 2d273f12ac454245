"""Python-level behaviour of the compiled core: errors, atomicity, no panics on garbage."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from small_kernel import TH, S, controller, structures
from tlfm_rs import _core
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError, TlfmError

# ---------------------------------------------------------------- structures


def test_presets_and_names():
    s = S.increment(0)
    assert s.term_names == [
        "dy1[k-1]",
        "dy1[k-2]",
        "dy2[k-1]",
        "dy2[k-2]",
        "u1[k-1]",
        "u1[k-2]",
        "u2[k-1]",
        "u2[k-2]",
    ]
    assert (s.n_params, s.max_lag, s.output, s.target) == (8, 3, 0, "increment")
    p = S.paper(1)
    assert p.n_params == 45 and p.target == "level" and p.term_names[-1] == "e2[k-1]"
    custom = S(["y1[k-1] * u2[k-2]^2", "1"], output=0, target="level")
    assert custom.term_names == ["y1[k-1]*u2[k-2]^2", "1"]
    assert pickle.loads(pickle.dumps(custom)) == custom
    assert custom != s
    assert "y1[k-1]*u2[k-2]^2" in repr(custom)


@pytest.mark.parametrize(
    "terms,kw,needle",
    [
        (["q1[k-1]"], {}, "q1[k-1]"),
        (["y3[k-1]"], {}, "n_outputs"),
        (["y1[k-0]"], {}, "lag"),
        ([], {}, "terms"),
        (["y1[k-1]"], {"target": "banana"}, "target"),
        (["y1[k-1]"], {"output": 5}, "output"),
    ],
)
def test_structure_errors_name_the_problem(terms, kw, needle):
    kw.setdefault("output", 0)
    with pytest.raises(SettingError, match=None) as info:
        S(terms, **kw)
    assert needle in str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, TlfmError)


def test_regressor_values_and_shape_errors():
    s = S(["y2[k-1]", "u1[k-2]^2", "dy1[k-1]", "e1[k-1]"], output=0, target="level")
    y = np.array([[1.0, 2.0], [4.0, 8.0]])
    u = np.array([[3.0, 0.0], [5.0, 0.0]])
    e = np.array([[0.0, 0.0], [0.25, 0.0]])
    np.testing.assert_allclose(s.regressor(y, u, e), [8.0, 9.0, 3.0, 0.25])
    with pytest.raises(ShapeError, match="u_hist has 1 rows"):
        s.regressor(y, u[:1], e)
    with pytest.raises(ShapeError, match="y_hist"):
        s.regressor(y[0], u, e)
    with pytest.raises(ShapeError, match="max_lag"):
        s.regressor(y[:1], u[:1], e[:1])
    with pytest.raises(ShapeError):
        s.regressor(np.empty((0, 2)), np.empty((0, 2)), np.empty((0, 2)))
    y_nan = y.copy()
    y_nan[0, 1] = np.nan
    with pytest.raises(NonFiniteError, match="y_hist"):
        s.regressor(y_nan, u, e)
    # other dtypes and lists are converted; strings are a TypeError, not a crash
    np.testing.assert_allclose(
        s.regressor(y.astype(np.int64), u.tolist(), e.astype(np.float32)), [8.0, 9.0, 3.0, 0.25]
    )
    with pytest.raises(TypeError):
        s.regressor([["a", "b"], ["c", "d"]], u, e)
    # non-contiguous and Fortran-ordered inputs read in logical order
    yf = np.asfortranarray(y)
    np.testing.assert_allclose(s.regressor(yf, u[:, ::1], e), [8.0, 9.0, 3.0, 0.25])


def test_regressor_matrix_rows():
    s = S.increment(0)
    rng = np.random.default_rng(0)
    y, u = rng.normal(size=(20, 2)), rng.normal(size=(20, 2))
    phi, target = s.regressor_matrix(y, u)
    assert phi.shape == (20 - 3, 8) and target.shape == (17,)
    np.testing.assert_allclose(phi[0], s.regressor(y[:3], u[:3], np.zeros((3, 2))))
    np.testing.assert_allclose(target[0], y[3, 0] - y[2, 0])


# ---------------------------------------------------------------- system


def test_system_predict_and_jacobian_shapes():
    sys = _core.NarmaxSystem(structures())
    h = np.zeros((3, 2))
    yhat = sys.predict(TH, h, h, h, np.ones((5, 2)))
    assert yhat.shape == (5, 2) and np.all(np.isfinite(yhat))
    yhat2, jac = sys.predict_moves(TH, h, h, h, np.array([[1.0, 0, 0], [1.0, 0, 0]]), horizon=5)
    np.testing.assert_allclose(yhat2, yhat, rtol=1e-12)
    assert jac.shape == (5, 2, 6)
    with pytest.raises(ShapeError, match="thetas\\[1\\] has length 7, expected 8"):
        sys.predict([TH[0], TH[1][:7]], h, h, h, np.ones((5, 2)))
    with pytest.raises(SettingError, match="blocks"):
        sys.predict_moves(TH, h, h, h, np.zeros((2, 3)), horizon=5, blocks=[2, 2, 2])
    with pytest.raises(SettingError):
        _core.NarmaxSystem([S.increment(1), S.increment(0)])
    with pytest.raises(TypeError):
        _core.NarmaxSystem([1, 2])


# ---------------------------------------------------------------- RLS


def test_rls_rejects_before_mutating():
    r = _core.Rls(4, forgetting=0.99, p0=10.0)
    r.update(np.arange(4.0), 1.0)
    theta, cov, n = r.theta, r.covariance, r.n_updates
    with pytest.raises(ShapeError, match="phi has length 3, expected 4"):
        r.update(np.arange(3.0), 1.0)
    with pytest.raises(ShapeError, match="phi"):
        r.update(np.zeros((2, 2)), 1.0)
    with pytest.raises(NonFiniteError, match="phi"):
        r.update(np.array([1.0, np.nan, 0.0, 0.0]), 1.0)
    with pytest.raises(NonFiniteError, match="y"):
        r.update(np.ones(4), float("inf"))
    with pytest.raises(NonFiniteError):
        r.update(np.full(4, 1e200), 1.0)
    with pytest.raises(ShapeError):
        r.update(np.array([]), 1.0)
    with pytest.raises(TypeError):
        r.update("abcd", 1.0)
    np.testing.assert_array_equal(r.theta, theta)
    np.testing.assert_array_equal(r.covariance, cov)
    assert r.n_updates == n
    # returned arrays are copies
    r.theta[0] = 123.0
    assert r.theta[0] != 123.0


@pytest.mark.parametrize(
    "kw,needle",
    [
        ({"forgetting": 0.0}, "forgetting"),
        ({"forgetting": 1.5}, "forgetting"),
        ({"forgetting": float("nan")}, "forgetting"),
        ({"p0": -1.0}, "p0"),
        ({"p0": np.array([[1.0, 2.0], [2.0, 1.0]])}, "p0"),
        ({"trace_max": 0.0}, "trace_max"),
    ],
)
def test_rls_settings(kw, needle):
    with pytest.raises((SettingError, ShapeError)) as info:
        _core.Rls(2, **kw)
    assert needle in str(info.value)


def test_rls_defaults_and_formula():
    r = _core.Rls(2)
    assert r.forgetting == 0.998 and r.trace_max == 200.0 and r.n_params == 2
    phi = np.array([1.0, 2.0])
    eps = r.update(phi, 3.0)
    assert eps == 3.0
    p0 = 100.0 * np.eye(2)
    g = p0 @ phi / (0.998 + phi @ p0 @ phi)
    np.testing.assert_allclose(r.theta, g * 3.0, rtol=1e-14)
    np.testing.assert_allclose(r.covariance, (p0 - np.outer(g, p0 @ phi)) / 0.998, rtol=1e-12)
    assert r.predict(phi) == pytest.approx(phi @ r.theta)


def test_batch_least_squares():
    rng = np.random.default_rng(1)
    phi = rng.normal(size=(50, 3))
    theta = np.array([0.5, -1.0, 2.0])
    np.testing.assert_allclose(_core.batch_least_squares(phi, phi @ theta), theta, rtol=1e-10)
    ridge = _core.batch_least_squares(phi, phi @ theta, ridge=1.0)
    want = np.linalg.solve(phi.T @ phi + np.eye(3), phi.T @ (phi @ theta))
    np.testing.assert_allclose(ridge, want, rtol=1e-10)
    with pytest.raises(SettingError, match="ridge"):
        _core.batch_least_squares(phi, phi @ theta, ridge=-1.0)
    with pytest.raises(ShapeError, match="y"):
        _core.batch_least_squares(phi, np.ones(3))
    with pytest.raises(ShapeError):
        _core.batch_least_squares(np.empty((0, 3)), np.empty(0))


# ---------------------------------------------------------------- NAMPC


def test_nampc_solution_and_limits():
    sys = _core.NarmaxSystem(structures())
    mpc = _core.Nampc(sys, u_min=-0.2, u_max=0.2, du_max=(0.1, 0.05), gn_iterations=2)
    h = np.zeros((3, 2))
    sol = mpc.solve(TH, h, h, h, np.full((30, 2), 1.0))
    assert sol.status == "constrained"
    assert sol.du.shape == (2, 3) and sol.u.shape == (2,) and sol.predicted.shape == (30, 2)
    assert np.all(np.abs(sol.du[0]) <= 0.1 + 1e-12) and np.all(np.abs(sol.du[1]) <= 0.05 + 1e-12)
    assert np.all(np.abs(np.cumsum(sol.du, axis=1)) <= 0.2 + 1e-12)
    assert sol.iterations == 2 and np.isfinite(sol.cost)
    assert mpc.q == [1.0, 1.0] and mpc.r_u == [0.3, 0.3] and mpc.blocks == [1, 1, 1]
    u_out = np.array([[0.0, 0.0], [0.0, 0.0], [0.5, 0.0]])
    with pytest.raises(SettingError, match="u_prev"):
        mpc.solve(TH, h, u_out, h, np.zeros((30, 2)))
    with pytest.raises(ShapeError, match="reference"):
        mpc.solve(TH, h, h, h, np.zeros((29, 2)))


@pytest.mark.parametrize(
    "kw,needle",
    [
        ({"moves": 0}, "moves"),
        ({"horizon": 2, "moves": 3}, "moves"),
        ({"blocks": [10, 10, 11]}, "blocks"),
        ({"blocks": [1, 1]}, "blocks"),
        ({"q": (1.0, -1.0)}, "q[1]"),
        ({"r_u": (1.0,)}, "r_u"),
        ({"u_min": 1.0, "u_max": 0.0}, "u_min"),
        ({"du_max": 0.0}, "du_max"),
        ({"gn_iterations": 0}, "gn_iterations"),
        ({"horizon": -3}, "horizon"),
    ],
)
def test_nampc_settings(kw, needle):
    sys = _core.NarmaxSystem(structures())
    with pytest.raises((SettingError, ShapeError)) as info:
        _core.Nampc(sys, **kw)
    assert needle in str(info.value)


# ---------------------------------------------------------------- controller


def _state(c):
    return (
        [t.copy() for t in c.thetas],
        [p.copy() for p in c.covariances],
        c.counter,
        c.held_input.copy(),
    )


def _assert_same(a, b):
    for x, y in zip(a[0] + a[1], b[0] + b[1]):
        np.testing.assert_array_equal(x, y)
    assert a[2] == b[2]
    np.testing.assert_array_equal(a[3], b[3])


def test_controller_decimation_and_hold():
    c = controller(decimation=4)
    ref = np.full((30, 2), 0.1)
    outs = [c.tick(np.array([0.001 * k, 0.0]), ref) for k in range(12)]
    assert c.counter == 12 and c.decimation == 4 and c.horizon == 30
    for k in range(12):
        np.testing.assert_array_equal(outs[k], outs[4 * (k // 4)])
    assert c.last_solution is not None and c.last_solution.status in ("optimal", "constrained")
    np.testing.assert_array_equal(c.held_input, outs[-1])


def test_rejected_tick_leaves_state_unchanged():
    c = controller(decimation=1)
    ref = np.full((30, 2), 0.1)
    c.tick(np.array([0.01, 0.02]), ref)
    before = _state(c)
    bad_calls = [
        (np.array([np.nan, 0.0]), ref),
        (np.array([0.0]), ref),
        (np.zeros((1, 2)), ref),
        (np.array([0.0, 0.0]), ref[:29]),
        (np.array([0.0, 0.0]), ref.T),
        (np.array([0.0, 0.0]), np.full((30, 2), np.inf)),
        (np.array([]), ref),
    ]
    for y, r in bad_calls:
        with pytest.raises(ValueError):
            c.tick(y, r)
        _assert_same(_state(c), before)
    with pytest.raises(TypeError):
        c.tick("garbage", ref)
    with pytest.raises((TypeError, ValueError)):
        c.tick(None, ref)
    _assert_same(_state(c), before)
    # a non-physical measurement is an outlier: not fed to RLS, the tick goes on
    thetas = [t.copy() for t in c.thetas]
    u = c.tick(np.array([1e300, -1e300]), ref)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
    assert c.last_solution.status == "outlier"
    for a, b in zip(c.thetas, thetas):
        assert np.array_equal(a, b)


def test_controller_reset_set_thetas_and_settings():
    c = controller(decimation=2)
    ref = np.zeros((30, 2))
    for _ in range(5):
        c.tick(np.array([0.01, 0.0]), ref)
    th = [t.copy() for t in c.thetas]
    with pytest.raises(SettingError, match="u0"):
        c.reset(np.zeros(2), np.array([2.0, 0.0]))
    with pytest.raises(ShapeError, match="y0"):
        c.reset(np.zeros(3))
    c.reset(np.array([0.1, 0.2]), np.array([0.5, -0.5]))
    assert c.counter == 0 and c.last_solution is None
    np.testing.assert_array_equal(c.held_input, [0.5, -0.5])
    for a, b in zip(c.thetas, th):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ShapeError):
        c.set_thetas([TH[0]])
    c.set_thetas(TH, p0=[1.0, 2.0 * np.eye(8)])
    np.testing.assert_array_equal(c.thetas[1], TH[1])
    np.testing.assert_array_equal(c.covariances[1], 2.0 * np.eye(8))
    c.adapt = False
    c.tick(np.array([0.02, 0.0]), ref)
    np.testing.assert_array_equal(c.thetas[1], TH[1])
    for kw, needle in [
        ({"decimation": 0}, "decimation"),
        ({"forgetting": 0.0}, "forgetting"),
        ({"p0": [1.0]}, "p0"),
        ({"trace_max": -1.0}, "trace_max"),
    ]:
        with pytest.raises(ValueError) as info:
            controller(**kw)
        assert needle in str(info.value)
