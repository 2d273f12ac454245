"""Tests of the Diophantine solver and the STC PID tuning formulas."""

from __future__ import annotations

import numpy as np
import pytest
from tlfm_rs.diophantine import (
    DELTA,
    PidGains,
    pid_gains,
    pid_polynomial,
    poly_add,
    poly_mul,
    poly_trim,
    solve_diophantine,
    stc_diophantine,
)
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError, SolverError


def _check_identity(a, b, c, x, y, atol=1e-9):
    lhs = poly_add(poly_mul(a, x), poly_mul(b, y))
    n = max(lhs.size, len(c))
    lhs = np.pad(lhs, (0, n - lhs.size))
    rhs = np.pad(np.asarray(c, float), (0, n - len(c)))
    np.testing.assert_allclose(lhs, rhs, atol=atol)


def test_hand_solved_delay_case():
    # (1 - 0.5 z^-1) E + z^-1 F = 1 with deg E = 0 -> E = 1, F = 0.5.
    x, y = solve_diophantine([1.0, -0.5], [0.0, 1.0], [1.0])
    np.testing.assert_allclose(x, [1.0])
    np.testing.assert_allclose(y, [0.5])


def test_hand_solved_two_step_prediction():
    # A = 1 - a z^-1, d = 2: 1 = A E + z^-2 F, E = 1 + a z^-1, F = a^2.
    a = 0.7
    x, y = solve_diophantine([1.0, -a], [0.0, 0.0, 1.0], [1.0])
    np.testing.assert_allclose(x, [1.0, a])
    np.testing.assert_allclose(y, [a * a])


def test_hand_solved_bezout_of_linear_factors():
    # (1 + z^-1) X + (1 - z^-1) Y = 2: X = Y = 1.
    x, y = solve_diophantine([1.0, 1.0], [1.0, -1.0], [2.0])
    np.testing.assert_allclose(x, [1.0])
    np.testing.assert_allclose(y, [1.0])


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("minimal", ["x", "y"])
def test_random_coprime_pairs_satisfy_identity_and_degree_bounds(seed, minimal):
    rng = np.random.default_rng(seed)
    na, nb, nc = rng.integers(1, 5, size=3)
    nc = int(rng.integers(0, na + nb + 3))
    a = rng.normal(size=na + 1)
    b = rng.normal(size=nb + 1)
    c = rng.normal(size=nc + 1)
    x, y = solve_diophantine(a, b, c, minimal=minimal)
    _check_identity(a, b, c, x, y, atol=1e-7)
    if minimal == "x":
        assert x.size == nb  # deg X <= nb - 1
        assert y.size == max(na - 1, nc - nb) + 1
    else:
        assert y.size == na
        assert x.size == max(nb - 1, nc - na) + 1


def test_minimal_solution_is_unique_among_bounded_degrees():
    rng = np.random.default_rng(3)
    a, b, c = rng.normal(size=3), rng.normal(size=4), rng.normal(size=5)
    x, y = solve_diophantine(a, b, c)
    # Any other solution is (x + b t, y - a t); with t != 0 it breaks the bound deg X < deg B.
    t = np.array([0.3])
    x2, y2 = poly_add(x, poly_mul(b, t)), poly_add(y, -poly_mul(a, t))
    _check_identity(a, b, c, x2, y2)
    assert poly_trim(x2).size > b.size - 1


def test_common_factor_raises_solver_error():
    g = [1.0, -0.4]
    a = poly_mul(g, [1.0, 0.3])
    b = poly_mul(g, [2.0, 1.0, 0.5])
    with pytest.raises(SolverError, match="common factor"):
        solve_diophantine(a, b, [1.0])


def test_shared_delay_is_a_common_factor():
    with pytest.raises(SolverError, match="common factor"):
        solve_diophantine([0.0, 1.0, 0.2], [0.0, 0.0, 1.0], [1.0])


def test_trailing_zeros_do_not_change_the_degree():
    x1, y1 = solve_diophantine([1.0, -0.5, 0.0, 0.0], [0.0, 1.0], [1.0, 0.2])
    x2, y2 = solve_diophantine([1.0, -0.5], [0.0, 1.0], [1.0, 0.2])
    np.testing.assert_allclose(x1, x2)
    np.testing.assert_allclose(y1, y2)


def test_constant_b_gives_zero_x():
    x, y = solve_diophantine([1.0, 2.0], [4.0], [2.0, 1.0])
    assert x.size == 0
    np.testing.assert_allclose(y, [0.5, 0.25])


def test_bad_inputs():
    with pytest.raises(ShapeError):
        solve_diophantine([], [1.0], [1.0])
    with pytest.raises(ShapeError):
        solve_diophantine([[1.0, 2.0]], [1.0], [1.0])
    with pytest.raises(NonFiniteError):
        solve_diophantine([1.0, np.nan], [0.0, 1.0], [1.0])
    with pytest.raises(SolverError):
        solve_diophantine([0.0], [0.0, 1.0], [1.0])
    with pytest.raises(SolverError, match="constants"):
        solve_diophantine([2.0], [3.0], [1.0])
    with pytest.raises(SettingError, match="minimal"):
        solve_diophantine([1.0, 1.0], [0.0, 1.0], [1.0], minimal="z")


@pytest.mark.parametrize("d", [1, 2, 3])
def test_stc_form_identity_and_degrees(d):
    a = np.array([1.0, -1.6, 0.64])
    p = np.array([1.0, -1.2, 0.36])
    e, f = stc_diophantine(a, p, d=d)
    assert e.size == d
    assert f.size == 3  # f0, f1, f2 for deg A = 2
    delay = np.zeros(d + 1)
    delay[-1] = 1.0
    _check_identity(poly_mul(DELTA, a), delay, p, e, f)
    assert e[0] == pytest.approx(1.0)  # monic P


def test_stc_d1_closed_form():
    # d = 1, E = 1: F = z (P - Δ A) -> f_i = p_{i+1} - (ΔA)_{i+1}.
    a1, a2 = -1.5, 0.7
    p1, p2 = -0.8, 0.16
    e, f = stc_diophantine([1.0, a1, a2], [1.0, p1, p2], d=1)
    np.testing.assert_allclose(e, [1.0])
    np.testing.assert_allclose(f, [p1 - (a1 - 1), p2 - (a2 - a1), a2])


def test_stc_bad_delay():
    for d in (0, -1, 1.5, True):
        with pytest.raises(SettingError, match="d must"):
            stc_diophantine([1.0, -0.5], [1.0], d=d)


def test_pid_gains_round_trip():
    t = 1e-2
    f = np.array([3.0, -4.5, 1.7])
    v = 2.5
    gains = pid_gains(f, t=t, v=v)
    np.testing.assert_allclose(gains.polynomial(), f / v, rtol=1e-12)
    # formulas of eqs. 59-61
    assert gains.k == pytest.approx(-(f[1] + 2 * f[2]) / v)
    assert gains.t_i == pytest.approx(-(f[1] + 2 * f[2]) / f.sum() * t)
    assert gains.t_d == pytest.approx(-f[2] / (f[1] + 2 * f[2]) * t)


def test_pid_gains_v_from_e_b_lambda():
    f = [2.0, -3.0, 1.2]
    g1 = pid_gains(f, t=1e-3, e=[1.0, 0.5], b=[0.2, 0.1], lam=0.05)
    g2 = pid_gains(f, t=1e-3, v=1.5 * 0.3 + 0.05)
    assert g1.k == pytest.approx(g2.k)
    assert g1.t_i == pytest.approx(g2.t_i)
    assert g1.t_d == pytest.approx(g2.t_d)


def test_pid_polynomial_matches_eq46_difference_form():
    k, t_i, t_d, t = 1.3, 0.4, 0.02, 1e-2
    l0, l1, l2 = pid_polynomial(k, t_i, t_d, t)
    assert l0 == pytest.approx(k * (1 + t / t_i + t_d / t))
    assert l1 == pytest.approx(-k * (1 + 2 * t_d / t))
    assert l2 == pytest.approx(k * t_d / t)
    g = pid_gains([l0, l1, l2], t=t, v=1.0)
    assert g == PidGains(k=pytest.approx(k), t_i=pytest.approx(t_i), t_d=pytest.approx(t_d), t=t)


def test_pid_without_integral_action():
    f = [1.0, -1.5, 0.5]  # sum 0
    g = pid_gains(f, t=1e-3, v=1.0)
    assert np.isinf(g.t_i)
    np.testing.assert_allclose(g.polynomial(), f)


def test_pid_degenerate_cases():
    with pytest.raises(SolverError, match="f1 \\+ 2 f2"):
        pid_gains([1.0, -2.0, 1.0], t=1e-3, v=1.0)
    with pytest.raises(SolverError, match="v ="):
        pid_gains([1.0, -1.0, 0.2], t=1e-3, e=[1.0], b=[1.0], lam=-1.0)
    with pytest.raises(ShapeError):
        pid_gains([1.0, -1.0, 0.2, 0.1], t=1e-3)
    with pytest.raises(SettingError):
        pid_gains([1.0, -1.0, 0.2], t=0.0)


# --------------------------------------------------------------------------------------------
# FixedDegreeDiophantine: the preallocated per-sample solve must equal the general one exactly
# --------------------------------------------------------------------------------------------


def _outcome(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - the exception type is the outcome compared
        return type(exc)


def _assert_same(general, fast):
    if isinstance(general, type) or isinstance(fast, type):
        assert general == fast
        return
    for g, f in zip(general, fast):
        assert g.shape == f.shape
        assert np.array_equal(g, f)  # bit for bit, not approximately


@pytest.mark.parametrize("minimal", ["x", "y"])
def test_fixed_degree_solver_equals_general_solver_bit_for_bit(minimal):
    from tlfm_rs.diophantine import FixedDegreeDiophantine

    rng = np.random.default_rng(42)
    for _ in range(300):
        na, nb = (int(v) for v in rng.integers(0, 5, size=2))
        nc = int(rng.integers(0, na + nb + 3))
        solver = FixedDegreeDiophantine(na, nb, nc, minimal=minimal)
        scale = rng.choice([1e-3, 1.0, 1e3], size=3)
        a = rng.normal(size=na + 1) * scale[0]
        b = rng.normal(size=nb + 1) * scale[1]
        c = rng.normal(size=nc + 1) * scale[2]
        if rng.random() < 0.3:
            b[0] = 0.0  # a delay, as in the STC's B
        general = _outcome(solve_diophantine, a, b, c, minimal=minimal)
        _assert_same(general, _outcome(solver.solve, a, b, c))
        _assert_same(general, _outcome(solver.solve, list(a), list(b), list(c)))


def test_fixed_degree_solver_the_stc_case_at_random_coefficients():
    # ΔA = Δ²(1 − α z⁻¹) of degree 3, B = b1 z⁻¹ + b2 z⁻² and a degree-4 P, as the STC solves it
    from tlfm_rs.diophantine import FixedDegreeDiophantine

    rng = np.random.default_rng(7)
    solver = FixedDegreeDiophantine(3, 2, 4, minimal="y")
    p = np.poly([0.93, 0.95, 0.9 + 0.05j, 0.9 - 0.05j]).real
    for _ in range(200):
        alpha = rng.uniform(-0.99, 0.99)
        da = poly_mul(DELTA, poly_mul(DELTA, [1.0, -alpha]))
        b = np.array([0.0, *rng.normal(size=2) * 10.0 ** rng.uniform(-5, 0)])
        general = solve_diophantine(da, b, p, minimal="y")
        fast = solver.solve(da, b, p)
        _assert_same(general, fast)
        _check_identity(da, b, p, *fast, atol=1e-6)
        pairs = solver.solve_many([da, da], [b, 2 * b], [p, p])
        _assert_same(general, pairs[0])
        _assert_same(solve_diophantine(da, 2 * b, p, minimal="y"), pairs[1])


def test_fixed_degree_solver_hands_other_degrees_to_the_general_solver():
    from tlfm_rs.diophantine import FixedDegreeDiophantine

    solver = FixedDegreeDiophantine(3, 2, 4, minimal="y")
    p = [1.0, -3.0, 3.4, -1.7, 0.3]
    # α = 0: ΔA loses a degree; a trailing zero on B; both as solve_diophantine answers them
    cases = (([1.0, -2.0, 1.0, 0.0], [0.0, 1e-3, 2e-3]), ([1.0, -2.9, 2.8, -0.9], [0, 1e-3, 0]))
    for da, b in cases:
        _assert_same(
            _outcome(solve_diophantine, da, b, p, minimal="y"),
            _outcome(solver.solve, da, b, p),
        )
    with pytest.raises(NonFiniteError):
        solver.solve([1.0, -2.9, 2.8, -0.9], [0.0, np.nan, 1e-3], p)


def test_fixed_degree_solver_detects_a_common_factor_like_the_general_solver():
    from tlfm_rs.diophantine import FixedDegreeDiophantine

    # B(1) = 0: B shares the factor Δ with ΔA
    solver = FixedDegreeDiophantine(3, 2, 4, minimal="y")
    da = poly_mul(DELTA, poly_mul(DELTA, [1.0, -0.5]))
    b = [0.0, 1e-3, -1e-3]
    p = [1.0, -3.0, 3.4, -1.7, 0.3]
    with pytest.raises(SolverError):
        solve_diophantine(da, b, p, minimal="y")
    with pytest.raises(SolverError):
        solver.solve(da, b, p)
    with pytest.raises(SolverError):  # the singular equation second in a batch
        solver.solve_many([da, da], [[0.0, 1e-3, 2e-3], b], [p, p])


def test_fixed_degree_solver_settings():
    from tlfm_rs.diophantine import FixedDegreeDiophantine

    with pytest.raises(SettingError):
        FixedDegreeDiophantine(-1, 2, 3)
    with pytest.raises(SettingError):
        FixedDegreeDiophantine(1, 2, 3, minimal="z")  # type: ignore[arg-type]
    with pytest.raises(ShapeError):
        FixedDegreeDiophantine(1, 1, 0).solve_many([[1.0, 1.0]], [], [[2.0]])
    # constant B: no fast path, the general solver's X = 0 solution
    x, y = FixedDegreeDiophantine(1, 0, 1).solve([1.0, 0.5], [2.0], [1.0, 1.0])
    assert x.size == 0
    np.testing.assert_allclose(y, [0.5, 0.5])
