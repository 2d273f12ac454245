"""NARMAX terms: canonical factor order, duplicate detection and the polynomial basis."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from tlfm_rs import _core
from tlfm_rs.errors import SettingError

S = _core.NarmaxStructure


def siso(terms):
    return S(terms, output=0, n_outputs=1, n_inputs=1, target="level")


def test_factor_order_does_not_matter():
    a, b = siso(["u1[k-1]*y1[k-1]"]), siso(["y1[k-1]*u1[k-1]"])
    assert a == b
    assert a.term_names == b.term_names == ["y1[k-1]*u1[k-1]"]
    assert siso(["y1[k-1]*y1[k-1]"]).term_names == ["y1[k-1]^2"]
    assert siso(["e1[k-1]*u1[k-2]*dy1[k-1]*y1[k-3]"]).term_names == [
        "y1[k-3]*dy1[k-1]*u1[k-2]*e1[k-1]"
    ]


@pytest.mark.parametrize(
    "terms",
    [
        ["y1[k-1]", "y1[k-1]"],
        ["y1[k-1]^2", "y1[k-1]*y1[k-1]"],
        ["1", "1"],
        ["u1[k-1]*y1[k-1]", "u1[k-2]", "y1[k-1]*u1[k-1]"],
    ],
)
def test_duplicate_terms_name_both(terms):
    with pytest.raises(SettingError) as err:
        siso(terms)
    msg = str(err.value)
    assert repr(terms[0]).replace("'", '"') in msg and repr(terms[-1]).replace("'", '"') in msg


def _oracle_matrix(y, u, ny, nu, degree):
    """SysIdentPy's polynomial basis built independently: products of lagged columns."""
    n = y.shape[0]
    lag = max(ny, nu)
    cols = [np.ones(n - lag)]
    names = ["1"]
    for o in range(y.shape[1]):
        for a in range(1, ny + 1):
            cols.append(y[lag - a : n - a, o])
            names.append(f"y{o + 1}[k-{a}]")
    for j in range(u.shape[1]):
        for b in range(1, nu + 1):
            cols.append(u[lag - b : n - b, j])
            names.append(f"u{j + 1}[k-{b}]")
    out = []
    for combo in itertools.combinations_with_replacement(range(len(cols)), degree):
        out.append(np.prod([cols[i] for i in combo], axis=0))
    return np.column_stack(out)


@pytest.mark.parametrize(
    ("ny", "nu", "degree", "n_outputs", "n_inputs"),
    [(2, 2, 2, 1, 1), (1, 3, 3, 1, 1), (2, 1, 1, 1, 2), (2, 2, 2, 2, 2), (3, 2, 3, 1, 1)],
)
def test_polynomial_regressor_matrix_matches_the_basis(ny, nu, degree, n_outputs, n_inputs):
    rng = np.random.default_rng(ny * 10 + nu)
    y = rng.normal(size=(60, n_outputs))
    u = rng.normal(size=(60, n_inputs))
    s = S.polynomial(0, ny=ny, nu=nu, degree=degree, n_outputs=n_outputs, n_inputs=n_inputs)
    assert s.target == "level"
    assert s.term_names[0] == "1"
    phi, target = s.regressor_matrix(y, u, start=max(ny, nu))
    want = _oracle_matrix(y, u, ny, nu, degree)
    assert phi.shape == want.shape
    np.testing.assert_allclose(phi, want, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(target, y[max(ny, nu) :, 0])


def test_polynomial_validates():
    with pytest.raises(SettingError, match="degree"):
        S.polynomial(0, ny=2, nu=2, degree=0)
    with pytest.raises(SettingError, match="MAX_DEGREE"):
        S.polynomial(0, ny=1, nu=1, degree=17)
    with pytest.raises(SettingError, match="MAX_PARAMS"):
        S.polynomial(0, ny=30, nu=30, degree=3)
    assert S.polynomial(0, ny=1, nu=1, degree=2, target="increment").target == "increment"


@pytest.mark.parametrize(("ny", "nu", "degree"), [(2, 2, 2), (1, 3, 3), (3, 1, 2)])
def test_sysidentpy_regressor_matrix_is_equal(ny, nu, degree):
    """Optional: SysIdentPy's own basis (skipped when it is not installed; its numpy pin keeps
    it out of the test extra)."""
    pytest.importorskip("sysidentpy")
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.narmax_base import build_input_output_matrix

    rng = np.random.default_rng(0)
    y = rng.normal(size=(50, 1))
    u = rng.normal(size=(50, 1))
    lagged = build_input_output_matrix(u, y, nu, ny)
    lag = max(ny, nu)
    want = Polynomial(degree=degree).fit(lagged, max_lag=lag, ylag=ny, xlag=nu)
    phi, _ = S.polynomial(0, ny=ny, nu=nu, degree=degree).regressor_matrix(y, u, start=lag)
    np.testing.assert_allclose(phi, want, rtol=1e-13, atol=1e-15)
