"""The benchmark fixture ``benches/study_models.json`` holds the study's current models."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tlfm_rs import NarmaxStructure
from tlfm_rs.controllers.nampc import DEFAULT_SETTINGS
from tlfm_rs.identification import DEFAULT_PAYLOAD, identify_model

FIXTURE = Path(__file__).resolve().parent.parent / "benches" / "study_models.json"


@pytest.fixture(scope="module")
def fixture() -> dict:
    return json.loads(FIXTURE.read_text())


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
