"""The Python boundary of the compiled core: panics, strict input types, error classes."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
from small_kernel import TH, S, controller
from tlfm_rs import _core
from tlfm_rs.controllers import make_controller
from tlfm_rs.errors import (
    ArrayTypeError,
    InternalError,
    NonFiniteError,
    SettingError,
    SettingTypeError,
    ShapeError,
    TlfmError,
)

REF = np.zeros((30, 2))


def nampc(**kw):
    return _core.Nampc(_core.NarmaxSystem([S.increment(0), S.increment(1)]), **kw)


# ---------------------------------------------------------------- panics


def test_error_classes_derive_from_tlfm_error_and_a_builtin():
    assert issubclass(InternalError, TlfmError) and issubclass(InternalError, RuntimeError)
    assert issubclass(ArrayTypeError, ShapeError) and issubclass(ArrayTypeError, TypeError)
    assert issubclass(SettingTypeError, SettingError)
    assert issubclass(SettingTypeError, TypeError)


def test_a_panic_becomes_internal_error():
    # _force_panic is a private test hook: it panics inside Rust on purpose
    try:
        _core._force_panic()
    except Exception as exc:  # noqa: BLE001 (a PanicException, a BaseException, would escape)
        assert isinstance(exc, InternalError)
        assert "forced by the test hook" in str(exc)
        assert re.search(r" at rust/\S+\.rs:\d+\)", str(exc)), str(exc)  # where it panicked
    else:
        pytest.fail("no exception")


def test_a_caught_panic_is_reported_once_not_also_on_stderr():
    import subprocess
    import sys

    code = ("from tlfm_rs import _core\n"
            "try:\n    _core._force_panic()\nexcept Exception as e:\n    print(type(e).__name__)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert run.stdout.strip() == "InternalError"
    assert "panicked" not in run.stderr, run.stderr


@pytest.mark.parametrize("n", [2**31, 2**32])
def test_rls_sizes_that_panicked_give_a_tlfm_error(n):
    # capacity overflow / index out of bounds inside the core reached Python as PanicException
    with pytest.raises(TlfmError):
        _core.Rls(n)


def test_a_wrapping_lag_gives_a_tlfm_error():
    h = np.zeros((2, 1))
    with pytest.raises(TlfmError):
        s = S(["dy1[k-18446744073709551615]"], output=0, n_outputs=1, n_inputs=1)
        s.regressor(h, h, h)


# ---------------------------------------------------------------- arrays of the wrong kind

BAD_ARRAYS = {
    "complex": np.array([1 + 5j, 2.0, 0.0, 0.0]),
    "complex list": [1 + 5j, 2.0, 0.0, 0.0],
    "numeric strings": np.array(["1", "2", "3", "4"]),
    "string list": ["1", "2", "3", "4"],
    "datetime64": np.array(["2020-01-01"] * 4, dtype="datetime64[D]"),
    "timedelta64": np.array([1, 2, 3, 4], dtype="timedelta64[s]"),
    "object": np.array([1.0, None, 2.0, 3.0], dtype=object),
    "bool": np.array([True, False, True, True]),
    "non-numeric": ["a", "b", "c", "d"],
}


@pytest.mark.parametrize("label", sorted(BAD_ARRAYS))
def test_rls_update_rejects_arrays_of_the_wrong_kind(label):
    r = _core.Rls(4)
    r.update(np.arange(4.0), 1.0)
    theta, cov = r.theta, r.covariance
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # complex used to be truncated with only a warning
        with pytest.raises(ArrayTypeError) as info:
            r.update(BAD_ARRAYS[label], 1.0)
    assert isinstance(info.value, ShapeError) and "phi" in str(info.value)
    np.testing.assert_array_equal(r.theta, theta)
    np.testing.assert_array_equal(r.covariance, cov)
    assert r.n_updates == 1


def _bad_2d(label):
    a = BAD_ARRAYS[label]
    a = np.asarray(a)
    return np.stack([a[:2]] * 3)


@pytest.mark.parametrize("label", sorted(BAD_ARRAYS))
def test_every_array_argument_rejects_the_wrong_kind(label):
    s = S.increment(0)
    sys = _core.NarmaxSystem([S.increment(0), S.increment(1)])
    h = np.zeros((3, 2))
    bad = _bad_2d(label)
    calls = [
        lambda: s.regressor(bad, h, h),
        lambda: s.regressor_matrix(h, bad),
        lambda: sys.predict(TH, h, h, bad, np.zeros((5, 2))),
        lambda: sys.predict(TH, h, h, h, bad),
        lambda: sys.predict_moves(TH, h, h, h, bad, horizon=5),
        lambda: sys.regressor_matrix(bad, h),
        lambda: _core.batch_least_squares(bad, np.zeros(3)),
        lambda: nampc().solve(TH, h, h, h, np.resize(bad, (30, 2))),
        lambda: controller().reset(bad[0]),
        lambda: controller().prediction_errors(bad[0]),
        lambda: controller().set_thetas([np.resize(BAD_ARRAYS[label], 8), TH[1]]),
        lambda: _core.Rls(2, theta0=bad[0]),
        lambda: _core.Rls(3, p0=bad),
    ]
    for i, call in enumerate(calls):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(ArrayTypeError):
                call()
            assert i >= 0


@pytest.mark.parametrize("label", sorted(BAD_ARRAYS))
def test_tick_rejects_the_wrong_kind_and_changes_nothing(label):
    c = controller()
    for _ in range(12):
        c.tick(np.array([0.01, -0.02]), REF + 0.1)
    before = (c.counter, c.held_input, [t.copy() for t in c.thetas])
    bad = np.resize(np.asarray(BAD_ARRAYS[label]), 2)
    with pytest.raises(ArrayTypeError):
        c.tick(bad, REF)
    with pytest.raises(ArrayTypeError):
        c.tick(np.zeros(2), np.resize(np.asarray(BAD_ARRAYS[label]), (30, 2)))
    assert c.counter == before[0]
    np.testing.assert_array_equal(c.held_input, before[1])
    for a, b in zip(c.thetas, before[2]):
        np.testing.assert_array_equal(a, b)


def test_numeric_arrays_of_other_dtypes_are_still_read():
    s = S(["y1[k-1]", "u1[k-1]"], output=0, n_outputs=1, n_inputs=1, target="level")
    y = np.array([[2]], dtype=np.int32)
    u = np.array([[3]], dtype=np.uint8)
    e = np.array([[0]], dtype=np.float32)
    np.testing.assert_array_equal(s.regressor(y, u, e), [2.0, 3.0])
    np.testing.assert_array_equal(s.regressor([[2]], [[3.5]], [[0]]), [2.0, 3.5])


# ---------------------------------------------------------------- settings of the wrong type


@pytest.mark.parametrize(
    "make",
    [
        lambda v: nampc(horizon=v),
        lambda v: nampc(moves=v),
        lambda v: nampc(gn_iterations=v),
        lambda v: nampc(blocks=[v, 1, 1]),
        lambda v: controller(horizon=v),
        lambda v: controller(decimation=v),
        lambda v: _core.Rls(v),
        lambda v: S.paper(0, ny=v),
        lambda v: S.increment(v),
        lambda v: S(["y1[k-1]"], output=v),
        lambda v: S.increment(0).regressor_matrix(np.zeros((9, 2)), np.zeros((9, 2)), start=v),
        lambda v: _core.NarmaxSystem([S.increment(0), S.increment(1)]).predict_moves(
            TH, np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((2, 1)), horizon=v
        ),
    ],
)
def test_integer_settings_are_strict(make):
    for bad in [True, False, np.True_, 3.0, "3", 3 + 0j, None if False else [3]]:
        with pytest.raises(SettingTypeError):
            make(bad)
    for huge in [2**63, 2**64 + 5, -(2**63) - 1]:
        with pytest.raises(SettingError) as info:
            make(huge)
        assert not isinstance(info.value, OverflowError)


def test_numpy_integers_are_integers():
    assert nampc(horizon=np.int64(20), moves=np.uint8(2)).horizon == 20
    assert S.increment(np.int32(1), ny=np.int64(3)).n_params == 10


def test_horizon_true_is_not_one():
    with pytest.raises(SettingTypeError, match="horizon is True"):
        controller(horizon=True)


@pytest.mark.parametrize(
    "make",
    [
        lambda v: _core.Rls(3, forgetting=v),
        lambda v: _core.Rls(3, p0=v),
        lambda v: _core.Rls(3, trace_max=v),
        lambda v: _core.Rls(3).update(np.ones(3), v),
        lambda v: _core.batch_least_squares(np.eye(2), np.ones(2), ridge=v),
        lambda v: nampc(q=v),
        lambda v: nampc(r_du=v),
        lambda v: nampc(u_max=v),
        lambda v: controller(forgetting=v),
        lambda v: controller(p0=v),
        lambda v: controller(trace_max=v),
    ],
)
def test_real_settings_are_strict(make):
    for bad in [True, np.True_, "0.5", 0.5 + 0j, np.complex128(0.5)]:
        with pytest.raises(SettingTypeError):
            make(bad)


def test_bool_settings_are_strict():
    for bad in [1, 0, "yes", 1.0]:
        with pytest.raises(SettingTypeError):
            S.increment(0, nonlinear=bad)
        with pytest.raises(SettingTypeError):
            controller(adapt=bad)
    c = controller()
    with pytest.raises(SettingTypeError):
        c.adapt = 0
    assert c.adapt is True
    c.adapt = np.False_
    assert c.adapt is False


def test_keyword_settings_are_named_and_checked():
    """The settings taken as keywords behave like named keyword-only parameters."""
    system = _core.NarmaxSystem([S.increment(0), S.increment(1)])
    hist = np.zeros((3, 2))
    for call, name in [
        (lambda: nampc(horizon=5, hrizon=3), "Nampc()"),
        (lambda: controller(decimation=1, decimaton=2), "NampcKernel()"),
        (lambda: S.increment(0, ny=2, nyy=2), "increment()"),
        (lambda: system.predict_moves(TH, hist, hist, hist, np.zeros((2, 3)), horizon=4, block=[1]),
         "predict_moves()"),
    ]:  # fmt: skip
        with pytest.raises(
            TypeError, match=re.escape(f"{name} got an unexpected keyword argument")
        ):
            call()
    with pytest.raises(TypeError, match="missing 1 required keyword-only argument: 'horizon'"):
        system.predict_moves(TH, hist, hist, hist, np.zeros((2, 3)))
    with pytest.raises(TypeError):
        _core.Nampc(system, 5)  # the settings are keyword-only
    assert nampc(horizon=7, moves=2).horizon == 7
    assert controller(decimation=4).decimation == 4
    assert S.increment(0, ny=3, nu=1, cross=False).n_params == 5


def test_object_arguments_of_the_wrong_type():
    with pytest.raises(SettingTypeError, match="structures\\[1\\]"):
        _core.NarmaxSystem([S.increment(0), 1])
    with pytest.raises(SettingTypeError, match="system"):
        _core.Nampc("not a system")
    with pytest.raises(SettingTypeError, match="target"):
        S(["y1[k-1]"], output=0, target=1)
    with pytest.raises(SettingTypeError, match="terms"):
        S("y1[k-1]", output=0)
    with pytest.raises(SettingTypeError, match="terms\\[1\\]"):
        S(["y1[k-1]", 2], output=0)


# ---------------------------------------------------------------- non-finite results


def test_finite_inputs_with_non_finite_results_raise():
    s = S(["y1[k-1]^2"], output=0, n_outputs=1, n_inputs=1, target="level")
    big = np.array([[1e200]])
    with pytest.raises(NonFiniteError, match="regressor"):
        s.regressor(big, np.zeros((1, 1)), np.zeros((1, 1)))
    with pytest.raises(NonFiniteError, match="regressor_matrix"):
        s.regressor_matrix(np.full((4, 1), 1e200), np.zeros((4, 1)))
    sys = _core.NarmaxSystem([S(["y1[k-1]"], output=0, n_outputs=1, n_inputs=1, target="level")])
    h = np.ones((1, 1))
    with pytest.raises(NonFiniteError, match="predict"):
        sys.predict([np.array([1e300])], h, h, h, np.zeros((3, 1)))
    with pytest.raises(NonFiniteError, match="predict"):
        _core.Rls(1, theta0=[1e300]).predict([1e300])


# ------------------------------------------------------ Python-side settings of the wrong type


def _stc(model, **kw):
    from tlfm_rs.controllers.stc import StcController
    return StcController(model, **kw)


def _nac(model, **kw):
    from tlfm_rs.controllers.nac import NacController
    return NacController(model, **kw)


def _nampc(model, **kw):
    from tlfm_rs.controllers.nampc import NampcController
    return NampcController(model, **kw)


def _pd(**kw):
    from tlfm_rs.controllers.pd import PdController
    return PdController(kp=1.0, kd=0.1, **kw)


_NOT_REAL = ["1", True, math.nan, None]


@pytest.mark.parametrize(
    ("make", "name", "bad"),
    [
        (lambda m, v: _stc(m, damping=v), "damping", [*_NOT_REAL, 0.0, -1.0]),
        (lambda m, v: _stc(m, extra_pole_factor=v), "extra_pole_factor", [*_NOT_REAL, 0.0]),
        (lambda m, v: _stc(m, feedforward_gain=v), "feedforward_gain", [*_NOT_REAL, -0.1]),
        (lambda m, v: _stc(m, setpoint_weight=v), "setpoint_weight", [*_NOT_REAL, 1.5, -0.1]),
        (lambda m, v: _stc(m, derivative_weight=v), "derivative_weight", [*_NOT_REAL, 1.01]),
        (lambda m, v: _nac(m, rho=v), "rho", [*_NOT_REAL, -1e-3]),
        (lambda m, v: _nac(m, adapt=v), "adapt", ["no", 1, None]),
        (lambda m, v: _stc(m, adapt=v), "adapt", ["no", 0, None]),
        (lambda m, v: _stc(m, forgetting=v), "forgetting", [*_NOT_REAL, 0.0, 1.5]),
        (lambda m, v: _nac(m, p0=v), "p0", [*_NOT_REAL, 0.0, -1.0]),
        (lambda m, v: _nac(m, horizon=v), "horizon", ["3", True, 2.5, 3.0, 0]),
        (lambda m, v: _nac(m, iterations=v), "iterations", ["3", True, 2.5, 0]),
        (lambda m, v: _nampc(m, resolution=v), "resolution",
         ["abc", True, [1e-4, 2e-4, 3e-4], [1e-4, -1e-4], [1e-4, math.nan], -1.0]),
        (lambda m, v: _nampc(m, dead_zone=v), "dead_zone", [*_NOT_REAL, -1.0]),
        (lambda m, v: _nampc(m, huber=v), "huber", ["x", True, math.nan, 0.0, -1.0]),
        (lambda m, v: _nampc(m, noise_std=v), "noise_std",
         ["1e-4", True, -1.0, [1e-4], [1e-4, math.inf]]),
        (lambda m, v: _pd(rate_filter_s=v), "rate_filter_s", [*_NOT_REAL, -1.0]),
        (lambda m, v: _nampc(m, horizon=v), "horizon", ["x", True, 2.5, math.nan, 0, -1]),
        (lambda m, v: _nampc(m, moves=v), "moves", ["3", 2.5, 0]),
        (lambda m, v: _nampc(m, gn_iterations=v), "gn_iterations", ["x", 1.5, 0]),
        (lambda m, v: _nampc(m, blocks=v), "blocks", ["abc", 3, [2, "a"], [2, 0]]),
        (lambda m, v: _nampc(m, adapt=v), "adapt", ["no", 1, None]),
        (lambda m, v: _nampc(m, forgetting=v), "forgetting", ["x", True, math.nan]),
        (lambda m, v: _nampc(m, p0=v), "p0", ["x", math.nan]),
        (lambda m, v: _nampc(m, trace_max=v), "trace_max", ["x", math.nan]),
        (lambda m, v: make_controller("pdff", payload_hint=v), "payload_hint",
         ["x", -1.0, math.nan]),
        (lambda m, v: make_controller("pd", preset=v), "preset", ["no", 1, None]),
    ],
)
def test_python_controller_settings_are_strict(model, make, name, bad):
    """Strings, bools, NaN, non-integers and out-of-range values are SettingErrors that name
    the setting, never a TypeError from numpy or a silently truncated number."""
    for value in bad:
        with pytest.raises(SettingError, match=name):
            make(model, value)


def test_make_controller_passes_a_name_setting_on():
    """``name`` is make_controller's positional argument and also every controller's label
    setting: the label goes to the controller."""
    assert make_controller("pd", name="mine").name == "mine"
    assert make_controller("pdff", name="ff").name == "ff"
    with pytest.raises(TypeError):
        make_controller(name="pd")  # the controller's key is positional


def test_per_link_settings_are_strict():
    from tlfm_rs.controllers.pd import PdController
    from tlfm_rs.controllers.stc import design_polynomial
    from tlfm_rs.sensors import Sensors

    for bad in ["1", True, [0.1, "1"], [True, 0.1], np.array(["1", "2"]), [0.1, 0.2, 0.3],
                [math.nan, 0.1], -0.1]:
        with pytest.raises(SettingError, match="kp"):
            PdController(kp=bad, kd=0.1)
        with pytest.raises(SettingError, match="noise"):
            Sensors(noise=bad)
    assert Sensors(bias=[-1e-3, 2e-3]).bias == (-1e-3, 2e-3)
    np.testing.assert_array_equal(PdController(kp=np.float32(2.0), kd=[0.1, 0.2]).kp, [2.0, 2.0])
    for bad in ["3", 2.5, True, 1]:
        with pytest.raises(SettingError, match="degree"):
            design_polynomial(bad, period=0.005)
    with pytest.raises(SettingError, match="period"):
        design_polynomial(3, period="0.005")
