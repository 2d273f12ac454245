"""NAMPC closed loop on the plant: acceptance scenarios and the Controller-protocol wrapper."""

from __future__ import annotations

import numpy as np
import pytest
from tlfm_rs import reference, run_scenario
from tlfm_rs.controllers import make_controller
from tlfm_rs.controllers.nampc import NampcLoop, kernel_module, make_nampc
from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.identification import IdentifiedModel, identify_model
from tlfm_rs.scenario import ScenarioResult


@pytest.fixture(scope="module")
def model() -> IdentifiedModel:
    return identify_model(payload_hint=0.157)


def _bare_kernel(model: IdentifiedModel, loop: NampcLoop) -> reference.NampcController:
    """The numpy kernel with the loop's settings (horizon 5), fed by hand in the tests."""
    return reference.NampcController(
        model.structures_reference(),
        model.thetas,
        horizon=5,
        moves=loop.settings["moves"],
        q=loop.settings["q"],
        r_u=loop.settings["r_u"],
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


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_acceptance(scenario: str) -> None:
    kwargs = SCENARIOS[scenario]
    # the model is identified at the payload the scenario starts with (never told of a switch)
    m = identify_model(payload_hint=kwargs["payload"])
    controller = make_controller("nampc", payload_hint=kwargs["payload"], model=m)
    result = run_scenario(controller, **kwargs)
    metrics = result.metrics()
    assert metrics["stable"]
    assert result.stopped_at is None
    assert max(metrics["final_tracking_error_mrad"]) < 5.0
    # NAMPC's claim in the paper: a small link-2 tracking error at modest torque (NAC: 1.7-1.8
    # mrad on these scenarios, docs/nampc.md)
    assert metrics["max_tracking_error_mrad"][1] < 1.0
    assert max(metrics["max_torque_nm"]) < 1.0


@pytest.mark.parametrize("profile", ["sharp", "calm"])
def test_profiles_mid_move_switch_and_mismatch(model: IdentifiedModel, profile: str) -> None:
    """Both profiles from the shared 0.157 kg model: unannounced switch at 2 s (mid-move)
    and a 0.457 kg arm from the start (NAC: 29 / 33 mrad link-2 max error)."""
    for kwargs in ({"payload": 0.157, "payload_switch": (2.0, 0.457)}, {"payload": 0.457}):
        loop = make_controller("nampc", model=model, profile=profile)
        result = run_scenario(loop, **kwargs)
        metrics = result.metrics()
        assert metrics["stable"]
        assert max(metrics["final_tracking_error_mrad"]) < 5.0
        assert metrics["max_tracking_error_mrad"][1] < 5.0
        if profile == "sharp":
            # the default settles completely: the last 2 s are still (measured: < 1e-3 mm)
            tail = np.abs(result.tip_deflection[result.t >= 6.0, 1])
            assert tail.max() < 0.02e-3


def _late_ripple_mm(result: ScenarioResult) -> float:
    """Largest link-2 tip deflection (mm) over t in [6, 8] s, after the move has ended."""
    return float(np.abs(result.tip_deflection[result.t >= 6.0, 1]).max()) * 1e3


def test_balanced_profile_settles_after_mid_move_switch_and_mismatch(
    model: IdentifiedModel,
) -> None:
    """"balanced" from the shared 0.157 kg model: unannounced switch to 0.457 kg at 2 s and a
    0.457 kg arm from the start.  The link-2 ripple left over 6-8 s must stay below 0.05 mm
    (measured: 0.029 / 0.042 mm); the calm profile, with the same 20 ms averaged model but
    the lighter move weight, is left with 0.78 / 0.57 mm."""
    for kwargs in ({"payload": 0.157, "payload_switch": (2.0, 0.457)}, {"payload": 0.457}):
        result = run_scenario(make_controller("nampc", model=model, profile="balanced"), **kwargs)
        metrics = result.metrics()
        assert metrics["stable"] and result.stopped_at is None
        assert max(metrics["final_tracking_error_mrad"]) < 5.0
        assert metrics["max_tracking_error_mrad"][1] < 5.0
        assert _late_ripple_mm(result) < 0.05
        calm = run_scenario(make_controller("nampc", model=model, profile="calm"), **kwargs)
        assert _late_ripple_mm(calm) > 0.2  # what "balanced" fixes


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_balanced_profile_paper_scenarios_within_2x_of_sharp(scenario: str) -> None:
    """Noise-free paper scenarios: "balanced" keeps the link-2 max error within 2x of the sharp
    profile's (measured 0.064 / 0.297 / 0.148 mrad against 0.076 / 0.167 / 0.076)."""
    kwargs = SCENARIOS[scenario]
    shared = identify_model(payload_hint=kwargs["payload"])
    errors = {}
    for profile in ("sharp", "balanced"):
        loop = make_controller("nampc", model=shared, profile=profile)
        metrics = run_scenario(loop, **kwargs).metrics()
        assert metrics["stable"]
        assert max(metrics["final_tracking_error_mrad"]) < 5.0
        errors[profile] = metrics["max_tracking_error_mrad"][1]
    assert errors["balanced"] < 1.0
    assert errors["balanced"] < 2.0 * errors["sharp"]


@pytest.mark.parametrize("payload", [0.157, 0.457])
@pytest.mark.parametrize("seed", [0, 1])
def test_balanced_profile_under_noise(payload: float, seed: int) -> None:
    """0.1 mrad tip-angle noise, built as the report builds its rows (shared 10 ms model
    handed to the registry): stable, peak torque < 0.3 N m, link-2 deflection < 1 mm
    (measured: <= 0.066 N m, <= 0.60 mm); the sharp profile reaches the 2 N m clip."""
    shared = identify_model(payload_hint=payload)
    loop = make_controller("nampc", model=shared, profile="balanced")
    result = run_scenario(loop, payload=payload, noise=1e-4, seed=seed)
    metrics = result.metrics()
    assert metrics["stable"] and result.stopped_at is None
    assert max(metrics["final_tracking_error_mrad"]) < 5.0
    assert max(metrics["max_torque_nm"]) < 0.3
    assert metrics["max_tip_deflection_mm"] < 1.0
    assert loop.skipped > loop.updates  # the 6-sigma dead zone holds the estimates
    sharp = make_controller("nampc", model=shared, profile="sharp")
    noisy = run_scenario(sharp, payload=payload, noise=1e-4, seed=seed).metrics()
    assert max(noisy["max_torque_nm"]) > 1.0  # what "balanced" fixes


def test_payload_mismatch_is_stable(model: IdentifiedModel) -> None:
    """Model identified at 0.157 kg, arm carrying 0.457 kg from the start: RLS copes."""
    result = run_scenario(NampcLoop(model), payload=0.457)
    metrics = result.metrics()
    assert metrics["stable"]
    assert max(metrics["final_tracking_error_mrad"]) < 5.0


def test_preview_subsampled_at_the_model_rate(model: IdentifiedModel) -> None:
    """The wrapper feeds the kernel r(k + (j+1) m) for j = 0..Np-1, and holds between."""
    # dead_zone=0: the kernel adapts on every model step, as the bare kernel below
    loop = NampcLoop(model, backend="reference", horizon=5, dead_zone=0.0)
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
    loop = NampcLoop(model)
    a = run_scenario(loop, duration=1.0)
    adapted = [t.copy() for t in loop.thetas]
    b = run_scenario(loop, duration=1.0)
    np.testing.assert_array_equal(a.torque, b.torque)
    assert any(not np.array_equal(x, y) for x, y in zip(adapted, model.thetas))


def test_core_backend_used_when_available(model: IdentifiedModel) -> None:
    from tlfm_rs import _core

    loop = NampcLoop(model)
    if hasattr(_core, "NampcController"):
        assert loop.backend == "core"
        assert kernel_module() is _core
    else:  # pragma: no cover - extension built without the controller
        assert loop.backend == "reference"
    assert NampcLoop(model, backend="reference").backend == "reference"


def test_settings_validated(model: IdentifiedModel) -> None:
    with pytest.raises(SettingError):
        NampcLoop(model, horizon=3, moves=5)
    with pytest.raises(SettingError):
        NampcLoop(model, u_min=1.0, u_max=-1.0)
    with pytest.raises(SettingError):
        NampcLoop(model, backend="fortran")
    with pytest.raises(SettingError):
        NampcLoop(object())


def test_dt_must_match_the_model(model: IdentifiedModel) -> None:
    loop = NampcLoop(model)
    with pytest.raises(SettingError):
        loop.reset(np.zeros(2), dt=2e-3)


def test_short_preview_rejected(model: IdentifiedModel) -> None:
    loop = NampcLoop(model)
    loop.reset(np.zeros(2), dt=1e-3)
    with pytest.raises(ShapeError):
        loop.step(0, np.zeros(2), np.zeros((loop.preview - 1, 2)))


def test_factory_identifies_when_no_model_given() -> None:
    loop = make_nampc(payload_hint=0.157, horizon=20)
    assert loop.preview == 20 * loop.decimation
    assert loop.model.payload == 0.157


def test_factory_profiles(model: IdentifiedModel) -> None:
    """"calm": 20 ms averaged model (re-identified from the shared point model), move
    weight; "sharp" (the default): the shared 10 ms point model as given, no move weight."""
    calm = make_nampc(model=model, profile="calm")
    assert calm.decimation == 2 * model.decimation and calm.filter == "mean"
    assert calm.model.payload == model.payload and calm.model.seed == model.seed
    assert calm.settings["r_du"] == (0.1, 0.1) and calm.preview == 300
    assert calm.noise_settings["noise_std"] is None  # dead zone from the online estimate
    sharp = make_nampc(model=model)
    assert sharp.decimation == model.decimation and sharp.filter == "point"
    assert make_nampc(model=model, noise_std=1e-4).filter == "mean"  # noise -> "calm"
    np.testing.assert_array_equal(sharp.model.thetas[1], model.thetas[1])
    assert sharp.settings == NampcLoop(model).settings  # the constructor defaults
    balanced = make_nampc(model=model, profile="balanced")
    assert balanced.decimation == calm.decimation and balanced.filter == "mean"
    assert balanced.settings["r_du"] == (0.3, 0.3) and balanced.settings["r_u"] == (1e-4, 1e-4)
    assert balanced.rls_settings["p0"] == 1000.0
    assert balanced.noise_settings == {"dead_zone": 6.0, "noise_std": None}
    assert make_nampc(model=model, decimation=10, sampling="point").decimation == 10
    with pytest.raises(SettingError, match="profile"):
        make_nampc(model=model, profile="blunt")


# ---------------------------------------------------------------------- measurement noise
@pytest.mark.parametrize("payload", [0.157, 0.457])
def test_calm_profile_under_noise(payload: float) -> None:
    """0.1 mrad tip-angle noise, "calm" profile, built as `tlfm-rs compare` / `paper` build
    their rows (the shared 10 ms model of the scenario handed to the registry factory).

    Measured: peak torque 0.048 / 0.068 N m, link-2 deflection 0.42 / 0.69 mm (the
    quasi-static floor is 0.16 / 0.43 mm); the sharp profile reaches the 2 N m clip and
    11.9 / 5.4 mm.
    """
    shared = identify_model(payload_hint=payload)
    loop = make_controller("nampc", payload_hint=payload, model=shared, profile="calm")
    result = run_scenario(loop, payload=payload, noise=1e-4, seed=0)
    metrics = result.metrics()
    assert metrics["stable"] and result.stopped_at is None
    assert max(metrics["final_tracking_error_mrad"]) < 5.0
    assert max(metrics["max_torque_nm"]) < 0.3
    assert metrics["max_tip_deflection_mm"] < 1.0


def test_sharp_profile_is_sharper_noise_free_but_not_calm_under_noise(
    model: IdentifiedModel,
) -> None:
    """The default profile "sharp": lower noise-free error than "calm", but 0.1 mrad of noise
    drives the torque far above calm's."""
    sharp = make_nampc(model=model, profile="sharp")
    calm = make_nampc(model=model, profile="calm")
    clean_sharp = run_scenario(sharp).metrics()["max_tracking_error_mrad"][1]
    clean_calm = run_scenario(calm).metrics()["max_tracking_error_mrad"][1]
    assert clean_sharp < clean_calm < 0.2
    noisy = run_scenario(sharp, noise=1e-4, seed=0).metrics()
    assert max(noisy["max_torque_nm"]) > 1.0


@pytest.mark.parametrize("payload", [0.157, 0.457])
def test_noise_profile_keeps_the_torque_quiet(payload: float) -> None:
    """0.1 mrad tip-angle noise with the noise level declared (``noise_std``): stable,
    accurate and quiet.

    The sharp profile passes this noise into the torque (peaks of 1-2 N m); 20 ms averaged
    samples, the move weight and the RLS dead zone at the declared level keep the peak torque
    near what the noise-free move needs (0.046 / 0.065 N m).
    """
    loop = make_nampc(payload_hint=payload, noise_std=1e-4)
    assert loop.filter == "mean" and loop.decimation == 20
    result = run_scenario(loop, payload=payload, noise=1e-4, seed=0)
    metrics = result.metrics()
    assert metrics["stable"] and result.stopped_at is None
    assert max(metrics["final_tracking_error_mrad"]) < 5.0
    assert max(metrics["max_torque_nm"]) < 0.3
    assert loop.skipped > loop.updates  # the dead zone holds the estimates most of the time


def test_noise_profile_noise_free_acceptance() -> None:
    loop = make_nampc(payload_hint=0.157, noise_std=1e-4)
    metrics = run_scenario(loop, payload=0.157).metrics()
    assert metrics["stable"]
    assert max(metrics["final_tracking_error_mrad"]) < 5.0
    assert metrics["max_tracking_error_mrad"][1] < 1.0


def test_noise_profile_reidentifies_a_point_model(model: IdentifiedModel) -> None:
    loop = make_nampc(model=model, noise_std=1e-4)
    assert loop.model.sampling == "mean" and loop.model.payload == model.payload
    assert loop.noise_settings["noise_std"] == 1e-4
    assert make_nampc(model=model, profile="sharp").model.sampling == "point"
    with pytest.raises(SettingError):
        NampcLoop(model, filter="mean")
    with pytest.raises(SettingError):
        NampcLoop(model, dead_zone=-1.0)
    with pytest.raises(SettingError):
        NampcLoop(model, noise_std=float("nan"))


def test_noise_estimate_from_the_1ms_samples(model: IdentifiedModel) -> None:
    """White noise of 0.1 mrad on a slow ramp is recovered from the second differences."""
    rng = np.random.default_rng(5)
    for sigma in (1e-4, 0.0):
        loop = NampcLoop(model, adapt=False)
        loop.reset(np.zeros(2), dt=1e-3)
        window = np.zeros((loop.preview, 2))
        for k in range(3000):
            y = np.array([1e-4 * k, -5e-5 * k]) + sigma * rng.standard_normal(2)
            loop.step(k, y, window)
        if sigma:
            np.testing.assert_allclose(loop.noise_estimate, sigma, rtol=0.15)
        else:
            assert np.all(loop.noise_estimate < 1e-9)


def test_dead_zone_gates_the_rls(model: IdentifiedModel) -> None:
    # a huge declared noise level: every error is inside the dead zone, nothing adapts
    loop = NampcLoop(model, noise_std=1.0)
    run_scenario(loop, duration=1.0)
    assert loop.updates == 0 and loop.skipped == 101
    for a, b in zip(loop.thetas, model.thetas):
        np.testing.assert_array_equal(a, b)
    # no dead zone: every model step adapts
    loop = NampcLoop(model, dead_zone=0.0)
    run_scenario(loop, duration=1.0)
    assert loop.updates == 101 and loop.skipped == 0


def test_mean_filter_feeds_period_averages() -> None:
    """filter="mean": the kernel sees the average of the last m measurements and the
    reference averaged over the same windows."""
    m_model = identify_model(payload_hint=0.157, sampling="mean")
    loop = NampcLoop(m_model, backend="reference", horizon=5, dead_zone=0.0)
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
