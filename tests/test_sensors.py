"""Sensor model, identification from the measured record, and factories that never simulate."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import tlfm_rs
from tlfm_rs import Sensors, controllers, identification, plant, run_scenario
from tlfm_rs import provider as provider_module
from tlfm_rs.controllers import available, make_controller
from tlfm_rs.errors import SettingError, TlfmError
from tlfm_rs.identification import identify_model, run_experiment
from tlfm_rs.params import PlantParams


def test_sensors_validate_every_field_by_name() -> None:
    for field, bad in (("noise", -1e-4), ("noise", math.nan), ("quantization", -1.0),
                       ("quantization", (1e-4, 1e-4, 1e-4)), ("bias", math.inf),
                       ("bias", "x"), ("noise", [[1.0, 2.0]])):
        with pytest.raises(SettingError, match=field) as info:
            Sensors(**{field: bad})
        assert isinstance(info.value, TlfmError) and isinstance(info.value, ValueError)
    for bad_seed in (-1, 1.5, True):
        with pytest.raises(SettingError, match="seed"):
            Sensors(seed=bad_seed)
    s = Sensors(noise=1e-4, quantization=(1e-4, 2e-4), bias=(-1e-3, 1e-3), seed=4)
    assert s.noise == (1e-4, 1e-4) and s.quantization == (1e-4, 2e-4)
    assert pickle.loads(pickle.dumps(s)) == s and hash(s) == hash(Sensors(**s.to_dict()))
    with pytest.raises(AttributeError):
        s.noise = (0.0, 0.0)  # type: ignore[misc]


def test_presets() -> None:
    assert Sensors.ideal().is_ideal and tlfm_rs.Sensors is Sensors
    real = Sensors.realistic(seed=2)
    assert real.quantization == pytest.approx((2 * math.pi / 2**14,) * 2)
    assert real.noise == (5e-5, 5e-5) and real.bias == (0.0, 0.0) and real.seed == 2
    assert "2^14" in (Sensors.realistic.__doc__ or "")


def test_measure_quantises_biases_and_adds_noise() -> None:
    rng = np.random.default_rng(0)
    y = np.array([0.12345678, -0.5])
    q = Sensors(quantization=(1e-3, 4e-4), bias=(0.0, 3e-4)).measure(y, rng)
    np.testing.assert_allclose(q, [0.123, -0.4996], atol=1e-12)
    np.testing.assert_allclose(q / [1e-3, 4e-4], np.round(q / [1e-3, 4e-4]), atol=1e-9)
    noisy = Sensors(noise=(1e-4, 0.0), seed=1)
    draws = np.array([noisy.measure(y, noisy.generator()) for _ in range(1)])
    rng = noisy.generator()
    samples = np.array([noisy.measure(y, rng) for _ in range(4000)])
    assert samples[:, 1].std() == 0.0
    assert samples[:, 0].std() == pytest.approx(1e-4, rel=0.05)
    np.testing.assert_array_equal(draws[0], samples[0])  # same seed, same first draw
    ideal = Sensors.ideal()
    np.testing.assert_array_equal(ideal.measure(y, np.random.default_rng(0)), y)


def test_run_scenario_sensors_and_shorthand() -> None:
    pd = controllers.PdController()
    kw = {"duration": 0.2, "td": 0.1, "target": (0.2, 0.3)}
    a = run_scenario(pd, noise=1e-4, seed=3, **kw)
    b = run_scenario(pd, sensors=Sensors(noise=1e-4, seed=3), **kw)
    np.testing.assert_array_equal(a.torque, b.torque)
    assert a.scenario["sensors"] == Sensors(noise=1e-4, seed=3).to_dict()
    c = run_scenario(pd, sensors=Sensors(noise=1e-4, quantization=4e-4, seed=3), **kw)
    assert not np.array_equal(a.torque, c.torque)
    with pytest.raises(SettingError, match="not both"):
        run_scenario(pd, noise=1e-4, sensors=Sensors(), **kw)
    with pytest.raises(SettingError, match="not both"):
        run_scenario(pd, seed=2, sensors=Sensors(), **kw)
    with pytest.raises(SettingError, match="noise"):
        run_scenario(pd, noise=-1.0, **kw)
    with pytest.raises(SettingError, match="sensors"):
        run_scenario(pd, sensors={"noise": 1e-4}, **kw)


def test_controller_sees_quantised_measurements() -> None:
    seen = []

    class Spy(controllers.PdController):
        def step(self, k, y, reference):  # type: ignore[override]
            seen.append(np.array(y))
            return super().step(k, y, reference)

    step = 4e-4
    run_scenario(Spy(name="spy"), sensors=Sensors(quantization=step, bias=(1e-3, -1e-3)),
                 duration=0.2, td=0.1, target=(0.2, 0.3))
    seen_arr = np.array(seen)
    np.testing.assert_allclose(seen_arr / step, np.round(seen_arr / step), atol=1e-9)
    assert np.abs(seen_arr[0] - [1e-3, -1e-3]).max() <= step / 2 + 1e-12


def test_identification_measures_through_the_sensors() -> None:
    kw = {"duration": 0.5, "decimation": 10}
    clean, _ = run_experiment(**kw)
    meter = Sensors(noise=1e-4, quantization=4e-4, seed=5)
    y, _ = run_experiment(sensors=meter, **kw)
    np.testing.assert_allclose(y / 4e-4, np.round(y / 4e-4), atol=1e-9)
    assert 0.0 < np.abs(y - clean).max() < 1e-3
    with pytest.raises(SettingError, match="not both"):
        run_experiment(sensors=meter, noise=1e-4, **kw)
    m = identify_model(sensors=meter, duration=4.0)
    assert m.sensors == meter
    np.testing.assert_allclose(m.y_data / 4e-4, np.round(m.y_data / 4e-4), atol=1e-9)
    shorthand = identify_model(noise=1e-4, seed=5, duration=4.0)
    assert shorthand.sensors == Sensors(noise=1e-4, seed=5)


def test_comparison_identifies_under_the_scenario_sensors(monkeypatch) -> None:
    from tlfm_rs import report

    asked = []

    def provider(**kwargs):
        asked.append(kwargs)

    monkeypatch.setattr(provider_module, "_model_provider", [provider])
    meter = Sensors(noise=1e-4, quantization=4e-4, seed=2)
    kw = {"duration": 0.05, "td": 0.05, "target": (0.2, 0.3)}
    report.run_jobs([report.Job("a", "pd", {**kw, "sensors": meter}),
                     report.Job("b", "pd", {**kw, "noise": 2e-4, "seed": 1}),
                     report.Job("c", "pd", kw)], workers=1)
    assert asked[0]["sensors"] == meter and asked[0]["seed"] == 2
    assert asked[1]["sensors"] == Sensors(noise=2e-4, seed=1)
    assert "sensors" not in asked[2]


def _refuse(*args, **kwargs):
    raise AssertionError("a controller factory touched the simulator or identified a model")


def test_factories_never_simulate_or_identify(monkeypatch) -> None:
    """Every registered controller is built from the identified model alone: with the plant,
    the experiment and the identification patched to raise, it builds and then runs on a
    plant made beforehand."""
    models = {}
    for name in available():
        opts = controllers.model_options(name)
        key = repr(sorted(opts.items()))
        if key not in models:
            models[key] = identify_model(payload_hint=0.157, **opts)
    arm = plant.FlexibleArm(PlantParams.quanser_2dsfl(payload=0.157))
    monkeypatch.setattr(plant, "FlexibleArm", _refuse)
    monkeypatch.setattr(tlfm_rs, "FlexibleArm", _refuse, raising=False)
    for module in (identification, identification.experiment, identification.fit):
        monkeypatch.setattr(module, "run_experiment", _refuse)
    for module in (identification, identification.fit):
        monkeypatch.setattr(module, "identify_model", _refuse)
    monkeypatch.setattr(identification.fit, "_identify_cached", _refuse)
    monkeypatch.setattr(provider_module, "_model_provider", [_refuse])
    for name in available():
        model = models[repr(sorted(controllers.model_options(name).items()))]
        ctrl = make_controller(name, payload_hint=0.157, model=model)
        res = run_scenario(ctrl, plant=arm, payload=0.157, duration=0.3)
        assert res.metrics()["stable"], name


def test_registry_model_options_match_nampc() -> None:
    from tlfm_rs.controllers import nampc

    assert controllers.model_options("NAMPC") == nampc.MODEL_OPTIONS
    record = {"duration": controllers.IDENTIFICATION_RECORD_S}
    for name in ("stc", "nac", "pd", "pdff"):  # one shared spec: one identification
        assert controllers.model_options(name) == record


def _measure_on_arrays(sensors, y_true, rng):
    """The measurement written on numpy arrays: the oracle of the scalar fast path."""
    y = np.array(y_true, dtype=float)
    if any(sensors.bias):
        y += sensors.bias
    if any(sensors.noise):
        y += rng.normal(0.0, 1.0, 2) * np.asarray(sensors.noise)
    for i, step in enumerate(sensors.quantization):
        if step > 0.0:
            with np.errstate(over="ignore"):  # a diverged reading: inf passes through
                y[i] = step * np.round(y[i] / step)
    return y


@pytest.mark.parametrize("sensors", [
    Sensors.realistic(seed=3),
    Sensors(noise=(1e-4, 0.0), quantization=(0.0, 4e-4), bias=(1e-3, -2e-3), seed=2),
    Sensors(quantization=1e-4),
    Sensors(),
])
def test_measure_is_bit_identical_to_the_array_form(sensors):
    """Same draws, same rounding (half to even) and the same sign of a zero reading."""
    g = np.random.default_rng(11)
    fast, slow = sensors.generator("run"), sensors.generator("run")
    step = max(sensors.quantization) or 1e-4
    for i in range(20000):
        kind = i % 5
        if kind == 0:
            y = g.uniform(-4.0, 4.0, 2)
        elif kind == 1:  # exactly half-way between two steps, before the noise
            y = (np.round(g.uniform(-4.0, 4.0, 2) / step) + 0.5) * step
        elif kind == 2:  # rounds to zero from either side
            y = g.uniform(-0.5, 0.5, 2) * step
        elif kind == 3:
            y = np.array([-0.0, 0.0])
        else:  # a diverged plant: the reading passes through, as through np.round
            y = (np.array([np.nan, np.inf]) if i % 4 == 1 else np.array([-np.inf, 0.1])
                 if i % 4 == 3 else np.array([1e305, -1e308]))  # the last overflows y / step
        a = sensors.measure(y, fast)
        b = _measure_on_arrays(sensors, y, slow)
        assert a.tobytes() == b.tobytes(), (i, y, a, b)
