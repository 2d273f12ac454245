"""FlexibleArm.linearize / to_statespace: finite differences, natural frequencies, interop."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest
import scipy.linalg as sl
from tlfm_rs import FlexibleArm, PlantParams
from tlfm_rs.errors import NonFiniteError, OptionalDependencyError, ShapeError, TlfmError

BASE = PlantParams.quanser_2dsfl()


def _undamped(**changes) -> FlexibleArm:
    return FlexibleArm(dataclasses.replace(BASE, **{"damping_ratio": 0.0, **changes}))


def _f(arm: FlexibleArm, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    n = arm.n_coords
    return np.concatenate((x[n:], arm.generalized_acceleration(x[:n], x[n:], tau)))


def _finite_difference(arm, q, qd, tau):
    n = arm.n_coords
    x0 = np.concatenate((q, qd))
    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, 2))
    for k in range(2 * n):
        h = 1e-6 * max(1.0, abs(x0[k]))
        e = np.zeros(2 * n)
        e[k] = h
        A[:, k] = (_f(arm, x0 + e, tau) - _f(arm, x0 - e, tau)) / (2 * h)
    for k in range(2):
        e = np.zeros(2)
        e[k] = 1e-6
        B[:, k] = (_f(arm, x0, tau + e) - _f(arm, x0, tau - e)) / 2e-6
    return A, B


def _random_point(rng, n):
    q = rng.normal(0.0, 0.5, n)
    q[2:] *= 2e-3  # modal coordinates, m
    qd = rng.normal(0.0, 0.5, n)
    qd[2:] *= 2e-2
    return q, qd


@pytest.mark.parametrize("case", ["equilibrium", "rest_with_torque", "moving"])
def test_linearize_matches_finite_differences(case: str) -> None:
    rng = np.random.default_rng(3)
    arm = FlexibleArm(BASE)
    n = arm.n_coords
    q, qd = _random_point(rng, n)
    tau = np.array([0.05, -0.01])
    if case == "equilibrium":
        q[2:] = 0.0
        qd[:] = 0.0
        tau[:] = 0.0
    elif case == "rest_with_torque":
        qd[:] = 0.0
    A, B, C, D = arm.linearize(q, qd, tau)
    A_fd, B_fd = _finite_difference(arm, q, qd, tau)
    assert A.shape == (2 * n, 2 * n) and B.shape == (2 * n, 2)
    assert C.shape == (2, 2 * n) and D.shape == (2, 2) and not D.any()
    np.testing.assert_allclose(A, A_fd, rtol=1e-5, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-8 * np.abs(B).max())
    if case == "equilibrium":
        # the analytic form at an equilibrium: [[0, I], [-B^-1 K, -B^-1 D]]
        Bq = arm.mass_matrix(q)
        np.testing.assert_allclose(A[n:, :n], -np.linalg.solve(Bq, arm.K), rtol=1e-12,
                                   atol=1e-9)
        np.testing.assert_allclose(A[n:, n:], -np.linalg.solve(Bq, arm.D), rtol=1e-12,
                                   atol=1e-12)
    else:
        # away from equilibrium the torque / velocity terms matter (the check is not vacuous)
        Bq = arm.mass_matrix(q)
        assert np.abs(A[n:, :n] + np.linalg.solve(Bq, arm.K)).max() > 1e-6


def test_output_matrix_is_the_tip_angle_readout() -> None:
    arm = FlexibleArm(BASE)
    n = arm.n_coords
    _, _, C, _ = arm.linearize()
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(0.0, 1e-2, 2 * n)
        np.testing.assert_allclose(C @ x, arm.tip_angles(x), rtol=1e-12, atol=1e-15)
    assert not C[:, n:].any()  # no velocity in the tip angles


def test_free_joints_give_the_plants_natural_frequencies() -> None:
    arm = _undamped()
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = np.zeros(arm.n_coords)
        q[:2] = rng.uniform(-np.pi, np.pi, 2)
        A, *_ = arm.linearize(q, np.zeros(arm.n_coords))
        ev = np.linalg.eigvals(A)
        assert np.abs(ev.real).max() < 1e-6 * np.abs(ev).max()  # undamped: on the axis
        f = np.sort(np.abs(ev.imag)) / (2 * np.pi)
        assert np.all(f[:4] < 1e-5)  # two rigid-body (double) zeros: the joints are free
        np.testing.assert_allclose(f[4::2], arm.natural_frequencies(q), rtol=1e-8)
        np.testing.assert_allclose(f[5::2], arm.natural_frequencies(q), rtol=1e-8)


def test_locked_joints_give_the_constrained_and_clamped_frequencies() -> None:
    # huge hub inertias lock both joints: the frequencies tend to those of K_ff v = w^2 B_ff v
    arm = _undamped(J_h1=1e9, J_h2=1e9)
    n = arm.n_coords
    A, *_ = arm.linearize(np.zeros(n), np.zeros(n))
    f = np.sort(np.abs(np.linalg.eigvals(A).imag)) / (2 * np.pi)
    Bq = arm.mass_matrix(np.zeros(n))
    locked = np.sqrt(sl.eigh(arm.K[2:, 2:], Bq[2:, 2:], eigvals_only=True)) / (2 * np.pi)
    np.testing.assert_allclose(f[4::2], np.sort(locked), rtol=1e-4)
    # ... and with link 1 rigid, link 2 is a beam clamped to a fixed base carrying the payload:
    # its clamped-mass frequencies (4.98 / 62.0 Hz at 0.157 kg), an independent oracle
    arm = _undamped(J_h1=1e9, J_h2=1e9, EI1=BASE.EI1 * 1e8)
    A, *_ = arm.linearize(np.zeros(n), np.zeros(n))
    f = np.sort(np.abs(np.linalg.eigvals(A).imag)) / (2 * np.pi)
    np.testing.assert_allclose(f[4:8:2], arm.clamped_mass_frequencies()[1], rtol=1e-5)


def test_damped_modes_decay_at_the_modal_rate() -> None:
    arm = _undamped(J_h1=1e9, J_h2=1e9, EI1=BASE.EI1 * 1e8, damping_ratio=0.02)
    A, *_ = arm.linearize()
    ev = np.linalg.eigvals(A)
    ev = ev[ev.imag > 1.0]
    ev = ev[np.argsort(ev.imag)][:2]  # link 2's two modes
    zeta = -ev.real / np.abs(ev)
    np.testing.assert_allclose(zeta, 0.02, rtol=1e-3)


def test_linear_model_predicts_a_small_torque_response() -> None:
    """A 1 mN m torque step for 0.2 s: the linear model follows the nonlinear plant."""
    arm = FlexibleArm(BASE)
    n = arm.n_coords
    A, B, C, _ = arm.linearize()
    dt, steps = 1e-3, 200
    tau = np.array([1e-3, -2e-4])
    Ad = sl.expm(np.block([[A, B], [np.zeros((2, 2 * n + 2))]]) * dt)
    x = np.zeros(2 * n)
    for _ in range(steps):
        arm.step(tau, dt, substeps=4)
        x = Ad[: 2 * n, : 2 * n] @ x + Ad[: 2 * n, 2 * n :] @ tau
    y_lin = C @ x
    y = arm.tip_angles()
    assert np.abs(y).max() > 1e-4  # it moved
    np.testing.assert_allclose(y_lin, y, rtol=2e-3, atol=1e-8)


def test_linearize_defaults_and_bad_input() -> None:
    arm = FlexibleArm(BASE)
    n = arm.n_coords
    q = np.zeros(n)
    q[0] = 0.3
    arm.set_state(q)
    A1, *_ = arm.linearize()
    A2, *_ = arm.linearize(q, np.zeros(n), np.zeros(2))
    np.testing.assert_array_equal(A1, A2)  # defaults: current state, zero torque
    before = arm.state.copy()
    with pytest.raises(ShapeError):
        arm.linearize(np.zeros(n + 1))
    with pytest.raises(ShapeError):
        arm.linearize(tau=[1.0])
    with pytest.raises(NonFiniteError):
        arm.linearize(qdot=np.full(n, np.nan))
    np.testing.assert_array_equal(arm.state, before)


def test_to_statespace_returns_a_control_statespace() -> None:
    control = pytest.importorskip("control")
    arm = FlexibleArm(BASE)
    sys_ = arm.to_statespace()
    assert isinstance(sys_, control.StateSpace)
    A, B, C, D = arm.linearize()
    np.testing.assert_array_equal(sys_.A, A)
    np.testing.assert_array_equal(sys_.B, B)
    np.testing.assert_array_equal(sys_.C, C)
    np.testing.assert_array_equal(sys_.D, D)
    assert sys_.ninputs == 2 and sys_.noutputs == 2
    assert list(sys_.input_labels) == ["tau1", "tau2"]
    assert list(sys_.output_labels) == ["y1", "y2"]
    # python-control's own analysis agrees with the plant: poles at the natural frequencies
    wn = np.sort(np.abs(control.poles(arm.to_statespace())))
    free = arm.natural_frequencies() * 2 * np.pi
    for w in free:
        assert np.min(np.abs(wn - w)) < 1e-2 * w  # damping (zeta = 0.02) shifts |pole| slightly


def test_to_statespace_without_control_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "control", None)  # import control -> ImportError
    arm = FlexibleArm(BASE)
    with pytest.raises(OptionalDependencyError, match=r"tlfm-rs\[control\]") as info:
        arm.to_statespace()
    assert isinstance(info.value, ImportError) and isinstance(info.value, TlfmError)
