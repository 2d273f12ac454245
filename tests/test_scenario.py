"""Tests of the scenario runner, the metrics and result persistence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import METRIC_KEYS
from tlfm_rs.controllers import PdController
from tlfm_rs.errors import SettingError, ShapeError
from tlfm_rs.scenario import (
    DIVERGENCE_RAD,
    Controller,
    ScenarioResult,
    paper_reference,
    run_scenario,
)
from tlfm_rs.sensors import Sensors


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
    # every controller is offered the same 0.5 s window, whatever its own preview (3 here)
    from tlfm_rs.scenario import REFERENCE_PREVIEW_S

    p = round(REFERENCE_PREVIEW_S / 1e-3)
    assert ctrl.preview < p and all(c[2].shape == (p, 2) for c in ctrl.calls)
    full = paper_reference(np.arange(n + p) * 1e-3, td=0.05)
    _k, _, window = ctrl.calls[10]
    np.testing.assert_allclose(window, full[11 : 11 + p])
    np.testing.assert_allclose(ctrl.calls[-1][2], np.repeat(full[n - 1 : n], p, axis=0))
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
    assert m["stable"] is True and m["unstable_because"] == ""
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
    assert m["unstable_because"].startswith(f"run stopped at {res.stopped_at:g} s")
    k = int(np.searchsorted(res.t, res.stopped_at))
    assert np.all(np.isfinite(res.tip_angle[: k + 1]))
    assert np.all(np.isnan(res.tip_angle[k + 1 :]))
    assert np.max(np.abs(res.tracking_error[: k + 1])) <= DIVERGENCE_RAD
    assert math.isfinite(m["max_tracking_error_mrad"][0])


@pytest.mark.parametrize("sensors", [None, "quantised"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["angle", "deflection"])
def test_a_non_finite_plant_output_stops_the_run(bad, where, sensors):
    class BreaksAt(StandInPlant):
        ticks = 0

        def step(self, tau, dt, substeps=1):
            super().step(tau, dt, substeps)
            self.ticks += 1

        def tip_angles(self):
            y = super().tip_angles()
            return np.array([y[0], bad]) if where == "angle" and self.ticks >= 30 else y

        def tip_deflections(self):
            d = super().tip_deflections()
            return np.array([bad, d[1]]) if where == "deflection" and self.ticks >= 30 else d

    meter = None if sensors is None else Sensors(quantization=1e-4, noise=1e-5)
    res = run_scenario(ConstantController((0.01, 0.01)), plant=BreaksAt(), duration=0.1,
                       sensors=meter)
    assert res.stopped_at == pytest.approx(0.029)
    assert np.all(np.isfinite(res.tip_angle[:30])) and np.all(np.isnan(res.tip_angle[30:]))
    assert np.all(np.isnan(res.torque[30:])) and res.metrics()["stable"] is False


def test_torques_are_clipped_per_joint_and_recorded_as_applied():
    applied = []

    class Records(StandInPlant):
        def step(self, tau, dt, substeps=1):
            applied.append(np.array(tau, dtype=float))
            super().step(tau, dt, substeps)

    res = run_scenario(ConstantController((5.0, -5.0)), plant=Records(), duration=0.01,
                       torque_limit=(0.5, 2.0))
    np.testing.assert_array_equal(res.torque, np.tile([0.5, -2.0], (11, 1)))
    np.testing.assert_array_equal(np.array(applied), np.tile([0.5, -2.0], (10, 1)))


def test_a_plant_of_the_wrong_shape_is_a_shape_error():
    class ThreeAngles(StandInPlant):
        def tip_angles(self):
            return np.zeros(3)

    with pytest.raises(ShapeError, match="tip_angles"):
        run_scenario(ConstantController(), plant=ThreeAngles(), duration=0.01)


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
    assert m["max_tracking_error_mm"] == pytest.approx([0.3 * 0.03 * 1e3, 0.25 * 0.02 * 1e3])
    assert m["max_link2_error_mm"] == pytest.approx(0.25 * 0.02 * 1e3)
    assert m["max_tracking_error_mrad"] == pytest.approx([30.0, 20.0])
    e = np.array([[0.0, 0.0], [0.01, -0.02], [-0.03, 0.01], [0.0, 0.004], [0.002, -0.001]])
    assert m["rms_tracking_error_mrad"] == pytest.approx(list(np.sqrt(np.mean(e**2, 0)) * 1e3))
    assert m["final_tracking_error_mrad"] == pytest.approx([2.0, 1.0])
    assert m["max_torque_nm"] == pytest.approx([0.7, 0.9])
    # 0.2 mm > 0.1 mm at t = 2, the last sample: the run never settles
    assert m["deflection_settling_s"] is None and m["settled"] is False
    assert m["controller_step_us"]["median"] == pytest.approx(3.0)
    assert m["controller_step_us"]["p99"] == pytest.approx(np.percentile([1, 2, 3, 4, 100], 99))
    assert m["stable"] is True


def test_settling_time_and_stability_flags():
    r = hand_result()
    r.tip_deflection[4, 1] = 0.05e-3
    assert r.metrics()["deflection_settling_s"] == pytest.approx(1.0)  # 1 s in band of 2 s
    assert r.metrics()["settled"] is True
    r.tip_deflection[:, 1] = 0.0
    assert r.metrics()["deflection_settling_s"] == 0.0
    r.tip_angle[2, 0] = 0.6  # |e| above 0.5 rad
    m = r.metrics()
    assert m["stable"] is False and m["unstable_because"].startswith("tracking error ")
    assert "(bound 500)" in m["unstable_because"]
    r = hand_result()
    r.torque[3, 0] = np.nan
    m = r.metrics()
    assert m["stable"] is False and m["unstable_because"] == "a non-finite sample"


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
        m["max_link2_error_mm"])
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


def test_pd_on_real_plant_paper_scenario_with_switch():
    res = run_scenario(PdController(), duration=8.0, payload_switch=(4.0, 0.457))
    m = res.metrics()
    assert m["stable"] is True
    assert max(m["final_tracking_error_mrad"]) < 5.0


# ---- the honest metrics: definitions against hand computations -----------------------------


def _long_result(n: int = 2001, dt: float = 0.005, **scenario) -> ScenarioResult:
    """A 10 s hand-made record with a smooth reference and small errors."""
    t = np.arange(n) * dt
    ref = np.column_stack([0.5 * np.tanh(t), 0.3 * np.tanh(t)])
    tip = ref - 1e-3 * np.column_stack([np.exp(-t), 0.5 * np.exp(-2 * t)])
    defl = np.zeros((n, 2))
    defl[:, 1] = 1e-4 * np.exp(-t) * np.sin(20 * t)
    return ScenarioResult(
        t=t, tip_angle=tip, reference=ref, torque=0.1 * np.ones((n, 2)), tip_deflection=defl,
        controller="hand", link_lengths=np.array([0.2, 0.25]),
        scenario={"td": 4.0, "torque_limit": [2.0, 2.0], **scenario},
    )


def test_cartesian_error_against_hand_forward_kinematics():
    r = _long_result()
    l1, l2 = 0.2, 0.25
    # a true end point with a deflection: rigid kinematics of the tip angles plus an offset
    rig = np.column_stack([
        l1 * np.cos(r.tip_angle[:, 0]) + l2 * np.cos(r.tip_angle.sum(1)),
        l1 * np.sin(r.tip_angle[:, 0]) + l2 * np.sin(r.tip_angle.sum(1)),
    ])
    r.tip_position = rig + np.column_stack([np.full(r.t.size, 3e-4), np.zeros(r.t.size)])
    ref_p = np.column_stack([
        l1 * np.cos(r.reference[:, 0]) + l2 * np.cos(r.reference.sum(1)),
        l1 * np.sin(r.reference[:, 0]) + l2 * np.sin(r.reference.sum(1)),
    ])
    dist = np.hypot(*(r.tip_position - ref_p).T)
    m = r.metrics()
    assert m["max_cartesian_error_mm"] == pytest.approx(dist.max() * 1e3, rel=1e-12)
    assert m["rms_cartesian_error_mm"] == pytest.approx(np.sqrt(np.mean(dist**2)) * 1e3,
                                                        rel=1e-12)
    # without a recorded end point the rigid kinematics of the true tip angles stand in
    r.tip_position = None
    dist0 = np.hypot(*(rig - ref_p).T)
    assert r.metrics()["max_cartesian_error_mm"] == pytest.approx(dist0.max() * 1e3, rel=1e-12)
    assert m["max_tracking_error_mm"] == pytest.approx([l1 * 1e-3 * 1e3, l2 * 0.5e-3 * 1e3])


def test_cartesian_error_of_a_real_run_counts_the_deflection():
    from tlfm_rs.params import PlantParams
    from tlfm_rs.plant import FlexibleArm

    res = run_scenario(PdController(), duration=0.5)
    assert res.tip_position is not None and np.all(np.isfinite(res.tip_position))
    arm = FlexibleArm(PlantParams.quanser_2dsfl())
    arm.reset()
    np.testing.assert_allclose(res.tip_position[0], arm.tip_position(), atol=1e-15)
    m = res.metrics()
    assert m["max_cartesian_error_mm"] == pytest.approx(res.cartesian_error.max() * 1e3)
    # saved and loaded with the run
    npz, _ = res.save(pytest.importorskip("pathlib").Path(
        __import__("tempfile").mkdtemp()) / "run")
    back = ScenarioResult.load(npz)
    np.testing.assert_array_equal(back.tip_position, res.tip_position)


def test_stable_false_when_torque_sits_at_its_limit():
    r = _long_result()
    n = r.t.size
    r.torque[: int(0.01 * n), 0] = 2.0  # exactly 1 %: allowed
    assert r.metrics()["stable"] is True
    r.torque[: int(0.01 * n) + 2, 0] = -2.0  # above 1 %
    m = r.metrics()
    assert m["torque_at_limit_fraction"] == pytest.approx((int(0.01 * n) + 2) / n)
    assert m["stable"] is False
    share = 100 * m["torque_at_limit_fraction"]
    assert m["unstable_because"] == f"torque at its limit {share:.3g} % of the run (bound 1 %)"
    # a lower limit recorded with the scenario counts
    r = _long_result(torque_limit=[0.1, 2.0])
    assert r.metrics()["stable"] is False


def _fit_growth(t: np.ndarray, x: np.ndarray, start: float, end: float) -> float:
    """Hand computation of the full-span fitted growth: 8 Hann-weighted sub-windows."""
    edges = np.linspace(start, end, 9)
    c, y = [], []
    for i in range(8):
        m = (t >= edges[i]) & ((t < edges[i + 1]) if i < 7 else (t <= end))
        w = np.sin(np.pi * (np.arange(m.sum()) + 0.5) / m.sum()) ** 2
        y.append(0.5 * math.log(w @ x[m] ** 2 / w.sum()))
        c.append(0.5 * (edges[i] + edges[i + 1]))
    slope = np.polyfit(c, y, 1)[0]
    return math.exp(slope * (end - start))


def test_stable_false_when_an_oscillation_grows_whatever_its_amplitude():
    rng = np.random.default_rng(0)
    for amp in (1e-9, 1e-3):
        r = _long_result()
        t = r.t
        # a 9.6 Hz deflection growing by 30 % per 2.5 s: x 1.69 over the judged span [5, 10]
        grow = amp * np.exp(t * math.log(1.3) / 2.5) * np.sin(2 * np.pi * 9.6 * t)
        r.tip_deflection[:, 1] = grow
        m = r.metrics()
        assert m["growth_ratio"] == pytest.approx(_fit_growth(t, grow, 5.0, 10.0), rel=1e-9)
        assert m["growth_ratio"] == pytest.approx(1.69, rel=0.02)
        assert m["growth_p"] < 1e-6 and m["stable"] is False
        assert m["unstable_because"] == (f"growth {m['growth_ratio']:.3g} after the move, "
                                         f"p {m['growth_p']:.2g}")
        # doubling per 2.5 s under white noise of 30 % of its starting amplitude: flagged
        # (seeds 0-4)
        fast = amp * np.exp(t * math.log(2.0) / 2.5) * np.sin(2 * np.pi * 9.6 * t)
        for _ in range(5):
            r.tip_deflection[:, 1] = fast + 0.3 * amp * rng.standard_normal(t.size)
            assert r.metrics()["stable"] is False
        # growing by 10 % over the span only: stable
        r.tip_deflection[:, 1] = amp * np.exp(t * math.log(1.1) / 5.0) * np.sin(2 * np.pi * 9.6 * t)
        m = r.metrics()
        assert m["growth_ratio"] == pytest.approx(1.1, rel=0.02)
        assert m["growth_p"] == 1.0 and m["stable"] is True and m["unstable_because"] == ""
    # a growing tracking error counts too
    r = _long_result()
    r.tip_angle[:, 0] = r.reference[:, 0] - 1e-6 * np.exp(r.t / 4.0) * np.cos(30 * r.t)
    assert r.metrics()["stable"] is False


def test_growth_after_a_transient_is_flagged():
    """A transient decaying at the start of the span does not hide a growth after it (the
    paper's switch at 4 s excites one just as the move ends)."""
    from tlfm_rs.scenario import growth_test

    t = np.arange(2001) * 0.005
    kick = 1e-4 * np.exp(-4.0 * (t - 5.0)) * np.sin(2 * np.pi * 6.0 * t) * (t >= 5.0)
    grow = 1e-7 * np.exp(0.8 * (t - 5.0)) * np.sin(2 * np.pi * 9.6 * t)
    g = growth_test(t, (kick + grow)[:, None], move_end=5.0)
    assert g.growing and g.p_value < 1e-3
    # the transient alone decays: not growing
    g = growth_test(t, (kick + 1e-9 * np.sin(2 * np.pi * 9.6 * t))[:, None], move_end=5.0)
    assert not g.growing and g.p_value == 1.0


def _narrow_band(seed: int, f_hz: float, zeta: float, t: np.ndarray) -> np.ndarray:
    """Stationary response of a lightly damped 2nd-order filter to white noise."""
    from scipy import signal

    dt = float(t[1] - t[0])
    w = 2 * np.pi * f_hz
    b, a, _ = signal.cont2discrete(([w * w], [1.0, 2 * zeta * w, w * w]), dt, method="bilinear")
    warm = int(20.0 / dt)
    u = np.random.default_rng(seed).standard_normal(warm + t.size)
    return signal.lfilter(np.ravel(b), a, u)[-t.size:]


@pytest.mark.parametrize("f_hz, zeta", [(9.6, 0.01), (2.0, 0.02)])
def test_stationary_narrow_band_noise_is_rarely_flagged(f_hz, zeta):
    """200 fixed seeds of an 8 s run, move ending at 4 s: the envelope time constants
    (1.7 s, 4 s) are comparable with the 4 s judged span, so the RMS of its last quarter often
    differs from the quarter before by more than 20 %; the test flags 1 and 3 of them
    (scripts/growth_test_rates.py)."""
    from tlfm_rs.scenario import growth_test

    t = np.arange(8001) * 1e-3
    old_rule = flagged = 0
    for seed in range(200):
        x = _narrow_band(seed, f_hz, zeta, t)
        flagged += growth_test(t, x[:, None], move_end=4.0).growing
        before, last = x[(t >= 4) & (t < 6)], x[t >= 6]
        old_rule += np.sqrt(np.mean(last**2)) > 1.2 * np.sqrt(np.mean(before**2))
    assert flagged <= 4  # at most 2 %
    assert old_rule >= 20  # the quarter-to-quarter RMS ratio would have flagged >= 10 %


def test_growth_from_rest_and_not_judged():
    from tlfm_rs.scenario import growth_test

    t = np.arange(2001) * 0.005
    x = np.where(t < 8.0, 0.0, 1e-12 * np.sin(40 * t))[:, None]  # zero, then not
    g = growth_test(t, x, move_end=4.0)
    assert g.growing and g.ratio == math.inf and g.p_value == 0.0
    g = growth_test(t, np.zeros((t.size, 2)), move_end=4.0)  # zero throughout
    assert not g.growing and g.ratio == 0.0
    g = growth_test(t, x, move_end=9.9)  # 0.1 s after the move: 2-3 samples per sub-window
    assert math.isnan(g.ratio) and math.isnan(g.p_value) and not g.growing


def test_growth_windows_follow_the_move_end():
    from tlfm_rs.scenario import growth_ratio

    t = np.arange(1001) * 0.01  # 10 s
    x = (np.exp(0.5 * np.minimum(t, 5.0)) * np.sin(2 * np.pi * 3.0 * t))[:, None]
    # grows until 5 s only, then steady: the span [5, 10] (move ending at 4 s) sees no growth
    assert growth_ratio(t, x, move_end=4.0) == pytest.approx(1.0, abs=0.02)
    # move ends at 2 s: still [5, 10] (the last half of the run)
    assert growth_ratio(t, x, move_end=2.0) == pytest.approx(1.0, abs=0.02)
    # growing until 8 s: the span [7, 10] of a move ending at 7 s sees it
    y = (np.exp(0.5 * np.minimum(t, 8.0)) * np.sin(2 * np.pi * 3.0 * t))[:, None]
    assert growth_ratio(t, y, move_end=7.0) == pytest.approx(_fit_growth(t, y[:, 0], 7.0, 10.0),
                                                             rel=1e-9)
    assert growth_ratio(t, y, move_end=7.0) > 1.4
    assert math.isnan(growth_ratio(t, x, move_end=9.9))  # too little after the move


@pytest.mark.slow
@pytest.mark.parametrize("duration, stable", [(30.0, False)])
def test_shipped_pd_old_gains_judged_unstable_over_30_s(duration, stable):
    """The former PD defaults (kp 6/0.6, kd 0.5/0.04, 5 ms rate filter) grow a 9.5 Hz mode."""
    old = PdController(kp=(6.0, 0.6), kd=(0.5, 0.04), rate_filter_s=0.005)
    m = run_scenario(old, duration=duration).metrics()
    assert m["stable"] is stable
    assert m["growth_ratio"] > 1.2 and m["growth_p"] < 0.01
    # the finite, |e| < 0.5 rad test alone passed it
    assert max(m["max_tracking_error_mrad"]) < 500 and m["torque_at_limit_fraction"] == 0.0


def test_a_preview_longer_than_the_longest_run_is_refused_before_running():
    class Greedy(PdController):
        preview = 10**9

    with pytest.raises(SettingError, match=r"controller.preview must cover at most 600 s"):
        run_scenario(Greedy(kp=1.0, kd=0.1), duration=0.1)


def test_load_of_a_foreign_or_damaged_file_is_a_file_format_error(tmp_path):
    import tlfm_rs
    from tlfm_rs.errors import FileFormatError

    assert tlfm_rs.FileFormatError is FileFormatError and issubclass(FileFormatError, ValueError)
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    (tmp_path / "junk.npz").write_bytes(b"not a zip archive")
    for name in ("other.npz", "junk.npz"):
        with pytest.raises(FileFormatError, match=f"{name} is not a ScenarioResult"):
            ScenarioResult.load(tmp_path / name)
    with pytest.raises(FileNotFoundError):
        ScenarioResult.load(tmp_path / "missing.npz")


def test_plot_creates_the_folders_of_its_path(tmp_path):
    pytest.importorskip("matplotlib")
    r = run_scenario(PdController(kp=1.0, kd=0.1), duration=0.05)
    path = tmp_path / "a" / "b" / "run.png"
    r.plot(path=path)
    assert path.stat().st_size > 0


def test_the_errors_and_the_controller_protocol_are_importable_from_the_package():
    import tlfm_rs
    from tlfm_rs import errors
    from tlfm_rs.scenario import Controller

    for name in errors.__all__:
        assert getattr(tlfm_rs, name) is getattr(errors, name) and name in tlfm_rs.__all__
    assert tlfm_rs.Controller is Controller


def test_repr_summarises_the_run_without_its_arrays():
    r = run_scenario(PdController(kp=1.0, kd=0.1), duration=0.5, payload_switch=(0.2, 0.457))
    text = repr(r)
    assert text == ("ScenarioResult(controller='pd', 501 samples over 0.5 s, "
                    "payload 0.157 kg -> 0.457 kg at 0.2 s)")
    assert "array" not in text and len(text) < 200


def test_paper_reference_refuses_non_finite_times():
    from tlfm_rs.errors import NonFiniteError

    for bad in ([0.0, math.nan], [math.inf], -math.inf):
        with pytest.raises(NonFiniteError, match="non-finite time"):
            paper_reference(bad)
