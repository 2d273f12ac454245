"""The plant's step path (one product for mass matrix and right-hand side, stages in one
buffer) agrees with the plain reference form (``_deriv`` / ``_rk4_reference``)."""

from __future__ import annotations

import numpy as np
import pytest
from tlfm_rs import FlexibleArm, PlantParams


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
    arm.set_state(states[3, : arm.n_coords], states[3, arm.n_coords :])
    np.testing.assert_allclose(arm.tip_angles(), batch["tip_angles"][3], rtol=1e-14)
