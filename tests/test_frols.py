"""FROLS structure selection and extended least squares: oracle tests on known systems."""

from __future__ import annotations

import numpy as np
import pytest
from tlfm_rs import frols as fr
from tlfm_rs.errors import SettingError


def _narx_record(n: int = 1000, sigma: float = 0.02, seed: int = 0):
    """y(k) = 0.2 y(k-1) + 0.1 y(k-1) u(k-1) + 0.9 u(k-2) + e(k), u ~ U(-1, 1)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.0, 1.0, n)
    e = sigma * rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 0.2 * y[k - 1] + 0.1 * y[k - 1] * u[k - 1] + 0.9 * u[k - 2] + e[k]
    return y[:, None], u[:, None]


TRUE = {"y1[k-1]": 0.2, "y1[k-1]*u1[k-1]": 0.1, "u1[k-2]": 0.9}


@pytest.mark.parametrize("criterion", ["bic", "validation"])
def test_frols_recovers_the_exact_terms_and_parameters(criterion: str) -> None:
    y, u = _narx_record()
    cand, noise = fr.candidate_terms(0, n_outputs=1, n_inputs=1, target="level", ny=2, nu=2)
    assert len(cand) == 15 and not noise  # 1 + 4 linear + 10 degree-2 products
    res = fr.frols(y, u, output=0, candidates=cand, target="level", criterion=criterion)
    assert sorted(res.terms) == sorted(TRUE)
    # stated tolerance: every parameter within 0.01 of the truth (noise std 0.02, N = 1000)
    for term, value in zip(res.terms, res.theta):
        assert value == pytest.approx(TRUE[term], abs=0.01), term
    assert res.terms[0] == "u1[k-2]"  # by far the largest error-reduction ratio
    assert all(a >= 0 for a in res.err) and 0.99 < sum(res.err) <= 1.0
    assert res.criterion == criterion and len(res.criterion_values) >= 3
    d = res.to_dict()
    assert d["terms"] == res.terms and d["n_candidates"] == 15


def test_aic_keeps_the_true_terms_first() -> None:
    """AIC penalises size less than BIC: it may add spurious terms, but after the true ones."""
    y, u = _narx_record()
    cand, _ = fr.candidate_terms(0, n_outputs=1, n_inputs=1, target="level", ny=2, nu=2)
    res = fr.frols(y, u, output=0, candidates=cand, target="level", criterion="aic")
    assert sorted(res.terms[:3]) == sorted(TRUE)


def test_frols_terms_plug_into_the_kernel_with_the_same_regressors() -> None:
    from tlfm_rs import _core

    y, u = _narx_record(n=200)
    cand, _ = fr.candidate_terms(0, n_outputs=1, n_inputs=1, target="level", ny=2, nu=2,
                                 constant=False)
    s = _core.NarmaxStructure(cand, output=0, n_outputs=1, n_inputs=1, target="level")
    phi_k, tgt_k = s.regressor_matrix(y, u)
    phi, tgt = fr.regressors(cand, y, u, output=0, target="level")
    np.testing.assert_allclose(phi, phi_k, rtol=1e-14, atol=0)
    np.testing.assert_allclose(tgt, tgt_k, rtol=1e-14, atol=0)
    cand2, noise2 = fr.candidate_terms(1, n_outputs=2, n_inputs=2, target="increment", ny=2,
                                       nu=1, ne=2)
    yy = np.column_stack([y[:, 0], np.cumsum(y[:, 0])])
    uu = np.column_stack([u[:, 0], u[::-1, 0]])
    ee = np.random.default_rng(1).standard_normal(yy.shape)
    terms = [t for t in cand2 + noise2 if t != "1"]
    s2 = _core.NarmaxStructure(terms, output=1, n_outputs=2, n_inputs=2, target="increment")
    start = int(s2.max_lag)
    phi_k, tgt_k = s2.regressor_matrix(yy, uu, ee)
    phi, tgt = fr.regressors(terms, yy, uu, ee, output=1, target="increment", start=start)
    np.testing.assert_allclose(phi, phi_k, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(tgt, tgt_k, rtol=1e-12, atol=1e-15)


def _armax_record(n: int = 4000, seed: int = 0):
    """y(k) = 0.5 y(k-1) + u(k-1) + e(k) + 0.8 e(k-1): coloured (MA) equation noise."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = 0.5 * rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.5 * y[k - 1] + u[k - 1] + e[k] + 0.8 * e[k - 1]
    return y[:, None], u[:, None]


def test_els_removes_the_bias_of_plain_ls_under_ma_noise() -> None:
    y, u = _armax_record()
    plain, _, passes0 = fr.extended_least_squares(["y1[k-1]", "u1[k-1]"], y, u, output=0)
    assert passes0 == 0
    # plain LS: y(k-1) correlates with e(k-1), so the AR coefficient is biased (about 0.66)
    assert abs(plain[0] - 0.5) > 0.1
    theta, resid, passes = fr.extended_least_squares(
        ["y1[k-1]", "u1[k-1]", "e1[k-1]"], y, u, output=0)
    assert 1 < passes < 30
    np.testing.assert_allclose(theta, [0.5, 1.0, 0.8], atol=0.03)
    assert np.std(resid[1:]) == pytest.approx(0.5, rel=0.05)  # the white innovation
    # FROLS with noise candidates picks the MA term and ELS fits it
    cand, noise = fr.candidate_terms(0, n_outputs=1, n_inputs=1, target="level", ny=2, nu=2,
                                     ne=2, degree=1, constant=False)
    res = fr.frols(y, u, output=0, candidates=cand, noise_candidates=noise, target="level")
    assert "e1[k-1]" in res.noise_terms and res.els_iterations > 1
    got = dict(zip(res.terms, res.theta))
    assert got["y1[k-1]"] == pytest.approx(0.5, abs=0.05)
    assert got["e1[k-1]"] == pytest.approx(0.8, abs=0.05)


def test_rank_deficient_candidates_are_dropped_and_named() -> None:
    y, u = _narx_record(n=400)
    u2 = np.column_stack([u[:, 0], 2.0 * u[:, 0]])  # input 2 is input 1 scaled: dependent
    cand, _ = fr.candidate_terms(0, n_outputs=1, n_inputs=2, target="level", ny=1, nu=2,
                                 degree=1)
    res = fr.frols(y, u2, output=0, candidates=cand, target="level", max_terms=len(cand))
    assert "u2[k-2]" in res.dropped or "u1[k-2]" in res.dropped
    assert not ({"u1[k-2]", "u2[k-2]"} <= set(res.terms))
    assert set(res.dropped).isdisjoint(res.terms)


def test_bad_settings() -> None:
    y, u = _narx_record(n=100)
    with pytest.raises(SettingError, match="criterion"):
        fr.frols(y, u, output=0, candidates=["y1[k-1]"], criterion="cp")
    with pytest.raises(SettingError, match="e terms"):
        fr.frols(y, u, output=0, candidates=["e1[k-1]"])
    with pytest.raises(SettingError, match="term"):
        fr.regressors(["z1[k-1]"], y, u, output=0)
    with pytest.raises(SettingError, match="ny"):
        fr.candidate_terms(0, ny=-1)


@pytest.mark.slow
def test_identify_model_with_frols_and_els_records_the_selection() -> None:
    from tlfm_rs.identification import identify_model

    kw = {"payload_hint": 0.157, "duration": 8.0, "decimation": 20, "sampling": "mean",
          "ny": 3, "nu": 3}
    m = identify_model(method="frols", ne=1, **kw)
    assert m.diagnostics["method"] == "frols" and len(m.diagnostics["frols"]) == 2
    for i, d in enumerate(m.diagnostics["frols"]):
        assert d["terms"] == m.structures[i] and len(d["err"]) == len(d["terms"])
        assert d["criterion"] == "bic" and d["n_candidates"] > 50
        assert 0.5 < d["err_total"] <= 1.0 + 1e-9
    assert m.system().max_lag >= 1  # the selected terms build in the kernel
    assert np.all(np.isfinite(m.diagnostics["free_run_rms_mrad"]))
    els = identify_model(method="els", ne=2, **kw)
    assert els.structures[0][-2:] == ["e1[k-1]", "e1[k-2]"]
    assert els.structures[1][-2:] == ["e2[k-1]", "e2[k-2]"]
    assert len(els.diagnostics["els_iterations"]) == 2
    with pytest.raises(SettingError, match="method"):
        identify_model(method="narmax", **kw)
    with pytest.raises(SettingError, match="ne"):
        identify_model(method="els", **kw)
    with pytest.raises(SettingError, match="criterion"):
        identify_model(method="frols", criterion="cp", **kw)
