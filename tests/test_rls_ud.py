"""The UD-factorised RLS: P stays symmetric positive definite by construction.

Oracles: the textbook covariance update on well-conditioned data (to 1e-10), the numpy twin
(same algorithm), exact recovery on consistent data, and the two failures the textbook form had
(a large constant regressor; column scales 1e-8..1e8 with forgetting 0.9), where every update
must now be accepted.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tlfm_rs import _core
from tlfm_rs.errors import NonFiniteError
from tlfm_rs.reference import rls as ref

PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
IMPLS = [pytest.param(_core.Rls, id="rust"), pytest.param(ref.Rls, id="numpy")]


def textbook(p, theta, phi, y, lam, trace_max):
    """One update in covariance form (the formulas of docs/core-spec.md)."""
    eps = y - phi @ theta
    h = p @ phi
    denom = lam + phi @ h
    theta = theta + h / denom * eps
    p = (p - np.outer(h, h) / denom) / lam
    p = 0.5 * (p + p.T)
    if np.trace(p) > trace_max:
        p = p * (trace_max / np.trace(p))
    return p, theta


def assert_spd_factors(rls):
    u, d = rls.factors
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(d))
    assert np.all(d > 0.0), d
    assert np.array_equal(np.triu(u), u) and np.all(np.diag(u) == 1.0)
    p = rls.covariance
    assert np.array_equal(p, p.T)
    np.testing.assert_allclose(p, (u * d) @ u.T, rtol=1e-12, atol=0)


@pytest.mark.parametrize("cls", IMPLS)
@pytest.mark.parametrize(
    ("n", "lam", "p0", "trace_max"),
    [(3, 1.0, 10.0, None), (28, 0.998, 100.0, None), (8, 0.95, 1.0, 2.0)],
)
def test_agrees_with_the_textbook_update(cls, n, lam, p0, trace_max):
    rng = np.random.default_rng(n)
    rls = cls(n, forgetting=lam, p0=p0, trace_max=trace_max)
    bound = rls.trace_max
    p, theta = p0 * np.eye(n), np.zeros(n)
    for _ in range(200):
        phi, y = rng.uniform(-1, 1, size=n), float(rng.uniform(-1, 1))
        rls.update(phi, y)
        p, theta = textbook(p, theta, phi, y, lam, bound)
        np.testing.assert_allclose(rls.theta, theta, rtol=0, atol=1e-10 * (1 + np.abs(theta).max()))
        np.testing.assert_allclose(rls.covariance, p, rtol=0, atol=1e-10 * np.abs(p).max())


@pytest.mark.parametrize("cls", IMPLS)
def test_large_constant_regressor_is_never_refused(cls):
    # the textbook form lost definiteness here and refused every update from the 6th on
    rls = cls(28)
    phi = 1e6 * np.ones(28)
    for k in range(300):
        rls.update(phi, 1.0 + 1e-3 * (k % 5))
    assert rls.n_updates == 300
    assert_spd_factors(rls)
    assert 0.0 < np.trace(rls.covariance) <= rls.trace_max * (1 + 1e-12)


def test_column_scales_1e_minus_8_to_1e8_with_forgetting_0_9():
    # before: 19,960 of 20,000 updates refused and trace(P) = -3.3e8 at the end
    n = 28
    scales = np.logspace(-8, 8, n)
    rng = np.random.default_rng(0)
    truth = rng.normal(size=n) / scales
    rust = _core.Rls(n, forgetting=0.9)
    twin = ref.Rls(n, forgetting=0.9)
    for k in range(20_000):
        phi = scales * rng.normal(size=n)
        rust.update(phi, float(phi @ truth))
        if k < 1000:
            twin.update(phi, float(phi @ truth))
    assert rust.n_updates == 20_000 and twin.n_updates == 1000
    assert_spd_factors(rust)
    assert_spd_factors(twin)
    assert 0.0 < np.trace(rust.covariance) <= rust.trace_max * (1 + 1e-12)


@PROPERTY
@given(
    n=st.integers(1, 8),
    lam=st.floats(0.5, 1.0),
    log_scales=st.lists(st.floats(-8.0, 8.0), min_size=8, max_size=8),
    seed=st.integers(0, 2**32 - 1),
)
def test_any_scaling_is_accepted_and_converges(n, lam, log_scales, seed):
    """Column scales 1e-8..1e8, forgetting 0.5..1: nothing refused, P SPD, theta converges."""
    scales = 10.0 ** np.array(log_scales[:n])
    rng = np.random.default_rng(seed)
    truth = rng.normal(size=n) / scales
    # a prior matched to the column scales (what a user with scaled data would choose); the
    # default scalar p0 must also be accepted on every update
    p0 = np.diag(1e8 / scales**2)
    rust = _core.Rls(n, forgetting=lam, p0=p0)
    twin = ref.Rls(n, forgetting=lam, p0=p0)
    plain = _core.Rls(n, forgetting=lam)
    for _ in range(60):
        phi = scales * rng.normal(size=n)
        y = float(phi @ truth)
        rust.update(phi, y)
        twin.update(phi, y)
        plain.update(phi, y)
    for rls in (rust, twin, plain):
        assert rls.n_updates == 60
        assert_spd_factors(rls)
    for rls in (rust, twin):
        # every column's parameter recovered relative to its own scale
        np.testing.assert_allclose(rls.theta * scales, truth * scales, rtol=0, atol=1e-6)
    # the two implementations run the same algorithm
    np.testing.assert_allclose(rust.factors[1], twin.factors[1], rtol=1e-6)


@PROPERTY
@given(
    n=st.integers(1, 10),
    lam=st.floats(0.9, 1.0),
    steps=st.integers(1, 80),
    seed=st.integers(0, 2**32 - 1),
)
def test_rust_and_numpy_factors_match(n, lam, steps, seed):
    rng = np.random.default_rng(seed)
    rust, twin = _core.Rls(n, forgetting=lam, p0=10.0), ref.Rls(n, forgetting=lam, p0=10.0)
    for _ in range(steps):
        phi, y = rng.normal(size=n), float(rng.normal())
        assert rust.update(phi, y) == pytest.approx(twin.update(phi, y), rel=1e-9, abs=1e-9)
    (ur, dr), (ut, dt) = rust.factors, twin.factors
    np.testing.assert_allclose(dr, dt, rtol=1e-9)
    np.testing.assert_allclose(ur, ut, rtol=0, atol=1e-9 * (1 + np.abs(ut).max()))
    np.testing.assert_allclose(rust.theta, twin.theta, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("cls", IMPLS)
def test_overflow_is_refused_atomically(cls):
    rls = cls(3)
    rls.update(np.array([1.0, 2.0, 3.0]), 1.0)
    before = (rls.theta, *rls.factors, rls.n_updates)
    with pytest.raises(NonFiniteError):
        rls.update(np.full(3, 1e200), 1.0)
    after = (rls.theta, *rls.factors, rls.n_updates)
    for a, b in zip(before, after):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("cls", IMPLS)
def test_from_factors_continues_bit_identically(cls):
    rng = np.random.default_rng(2)
    rls = cls(5, forgetting=0.97, p0=3.0)
    for _ in range(15):
        rls.update(rng.normal(size=5), float(rng.normal()))
    u, d = rls.factors
    copy = cls.from_factors(
        rls.theta, u, d, forgetting=rls.forgetting, trace_max=rls.trace_max, n_updates=15
    )
    assert copy.n_updates == 15
    phi = rng.normal(size=5)
    assert copy.update(phi, 0.2) == rls.update(phi, 0.2)
    assert np.array_equal(copy.theta, rls.theta)
    assert np.array_equal(copy.covariance, rls.covariance)
    with pytest.raises(ValueError):
        cls.from_factors(rls.theta, u, -d, forgetting=0.97, trace_max=15.0)
    with pytest.raises(ValueError):
        cls.from_factors(rls.theta, u.T, d, forgetting=0.97, trace_max=15.0)
