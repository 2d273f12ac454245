"""The benchmark fixture ``benches/study_models.json`` holds the study's current models, and the
product's current NAMPC model, settings and closed loop."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from repo_scripts import load
from tlfm_rs import NarmaxStructure
from tlfm_rs.controllers import make_controller, model_options
from tlfm_rs.controllers.nampc import DEFAULT_SETTINGS
from tlfm_rs.identification import DEFAULT_PAYLOAD, identify_model
from tlfm_rs.tuning import tuned_options

BENCHES = Path(__file__).resolve().parent.parent / "benches"
FIXTURE = BENCHES / "study_models.json"

#: the ``NampcKernel`` keyword arguments of the product's NAMPC the fixture stores (with the
#: model's ``decimation``)
PRODUCT_KERNEL_KEYS = (
    "horizon", "horizon_start", "moves", "q", "r_u", "r_du", "u_min", "u_max", "gn_iterations",
    "forgetting", "p0",
)


@pytest.fixture(scope="module")
def fixture() -> dict:
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module")
def product_model() -> Any:
    """The model the product's NAMPC runs on (``make_controller("nampc")`` is given it)."""
    return identify_model(payload_hint=DEFAULT_PAYLOAD, **model_options("nampc"))


def _pairs(value: Any) -> Any:
    """A preset value as the fixture stores it (per-joint pairs as lists; a number given for a
    per-joint weight is broadcast by the controller)."""
    return list(value) if isinstance(value, (tuple, list)) else value


def test_study_model_is_the_identified_one(fixture: dict) -> None:
    """When the identification changes, regenerate the fixture:
    ``PYTHONPATH=$PWD/python python benches/make_fixture.py``."""
    entry = fixture["models"]["study"]
    model = identify_model(payload_hint=DEFAULT_PAYLOAD)
    assert entry["structures"] == [list(s) for s in model.structures], "regenerate the fixture"
    assert entry["targets"] == list(model.targets)
    # the least-squares fit amplifies round-off of the simulated record (~1e-15) to ~1e-8
    # relative; a different model is off by far more
    for got, want in zip(entry["thetas"], model.thetas):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    assert all(len(t) == 28 for t in entry["thetas"])


def test_controller_settings_are_the_studys(fixture: dict) -> None:
    for key, value in fixture["controller"].items():
        want = DEFAULT_SETTINGS[key]
        want = list(want) if isinstance(want, tuple) else want
        assert value == want, key


def test_every_case_is_usable(fixture: dict) -> None:
    for name, case in fixture["cases"].items():
        model = fixture["models"][case["model"]]
        for i, (names, target) in enumerate(zip(model["structures"], model["targets"])):
            s = NarmaxStructure(names, output=i, target=target)
            assert s.n_params == len(model["thetas"][i])
        y = np.asarray(case["y"])
        assert y.shape == (case["ticks"], 2) and np.all(np.isfinite(y)), name
        # a tracked move: the measurements stay near the reference's range
        assert np.max(np.abs(y)) < 1.0, name
        assert sum(case["blocks"]) <= case["horizon"]


def test_product_model_is_the_identified_one(fixture: dict, product_model: Any) -> None:
    """When the identification or NAMPC's MODEL_OPTIONS change, regenerate the fixture:
    ``PYTHONPATH=$PWD/python python benches/make_fixture.py``."""
    entry = fixture["models"]["product"]
    model = product_model
    assert entry["structures"] == [list(s) for s in model.structures], "regenerate the fixture"
    assert entry["targets"] == list(model.targets)
    assert (entry["dt"], entry["decimation"], entry["tick"], entry["sampling"]) == (
        model.model_period, model.decimation, model.tick, model.sampling
    ), "regenerate the fixture"
    assert (entry["payload"], entry["seed"]) == (model.payload, model.seed)
    # the same tolerance as the study model's (round-off of the simulated record)
    for got, want in zip(entry["thetas"], model.thetas):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)


def test_product_controller_is_the_tuned_preset(fixture: dict, product_model: Any) -> None:
    """``product_controller`` is what ``make_controller("nampc")`` passes to its kernel today."""
    stored = fixture["product_controller"]
    assert set(stored) == {*PRODUCT_KERNEL_KEYS, "decimation"}
    ctrl = make_controller("nampc", model=product_model)
    kernel = {**ctrl.settings, **ctrl.rls_settings}
    want = {k: _pairs(kernel[k]) for k in PRODUCT_KERNEL_KEYS}
    want["decimation"] = ctrl.decimation
    assert stored == want, "regenerate the fixture"
    # the kernel settings the fixture leaves out are the kernel's defaults (the benches assume so)
    assert kernel["blocks"] is None and kernel["trace_max"] is None and kernel["adapt"] is True
    assert kernel["du_max"] == (math.inf, math.inf)
    # and straight from the preset: every kernel setting it names is the stored one
    preset = tuned_options("nampc")
    assert preset, "the nampc preset is gone"
    for key, value in preset.items():
        if key in PRODUCT_KERNEL_KEYS:
            value = _pairs(value)
            if key in ("q", "r_u", "r_du", "u_min", "u_max") and not isinstance(value, list):
                value = [value, value]
            assert stored[key] == value, key
    # the Python-side gate: not a kernel setting, recorded in the product case's switches
    assert "dead_zone" not in stored


def test_product_case_is_usable(fixture: dict) -> None:
    settings = fixture["product_controller"]
    assert fixture["product_cases"], "no product case"
    for name, case in fixture["product_cases"].items():
        assert case["controller"] == "product_controller", name
        model = fixture["models"][case["model"]]
        assert model["decimation"] == settings["decimation"], name
        assert case["horizon"] == settings["horizon"], name
        assert case["blocks"] == [1] * settings["moves"], name
        assert settings["horizon_start"] <= case["horizon"], name
        y, u = np.asarray(case["y"]), np.asarray(case["u"])
        n = case["ticks"]
        assert y.shape == (n, 2) and u.shape == (n, 2) and len(case["adapt"]) == n, name
        assert all(isinstance(a, bool) for a in case["adapt"]), name
        assert np.all(np.isfinite(y)) and np.max(np.abs(y)) < 1.0, name
        assert np.all(np.abs(u) <= np.asarray(settings["u_max"])), name


def test_product_case_is_todays_product_loop(fixture: dict, product_model: Any) -> None:
    """The recorded case is what the product's loop gives today (plant, runner, controller);
    ``benches/make_fixture.py`` records it and checks the benches' replay against it."""
    make_fixture = load("benches/make_fixture.py")
    case = fixture["product_cases"][make_fixture.PRODUCT_CASE]
    now = make_fixture.record_product(product_model, fixture["product_controller"])
    assert now["ticks"] == case["ticks"], "regenerate the fixture"
    assert now["adapt"] == case["adapt"], "regenerate the fixture"
    # rounding (1e-10) and the fit's round-off (thetas ~1e-8 relative) only
    np.testing.assert_allclose(now["y"], case["y"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(now["u"], case["u"], rtol=0, atol=1e-6)
