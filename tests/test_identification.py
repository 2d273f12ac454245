"""Tests of the identification workflow (experiment, least-squares fit, validation, model object)."""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest
from tlfm_rs import reference
from tlfm_rs.backend import kernels
from tlfm_rs.errors import SettingError
from tlfm_rs.identification import (
    DEFAULT_PAYLOAD,
    IdentifiedModel,
    excitation_signal,
    identify_model,
    run_experiment,
)
from tlfm_rs.provider import identify


def test_model_fields(model: IdentifiedModel) -> None:
    assert model.payload == DEFAULT_PAYLOAD
    assert model.decimation == 10
    assert model.tick == pytest.approx(1e-3)
    assert model.model_period == pytest.approx(0.01)
    assert len(model.structures) == len(model.thetas) == len(model.targets) == 2
    assert all(t == "increment" for t in model.targets)
    for names, theta in zip(model.structures, model.thetas):
        assert all(isinstance(n, str) for n in names)
        assert theta.shape == (len(names),)
        assert np.all(np.isfinite(theta))
    # 20 s at a 10 ms model period
    assert model.y_data.shape == model.u_data.shape == (2000, 2)


def test_held_out_experiment_predicted_one_step(model: IdentifiedModel) -> None:
    """A fresh experiment (other seed, never seen by the fit) is predicted one step ahead."""
    y, u = run_experiment(seed=7, duration=6.0)
    scale = np.abs(np.diff(y, axis=0)).max(axis=0)  # largest increment per model period
    for i, (s, theta) in enumerate(zip(model.structures_core(), model.thetas)):
        phi, target = s.regressor_matrix(y, u)
        err = np.asarray(phi) @ theta - target
        rms = float(np.sqrt(np.mean(err**2)))
        # well under 1 % of the largest increment, and under 0.01 mrad
        assert rms < 0.01 * scale[i]
        assert rms < 1e-5


def test_diagnostics(model: IdentifiedModel) -> None:
    d = model.diagnostics
    assert d["n_train"] + d["n_validation"] == model.y_data.shape[0]
    assert all(v < 0.01 for v in d["one_step_rms_mrad"])
    # 0.3 s free-run predictions on the held-out tail stay within a milliradian
    assert all(v < 1.0 for v in d["free_run_rms_mrad"])
    assert d["validation_horizon"] == 30


def test_free_run_matches_diagnostic_windows(model: IdentifiedModel) -> None:
    y, u = model.y_data, model.u_data
    lag = model.max_lag
    k = 1700
    yhat = model.free_run(y[k - lag + 1 : k + 1], u[k - lag : k], u[k : k + 30])
    assert yhat.shape == (30, 2)
    assert np.max(np.abs(yhat - y[k + 1 : k + 31])) < 1e-3


def test_deterministic_and_cached_copies() -> None:
    a = identify_model(seed=0)
    b = identify_model(seed=0)
    assert a is not b
    for ta, tb in zip(a.thetas, b.thetas):
        np.testing.assert_array_equal(ta, tb)
    a.thetas[0][:] = 0.0  # a caller's mutation must not leak into the cache
    c = identify_model(seed=0)
    np.testing.assert_array_equal(c.thetas[0], b.thetas[0])
    d = identify_model(seed=1)
    assert not np.array_equal(d.thetas[0], b.thetas[0])


def test_provider_registered() -> None:
    m = identify(payload_hint=0.457, seed=0, dt=1e-3)
    assert isinstance(m, IdentifiedModel)
    assert m.payload == 0.457


def test_pickle_and_deepcopy(model: IdentifiedModel) -> None:
    for other in (pickle.loads(pickle.dumps(model)), copy.deepcopy(model), model.copy()):
        assert other.structures == model.structures
        for ta, tb in zip(other.thetas, model.thetas):
            np.testing.assert_array_equal(ta, tb)


def test_reference_and_core_structures_agree(model: IdentifiedModel) -> None:
    core = model.structures_core()
    ref = model.structures_reference()
    assert [list(s.term_names) for s in core] == [s.term_names for s in ref]
    y, u = model.y_data[:200], model.u_data[:200]
    for sc, sr in zip(core, ref):
        pc, tc = sc.regressor_matrix(y, u)
        pr, tr = sr.regressor_matrix(y, u)
        np.testing.assert_allclose(pc, pr, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(tc, tr, rtol=1e-12, atol=1e-15)
    assert isinstance(model.system(backend="reference"), reference.NarmaxSystem)


def test_linear_part_reproduces_the_linear_model(model: IdentifiedModel) -> None:
    y, u = model.y_data[:300], model.u_data[:300]
    dy = np.diff(y, axis=0, prepend=y[:1])
    for i, s in enumerate(model.structures_core()):
        lp = model.linear_part(i)
        assert lp.other_terms == []
        assert lp.a[0] == 1.0
        np.testing.assert_allclose(lp.a, np.convolve(lp.a_increment, [1.0, -1.0]))
        assert np.all(lp.b[:, 0] == 0.0) and np.all(lp.c[i] == 0.0)
        phi, _ = s.regressor_matrix(y, u)
        start = 300 - phi.shape[0]
        pred = np.zeros(phi.shape[0])
        for n, t in enumerate(range(start, 300)):
            v = -np.dot(lp.a_increment[1:], dy[t - np.arange(1, len(lp.a_increment)), i])
            for j in range(2):
                v += np.dot(lp.b[j, 1:], u[t - np.arange(1, lp.b.shape[1]), j])
                v += np.dot(lp.c[j, 1:], dy[t - np.arange(1, lp.c.shape[1]), j])
            pred[n] = v
        np.testing.assert_allclose(pred, np.asarray(phi) @ model.thetas[i], rtol=1e-9, atol=1e-15)
    with pytest.raises(SettingError):
        model.linear_part(2)


def test_excitation_signal() -> None:
    ex = excitation_signal(2000, 0.01, seed=0)
    assert ex.shape == (2000, 2)
    # only the two levels (or zero before/after the bang-bang pulses)
    for j, amp in enumerate((0.042, 0.008)):
        assert set(np.round(np.abs(ex[:, j]) / amp, 12)) <= {0.0, 1.0}
    # both joints switch, and not in lock-step
    tail = ex[500:]
    assert np.count_nonzero(np.diff(np.sign(tail[:, 0]))) > 20
    assert np.mean(np.sign(tail[:, 0]) == np.sign(tail[:, 1])) < 0.8


def test_experiment_stays_centred(model: IdentifiedModel) -> None:
    # the centring loop keeps the arm within a few degrees of its start over the 20 s record
    assert np.max(np.abs(model.y_data)) < 0.3
    assert np.max(np.abs(model.u_data[:, 0])) < 0.3


@pytest.mark.parametrize(
    "kwargs",
    [
        {"payload_hint": -1.0},
        {"decimation": 0},
        {"ny": 0},
        {"holdout": 1.0},
        {"duration": 0.05},
        {"structure": "wiener"},
        {"ridge": -1.0},
    ],
)
def test_bad_arguments(kwargs: dict) -> None:
    with pytest.raises(SettingError):
        identify_model(**kwargs)


def test_kernels_prefers_core() -> None:
    from tlfm_rs import _core

    assert kernels() is _core
    assert kernels("core") is _core
    assert kernels("reference") is reference
    with pytest.raises(SettingError):
        kernels("fortran")


def test_sampling_field_and_default(model: IdentifiedModel) -> None:
    assert model.sampling == "point"
    with pytest.raises(SettingError):
        identify_model(sampling="median")
    with pytest.raises(SettingError):
        identify_model(noise=-1.0)


def test_mean_sampling_averages_the_period() -> None:
    # one tick per period: the average of one measurement is the measurement
    y_p, u_p = run_experiment(duration=0.5, decimation=1, sampling="point")
    y_m, u_m = run_experiment(duration=0.5, decimation=1, sampling="mean")
    np.testing.assert_array_equal(y_p, y_m)
    np.testing.assert_array_equal(u_p, u_m)
    # 10 ticks per period: white noise on the averages is sqrt(10) smaller than on points
    # (same excitation, centring loop off so the noise does not reach the torque)
    sigma = 1e-4
    stds = {}
    off = {"centring_kp": (0.0, 0.0), "centring_kd": (0.0, 0.0), "duration": 1.0}
    for sampling in ("point", "mean"):
        clean, _ = run_experiment(sampling=sampling, **off)
        noisy, _ = run_experiment(sampling=sampling, noise=sigma, noise_seed=3, **off)
        stds[sampling] = float(np.std(noisy[1:] - clean[1:]))
    assert stds["point"] == pytest.approx(sigma, rel=0.15)
    assert stds["mean"] == pytest.approx(sigma / np.sqrt(10), rel=0.15)


def test_mean_sampled_model_predicts_its_record() -> None:
    m = identify_model(sampling="mean")
    assert m.sampling == "mean"
    assert all(v < 0.01 for v in m.diagnostics["one_step_rms_mrad"])
    assert all(v < 1.0 for v in m.diagnostics["free_run_rms_mrad"])


@pytest.mark.parametrize(("name", "bad"), [
    ("payload_hint", "0.157"), ("payload_hint", -0.1), ("payload_hint", math.nan),
    ("seed", 1.5), ("seed", "1"), ("seed", -1), ("decimation", 0), ("decimation", 2.0),
    ("dt", 0.0), ("dt", 0.2), ("duration", -1.0), ("ridge", "0"), ("ny", 0),
])
def test_identify_model_names_a_bad_setting_before_it_runs(monkeypatch, name, bad):
    from tlfm_rs.identification import fit

    def no_experiment(*args, **kwargs):
        raise AssertionError("the experiment ran before the settings were checked")

    monkeypatch.setattr(fit, "run_experiment", no_experiment)
    with pytest.raises(SettingError, match=name):
        identify_model(**{name: bad})


def test_an_experiment_longer_than_600_s_is_refused_before_running():
    from tlfm_rs.identification import experiment, fit
    from tlfm_rs.identification.experiment import run_experiment

    fit._identify_cached.cache_clear()
    for call in (lambda: identify_model(duration=1e6), lambda: run_experiment(duration=601.0)):
        with pytest.raises(SettingError, match="duration must be at most 600 s"):
            call()
    assert experiment.MAX_EXPERIMENT_S == 600.0
