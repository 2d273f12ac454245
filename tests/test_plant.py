"""Tests of the assumed-modes plant against exact oracles (no stored runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError
from tlfm_rs.experiments import bang_bang_torques, openloop_experiment
from tlfm_rs.params import PlantParams
from tlfm_rs.plant import (
    FlexibleArm,
    clamped_mass_modes,
    complex_step,
    frequency_determinant,
    frequency_equation,
    quintic_reference,
)
from tlfm_rs.plant.modes import _gauss

QUANSER = PlantParams.quanser_2dsfl()
DLS = PlantParams.de_luca_siciliano()


@pytest.fixture(scope="module")
def quanser_arm() -> FlexibleArm:
    return FlexibleArm(QUANSER)


@pytest.fixture(scope="module")
def dls_arm() -> FlexibleArm:
    return FlexibleArm(DLS)


def random_state(arm: FlexibleArm, rng: np.random.Generator, scale: float = 1.0):
    n = arm.modes_per_link
    q = np.concatenate([rng.uniform(-math.pi, math.pi, 2), scale * rng.normal(0, 2e-3, 2 * n)])
    qd = np.concatenate([rng.normal(0, 1.0, 2), scale * rng.normal(0, 0.05, 2 * n)])
    return q, qd


# ---------------------------------------------------------------------- modes
def test_cantilever_roots():
    """No tip load: beta l = 1.8751, 4.6941; tip mass equal to the beam mass: 1.2479."""
    bare = clamped_mass_modes(1.0, 1.0, 1.0, 0.0, 0.0, 2)
    assert bare.beta == pytest.approx([1.87510407, 4.69409113], abs=1e-7)
    loaded = clamped_mass_modes(1.0, 1.0, 1.0, 1.0, 0.0, 1)
    assert loaded.beta[0] == pytest.approx(1.2479, abs=1e-4)


@pytest.mark.parametrize("M,J", [(0.0, 0.0), (1.2, 0.134), (0.1, 5e-4), (3.0, 0.0), (0.0, 0.2)])
def test_frequency_equation_matches_boundary_determinant(M, J):
    """The closed-form frequency equation (docs/model.md, corrected sign) is the 2x2 determinant."""
    bl = np.linspace(0.1, 12.0, 97)
    lhs = frequency_determinant(bl, 0.5, 0.2, M, J)
    rhs = -2.0 * frequency_equation(bl, 0.5, 0.2, M, J) / np.cosh(bl) ** 2
    np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-12)
    modes = clamped_mass_modes(0.5, 1.0, 0.2, M, J, 3)
    np.testing.assert_allclose(
        frequency_equation(modes.beta * 0.5, 0.5, 0.2, M, J) / np.cosh(modes.beta * 0.5) ** 2,
        0.0,
        atol=1e-10,
    )


def test_paper_sign_of_the_j_term_is_wrong():
    """With a '+' on the J term (as printed) the tip-inertia roots would differ."""
    modes = clamped_mass_modes(0.5, 1.0, 0.2, 0.0, 0.2, 1)
    bl = modes.beta[0] * 0.5
    s, c, sh, ch = np.sin(bl), np.cos(bl), np.sinh(bl), np.cosh(bl)
    printed = (1 + c * ch) + (0.2 * modes.beta[0] ** 3 / 0.2) * (s * ch + c * sh)
    assert abs(printed) > 1.0


@pytest.mark.parametrize("M,J", [(0.0, 0.0), (1.58, 0.0102), (0.157, 3.25e-5), (0.5, 0.05)])
def test_modes_satisfy_tip_boundary_conditions_and_orthonormality(M, J):
    l, EI, rho = 0.202, 0.461, 0.266
    modes = clamped_mass_modes(l, EI, rho, M, J, 3)
    w2 = modes.omega**2
    phi = modes.shape([l])[:, 0]
    d1, d2, d3 = (modes.shape([l], k)[:, 0] for k in (1, 2, 3))
    scale = np.abs(d3) + w2 * M * np.abs(phi) + 1.0
    # moment: EI phi'' = omega^2 J phi';  shear: EI phi''' = -omega^2 M phi
    np.testing.assert_allclose(EI * d2 - w2 * J * d1, 0.0, atol=1e-8 * np.max(scale))
    np.testing.assert_allclose(EI * d3 + w2 * M * phi, 0.0, atol=1e-8 * np.max(scale) * EI)
    x, w = _gauss(l, 80)
    P = modes.shape(x)
    gram = rho * (P * w) @ P.T + M * np.outer(phi, phi) + J * np.outer(d1, d1)
    np.testing.assert_allclose(gram, rho * l * np.eye(3), atol=1e-9)
    P2 = modes.shape(x, 2)
    stiff = EI * (P2 * w) @ P2.T
    np.testing.assert_allclose(stiff, np.diag(w2 * rho * l), rtol=1e-8, atol=1e-8 * w2.max())
    assert np.all(phi > 0)


def test_de_luca_siciliano_oracle(dls_arm):
    f = dls_arm.clamped_mass_frequencies()
    assert f.shape == (2, 2)
    np.testing.assert_allclose(np.round(f, 2), [[0.48, 1.80], [2.18, 15.91]])
    m1 = dls_arm.modes[0]
    assert m1.shape([0.5])[0, 0] == pytest.approx(0.186, abs=5e-4)
    assert m1.shape([0.5], 1)[0, 0] == pytest.approx(0.657, abs=5e-4)


@pytest.mark.parametrize(
    "payload,expected",
    [(0.157, [[3.34, 13.4], [4.98, 62.0]]), (0.457, [[2.73, 10.1], [2.99, 44.2]])],
)
def test_quanser_frequencies(payload, expected):
    f = FlexibleArm(PlantParams.quanser_2dsfl(payload)).clamped_mass_frequencies()
    np.testing.assert_allclose(f[:, 0], np.array(expected)[:, 0], atol=0.006)
    np.testing.assert_allclose(f[:, 1], np.array(expected)[:, 1], atol=0.06)


def test_stiffness_is_modal(quanser_arm):
    K = quanser_arm.K
    n = quanser_arm.modes_per_link
    for i, modes in enumerate(quanser_arm.modes):
        blk = K[2 + i * n : 2 + (i + 1) * n, 2 + i * n : 2 + (i + 1) * n]
        np.testing.assert_allclose(
            blk, np.diag(modes.omega**2 * modes.modal_mass), rtol=1e-8, atol=1e-8 * blk.max()
        )
    assert np.all(K[:2] == 0) and np.all(K[:, :2] == 0)


# ---------------------------------------------------------------------- inertia matrix
@pytest.mark.parametrize("params", [QUANSER, DLS, PlantParams(elbow_inertia="absolute")])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_closed_form_matches_quadrature(params, n):
    arm = FlexibleArm(params, n)
    rng = np.random.default_rng(n)
    for _ in range(5):
        q, _ = random_state(arm, rng, scale=20.0)  # large deflections exercise every term
        B = arm.mass_matrix(q)
        Bq = arm.mass_matrix_quadrature(q)
        np.testing.assert_allclose(B, Bq, rtol=1e-10, atol=1e-12 * np.abs(B).max())


@settings(max_examples=40, deadline=None)
@given(
    th=st.lists(st.floats(-10, 10), min_size=2, max_size=2),
    d=st.lists(st.floats(-0.02, 0.02), min_size=4, max_size=4),
)
def test_mass_matrix_symmetric_positive_definite(quanser_arm, th, d):
    q = np.array(th + d)
    B = quanser_arm.mass_matrix(q)
    np.testing.assert_array_equal(B, B.T)
    assert np.linalg.eigvalsh(B).min() > 0.0


def test_christoffel_terms_and_skew_symmetry(quanser_arm, dls_arm):
    rng = np.random.default_rng(7)
    for arm in (quanser_arm, dls_arm, FlexibleArm(QUANSER, 3)):
        for _ in range(4):
            q, qd = random_state(arm, rng, scale=10.0)
            C = arm.coriolis_matrix(q, qd)
            h = arm.h(q, qd)
            np.testing.assert_allclose(C @ qd, h, rtol=1e-9, atol=1e-12 * np.abs(h).max())
            Bdot = np.einsum("kij,k->ij", arm.mass_matrix_derivatives(q), qd)
            N = Bdot - 2.0 * C
            np.testing.assert_allclose(N + N.T, 0.0, atol=1e-12 * np.abs(Bdot).max())


def test_h_against_finite_differences_of_quadrature_B(quanser_arm):
    """Independent route: h = B' q' - d(q'^T B q'/2)/dq with dB/dq by central differences."""
    arm = quanser_arm
    rng = np.random.default_rng(11)
    q, qd = random_state(arm, rng, scale=10.0)
    N = arm.n_coords
    dB = np.empty((N, N, N))
    for k in range(N):
        e = np.zeros(N)
        e[k] = 1e-6 if k < 2 else 1e-8
        dB[k] = (arm.mass_matrix_quadrature(q + e) - arm.mass_matrix_quadrature(q - e)) / (2 * e[k])
    Bdot = np.einsum("kij,k->ij", dB, qd)
    grad = 0.5 * np.einsum("kij,i,j->k", dB, qd, qd)
    h_fd = Bdot @ qd - grad
    np.testing.assert_allclose(arm.h(q, qd), h_fd, rtol=1e-5, atol=1e-7 * np.abs(h_fd).max())


def test_rigid_limit_matches_two_link_arm():
    """Very stiff links: the joint block of B is the rigid two-link inertia matrix."""
    p = QUANSER
    arm = FlexibleArm(p)
    th2 = 0.7
    B = arm.mass_matrix(np.array([0.3, th2, 0, 0, 0, 0]))
    m2, Mp = p.rho2 * p.l2, p.payload
    I1 = p.rho1 * p.l1**3 / 3
    I2 = p.rho2 * p.l2**3 / 3 + Mp * p.l2**2 + p.payload_inertia
    s2 = m2 * p.l2 / 2 + Mp * p.l2
    mr = p.m_h2 + m2 + Mp
    b12 = I2 + s2 * p.l1 * math.cos(th2)
    b11 = p.J_h1 + I1 + mr * p.l1**2 + I2 + 2 * s2 * p.l1 * math.cos(th2)
    b22 = I2 + p.J_h2
    np.testing.assert_allclose(B[:2, :2], [[b11, b12], [b12, b22]], rtol=1e-12)


# ---------------------------------------------------------------------- energy
def _free_drift(arm: FlexibleArm, q0, qd0, dt: float, duration: float) -> float:
    arm.reset(q0, qd0)
    e0 = arm.energy()
    worst = 0.0
    for _ in range(round(duration / dt)):
        arm.step((0.0, 0.0), dt)
        worst = max(worst, abs(arm.energy() - e0))
    return worst / e0


def test_energy_drift_shrinks_with_the_step():
    arm = FlexibleArm(DLS)
    q0 = np.array([0.3, -0.5, 0.01, 0.0, 0.01, 0.0])
    qd0 = np.array([1.0, -2.0, 0, 0, 0, 0])
    drifts = [_free_drift(arm, q0, qd0, dt, 1.0) for dt in (4e-3, 2e-3, 1e-3)]
    assert drifts[0] > 8 * drifts[1] > 64 * drifts[2]
    assert drifts[2] < 1e-7


def test_energy_drift_quanser_undamped():
    arm = FlexibleArm(QUANSER.with_damping(0.0))
    q0 = np.array([0.3, -0.5, 1e-3, 0.0, 1e-3, 0.0])
    qd0 = np.array([1.0, -2.0, 0, 0, 0, 0])
    d1 = _free_drift(arm, q0, qd0, 1e-3, 0.5)
    d4 = _free_drift(arm, q0, qd0, 2.5e-4, 0.5)
    assert d1 < 1e-4
    assert d4 < d1 / 10


def test_power_balance_instantaneous(quanser_arm):
    """dE/dt along the exact flow equals tau^T theta' - q'^T D q'."""
    arm = FlexibleArm(QUANSER.with_damping(0.05))
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd = random_state(arm, rng, scale=5.0)
        tau = rng.normal(0, 0.1, 2)
        arm.set_state(q, qd)
        x = arm.state
        f = np.concatenate((qd, arm.generalized_acceleration(q, qd, tau)))
        eps = 1e-6
        energies = []
        for sgn in (1.0, -1.0):
            arm.set_state(*np.split(x + sgn * eps * f, 2))
            energies.append(arm.energy())
        dEdt = (energies[0] - energies[1]) / (2 * eps)
        expected = tau @ qd[:2] - qd @ arm.D @ qd
        assert dEdt == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_power_balance_integrated():
    arm = FlexibleArm(QUANSER.with_damping(0.05))
    arm.reset()
    dt = 2.5e-4
    steps = 2000
    tau = np.array([0.05, -0.01])
    powers, energies = [], [arm.energy()]
    for _ in range(steps):
        powers.append(tau @ arm.qdot[:2] - arm.power_loss())
        arm.step(tau, dt)
        energies.append(arm.energy())
    powers.append(tau @ arm.qdot[:2] - arm.power_loss())
    p = np.array(powers)
    work = dt * (p.sum() - 0.5 * (p[0] + p[-1]))
    assert energies[-1] - energies[0] == pytest.approx(work, rel=1e-4)
    assert energies[-1] > 0


# ---------------------------------------------------------------------- physical sense
def test_initial_acceleration_tau_over_B11():
    """Joint 2 driven so the rigid elbow does not accelerate: theta1'' ~ tau1 / B11 at first."""
    arm = FlexibleArm(QUANSER)
    B = arm.mass_matrix(np.zeros(arm.n_coords))
    tau1 = 1e-3
    tau = np.array([tau1, B[1, 0] / B[0, 0] * tau1])
    T = 1.0  # several periods of the slowest mode: the elastic ripple averages out
    dt = 1e-3
    for _ in range(round(T / dt)):
        arm.step(tau, dt)
    a_mean = 2 * arm.q[0] / T**2
    assert a_mean == pytest.approx(tau1 / B[0, 0], rel=0.03)
    assert abs(arm.q[1]) < 0.05 * abs(arm.q[0])
    # and at t = 0 exactly, from rest, B q'' = tau
    qdd = arm.generalized_acceleration(np.zeros(6), np.zeros(6), tau)
    np.testing.assert_allclose(B @ qdd, np.r_[tau, 0, 0, 0, 0], atol=1e-15)


def test_free_elbow_initial_acceleration():
    """Stiff links, joint 2 free: the rigid Schur complement B11 - B12^2/B22 governs joint 1."""
    p = PlantParams.quanser_2dsfl()
    stiff = PlantParams(**{**p.__dict__, "EI1": p.EI1 * 100, "EI2": p.EI2 * 100})
    arm = FlexibleArm(stiff)
    B = arm.mass_matrix(np.zeros(6))
    tau1 = 1e-3
    T = 0.2
    for _ in range(1000):
        arm.step((tau1, 0.0), T / 1000, substeps=2)
    a = tau1 / (B[0, 0] - B[0, 1] ** 2 / B[1, 1])
    assert 2 * arm.q[0] / T**2 == pytest.approx(a, rel=1e-3)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_static_tip_deflection_beam_theory(n):
    """Tip force F normal to link 2 (joints held): d2(l2) -> F l^3 / (3 EI)."""
    arm = FlexibleArm(QUANSER, n)
    q = np.zeros(arm.n_coords)
    q[1] = 0.4
    F = 0.05
    # generalised force of the tip force via the tip Jacobian (complex step on the kinematics)
    N = arm.n_coords
    J = np.empty((2, N))
    for k in range(N):
        qc = q.astype(complex)
        qc[k] += 1e-30j
        J[:, k] = complex_step._positions(arm, qc)[3].imag / 1e-30
    normal = np.array([-math.sin(q[1]), math.cos(q[1])])
    Qf = J.T @ (F * normal)
    f = slice(2, N)
    delta = np.linalg.solve(arm.K[f, f], Qf[f])
    q[f] = delta
    arm.set_state(q)
    d2 = arm.tip_deflections()[1]
    exact = F * QUANSER.l2**3 / (3 * QUANSER.EI2)
    err = abs(d2 - exact) / exact
    assert err < {1: 0.05, 2: 0.01, 3: 0.003, 4: 0.002}[n]
    assert d2 < exact * (1 + 1e-9)  # Ritz: a truncated basis is stiffer


# ---------------------------------------------------------------------- integration API
def test_substeps_equal_smaller_steps():
    a, b = FlexibleArm(), FlexibleArm()
    tau = np.array([0.03, -0.005])
    for _ in range(20):
        a.step(tau, 1e-3, substeps=2)
        b.step(tau, 5e-4)
        b.step(tau, 5e-4)
    np.testing.assert_allclose(a.state, b.state, rtol=1e-12, atol=1e-15)
    assert a.time == pytest.approx(0.02)


def test_step_rejects_bad_input():
    arm = FlexibleArm()
    with pytest.raises(ShapeError):
        arm.step(np.zeros(3), 1e-3)
    with pytest.raises(NonFiniteError):
        arm.step([np.nan, 0.0], 1e-3)
    with pytest.raises(SettingError):
        arm.step([0.0, 0.0], 0.0)
    with pytest.raises(ShapeError):
        arm.reset(q=np.zeros(5))
    with pytest.raises(SettingError):
        FlexibleArm(modes_per_link=0)


def test_readouts(quanser_arm):
    arm = FlexibleArm()
    q = np.array([0.2, 0.5, 1e-3, -2e-4, 5e-4, 1e-4])
    arm.set_state(q)
    d = arm.tip_deflections()
    m1, m2 = arm.modes
    assert d[0] == pytest.approx(m1.shape([0.202])[:, 0] @ q[2:4])
    assert d[1] == pytest.approx(m2.shape([0.202])[:, 0] @ q[4:6])
    np.testing.assert_allclose(arm.tip_angles(), q[:2] + d / 0.202)
    # tip position: rigid chain plus the deflections, rotated by link 1's tip slope
    slope = m1.shape([0.202], 1)[:, 0] @ q[2:4]
    r = 0.202 * np.array([math.cos(0.2), math.sin(0.2)]) + d[0] * np.array(
        [-math.sin(0.2), math.cos(0.2)]
    )
    g = 0.2 + 0.5 + slope
    tip = (
        r
        + 0.202 * np.array([math.cos(g), math.sin(g)])
        + d[1] * np.array([-math.sin(g), math.cos(g)])
    )
    np.testing.assert_allclose(arm.tip_position(), tip, rtol=1e-13)
    states = np.tile(arm.state, (3, 1))
    assert arm.tip_angles(states).shape == (3, 2)
    assert arm.tip_position(states).shape == (3, 2)


# ---------------------------------------------------------------------- payload change
def test_set_payload_continuity():
    arm = FlexibleArm()
    tau = np.array([0.04, 0.008])
    for _ in range(300):
        arm.step(tau, 1e-3)
    before = {
        "theta": arm.q[:2],
        "thetad": arm.qdot[:2],
        "angles": arm.tip_angles(),
        "defl": arm.tip_deflections(),
        "pos": arm.tip_position(),
        "t": arm.time,
    }
    tip_rate_before = arm.qdot[4:6] @ arm._Phi2
    arm.set_payload(0.457)
    assert arm.params.payload == 0.457
    assert arm.params.payload_inertia == pytest.approx(9.45e-5, rel=2e-3)
    np.testing.assert_allclose(
        arm.clamped_mass_frequencies(), [[2.73, 10.1], [2.99, 44.2]], atol=0.06
    )
    np.testing.assert_array_equal(arm.q[:2], before["theta"])
    np.testing.assert_array_equal(arm.qdot[:2], before["thetad"])
    np.testing.assert_allclose(arm.tip_angles(), before["angles"], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(arm.tip_deflections(), before["defl"], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(arm.tip_position(), before["pos"], rtol=1e-12)
    assert arm.qdot[4:6] @ arm._Phi2 == pytest.approx(tip_rate_before, rel=1e-9)
    assert arm.time == before["t"]
    arm.step(tau, 1e-3)  # and it keeps running
    kept = FlexibleArm()
    kept.step(tau, 1e-3)
    x = kept.state
    kept.set_payload(0.457, reexpress=False)
    np.testing.assert_array_equal(kept.state, x)


# ---------------------------------------------------------------------- deflection floor
def test_quintic_reference_derivatives():
    t = np.linspace(0, 8, 8001)
    th, thd, thdd = quintic_reference(t)
    np.testing.assert_allclose(th[-1], [math.pi / 4, math.pi / 6])
    np.testing.assert_allclose(np.gradient(th, t, axis=0)[1:-1], thd[1:-1], atol=1e-5)
    # (the jerk jumps at t = 4 s, where the difference quotient is off by ~2e-4)
    np.testing.assert_allclose(np.gradient(thd, t, axis=0)[1:-1], thdd[1:-1], atol=3e-4)


def test_quintic_reference_is_the_runners_reference():
    from tlfm_rs.trajectory import paper_reference

    t = np.linspace(-0.5, 1.5, 2001)
    kw = {"target": (1.0, -1.0), "td": 1.0, "start": (0.5, 0.25)}
    th, thd, thdd = quintic_reference(t, **kw)
    np.testing.assert_array_equal(th, paper_reference(t, **kw))
    np.testing.assert_allclose(np.gradient(th, t, axis=0)[1:-1], thd[1:-1], atol=2e-5)
    np.testing.assert_allclose(np.gradient(thd, t, axis=0)[1:-1], thdd[1:-1], atol=2e-2)
    still = (t <= 0.0) | (t >= 1.0)
    assert np.all(thd[still] == 0.0) and np.all(thdd[still] == 0.0)
    np.testing.assert_allclose(th[t >= 1.0], np.tile([1.0, -1.0], (int((t >= 1.0).sum()), 1)))
    with pytest.raises(SettingError):
        quintic_reference(t, td=0.0)


def test_deflection_floor_physics():
    arm = FlexibleArm()
    t = np.arange(0, 4.0, 2e-3)
    th, thd, thdd = quintic_reference(t)
    full = arm.quasi_static_deflection(t, th, thd, thdd)
    assert full.tip_deflection.shape == (t.size, 2)
    assert full.max_link2 == pytest.approx(np.abs(full.tip_deflection[:, 1]).max())
    # inertial loads scale linearly with the reference, centrifugal ones quadratically
    half = arm.quasi_static_deflection(t, th / 2, thd / 2, thdd / 2)
    assert 0.45 < half.max_link2 / full.max_link2 < 0.55
    # heavier payload, larger floor
    heavy = FlexibleArm(PlantParams.quanser_2dsfl(0.457)).quasi_static_deflection(t, th, thd, thdd)
    assert heavy.max_link2 > 2 * full.max_link2
    # at rest with zero acceleration there is no deflection
    assert np.all(full.tip_deflection[0] == 0)
    # order of magnitude from beam theory: tip load ~ (Mp + m2/3) * tip acceleration
    p = arm.params
    acc = np.max(np.abs(thdd[:, 0] * (p.l1 + p.l2) + thdd[:, 1] * p.l2))
    est = (p.payload + p.rho2 * p.l2 / 3) * acc * p.l2**3 / (3 * p.EI2)
    assert 0.5 * est < full.max_link2 < 2 * est


@pytest.mark.slow
def test_deflection_floor_default_reference_matches_explicit():
    arm = FlexibleArm()
    t = np.arange(8001) * 1e-3
    th, thd, thdd = quintic_reference(t)
    a = arm.deflection_floor()
    b = arm.quasi_static_deflection(t, th, thd, thdd).max_link2
    assert a == pytest.approx(b, rel=1e-12)
    # finite-difference derivatives give nearly the same floor
    c = arm.quasi_static_deflection(t, th).max_link2
    assert c == pytest.approx(a, rel=1e-3)


# ---------------------------------------------------------------------- experiment
def test_bang_bang_profile():
    t = np.arange(0, 6, 1e-3)
    tau = bang_bang_torques(t)
    assert tau.shape == (t.size, 2)
    np.testing.assert_allclose(np.abs(tau).max(axis=0), [0.042, 0.008])
    assert abs(tau[:, 0].sum()) < 1e-9  # symmetric: zero net impulse
    np.testing.assert_allclose(bang_bang_torques(0.75), [0.042, 0.008])
    np.testing.assert_allclose(bang_bang_torques(1.25), [-0.042, -0.008])
    np.testing.assert_allclose(bang_bang_torques(5.0), [0.0, 0.0])


@pytest.mark.slow
def test_openloop_experiment_writes_figures(tmp_path):
    res = openloop_experiment(duration=1.5, out_dir=tmp_path)
    assert res.theta.shape == res.tip_deflection.shape == (1501, 2)
    assert len(res.files) == 5 and all(f.stat().st_size > 1000 for f in res.files)
    summary = res.summary()
    assert summary["theta1_max_deg"] > 0 and summary["d2_max_abs_mm"] > 0


def test_natural_frequencies_scale_with_stiffness_and_step_limit():
    p = PlantParams.quanser_2dsfl()
    base = FlexibleArm(p).natural_frequencies()
    stiff = FlexibleArm(PlantParams(**{**p.__dict__, "EI1": p.EI1 * 4, "EI2": p.EI2 * 4}))
    np.testing.assert_allclose(stiff.natural_frequencies(), 2 * base, rtol=1e-10)
    arm = FlexibleArm(p, 3)
    assert arm.max_stable_step() < 1e-3  # the third modes need sub-steps at 1 ms
    arm.reset(np.r_[0, 0, 0, 0, 1e-5, 0, 0, 0], None)
    for _ in range(200):
        arm.step((0.0, 0.0), 1e-3, substeps=2)
    assert np.all(np.abs(arm.q[2:]) < 1e-3)


def test_divergence_raises_non_finite_error():
    """Above the RK4 limit the run diverges; the plant says so with NonFiniteError."""
    arm = FlexibleArm(QUANSER, 3)
    assert arm.max_stable_step() < 1e-3
    arm.reset(np.r_[0, 0, 0, 0, 1e-5, 0, 0, 0], None)
    with pytest.raises(NonFiniteError):
        for _ in range(5000):
            arm.step((0.0, 0.0), 1e-3)


def test_model_queries_reject_bad_coordinates_with_named_errors():
    arm = FlexibleArm()
    q = np.zeros(arm.n_coords)
    for call in (lambda v: arm.mass_matrix(v), lambda v: arm.h(v, q),
                 lambda v: arm.generalized_acceleration(q, v), lambda v: arm.natural_frequencies(v)):
        with pytest.raises(ShapeError):
            call(np.zeros(arm.n_coords + 1))
        with pytest.raises(ShapeError):
            call("abc")
        bad = q.copy()
        bad[1] = np.nan
        with pytest.raises(NonFiniteError):
            call(bad)
    for tau in ([1.0], [1.0, 2.0, 3.0], [np.inf, 0.0]):
        with pytest.raises((ShapeError, NonFiniteError), match="tau"):
            arm.generalized_acceleration(q, q, tau)
