"""The fair comparison: PD defaults, the pdff baseline, seeds with median and worst."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tlfm_rs.cli import main
from tlfm_rs.controllers import PdController, PdffController, make_controller
from tlfm_rs.controllers.pd import DEFAULT_KD, DEFAULT_KP, closed_loop_poles
from tlfm_rs.report import aggregate_metrics
from tlfm_rs.scenario import paper_reference, run_scenario


@pytest.mark.parametrize("payload", [0.0, 0.157, 1.0])
def test_pd_defaults_stable_by_the_linearised_closed_loop(payload):
    poles = closed_loop_poles(payload=payload)
    assert poles.shape == (2 * 6 + 2,)
    assert np.max(poles.real) < -0.05
    # the same test finds the former defaults unstable at 0.157 kg: a ~9.5 Hz mode, ζ < 0
    if payload == 0.157:
        old = closed_loop_poles((6.0, 0.6), (0.5, 0.04), rate_filter_s=0.005, payload=payload)
        worst = old[np.argmax(old.real)]
        assert worst.real > 0
        assert abs(worst.imag) / (2 * np.pi) == pytest.approx(9.5, abs=0.3)


def test_closed_loop_poles_open_loop_limit():
    # zero gains: the arm is free, so the two rigid joint modes sit at the origin and every
    # flexible mode is damped by the structural damping (real parts < 0)
    poles = closed_loop_poles((0.0, 0.0), (0.0, 0.0), payload=0.157)
    near_zero = np.abs(poles) < 1e-6
    assert near_zero.sum() == 4  # two double integrators
    assert np.all(poles[~near_zero].real < 0)


def test_pd_default_gains_are_the_stable_ones():
    c = PdController()
    np.testing.assert_array_equal(c.kp, DEFAULT_KP)
    np.testing.assert_array_equal(c.kd, DEFAULT_KD)
    assert c.rate_filter_s == pytest.approx(0.02)


@pytest.mark.parametrize("preset", ["quanser", "de_luca"])
def test_pdff_feedforward_is_the_rigid_inverse_dynamics(preset):
    """Against Lagrange's equations of the rigid arm, with B from the plant's quadrature oracle
    (relative and absolute elbow inertia)."""
    from tlfm_rs.params import PlantParams
    from tlfm_rs.plant import FlexibleArm

    params = (PlantParams.quanser_2dsfl(payload=0.3) if preset == "quanser"
              else PlantParams.de_luca_siciliano())
    c = PdffController(params=params)
    arm = FlexibleArm(params)
    r, rd, rdd = np.array([0.3, 0.2]), np.array([0.4, -0.1]), np.array([1.0, 2.0])

    def b_rigid(th: np.ndarray) -> np.ndarray:
        q = np.zeros(arm.n_coords)
        q[:2] = th
        return arm.mass_matrix_quadrature(q)[:2, :2]

    # tau = B r'' + dB/dt r' - 1/2 d(r'^T B r')/dr  (rigid Lagrangian, no potential energy)
    h = 1e-6
    db = [(b_rigid(r + h * e) - b_rigid(r - h * e)) / (2 * h) for e in np.eye(2)]
    b_dot = db[0] * rd[0] + db[1] * rd[1]
    grad = np.array([rd @ db[j] @ rd for j in range(2)])
    tau = b_rigid(r) @ rdd + b_dot @ rd - 0.5 * grad
    np.testing.assert_allclose(c.feedforward(r, rd, rdd), tau, rtol=1e-6, atol=1e-9)


@pytest.mark.slow
def test_pdff_uses_only_the_preview_and_beats_pd():
    c = make_controller("pdff", payload_hint=0.157)
    assert c.preview == 3 and c.name == "pdff"
    with pytest.raises(ValueError, match="shape"):
        c.reset(np.zeros(2), dt=1e-3)
        c.step(0, np.zeros(2), np.zeros((2, 2)))
    # at the class defaults (same PD gains) the feedforward takes out most of the error
    m_ff = run_scenario(make_controller("pdff", payload_hint=0.157, preset=False),
                        duration=5.0).metrics()
    m_pd = run_scenario(make_controller("pd", preset=False), duration=5.0).metrics()
    assert m_ff["stable"] and m_pd["stable"]
    assert m_ff["max_link2_error_mm"] < 0.2 * m_pd["max_link2_error_mm"]
    assert m_ff["rms_cartesian_error_mm"] < 0.2 * m_pd["rms_cartesian_error_mm"]
    # and at their tuned presets PD + FF still beats PD
    t_ff = run_scenario(make_controller("pdff", payload_hint=0.157), duration=5.0).metrics()
    t_pd = run_scenario(make_controller("pd"), duration=5.0).metrics()
    assert t_ff["stable"] and t_pd["stable"]
    assert t_ff["rms_cartesian_error_mm"] < t_pd["rms_cartesian_error_mm"]


def test_pdff_feedforward_alone_reproduces_the_reference_torque():
    """On a steady ramp in the preview the feedforward equals the hand-computed inverse."""
    c = PdffController(kp=0.0, kd=0.0, payload=0.157)
    c.reset(np.zeros(2), dt=1e-3)
    t = np.arange(1, 4) * 1e-3 + 1.0
    ref = paper_reference(t)
    u = c.step(0, ref[0], ref)
    dt = 1e-3
    rd = (ref[2] - ref[0]) / (2 * dt)
    rdd = (ref[2] - 2 * ref[1] + ref[0]) / dt**2
    np.testing.assert_allclose(u, c.feedforward(ref[1], rd, rdd), rtol=1e-12)


def test_aggregate_median_and_worst_against_hand_values():
    runs = [
        {"a": 1.0, "b": [1.0, 5.0], "stable": True, "deflection_settling_s": 4.0,
         "step": {"median": 1.0}},
        {"a": 3.0, "b": [2.0, 4.0], "stable": False, "deflection_settling_s": 5.0,
         "step": {"median": 2.0}},
        {"a": 2.0, "b": [9.0, 3.0], "stable": True, "deflection_settling_s": 6.0,
         "step": {"median": 3.0}},
    ]
    med, worst = aggregate_metrics(runs)
    assert med["a"] == 2.0 and worst["a"] == 3.0
    assert med["b"] == [2.0, 4.0] and worst["b"] == [9.0, 5.0]
    assert med["stable"] is False and worst["stable"] is False
    assert med["deflection_settling_s"] == 5.0 and worst["deflection_settling_s"] == 6.0
    assert med["step"] == {"median": 2.0} and worst["step"] == {"median": 3.0}
    runs[1]["deflection_settling_s"] = None
    med, worst = aggregate_metrics(runs)
    assert med["deflection_settling_s"] is None and worst["deflection_settling_s"] is None
    # the reasons of instability: every run's, each once, in run order
    for r, why in zip(runs, ("", "growth 3 after the move, p 1e-06", "a non-finite sample")):
        r["unstable_because"] = why
    runs.append({**runs[1]})
    med, worst = aggregate_metrics(runs)
    both = "growth 3 after the move, p 1e-06 | a non-finite sample"
    assert med["unstable_because"] == both and worst["unstable_because"] == both


@pytest.mark.slow
def test_compare_seeds_report_median_and_worst(tmp_path, capsys):
    out = tmp_path / "cmp.json"
    rc = main(["compare", "--controllers", "pd,pdff", "--seeds", "0,1,2", "--noise", "2e-4",
               "--duration", "0.6", "--td", "0.5", "--json", str(out), "--jobs", "1"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "median over seeds 0,1,2" in text and "worst over seeds 0,1,2" in text
    data = json.loads(out.read_text())
    assert data["scenario"]["seeds"] == [0, 1, 2]
    for name in ("pd", "pdff"):
        vals = [data["per_seed"][s][name]["rms_cartesian_error_mm"] for s in ("0", "1", "2")]
        assert len(set(vals)) == 3  # the seeds differ
        assert data["results"][name]["rms_cartesian_error_mm"] == pytest.approx(np.median(vals))
        assert data["worst"][name]["rms_cartesian_error_mm"] == pytest.approx(max(vals))


def test_report_folds_seeds_into_median_and_worst_rows(tmp_path):
    from tlfm_rs.report import write_report
    from tlfm_rs.scenario import ScenarioResult

    def fake(scale: float) -> ScenarioResult:
        t = np.arange(101) * 0.01
        ref = np.column_stack([np.sin(t), np.cos(t)])
        tip = ref - scale * 1e-3
        return ScenarioResult(t=t, tip_angle=tip, reference=ref, torque=0.1 * np.ones((101, 2)),
                              tip_deflection=np.zeros((101, 2)), controller="pd",
                              scenario={"payload": 0.157, "noise": 1e-4})

    runs = {"noisy": {"pd@seed0": fake(1.0), "pd@seed1": fake(3.0), "pd@seed2": fake(2.0)}}
    text = write_report(tmp_path, runs).read_text()
    assert "| PD (median of 3 seeds) |" in text and "| PD (worst of 3 seeds) |" in text
    assert "Seeds 0, 1, 2" in text
    data = json.loads((tmp_path / "results.json").read_text())["results"]["noisy"]
    l2 = 0.202
    assert data["pd"]["max_link2_error_mm"] == pytest.approx(l2 * 2e-3 * 1e3)
    assert data["pd@worst"]["max_link2_error_mm"] == pytest.approx(l2 * 3e-3 * 1e3)


def test_stc_feedforward_from_its_identified_model_uses_the_preview():
    from tlfm_rs.controllers.stc import StcController
    from tlfm_rs.identification import identify_model

    model = identify_model(payload_hint=0.157)
    plain = StcController(model)
    ff = StcController(model, feedforward_gain=1.0)
    assert ff.preview == 2 * ff.view.decimation  # r(t+2) of the model period
    m0 = run_scenario(plain, duration=4.5).metrics()
    m1 = run_scenario(ff, duration=4.5).metrics()
    # the feedforward takes the lag out of the link-1 error during the move
    assert m1["max_tracking_error_mm"][0] < 0.7 * m0["max_tracking_error_mm"][0]
    assert m1["rms_cartesian_error_mm"] < 0.7 * m0["rms_cartesian_error_mm"]
    with pytest.raises(ValueError, match="feedforward_gain"):
        StcController(model, feedforward_gain=-1.0)


def test_claim_check_per_metric_wins_ties_losses():
    from tlfm_rs.report import claim_check_lines, claim_verdict

    assert claim_verdict(1.0, 2.0) == "wins" and claim_verdict(2.0, 1.0) == "loses"
    assert claim_verdict(1.0, 1.05) == "ties" and claim_verdict(1.05, 1.0) == "ties"

    def m(e2, cart, e1, tau, d2, stable=True):
        return {"max_link2_error_mm": e2, "rms_cartesian_error_mm": cart,
                "max_tracking_error_mm": [e1, e2], "max_torque_nm": [tau, 0.1 * tau],
                "max_tip_deflection_mm": d2, "stable": stable}

    metrics = {"s": {"nampc": m(0.1, 1.0, 1.0, 1.0, 1.0), "stc": m(1.0, 1.0, 0.5, 1.0, 0.5),
                     "pdff": m(0.1, 2.0, 1.0, 1.0, 1.0, stable=False),
                     "stc@worst": m(0.0, 0.0, 0.0, 0.0, 0.0),
                     "nampc_variant": m(0.0, 0.0, 0.0, 0.0, 0.0)}}
    text = "\n".join(claim_check_lines(metrics, titles={"s": "scenario S"}))
    row = next(line for line in text.splitlines() if line.startswith("| scenario S |"))
    cells = [c.strip() for c in row.split("|")[2:-1]]
    assert cells[0] == "wins vs STC, PDFF"  # link-2: 10x below STC; PDFF unstable
    assert cells[1] == "wins vs PDFF; ties vs STC"  # Cartesian
    assert cells[2] == "wins vs PDFF; loses vs STC"  # link 1
    assert cells[4] == "wins vs PDFF; loses vs STC"  # deflection
    assert "link-1 error (max, mm): 1 wins, 0 ties, 1 losses" in text
    assert "no controller was tuned on any scenario of this report" in text


@pytest.mark.parametrize("name", ["pd", "pdff"])
@pytest.mark.parametrize("payload", [0.0, 0.157, 1.0])
def test_default_pd_loops_are_their_stable_tuned_presets(name, payload):
    """The default of pd and pdff is the tuned preset; its linearised loop is stable."""
    from tlfm_rs.tuning import tuned_options

    opts = tuned_options(name)
    c = make_controller(name, payload_hint=0.157)
    if opts:
        np.testing.assert_allclose(c.kp, opts["kp"])
        np.testing.assert_allclose(c.kd, opts["kd"])
    poles = closed_loop_poles(c.kp, c.kd, rate_filter_s=c.rate_filter_s, payload=payload)
    assert np.max(poles.real) < 0.0


def test_the_design_check_covers_the_payload_range_not_only_its_ends():
    """Gains a PD study returned when only 0 and 1.0 kg were checked: stable linearised at both
    ends, unstable at 0.1 kg; the design check rejects them, and accepts the class defaults."""
    from tlfm_rs.controllers.pd import (
        STABILITY_CHECK_PAYLOADS,
        STABILITY_CHECK_TARGET,
        design_check,
    )

    gains = {"kp": (37.68, 3.835), "kd": (0.1095, 0.1229), "rate_filter_s": 0.04077}

    def worst_pole(kg: float) -> float:
        poles = closed_loop_poles(gains["kp"], gains["kd"], rate_filter_s=gains["rate_filter_s"],
                                  payload=kg, target=STABILITY_CHECK_TARGET)
        return float(np.max(poles.real))

    assert worst_pole(0.0) < 0.0 and worst_pole(1.0) < 0.0
    assert worst_pole(0.1) > 0.0
    assert 0.1 in STABILITY_CHECK_PAYLOADS
    assert not design_check(gains)
    assert design_check({})
