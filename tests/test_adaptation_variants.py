"""scripts/adaptation_variants.py: the prototypes measured in docs/nampc.md, "Known limits"."""

from __future__ import annotations

import math

import numpy as np
import pytest
from repo_scripts import load
from tlfm_rs.backend import kernels
from tlfm_rs.controllers import model_options
from tlfm_rs.controllers.nampc import NampcController
from tlfm_rs.identification import identify_model
from tlfm_rs.scenario import run_scenario
from tlfm_rs.tuning import tuned_options

#: A short mid-move switch: the RLS updates during and after the move.
RUN = {"payload": 0.157, "td": 3.0, "duration": 4.0, "payload_switch": (1.5, 0.457)}


def _script():
    return load("scripts/adaptation_variants.py")


@pytest.fixture(scope="module")
def model():
    return identify_model(payload_hint=0.157, **model_options("nampc"))


def _run(ctrl):
    result = run_scenario(ctrl, **RUN)
    assert result.stopped_at is None
    return np.asarray(result.torque), ctrl


def test_neutral_prototypes_are_the_preset(model):
    script = _script()
    preset = tuned_options("nampc")
    plain, ctrl = _run(NampcController(model, **preset))
    assert ctrl.updates > 0  # the comparison covers adapting model steps
    torque, _ = _run(script.ExcitationWindow(model, window=math.inf, **preset))
    assert np.array_equal(torque, plain)
    torque, _ = _run(script.ReferenceProbe(model, amplitude=0.0, **preset))
    assert np.array_equal(torque, plain)
    # no leakage: the estimates are written back unchanged (to rounding: theta0 + (theta -
    # theta0)); the covariance and the histories are untouched
    torque, _ = _run(script.Leakage(model, leak=0.0, **preset))
    np.testing.assert_allclose(torque, plain, rtol=0, atol=1e-9)


def _updates_by_tick(ctrl):
    """Run ``ctrl`` and return its RLS update count at every tick."""
    counted = []
    step = ctrl.step

    def counting_step(k, y, reference):
        counted.append((k, ctrl.updates))
        return step(k, y, reference)

    ctrl.step = counting_step
    _run(ctrl)
    return counted


def test_excitation_window_stops_the_updates_once_the_reference_rests(model):
    script = _script()
    preset = tuned_options("nampc")
    window = 0.1
    ctrl = script.ExcitationWindow(model, window=window, **preset)
    dt = float(model.tick)
    # the averaged reference sample of a model step covers the next model period
    rest_from = RUN["td"] + window + 2 * ctrl.decimation * dt
    at_rest = [u for k, u in _updates_by_tick(ctrl) if k * dt >= rest_from]
    assert at_rest and at_rest[0] == at_rest[-1]  # no update after the window
    plain = [u for k, u in _updates_by_tick(NampcController(model, **preset))
             if k * dt >= rest_from]
    assert plain[-1] > plain[0]  # where the plain loop does update


def test_leakage_pulls_the_estimates_back_to_the_identified_ones(model):
    script = _script()
    preset = tuned_options("nampc")
    ctrl = script.Leakage(model, leak=1.0, **preset)
    _run(ctrl)
    # full leakage: after every model step the estimates are the identified ones again
    for theta, theta0 in zip(ctrl.thetas, model.thetas):
        np.testing.assert_allclose(theta, theta0, rtol=0, atol=1e-14)


def test_record_prior_is_the_fits_own_information(model):
    script = _script()
    ctrl = script.RecordPrior(model, **tuned_options("nampc"))
    n = int(model.diagnostics["n_train"])
    ridge = float(model.diagnostics["ridge"])
    for s, cov in zip(model._structures(kernels("core")), ctrl.kernel.covariances):
        phi = np.asarray(s.regressor_matrix(model.y_data[:n], model.u_data[:n])[0])
        info = phi.T @ phi
        info += ridge * np.trace(info) / len(info) * np.eye(len(info))
        # P0 = (Phi'Phi + ridge)^-1: the RLS starts with the batch fit's information (to the
        # rounding of its UD factors, relative to the largest entry)
        p0 = np.linalg.inv(info)
        assert np.abs(np.asarray(cov) - p0).max() <= 1e-7 * np.abs(p0).max()
    scaled = script.RecordPrior(model, scale=100.0, **tuned_options("nampc"))
    np.testing.assert_allclose(np.asarray(scaled.kernel.covariances[0]),
                               100.0 * np.asarray(ctrl.kernel.covariances[0]), rtol=1e-9)


def test_fallback_predicts_with_the_identified_model_as_the_kernel_does(model):
    # with the adaptation off the kernel's estimates stay the identified ones, so the
    # prototype's own one-step errors (from its sample and torque histories) must equal the
    # kernel's a-priori errors at every model step: its histories are the kernel's
    script = _script()
    ctrl = script.Fallback(model, window=10, **{**tuned_options("nampc"), "adapt": False})
    _run(ctrl)
    assert len(ctrl.error_log) == RUN["duration"] / (ctrl.decimation * float(model.tick))
    scale = max(float(np.abs(a).max()) for a, _ in ctrl.error_log)
    assert scale > 0.0
    for adapted, identified in ctrl.error_log:
        np.testing.assert_allclose(identified, adapted, rtol=0, atol=1e-9 * scale)
    assert ctrl.fallbacks == 0  # nothing to fall back from


def test_reference_probe_starts_at_the_first_update(model):
    script = _script()
    preset = tuned_options("nampc")
    plain, _ = _run(NampcController(model, **preset))
    first = next(k for k, u in _updates_by_tick(NampcController(model, **preset)) if u > 0)
    torque, _ = _run(script.ReferenceProbe(model, amplitude=1e-4, **preset))
    # the same loop up to the first update, a probed one from there
    assert np.array_equal(torque[:first], plain[:first])
    assert not np.array_equal(torque[first:], plain[first:])


def test_rest_window_adapts_only_while_the_reference_moves(model):
    script = _script()
    preset = tuned_options("nampc")
    ctrl = script.RestWindow(model, window=0.0, **preset)
    dt = float(model.tick)
    rest_from = RUN["td"] + 2 * ctrl.decimation * dt
    counted = _updates_by_tick(ctrl)
    during = [u for k, u in counted if k * dt < RUN["td"]]
    at_rest = [u for k, u in counted if k * dt >= rest_from]
    assert during[-1] > 0 and at_rest[0] == at_rest[-1] == during[-1]
    # the move's estimates are dropped once the reference rests: the identified ones, p0 I
    assert ctrl.restores == 1
    for theta, theta0, cov in zip(ctrl.thetas, model.thetas, ctrl.kernel.covariances):
        np.testing.assert_array_equal(theta, theta0)
        np.testing.assert_array_equal(cov, preset["p0"] * np.eye(len(theta0)))
    # restore_only: the same restore, and the dead zone goes on deciding (the plain loop's
    # updates at rest)
    again = script.RestWindow(model, window=0.0, restore_only=True, **preset)
    counted = _updates_by_tick(again)
    at_rest = [u for k, u in counted if k * dt >= rest_from]
    assert again.restores == 1 and at_rest[-1] > at_rest[0]


def test_torque_probe_is_applied_and_regressed_on(model):
    script = _script()
    preset = tuned_options("nampc")
    plain, _ = _run(NampcController(model, **preset))
    # a zero probe: the kernel rebuilt from its state at every model step changes nothing
    torque, _ = _run(script.TorqueProbe(model, amplitude=(0.0, 0.0), **preset))
    assert np.array_equal(torque, plain)
    ctrl = script.TorqueProbe(model, amplitude=(2e-3, 5e-4), **preset)
    torque, _ = _run(ctrl)
    first = ctrl._probe_from
    assert first is not None
    assert np.array_equal(torque[:first], plain[:first])
    m = ctrl.decimation
    probed = torque[first:first + round(ctrl.duration / float(model.tick))]
    # held over each model period, and not the plain loop's
    blocks = probed[: len(probed) // m * m].reshape(-1, m, 2)
    assert np.all(blocks == blocks[:, :1, :])
    assert not np.allclose(probed, plain[first:first + len(probed)], rtol=0, atol=1e-4)
    # at a probed model step the kernel's input history holds the applied torque, not the
    # one it solved for: the RLS regresses on what the arm got
    again = script.TorqueProbe(model, amplitude=(2e-3, 5e-4), **preset)
    seen = []
    step = again.step

    def spying_step(k, y, reference):
        u = step(k, y, reference)
        if again._probe_from is not None and (k - again._probe_from) % m == 0 and len(seen) < 5:
            state = again.kernel.__reduce__()[1][0]
            ring = state["u_ring"]
            row = (ring["head"] - 1) % (len(ring["data"]) // 2)
            seen.append((np.asarray(u), np.asarray(ring["data"][2 * row:2 * row + 2]),
                         np.asarray(again.kernel.last_solution.u)))
        return u

    again.step = spying_step
    _run(again)
    assert len(seen) == 5
    for applied, recorded, solved in seen[1:]:
        np.testing.assert_array_equal(recorded, applied)
        assert not np.allclose(applied, solved, rtol=0, atol=1e-6)


def test_horizon_fallback_predicts_from_the_kernels_history(model):
    # one start, a one-step horizon, no adaptation: the misfit of the identified estimates at
    # a model step is the squared a-priori error the kernel computed for that sample, so the
    # prototype's sample and torque histories are aligned with the kernel's
    script = _script()
    options = {**tuned_options("nampc"), "adapt": False, "horizon": 1, "horizon_start": 1,
               "moves": 1}
    ctrl = script.HorizonFallback(model, starts=1, **options)
    pairs = []
    step = ctrl.step

    def checking_step(k, y, reference):
        model_step = ctrl._counter % ctrl.decimation == 0
        before = np.asarray(ctrl.kernel.prediction_errors(ctrl._sample(y))) if model_step else None
        u = step(k, y, reference)
        if model_step and ctrl._counter > ctrl._keep * ctrl.decimation:
            ys, us = np.asarray(ctrl._ys), np.asarray(ctrl._us)
            pairs.append((ctrl._misfit(ctrl.model.thetas, ys, us), float(before @ before)))
        return u

    ctrl.step = checking_step
    # a one-step horizon is a poor controller: only the history matters here
    run_scenario(ctrl, payload=0.157, duration=2.5)
    assert len(pairs) > 50 and max(b for _, b in pairs) > 0.0
    for misfit, squared_error in pairs:
        assert misfit == pytest.approx(squared_error, rel=1e-9, abs=1e-30)
    assert ctrl.restores == 0  # nothing adapted, nothing to go back from


def test_directional_forgetting_discounts_the_information_along_the_regressor_only(model):
    script = _script()
    preset = tuned_options("nampc")
    lam = float(preset["forgetting"])
    seen = []

    class Spy(script.DirectionalForgetting):
        def _sample(self, y):
            self.last_sample = super()._sample(y)
            return self.last_sample

        def _gate(self, errors):
            before = [np.array(p) for p in self._kernel.covariances]
            thetas = [np.array(t) for t in self._kernel.thetas]
            ys, us = np.asarray(self._ys), np.asarray(self._us)
            super()._gate(errors)
            if self._kernel.adapt and self._counter > 0 and len(seen) < 4:
                phis = [np.asarray(s.regressor(ys, us, np.zeros_like(ys)))
                        for s in self._structures]
                # the rebuilt regressor is the kernel's: it gives the kernel's a-priori errors
                for i, (phi, theta) in enumerate(zip(phis, thetas)):
                    predicted = self.last_sample[i] - ys[-1, i] - phi @ theta
                    assert predicted == pytest.approx(errors[i], rel=1e-9, abs=1e-15)
                seen.append((before, [np.array(p) for p in self._kernel.covariances], phis))

    ctrl = Spy(model, **preset)
    assert ctrl.directional == lam and ctrl.rls_settings["forgetting"] == 1.0
    _run(ctrl)
    assert len(seen) == 4 and ctrl.discounts == ctrl.updates  # one discount per update
    rng = np.random.default_rng(0)
    for before, after, phis in seen:
        for p, p_new, phi in zip(before, after, phis):
            r, r_new = np.linalg.inv(p), np.linalg.inv(p_new)
            # the information along phi shrinks by lambda ...
            np.testing.assert_allclose(phi @ r_new @ phi, lam * (phi @ r @ phi), rtol=1e-7)
            # ... and is kept in every direction R-orthogonal to phi
            v = rng.standard_normal(len(phi))
            w = v - (v @ r @ phi) / (phi @ r @ phi) * phi
            np.testing.assert_allclose(r_new @ w, r @ w, rtol=0,
                                       atol=1e-7 * np.linalg.norm(r) * np.linalg.norm(w))


def test_held_response_keeps_the_linear_response_at_the_held_frequencies(model):
    script = _script()
    preset = tuned_options("nampc")
    ctrl = script.HeldResponse(model, hold_hz=(6.0, 12.0), **preset)
    assert ctrl.free_dims == [28 - 16, 28 - 16]  # 4 polynomial values x (re, im) x 2 frequencies
    _run(ctrl)
    assert ctrl.updates > 0
    moved = max(float(np.max(np.abs(np.asarray(t) - t0)))
                for t, t0 in zip(ctrl.thetas, model.thetas))
    assert moved > 1e-4  # the estimates did move ...
    for hz in (6.0, 12.0):  # ... and the response there did not
        held = script._gain(model, ctrl.thetas, hz)
        assert held == pytest.approx(script._gain(model, model.thetas, hz), rel=1e-6)
    # elsewhere it did
    assert script._gain(model, ctrl.thetas, 0.5) != pytest.approx(
        script._gain(model, model.thetas, 0.5), rel=1e-3)


def test_held_response_at_the_models_modes_and_the_registered_prototype(model, monkeypatch):
    import tlfm_rs.controllers as registry
    from tlfm_rs.controllers import make_controller

    script = _script()
    (f1, _), (f2, _) = script._mode_list(model, model.thetas)[:2]
    label, cls, extra = script._variant("hold=modes")
    assert cls is script.HeldResponse and extra == {"hold_hz": "modes"}
    monkeypatch.setitem(registry.CONTROLLERS, "nampc", registry.CONTROLLERS["nampc"])
    script._register((label, cls, extra))
    ctrl = make_controller("nampc", model=model)  # the package's preset, as a study's trial
    assert isinstance(ctrl, script.HeldResponse)
    assert ctrl.hold_hz == (f1, 0.5 * (f1 + f2), f2) and 4.0 < f1 < f2 < 12.0
    assert ctrl.rls_settings["p0"] == tuned_options("nampc")["p0"]
