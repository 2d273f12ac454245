"""NAMPC closed loop on the plant: acceptance scenarios and the Controller-protocol wrapper."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from tlfm_rs import reference, run_scenario
from tlfm_rs.backend import kernels
from tlfm_rs.controllers import make_controller, model_options
from tlfm_rs.controllers.nampc import NampcController, make_nampc
from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.identification import IdentifiedModel, identify_model
from tlfm_rs.scenario import ScenarioResult


def _bare_kernel(model: IdentifiedModel, loop: NampcController) -> reference.NampcKernel:
    """The numpy kernel with the loop's settings (horizon 5), fed by hand in the tests."""
    return reference.NampcKernel(
        model.structures_reference(),
        model.thetas,
        horizon=5,
        moves=loop.settings["moves"],
        q=loop.settings["q"],
        r_u=loop.settings["r_u"],
        r_du=loop.settings["r_du"],
        u_min=loop.settings["u_min"],
        u_max=loop.settings["u_max"],
        decimation=model.decimation,
        forgetting=loop.rls_settings["forgetting"],
        p0=loop.rls_settings["p0"],
    )


SCENARIOS = {
    "0.157kg": {"payload": 0.157},
    "0.457kg": {"payload": 0.457},
    "switch": {"payload": 0.157, "payload_switch": (4.0, 0.457)},
}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_acceptance(scenario: str) -> None:
    """The class defaults (``preset=False``) on the paper's three scenarios."""
    kwargs = SCENARIOS[scenario]
    # the model is identified at the payload the scenario starts with (never told of a switch)
    m = identify_model(payload_hint=kwargs["payload"], **model_options("nampc"))
    controller = make_controller("nampc", payload_hint=kwargs["payload"], model=m, preset=False)
    result = run_scenario(controller, **kwargs)
    metrics = result.metrics()
    assert result.stopped_at is None
    assert max(metrics["final_tracking_error_mrad"]) < 5.0
    # NAMPC's claim in the paper: a small link-2 tracking error at modest torque (NAC: 1.7-1.8
    # mrad on these scenarios, docs/nampc.md)
    assert metrics["max_tracking_error_mrad"][1] < 1.0
    assert max(metrics["max_torque_nm"]) < 1.0
    assert metrics["stable"]


def _late_ripple_mm(result: ScenarioResult) -> float:
    """Largest link-2 tip deflection (mm) over t in [6, 8] s, after the move has ended."""
    return float(np.abs(result.tip_deflection[result.t >= 6.0, 1]).max()) * 1e3


def test_payload_mismatch_is_stable(model: IdentifiedModel) -> None:
    """Model identified at 0.157 kg, arm carrying 0.457 kg from the start: RLS copes."""
    result = run_scenario(NampcController(model), payload=0.457)
    metrics = result.metrics()
    assert metrics["stable"]
    assert max(metrics["final_tracking_error_mrad"]) < 5.0


def test_preview_subsampled_at_the_model_rate(model: IdentifiedModel) -> None:
    """The wrapper feeds the kernel r(k + (j+1) m) for j = 0..Np-1, and holds between."""
    # dead_zone=0: the kernel adapts on every model step, as the bare kernel below
    loop = NampcController(model, backend="reference", horizon=5, dead_zone=0.0)
    m = model.decimation
    assert loop.preview == 5 * m
    kernel = _bare_kernel(model, loop)
    y0 = np.array([0.001, -0.002])
    loop.reset(y0, dt=1e-3)
    kernel.reset(y0)
    rng = np.random.default_rng(3)
    ticks = np.arange(200)
    r_all = 0.05 * np.sin(np.stack([ticks, 0.5 * ticks], axis=1) * 1e-2)
    for k in range(3 * m):
        y = y0 + 1e-4 * rng.standard_normal(2)
        window = r_all[k + 1 : k + 1 + loop.preview]
        u_loop = loop.step(k, y, window)
        u_ref = kernel.tick(y, window[m - 1 :: m])
        np.testing.assert_allclose(u_loop, u_ref, rtol=1e-12, atol=1e-15)


def test_reset_restarts_from_the_identified_model(model: IdentifiedModel) -> None:
    loop = NampcController(model, dead_zone=0.0)  # adapt on every model step
    a = run_scenario(loop, duration=1.0)
    adapted = [t.copy() for t in loop.thetas]
    b = run_scenario(loop, duration=1.0)
    np.testing.assert_array_equal(a.torque, b.torque)
    assert any(not np.array_equal(x, y) for x, y in zip(adapted, model.thetas))


def test_core_backend_used_when_available(model: IdentifiedModel) -> None:
    from tlfm_rs import _core

    loop = NampcController(model)
    if hasattr(_core, "NampcKernel"):
        assert loop.backend == "core"
        assert kernels() is _core
    else:  # pragma: no cover - extension built without the controller
        assert loop.backend == "reference"
    assert NampcController(model, backend="reference").backend == "reference"


def test_settings_validated(model: IdentifiedModel) -> None:
    with pytest.raises(SettingError):
        NampcController(model, horizon=3, moves=5)
    with pytest.raises(SettingError):
        NampcController(model, u_min=1.0, u_max=-1.0)
    with pytest.raises(SettingError):
        NampcController(model, backend="fortran")
    with pytest.raises(SettingError):
        NampcController(object())
    for bad in (0, 10_000, 2.5, "3", True, np.bool_(True)):  # beyond any horizon, not an int
        with pytest.raises(SettingError, match="horizon_start"):
            NampcController(model, horizon_start=bad)


def test_horizon_start_reaches_the_kernel(model: IdentifiedModel) -> None:
    """The first costed step is the kernel's (both backends agree) and changes the loop."""
    torque = {
        backend: run_scenario(NampcController(model, horizon_start=6, backend=backend),
                              duration=0.6).torque
        for backend in ("core", "reference")
    }
    np.testing.assert_allclose(torque["core"], torque["reference"], rtol=1e-9, atol=1e-12)
    every_step = run_scenario(NampcController(model), duration=0.6).torque
    assert np.max(np.abs(every_step - torque["core"])) > 1e-6
    assert NampcController(model, horizon_start=6).settings["horizon_start"] == 6


def test_dt_must_match_the_model(model: IdentifiedModel) -> None:
    loop = NampcController(model)
    with pytest.raises(SettingError):
        loop.reset(np.zeros(2), dt=2e-3)


def test_short_preview_rejected(model: IdentifiedModel) -> None:
    loop = NampcController(model)
    loop.reset(np.zeros(2), dt=1e-3)
    with pytest.raises(ShapeError):
        loop.step(0, np.zeros(2), np.zeros((loop.preview - 1, 2)))


# ---------------------------------------------------------------------- measurement noise


def test_noise_estimate_from_the_1ms_samples(model: IdentifiedModel) -> None:
    """White noise of 0.1 mrad on a slow ramp is recovered from the second differences."""
    rng = np.random.default_rng(5)
    for sigma in (1e-4, 0.0):
        loop = NampcController(model, adapt=False)
        loop.reset(np.zeros(2), dt=1e-3)
        window = np.zeros((loop.preview, 2))
        for k in range(3000):
            y = np.array([1e-4 * k, -5e-5 * k]) + sigma * rng.standard_normal(2)
            loop.step(k, y, window)
        if sigma:
            np.testing.assert_allclose(loop.noise_estimate, sigma, rtol=0.15)
        else:
            assert np.all(loop.noise_estimate < 1e-9)


def test_resolution_estimate_from_the_1ms_samples(model: IdentifiedModel) -> None:
    """A quantised move from rest gives its step; a continuous one a negligible step (the
    smallest change, made as it leaves rest); a declared resolution is used as given."""
    for step in (4e-4, 0.0):
        loop = NampcController(model, adapt=False)
        loop.reset(np.zeros(2), dt=1e-3)
        window = np.zeros((loop.preview, 2))
        for k in range(3000):
            y = np.array([0.3, -0.15]) * (k / 3000) ** 3
            if step:
                y = step * np.round(y / step)
            loop.step(k, y, window)
        if step:
            np.testing.assert_allclose(loop.resolution_estimate, step, rtol=1e-9)
        else:
            assert np.all(loop.resolution_estimate < 1e-6)
    assert np.all(NampcController(model, resolution=1e-3).resolution_estimate == 1e-3)
    # per link, as the sensors declare them
    np.testing.assert_array_equal(
        NampcController(model, resolution=(1e-3, 4e-4)).resolution_estimate, [1e-3, 4e-4])
    np.testing.assert_array_equal(
        NampcController(model, noise_std=[5e-5, 2e-4]).noise_estimate, [5e-5, 2e-4])


def test_dead_zone_waits_for_a_changed_measurement(model: IdentifiedModel) -> None:
    """Until both measured angles have changed the record says nothing of the sensor's
    resolution (a quantised angle sits on one level): no update, whatever the errors."""
    loop = NampcController(model)
    loop.reset(np.zeros(2), dt=1e-3)
    window = np.full((loop.preview, 2), 0.1)  # a far reference: the model predicts motion
    for k in range(200):
        loop.step(k, np.zeros(2), window)
    assert loop.updates == 0 and loop.skipped == 20
    for a, b in zip(loop.thetas, model.thetas):
        np.testing.assert_array_equal(a, b)
    # a declared resolution (here none) or no dead zone: the updates run
    for kwargs in ({"resolution": 0.0}, {"dead_zone": 0.0}):
        loop = NampcController(model, **kwargs)
        loop.reset(np.zeros(2), dt=1e-3)
        for k in range(200):
            loop.step(k, np.zeros(2), window)
        assert loop.updates > 0


def test_dead_zone_stops_waiting_for_an_angle_held_still(model: IdentifiedModel) -> None:
    """One angle moves, the other never changes (a joint held still under a quantised sensor):
    the wait for it ends UNSEEN_WAIT ticks after the first change, and the RLS then updates."""
    from tlfm_rs.controllers.nampc import UNSEEN_WAIT

    loop = NampcController(model)
    loop.reset(np.zeros(2), dt=1e-3)
    window = np.full((loop.preview, 2), 0.1)  # a far reference: large a-priori errors
    m = loop.decimation
    # link 1 changes from tick 1 on; link 2 stays on its level
    ticks = UNSEEN_WAIT + 1 + 3 * m
    updates_at = []
    for k in range(ticks):
        loop.step(k, np.array([1e-4 * k, 0.0]), window)
        updates_at.append(loop.updates)
    assert updates_at[UNSEEN_WAIT] == 0  # still waiting for link 2 within the bound
    assert loop.updates > 0  # past it
    np.testing.assert_allclose(loop.resolution_estimate, [1e-4, 0.0], rtol=1e-9, atol=0)


def test_dead_zone_band_covers_the_models_held_out_error(model: IdentifiedModel) -> None:
    """Noise-free, the band is the identified model's held-out one-step error: a model that
    claims a large error never adapts on the arm it was identified on; one without that
    diagnostic has no floor."""
    wide = copy.deepcopy(model)
    wide.diagnostics["one_step_rms_mrad"] = [50.0, 50.0]
    loop = NampcController(wide)
    run_scenario(loop, duration=1.0)
    assert loop.updates == 0 and loop.skipped == 101
    for a, b in zip(loop.thetas, model.thetas):
        np.testing.assert_array_equal(a, b)
    bare = copy.deepcopy(model)
    del bare.diagnostics["one_step_rms_mrad"]
    for m, adapts in ((wide, False), (bare, True)):
        loop = NampcController(m, dead_zone=1.0)
        run_scenario(loop, duration=1.0)
        assert (loop.updates > 0) is adapts


def test_dead_zone_gates_the_rls(model: IdentifiedModel) -> None:
    # a huge declared noise level: every error is inside the dead zone, nothing adapts
    loop = NampcController(model, noise_std=1.0)
    run_scenario(loop, duration=1.0)
    assert loop.updates == 0 and loop.skipped == 101
    for a, b in zip(loop.thetas, model.thetas):
        np.testing.assert_array_equal(a, b)
    # no dead zone: every model step adapts
    loop = NampcController(model, dead_zone=0.0)
    run_scenario(loop, duration=1.0)
    assert loop.updates == 101 and loop.skipped == 0


def test_persist_needs_errors_outside_the_band_in_a_row(model: IdentifiedModel) -> None:
    """``persist = k``: the RLS updates only from the k-th model step in a row whose a-priori
    error leaves the dead zone's band; a step inside the band starts the count again."""
    outside, inside = np.array([1.0, 1.0]), np.zeros(2)  # rad: far outside / inside the band
    pattern = [outside, outside, outside, inside, outside, inside, outside, outside]
    want = {1: [True, True, True, False, True, False, True, True],
            2: [False, True, True, False, False, False, False, True],
            3: [False, False, True, False, False, False, False, False]}
    for k, expected in want.items():
        loop = NampcController(model, dead_zone=1.0, noise_std=1e-4, resolution=0.0, persist=k)
        loop.reset(np.zeros(2), dt=float(model.tick))
        got = []
        for errors in pattern:
            loop._gate(errors)
            got.append(loop.kernel.adapt)
        assert got == expected, k
        assert loop.updates == sum(expected) and loop.skipped == len(pattern) - sum(expected)
    with pytest.raises(SettingError, match="persist"):
        NampcController(model, persist=0)
    assert NampcController(model).noise_settings["persist"] == 1


def test_factory_takes_the_model_and_validates() -> None:
    with pytest.raises(SettingError, match="identified model"):
        make_nampc(payload_hint=0.157)
    point = identify_model(payload_hint=0.157)
    with pytest.raises(SettingError, match="sampling='mean'"):
        NampcController(point, filter="mean")
    with pytest.raises(SettingError):
        NampcController(point, dead_zone=-1.0)
    with pytest.raises(SettingError):
        NampcController(point, noise_std=float("nan"))
    for bad in (-1e-4, float("nan"), float("inf")):
        with pytest.raises(SettingError, match="resolution"):
            NampcController(point, resolution=bad)


def test_mean_filter_feeds_period_averages() -> None:
    """filter="mean": the kernel sees the average of the last m measurements and the
    reference averaged over the same windows."""
    m_model = identify_model(payload_hint=0.157, sampling="mean")
    loop = NampcController(m_model, backend="reference", horizon=5, dead_zone=0.0)
    assert loop.filter == "mean"
    m = m_model.decimation
    kernel = _bare_kernel(m_model, loop)
    y0 = np.array([0.001, -0.002])
    loop.reset(y0, dt=1e-3)
    kernel.reset(y0)
    rng = np.random.default_rng(4)
    ticks = np.arange(200)
    r_all = 0.05 * np.sin(np.stack([ticks, 0.5 * ticks], axis=1) * 1e-2)
    history = [y0] * m
    for k in range(4 * m):
        y = y0 + 1e-4 * rng.standard_normal(2) if k else y0
        history = history[1:] + [y]
        window = r_all[k + 1 : k + 1 + loop.preview]
        u_loop = loop.step(k, y, window)
        r_avg = window.reshape(-1, m, 2).mean(axis=1)
        u_ref = kernel.tick(np.mean(history, axis=0), r_avg)
        np.testing.assert_allclose(u_loop, u_ref, rtol=1e-10, atol=1e-14)


def test_short_run_sees_the_long_runs_preview(model: IdentifiedModel) -> None:
    """A 2 s run (shorter than the 4 s move) behaves as the first 2 s of the 8 s run.

    The preview beyond the run's end continues the analytic reference, so NAMPC is not told to
    stop at t = 2 s; holding the reference there made it brake with about 6x the torque.
    """
    short = run_scenario(NampcController(model), payload=0.157, duration=2.0)
    full = run_scenario(NampcController(model), payload=0.157, duration=8.0)
    window = full.t <= 2.0 + 1e-9
    assert short.t.shape == full.t[window].shape
    peak_short = np.abs(short.torque).max(axis=0)
    peak_full = np.abs(full.torque[window]).max(axis=0)
    np.testing.assert_allclose(peak_short, peak_full, rtol=0.10)
    d_short = np.abs(short.tip_deflection[:, 1]).max()
    d_full = np.abs(full.tip_deflection[window, 1]).max()
    assert abs(d_short - d_full) <= 0.10 * d_full
    # the controller cannot tell the two runs apart: the same torques to rounding
    np.testing.assert_allclose(short.torque, full.torque[window], rtol=0, atol=1e-12)


class _WeightSpy(NampcController):
    """Records, per adapting model step, the a-priori errors, the band and the kernel's
    update weights after the gate."""

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        self.seen: list[tuple[list[float], tuple[float, float], list[float]]] = []

    def _gate(self, errors: np.ndarray) -> None:
        before = self.updates
        sigmas = self._band_sigmas()
        super()._gate(errors)
        if self.updates > before:
            self.seen.append((errors.tolist(), sigmas, self._kernel.update_weights.tolist()))


def test_huber_weights_bound_each_errors_influence(model: IdentifiedModel) -> None:
    """On an arm far heavier than the model's, the adapting model steps carry the Huber weight
    min(1, c sigma_i / |eps_i|) per model; huber=inf (the default) leaves every weight at 1."""
    runs = {}
    for huber in (4.0, 2.0, float("inf")):
        loop = _WeightSpy(model, dead_zone=4.0, huber=huber)
        run_scenario(loop, payload=1.0, duration=1.5)
        runs[huber] = loop
        c = huber
        assert loop.seen, "the mismatched arm must open the dead zone"
        for errors, sigmas, weights in loop.seen:
            want = [min(1.0, c * s / abs(e)) if c * s < abs(e) else 1.0
                    for e, s in zip(errors, sigmas)]
            if c == float("inf"):
                want = [1.0, 1.0]
            np.testing.assert_allclose(weights, want, rtol=1e-12)
    assert min(min(w) for _, _, w in runs[4.0].seen) < 0.5
    assert NampcController(model).noise_settings["huber"] == float("inf")
    assert all(w == [1.0, 1.0] for _, _, w in runs[float("inf")].seen)
    # the bounded updates move the estimate less than the plain ones
    first = [np.asarray(t) for t in model.thetas]
    step = {k: sum(np.linalg.norm(np.asarray(a) - b) for a, b in zip(v.thetas, first))
            for k, v in runs.items()}
    assert step[2.0] < step[float("inf")]


@pytest.mark.slow
def test_huber_weights_settle_the_heavy_mid_move_switch() -> None:
    """docs/nampc.md, "Known limits": the preset leaves a ripple after the unannounced switch
    to 1.0 kg at 2 s (late link-2 deflection above the 0.05 mm bound); with the Huber bound at
    the preset's dead zone the same run settles below it."""
    from tlfm_rs.provider import identify
    from tlfm_rs.report import Job
    from tlfm_rs.report.checks import LATE_DEFLECTION_MM, check_scenarios, measure
    from tlfm_rs.report.jobs import _model_spec
    from tlfm_rs.tuning import tuned_options

    kw = check_scenarios((0,))["switch 0.157 -> 1.0 kg at 2 s"].kwargs
    model = identify(**_model_spec(Job("switch", "nampc", dict(kw))))
    late = {}
    for huber in (float("inf"), tuned_options("nampc")["dead_zone"]):
        loop = make_controller("nampc", model=model, payload_hint=0.157, huber=huber)
        result = run_scenario(loop, duration=8.0, **kw)
        assert result.metrics()["stable"]
        late[huber] = measure(result)["late_deflection_mm"]
    assert late[float("inf")] > LATE_DEFLECTION_MM
    assert max(late.values()) == late[float("inf")]
    assert min(late.values()) < LATE_DEFLECTION_MM / 10
