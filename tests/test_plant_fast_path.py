"""The plant's step path (``tlfm_rs.plant.rk4``: stages in preallocated rows, one product for
mass matrix and right-hand side, the solve in place) agrees with the plain reference form
(``_deriv`` / ``_rk4_reference``)."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from tlfm_rs import FlexibleArm, PlantParams
from tlfm_rs.errors import NonFiniteError


def random_state(arm: FlexibleArm, rng: np.random.Generator) -> np.ndarray:
    """A state of the size a run sees: angles and rates of order 1, deflections of mm."""
    N = arm.n_coords
    x = rng.normal(scale=0.5, size=2 * N)
    x[2:N] *= 2e-3
    x[N + 2 :] *= 2e-2
    return x


@pytest.mark.parametrize(
    "modes, payload, substeps",
    [(2, 0.157, 1), (2, 0.457, 1), (1, 0.0, 1), (3, 0.457, 2), (2, 0.157, 3), (4, 0.157, 4)],
)
def test_step_matches_the_reference_on_random_states(
    modes: int, payload: float, substeps: int
) -> None:
    """One step from random states and torques equals the plain RK4 within 1e-12 (relative to
    the state's size).  With three or more modes per link the stiff high modes (above 500 Hz)
    amplify rounding: two correct orders of the same sums differ by up to ~4e-12 there."""
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=payload), modes)
    tol = 1e-12 if modes <= 2 else 1e-11
    N = arm.n_coords
    rng = np.random.default_rng(100 * modes + substeps)
    for _ in range(100):
        x = random_state(arm, rng)
        tau = rng.uniform(-0.5, 0.5, size=2)
        dt = float(rng.choice([1e-3, 5e-4]))
        arm.set_state(x[:N], x[N:])
        got = arm.step(tau, dt, substeps)
        want = arm._rk4_reference(x, float(tau[0]), float(tau[1]), dt / substeps, substeps)
        assert not np.shares_memory(got, x)
        np.testing.assert_allclose(got, want, rtol=0, atol=tol * max(1.0, np.max(np.abs(want))))
        assert np.any(got != x)


def test_copies_and_pickles_step_on_their_own_buffers() -> None:
    """A copy, a deep copy and an unpickled arm step exactly like the original, and stepping
    one does not disturb the others (each has its own workspace)."""
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=0.457))
    rng = np.random.default_rng(5)
    x = random_state(arm, rng)
    arm.set_state(x[: arm.n_coords], x[arm.n_coords :])
    others = [copy.copy(arm), copy.deepcopy(arm), pickle.loads(pickle.dumps(arm))]
    # a pickle of an older version lacks the step path's and read-outs' blocks: rebuilt
    state = copy.deepcopy(arm).__getstate__()
    for name in ("_T_defl", "_T_tip", "_T_pos", "_lengths"):
        del state[name]
    old = FlexibleArm.__new__(FlexibleArm)
    old.__setstate__(state)
    others.append(old)
    taus = rng.uniform(-0.3, 0.3, size=(50, 2))
    ref = [arm.step(t, 1e-3).copy() for t in taus]
    for other in others:
        got = [other.step(t, 1e-3).copy() for t in taus]
        np.testing.assert_array_equal(np.array(got), np.array(ref))
        np.testing.assert_array_equal(other.tip_position(), arm.tip_position())


def test_a_diverged_step_leaves_the_arm_usable() -> None:
    """After a NonFiniteError the state is unchanged and the next steps from a sane state equal
    those of a fresh arm: nothing of the failed step stays in the workspace."""
    arm = FlexibleArm(PlantParams.quanser_2dsfl(), 3)
    fresh = FlexibleArm(PlantParams.quanser_2dsfl(), 3)
    N = arm.n_coords
    arm.reset(np.r_[0, 0, 0, 0, 1e-5, 0, 0, 0], None)
    with pytest.raises(NonFiniteError):
        for _ in range(5000):
            before = arm.state
            arm.step((0.0, 0.0), 1e-3)
    np.testing.assert_array_equal(arm.state, before)
    rng = np.random.default_rng(9)
    x = random_state(arm, rng)
    for a in (arm, fresh):
        a.reset(x[:N], x[N:])
    for _ in range(20):
        tau = rng.uniform(-0.3, 0.3, size=2)
        np.testing.assert_array_equal(arm.step(tau, 1e-3, 2), fresh.step(tau, 1e-3, 2))


@pytest.mark.parametrize("modes, payload", [(2, 0.157), (1, 0.0), (3, 0.457)])
def test_derivative_matches_the_reference_form(modes: int, payload: float) -> None:
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=payload), modes)
    rng = np.random.default_rng(modes)
    out = np.empty(2 * arm.n_coords)
    for _ in range(50):
        x = rng.normal(scale=0.3, size=2 * arm.n_coords)
        x[2 : arm.n_coords] *= 1e-2  # modal coordinates are small
        tau = rng.uniform(-1.0, 1.0, size=2)
        want = arm._deriv(x, *tau)
        arm._deriv_into(x, *tau, out)
        np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


@pytest.mark.parametrize("substeps", [1, 2])
def test_trajectory_matches_the_reference_integration(substeps: int) -> None:
    """2 s of random torques with a payload change: the state stays within 1e-12."""
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=0.157))
    ref = arm.state
    rng = np.random.default_rng(substeps)
    worst = 0.0
    for k in range(2000):
        if k == 1000:
            arm.set_payload(0.457)
            # the arm re-expresses its state in the new modes; follow it exactly
            ref = arm.state
        tau = rng.uniform(-0.5, 0.5, size=2)
        x = arm.step(tau, 1e-3, substeps)
        ref = arm._rk4_reference(ref, float(tau[0]), float(tau[1]), 1e-3 / substeps, substeps)
        worst = max(worst, float(np.max(np.abs(x - ref))))
    assert np.max(np.abs(ref)) > 0.05  # the arm moved
    assert worst <= 1e-12, worst


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_one_state_read_outs_equal_the_vectorised_ones(modes: int) -> None:
    """The read-outs of one state (their own short path) equal those of a batch (to rounding:
    a batch takes matrix products, one state dot products)."""
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=0.457), modes)
    rng = np.random.default_rng(modes)
    states = rng.normal(scale=0.3, size=(20, 2 * arm.n_coords))
    states[:, 2 : arm.n_coords] *= 1e-2
    batch = {f: getattr(arm, f)(states) for f in ("tip_deflections", "tip_angles",
                                                  "tip_position")}
    for i, x in enumerate(states):
        for f, want in batch.items():
            got = getattr(arm, f)(x)
            assert got.shape == (2,), f
            np.testing.assert_allclose(got, want[i], rtol=1e-14, atol=1e-18, err_msg=f)
    for i in (3, 7):  # the current state's read-outs (their own products)
        arm.set_state(states[i, : arm.n_coords], states[i, arm.n_coords :])
        for f, want in batch.items():
            got = getattr(arm, f)()
            assert got.shape == (2,), f
            np.testing.assert_allclose(got, want[i], rtol=1e-14, atol=1e-18, err_msg=f)
        np.testing.assert_array_equal(arm.joint_angles(), states[i, :2])
