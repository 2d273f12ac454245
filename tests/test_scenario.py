"""Tests of the scenario runner, the metrics and result persistence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tlfm_rs.controllers import PdController
from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.scenario import (
    DIVERGENCE_RAD,
    Controller,
    ScenarioResult,
    paper_reference,
    run_scenario,
)

METRIC_KEYS = {
    "max_tip_deflection_mm",
    "max_tracking_error_mm",
    "max_tracking_error_mrad",
    "rms_tracking_error_mrad",
    "final_tracking_error_mrad",
    "max_torque_nm",
    "deflection_settling_s",
    "controller_step_us",
    "stable",
}


class StandInPlant:
    """Two decoupled hubs, each carrying one flexible mode excited by the hub acceleration.

    ``J θ̈ = τ``, ``δ̈ + 2ζω δ̇ + ω² δ = −l θ̈ / 2`` and tip angle ``θ + δ/l``; the payload adds
    ``kg·l²`` to each hub inertia.  Enough physics to exercise the runner without the real arm.
    """

    def __init__(self, payload: float = 0.157) -> None:
        self.l = 0.2
        self.base = np.array([0.05, 0.005])
        self.omega = 2 * np.pi * np.array([4.0, 6.0])
        self.zeta = 0.05
        self.set_payload(payload)
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros((4, 2))  # theta, theta_dot, delta, delta_dot per joint

    def set_payload(self, kg: float) -> None:
        self.payload = kg
        self.inertia = self.base + kg * self.l**2

    def step(self, tau: np.ndarray, dt: float, substeps: int = 1) -> None:
        h = dt / substeps
        for _ in range(substeps):
            th, thd, de, ded = self.x
            thdd = np.asarray(tau) / self.inertia
            dedd = -self.l * thdd / 2 - 2 * self.zeta * self.omega * ded - self.omega**2 * de
            thd = thd + h * thdd
            ded = ded + h * dedd
            self.x = np.array([th + h * thd, thd, de + h * ded, ded])

    def tip_angles(self) -> np.ndarray:
        return self.x[0] + self.x[2] / self.l

    def tip_deflections(self) -> np.ndarray:
        return self.x[2].copy()

    def joint_angles(self) -> np.ndarray:
        return self.x[0].copy()


def stand_in_pd() -> PdController:
    return PdController(kp=(2.0, 0.3), kd=(0.4, 0.05), ki=(1.0, 0.1))


class ConstantController:
    name = "const"
    preview = 3

    def __init__(self, torque=(0.0, 0.0)) -> None:
        self.torque = np.asarray(torque, float)
        self.calls: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.reset_args = None

    def reset(self, y0, *, dt):
        self.reset_args = (np.array(y0), dt)

    def step(self, k, y, reference):
        self.calls.append((k, np.array(y), np.array(reference)))
        return self.torque


# ---- reference ---------------------------------------------------------------------------------


def test_paper_reference_endpoints_and_symmetry():
    t = np.array([-1.0, 0.0, 2.0, 4.0, 6.0])
    r = paper_reference(t)
    assert r.shape == (5, 2)
    np.testing.assert_allclose(r[0], 0.0)
    np.testing.assert_allclose(r[1], 0.0)
    np.testing.assert_allclose(r[2], [math.pi / 8, math.pi / 12])  # s = 1/2 -> half way
    np.testing.assert_allclose(r[3], [math.pi / 4, math.pi / 6])
    np.testing.assert_allclose(r[4], [math.pi / 4, math.pi / 6])
    assert paper_reference(1.0).shape == (1, 2)


def test_paper_reference_zero_end_velocity_and_custom_start():
    h = 1e-4
    r = paper_reference([h, 4.0 - h], target=(1.0, -1.0), td=4.0, start=(0.5, 0.5))
    np.testing.assert_allclose(r[0], [0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(r[1], [1.0, -1.0], atol=1e-9)
    with pytest.raises(SettingError, match="td"):
        paper_reference([0.0], td=0.0)
    with pytest.raises(SettingError, match="target"):
        paper_reference([0.0], target=(1.0,))


# ---- runner on the stand-in plant -------------------------------------------------------------


def test_pd_is_a_controller():
    assert isinstance(PdController(), Controller)


def test_runner_calls_controller_with_preview_and_records():
    ctrl = ConstantController(torque=(0.01, -0.002))
    res = run_scenario(ctrl, plant=StandInPlant(), duration=0.1, td=0.05)
    n = 101
    assert res.t.shape == (n,)
    for arr in (res.tip_angle, res.reference, res.torque, res.tip_deflection, res.joint_angle):
        assert arr.shape == (n, 2)
    assert res.controller == "const"
    assert ctrl.reset_args[1] == pytest.approx(1e-3)
    assert [c[0] for c in ctrl.calls] == list(range(n))
    # reference[i] = r at tick k+1+i; held at the final value beyond the end
    full = paper_reference(np.arange(n + 3) * 1e-3, td=0.05)
    _k, _, window = ctrl.calls[10]
    np.testing.assert_allclose(window, full[11:14])
    np.testing.assert_allclose(ctrl.calls[-1][2], np.repeat(full[n - 1 : n], 3, axis=0))
    np.testing.assert_allclose(res.reference, full[:n])
    np.testing.assert_allclose(res.torque, np.tile([0.01, -0.002], (n, 1)))
    assert res.step_time_ns.shape == (n,) and np.all(res.step_time_ns >= 0)
    assert res.stopped_at is None


def test_runner_clips_torque():
    res = run_scenario(ConstantController((5.0, -5.0)), plant=StandInPlant(), duration=0.01,
                       torque_limit=(1.0, 0.5))
    np.testing.assert_allclose(res.torque, np.tile([1.0, -0.5], (11, 1)))
    res = run_scenario(ConstantController((5.0, -5.0)), plant=StandInPlant(), duration=0.01,
                       torque_limit=0.3)
    np.testing.assert_allclose(res.torque[0], [0.3, -0.3])


def test_pd_tracks_on_stand_in_plant():
    res = run_scenario(stand_in_pd(), plant=StandInPlant(), duration=6.0)
    m = res.metrics()
    assert set(m) == METRIC_KEYS
    assert m["stable"] is True
    assert max(m["final_tracking_error_mrad"]) < 5.0
    assert isinstance(m["max_tip_deflection_mm"], float)
    assert len(m["max_torque_nm"]) == 2 and all(isinstance(v, float) for v in m["max_torque_nm"])
    assert set(m["controller_step_us"]) == {"median", "p99"}
    assert m["controller_step_us"]["p99"] >= m["controller_step_us"]["median"] > 0


def test_diverging_run_stops_early_without_garbage():
    res = run_scenario(ConstantController((2.0, 2.0)), plant=StandInPlant(), duration=5.0)
    m = res.metrics()
    assert m["stable"] is False
    assert res.stopped_at is not None and res.stopped_at < 5.0
    k = int(np.searchsorted(res.t, res.stopped_at))
    assert np.all(np.isfinite(res.tip_angle[: k + 1]))
    assert np.all(np.isnan(res.tip_angle[k + 1 :]))
    assert np.max(np.abs(res.tracking_error[: k + 1])) <= DIVERGENCE_RAD
    assert math.isfinite(m["max_tracking_error_mrad"][0])


def test_nan_torque_stops_the_run():
    class NanAfter(ConstantController):
        def step(self, k, y, reference):
            return np.array([np.nan, 0.0]) if k >= 20 else np.zeros(2)

    res = run_scenario(NanAfter(), plant=StandInPlant(), duration=0.1)
    assert res.stopped_at == pytest.approx(0.019)
    assert np.all(np.isfinite(res.torque[:20])) and np.all(np.isnan(res.torque[20:]))
    assert res.metrics()["stable"] is False


def test_payload_switch_is_applied_at_its_time_and_is_continuous():
    class Spy(StandInPlant):
        def __init__(self):
            self.log: list[tuple[int, float]] = []
            self.n_steps = 0
            super().__init__()

        def set_payload(self, kg):
            super().set_payload(kg)
            self.log.append((getattr(self, "n_steps", 0), kg))

        def step(self, tau, dt, substeps=1):
            super().step(tau, dt, substeps)
            self.n_steps += 1

    plant = Spy()
    res = run_scenario(stand_in_pd(), plant=plant, duration=3.0, td=2.0, payload_switch=(1.5, 0.457))
    assert plant.log[-1] == (1500, 0.457)
    assert res.scenario["payload_switch"] == [1.5, 0.457]
    # the state is continuous across the switch: no jump larger than the neighbouring steps
    dy = np.abs(np.diff(res.tip_angle, axis=0))
    assert np.all(dy[1499:1502] < 5 * np.max(dy[1490:1499], axis=0) + 1e-12)
    assert res.metrics()["stable"]


def test_noise_is_reproducible_and_only_in_the_measurement():
    def run(seed, noise=1e-3):
        ctrl = ConstantController()
        res = run_scenario(ctrl, plant=StandInPlant(), duration=0.05, noise=noise, seed=seed)
        return res, np.array([c[1] for c in ctrl.calls])

    r1, y1 = run(3)
    _r2, y2 = run(3)
    _, y3 = run(4)
    np.testing.assert_array_equal(y1, y2)
    assert not np.allclose(y1, y3)
    assert np.std(y1 - r1.tip_angle) == pytest.approx(1e-3, rel=0.3)
    np.testing.assert_allclose(r1.tip_angle, 0.0)  # zero torque: the true arm does not move
    _, y0 = run(3, noise=0.0)
    np.testing.assert_array_equal(y0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"payload": -0.1}, "payload"),
        ({"payload": float("nan")}, "payload"),
        ({"target": (1.0,)}, "target"),
        ({"td": 0}, "td"),
        ({"duration": -1.0}, "duration"),
        ({"duration": 1e-4}, "duration"),
        ({"payload_switch": (1.0,)}, "payload_switch"),
        ({"payload_switch": (99.0, 0.4)}, "payload_switch"),
        ({"payload_switch": (1.0, -0.4)}, "payload_switch"),
        ({"noise": -1e-3}, "noise"),
        ({"seed": 1.5}, "seed"),
        ({"seed": -1}, "seed"),
        ({"dt": 0.0}, "dt"),
        ({"dt": 1.0}, "dt"),
        ({"torque_limit": (1.0, 0.0)}, "torque_limit"),
        ({"torque_limit": "big"}, "torque_limit"),
        ({"substeps": 0}, "substeps"),
    ],
)
def test_bad_keywords_raise_setting_error_naming_them(kwargs, word):
    with pytest.raises(SettingError, match=word):
        run_scenario(ConstantController(), plant=StandInPlant(), duration=kwargs.pop(
            "duration", 0.01), **kwargs)


def test_bad_controller():
    class NoStep:
        name = "x"
        preview = 0

        def reset(self, y0, *, dt):
            pass

    with pytest.raises(SettingError, match="step"):
        run_scenario(NoStep(), plant=StandInPlant(), duration=0.01)

    class BadPreview(ConstantController):
        preview = -1

    with pytest.raises(SettingError, match="preview"):
        run_scenario(BadPreview(), plant=StandInPlant(), duration=0.01)

    class ThreeTorques(ConstantController):
        def step(self, k, y, reference):
            return np.zeros(3)

    with pytest.raises(ShapeError, match="shape"):
        run_scenario(ThreeTorques(), plant=StandInPlant(), duration=0.01)


# ---- metrics on hand-made results ----------------------------------------------------------


def hand_result() -> ScenarioResult:
    t = np.arange(5) * 0.5  # 0, 0.5, 1, 1.5, 2
    ref = np.zeros((5, 2))
    tip = np.array([[0.0, 0.0], [0.01, -0.02], [-0.03, 0.01], [0.0, 0.004], [0.002, -0.001]])
    torque = np.array([[0.1, -0.2], [0.5, 0.1], [-0.7, 0.3], [0.0, -0.9], [0.0, 0.0]])
    defl = np.zeros((5, 2))
    defl[:, 1] = [0.0, 1e-3, -2e-3, 0.05e-3, 0.2e-3]  # |d2| peak 2 mm, 5 % = 0.1 mm
    return ScenarioResult(
        t=t, tip_angle=tip, reference=ref, torque=torque, tip_deflection=defl,
        controller="hand", link_lengths=np.array([0.3, 0.25]),
        step_time_ns=np.array([1000, 2000, 3000, 4000, 100000]),
    )


def test_metrics_exact_values():
    m = hand_result().metrics()
    assert set(m) == METRIC_KEYS
    assert m["max_tip_deflection_mm"] == pytest.approx(2.0)
    assert m["max_tracking_error_mm"] == pytest.approx(0.25 * 0.02 * 1e3)
    assert m["max_tracking_error_mrad"] == pytest.approx([30.0, 20.0])
    e = np.array([[0.0, 0.0], [0.01, -0.02], [-0.03, 0.01], [0.0, 0.004], [0.002, -0.001]])
    assert m["rms_tracking_error_mrad"] == pytest.approx(list(np.sqrt(np.mean(e**2, 0)) * 1e3))
    assert m["final_tracking_error_mrad"] == pytest.approx([2.0, 1.0])
    assert m["max_torque_nm"] == pytest.approx([0.7, 0.9])
    assert m["deflection_settling_s"] == pytest.approx(2.0)  # 0.2 mm > 0.1 mm at t = 2
    assert m["controller_step_us"]["median"] == pytest.approx(3.0)
    assert m["controller_step_us"]["p99"] == pytest.approx(np.percentile([1, 2, 3, 4, 100], 99))
    assert m["stable"] is True


def test_settling_time_and_stability_flags():
    r = hand_result()
    r.tip_deflection[4, 1] = 0.05e-3
    assert r.metrics()["deflection_settling_s"] == pytest.approx(1.0)
    r.tip_deflection[:, 1] = 0.0
    assert r.metrics()["deflection_settling_s"] == 0.0
    r.tip_angle[2, 0] = 0.6  # |e| above 0.5 rad
    assert r.metrics()["stable"] is False
    r = hand_result()
    r.torque[3, 0] = np.nan
    assert r.metrics()["stable"] is False


def test_metrics_are_json_serialisable():
    import json

    json.dumps(hand_result().metrics())


# ---- persistence and plotting --------------------------------------------------------------


def test_save_round_trip(tmp_path):
    res = run_scenario(stand_in_pd(), plant=StandInPlant(), duration=0.2, noise=1e-4)
    npz, csv_path = res.save(tmp_path / "sub" / "run.npz")
    assert npz.name == "run.npz" and csv_path.name == "run.csv"
    back = ScenarioResult.load(npz)
    for name in ("t", "tip_angle", "reference", "torque", "tip_deflection", "joint_angle",
                 "step_time_ns", "link_lengths"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert back.controller == res.controller
    assert back.scenario == res.scenario
    assert back.stopped_at is None
    assert back.metrics() == res.metrics()
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header[0] == "t_s"
    units = ("_s", "_rad", "_mrad", "_mm", "_nm", "_us")
    assert all(name.endswith(units) for name in header), header
    table = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    assert table.shape == (res.t.size, len(header))
    np.testing.assert_allclose(table[:, header.index("torque1_nm")], res.torque[:, 0])
    # the columns that metrics() summarises use its units: their extrema are its numbers
    m = res.metrics()
    col = {name: table[:, i] for i, name in enumerate(header)}
    assert np.nanmax(np.abs(col["tip_deflection2_mm"])) == pytest.approx(m["max_tip_deflection_mm"])
    assert np.nanmax(np.abs(col["tip_tracking_error2_mm"])) == pytest.approx(
        m["max_tracking_error_mm"])
    for i in (1, 2):
        assert np.nanmax(np.abs(col[f"tracking_error{i}_mrad"])) == pytest.approx(
            m["max_tracking_error_mrad"][i - 1])
        assert np.nanmax(np.abs(col[f"torque{i}_nm"])) == pytest.approx(m["max_torque_nm"][i - 1])


def test_save_stopped_run_without_joint_angles(tmp_path):
    r = hand_result()
    r.stopped_at = 1.0
    r.tip_angle[3:] = np.nan
    _npz, _ = r.save(tmp_path / "x")
    back = ScenarioResult.load(tmp_path / "x")
    assert back.joint_angle is None and back.stopped_at == 1.0
    assert back.metrics()["stable"] is False
    assert back.metrics()["max_tracking_error_mrad"] == pytest.approx([30.0, 20.0])


def test_plot_writes_png(tmp_path):
    res = run_scenario(stand_in_pd(), plant=StandInPlant(), duration=0.2)
    fig = res.plot(path=tmp_path / "run.png")
    assert (tmp_path / "run.png").stat().st_size > 1000
    assert len(fig.axes) == 3
    with pytest.raises(ShapeError):
        res.plot(ax=fig.axes[:2])


# ---- the real plant ------------------------------------------------------------------------


def _real_plant_available() -> bool:
    try:
        import tlfm_rs.plant  # noqa: F401
    except ImportError:
        return False
    return True


real = pytest.mark.skipif(not _real_plant_available(), reason="tlfm_rs.plant not available")


@real
def test_pd_on_real_plant_short_run():
    res = run_scenario(PdController(), duration=1.0)
    m = res.metrics()
    assert set(m) == METRIC_KEYS
    assert m["stable"] is True
    np.testing.assert_allclose(res.link_lengths, [0.202, 0.202])
    assert res.scenario["payload"] == 0.157
    assert res.joint_angle is not None and np.all(np.isfinite(res.joint_angle))
    # tip angle = joint angle + tip deflection / link length
    np.testing.assert_allclose(res.tip_angle, res.joint_angle + res.tip_deflection / 0.202,
                               atol=1e-9)


@real
def test_pd_on_real_plant_paper_scenario_with_switch():
    res = run_scenario(PdController(), duration=8.0, payload_switch=(4.0, 0.457))
    m = res.metrics()
    assert m["stable"] is True
    assert max(m["final_tracking_error_mrad"]) < 5.0
