"""Tests of the plant parameter record."""

from __future__ import annotations

import dataclasses
import math

import pytest
from tlfm_rs.errors import SettingError
from tlfm_rs.params import PlantParams


@pytest.mark.parametrize(
    "field,value",
    [
        ("l1", 0.0),
        ("l2", -0.1),
        ("EI1", 0.0),
        ("EI2", -1.0),
        ("rho1", 0.0),
        ("rho2", math.nan),
        ("m_h2", -1.0),
        ("payload", -0.1),
        ("payload_inertia", -1e-6),
        ("J_h1", -0.01),
        ("Kt1", 0.0),
        ("damping_ratio", -0.01),
        ("hub_damping2", math.inf),
        ("l1", "abc"),
    ],
)
def test_non_physical_values_raise_naming_the_field(field, value):
    with pytest.raises(SettingError, match=field) as info:
        PlantParams(**{field: value})
    assert isinstance(info.value, ValueError)


def test_bad_elbow_model():
    with pytest.raises(ValueError, match="elbow_inertia"):
        PlantParams(elbow_inertia="sideways")


def test_quanser_preset_and_payload_scaling():
    p = PlantParams.quanser_2dsfl()
    assert p == PlantParams()
    assert p.payload == 0.157
    assert p.payload_inertia == pytest.approx(3.25e-5, rel=2e-3)
    heavy = PlantParams.quanser_2dsfl(0.457)
    assert heavy.payload_inertia == pytest.approx(9.45e-5, rel=2e-3)
    moved = p.with_payload(0.457)
    assert moved.payload == 0.457
    assert moved.payload_inertia == pytest.approx(heavy.payload_inertia, rel=1e-12)
    assert p.with_payload(0.3, inertia=1e-4).payload_inertia == 1e-4
    (m1, j1), (m2, j2) = p.tip_loads
    assert m1 == pytest.approx(1.58, abs=0.005)  # the maker's 1.578 kg at link 1's tip
    assert j1 == pytest.approx(0.0102, abs=5e-5)
    assert (m2, j2) == (p.payload, p.payload_inertia)


def test_de_luca_siciliano_preset():
    p = PlantParams.de_luca_siciliano()
    assert (p.l1, p.rho1, p.EI1, p.m_h2, p.payload, p.J_h1, p.payload_inertia) == (
        0.5,
        0.2,
        1.0,
        1.0,
        0.1,
        0.1,
        5e-4,
    )
    assert p.damping_ratio == 0.0


def test_frozen_and_zero_payload_allowed():
    p = PlantParams(payload=0.0, payload_inertia=0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.l1 = 1.0  # type: ignore[misc]
    assert p.with_payload(0.2).payload_inertia == 0.0
    assert PlantParams().with_damping(0.0).damping_ratio == 0.0
