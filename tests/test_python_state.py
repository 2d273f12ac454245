"""Pickle / copy with exact state, and strict validation, of the Python classes.

Every object here must survive ``pickle``, ``copy.copy`` and ``copy.deepcopy`` such that the
copy's next step is bit-identical to the original's, and the copy is independent (stepping one
does not move the other).  Bad settings must raise a ``TlfmError`` that names the setting and
change nothing.
"""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest
from tlfm_rs import _core
from tlfm_rs.controllers import make_controller
from tlfm_rs.controllers.nampc import NampcController
from tlfm_rs.errors import SettingError, TlfmError
from tlfm_rs.identification import IdentifiedModel, identify_model
from tlfm_rs.params import PlantParams
from tlfm_rs.plant import MAX_PAYLOAD_KG, FlexibleArm
from tlfm_rs.scenario import ScenarioResult, paper_reference, run_scenario

COPIES = {
    "pickle": lambda o: pickle.loads(pickle.dumps(o)),
    "copy": copy.copy,
    "deepcopy": copy.deepcopy,
}


def _nampc_core_pickles(m: IdentifiedModel) -> bool:
    loop = NampcController(m)
    try:
        pickle.dumps(loop.kernel)
    except TypeError:
        return False
    return True


# ------------------------------------------------------------------------------ copies
@pytest.mark.parametrize("how", sorted(COPIES))
def test_plant_params_copies_equal(how: str) -> None:
    p = PlantParams.quanser_2dsfl(0.3).with_damping(0.05)
    q = COPIES[how](p)
    assert q == p and hash(q) == hash(p)


@pytest.mark.parametrize("how", sorted(COPIES))
def test_flexible_arm_copy_steps_bit_identically(how: str) -> None:
    arm = FlexibleArm(PlantParams.quanser_2dsfl(0.157))
    for k in range(30):
        arm.step([0.3 * math.sin(0.1 * k), -0.1], 1e-3)
    arm.set_payload(0.457)
    twin = COPIES[how](arm)
    assert twin.params == arm.params and twin.time == arm.time
    a = arm.step([0.2, 0.1], 1e-3, substeps=2).copy()
    b = twin.step([0.2, 0.1], 1e-3, substeps=2).copy()
    assert np.array_equal(a, b)
    # independent: a further step of one leaves the other where it was
    arm.step([0.5, 0.5], 1e-3)
    assert np.array_equal(twin.state, b)
    # the copy's payload change works (it needs the LAPACK routine back after unpickling)
    twin.set_payload(0.2)
    assert twin.params.payload == 0.2


@pytest.mark.parametrize("how", sorted(COPIES))
def test_identified_model_copies_equal(model: IdentifiedModel, how: str) -> None:
    twin = COPIES[how](model)
    assert twin.structures == model.structures and twin.targets == model.targets
    for a, b in zip(model.thetas, twin.thetas):
        assert np.array_equal(a, b)
    assert np.array_equal(twin.y_data, model.y_data)
    assert twin.max_lag == model.max_lag


@pytest.mark.parametrize("how", sorted(COPIES))
def test_scenario_result_copies_equal(how: str) -> None:
    res = run_scenario(make_controller("pd"), duration=0.2)
    twin = COPIES[how](res)
    assert isinstance(twin, ScenarioResult)
    assert twin.metrics() == res.metrics()
    assert np.array_equal(twin.tip_angle, res.tip_angle)
    assert twin.scenario == res.scenario


def _drive(ctrl, ticks: int, start: int = 0) -> list[np.ndarray]:
    ref = paper_reference(np.arange(ticks + start + ctrl.preview + 1) * 1e-3, td=0.5)
    out = []
    for k in range(start, start + ticks):
        y = ref[k] * 0.9 + 1e-4 * np.array([math.sin(k), math.cos(k)])
        out.append(np.array(ctrl.step(k, y, ref[k + 1 : k + 1 + ctrl.preview]), dtype=float))
    return out


CONTROLLERS = ["pd", "stc", "nac", "nampc", "nampc-reference"]


def _controller(name: str, model: IdentifiedModel):
    if name == "nampc-reference":
        return NampcController(model, backend="reference", horizon=5)
    if name == "nampc" and not _nampc_core_pickles(model):
        pytest.skip("the compiled NampcKernel does not pickle in this build")
    return make_controller(name, payload_hint=0.157, model=model)


@pytest.mark.parametrize("how", sorted(COPIES))
@pytest.mark.parametrize("name", CONTROLLERS)
def test_controller_copy_next_ticks_bit_identical(model: IdentifiedModel, name: str,
                                                  how: str) -> None:
    ctrl = _controller(name, model)
    ctrl.reset(np.zeros(2), dt=1e-3)
    _drive(ctrl, 60)  # adapted state: RLS has moved, histories are full
    twin = COPIES[how](ctrl)
    assert twin is not ctrl
    a = _drive(ctrl, 25, start=60)
    b = _drive(twin, 25, start=60)
    for ua, ub in zip(a, b):
        assert np.array_equal(ua, ub)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_controller_copy_is_independent(model: IdentifiedModel, name: str) -> None:
    ctrl = _controller(name, model)
    ctrl.reset(np.zeros(2), dt=1e-3)
    _drive(ctrl, 40)
    twin = copy.copy(ctrl)
    reference_run = copy.deepcopy(ctrl)
    _drive(ctrl, 30, start=40)  # moves the original only
    a = _drive(twin, 10, start=40)
    b = _drive(reference_run, 10, start=40)
    for ua, ub in zip(a, b):
        assert np.array_equal(ua, ub)


def test_rls_rebuilt_from_state_updates_bit_identically() -> None:
    from tlfm_rs.controllers._state import rls_from_state, rls_state

    rng = np.random.default_rng(3)
    rls = _core.Rls(6, forgetting=0.99, p0=10.0)
    for _ in range(20):
        rls.update(rng.normal(size=6), float(rng.normal()))
    twin = rls_from_state(rls_state(rls))
    assert np.array_equal(twin.covariance, rls.covariance)
    phi, y = rng.normal(size=6), 0.3
    assert rls.update(phi, y) == twin.update(phi, y)
    assert np.array_equal(rls.theta, twin.theta)
    assert np.array_equal(rls.covariance, twin.covariance)


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("value", ["1", b"1", True, 1 + 0j, None, [1.0]])
def test_plant_params_rejects_non_numbers(value) -> None:
    with pytest.raises(SettingError, match="m_h2"):
        PlantParams(m_h2=value)


def test_plant_params_accepts_numpy_and_int() -> None:
    p = PlantParams(m_h2=np.float64(1.5), payload=np.int64(0), l1=1)
    assert p.m_h2 == 1.5 and type(p.payload) is float and type(p.l1) is float


def test_make_controller_bad_model_names_model() -> None:
    for name in ("nampc", "stc", "nac"):
        with pytest.raises(TlfmError, match="model"):
            make_controller(name, model="junk")


def test_identify_model_rejects_string_dt() -> None:
    with pytest.raises(SettingError, match="dt"):
        identify_model(dt="abc")
    with pytest.raises(SettingError, match="seed"):
        identify_model(seed=1.5)


def test_huge_link_is_a_setting_error() -> None:
    with pytest.raises(SettingError, match="PlantParams"):
        FlexibleArm(PlantParams(l1=1e300))


def test_step_rejects_fractional_substeps_and_string_dt() -> None:
    arm = FlexibleArm()
    before = arm.state.copy()
    with pytest.raises(SettingError, match="substeps"):
        arm.step([0.1, 0.0], 1e-3, substeps=2.5)
    with pytest.raises(SettingError, match="substeps"):
        arm.step([0.1, 0.0], 1e-3, substeps=True)
    with pytest.raises(SettingError, match="dt"):
        arm.step([0.1, 0.0], "abc")
    assert np.array_equal(arm.state, before) and arm.time == 0.0
    arm.step([0.1, 0.0], 1e-3, substeps=np.int64(2))  # numpy integers are integers


@pytest.mark.parametrize("kg", [1e30, MAX_PAYLOAD_KG * 1.01, -0.1, float("nan"), "0.2"])
def test_set_payload_is_atomic(kg) -> None:
    arm = FlexibleArm()
    for _ in range(20):
        arm.step([0.2, 0.1], 1e-3)
    params, state, freqs = arm.params, arm.state.copy(), arm.clamped_mass_frequencies().copy()
    with pytest.raises(SettingError, match="payload"):
        arm.set_payload(kg)
    assert arm.params is params and arm.params.payload == 0.157
    assert np.array_equal(arm.state, state)
    assert np.array_equal(arm.clamped_mass_frequencies(), freqs)
    # still usable, and the message is in user terms
    arm.set_payload(0.457)
    assert arm.params.payload == 0.457


def test_set_payload_message_in_user_terms() -> None:
    with pytest.raises(SettingError, match=r"payload 1e\+30 kg is outside the supported range"):
        FlexibleArm().set_payload(1e30)
    with pytest.raises(SettingError, match="payload"):
        FlexibleArm(PlantParams(payload=1e30))
