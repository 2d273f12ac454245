"""Tests of the report's scenario plumbing: extra scenarios, model payload, variant rows."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np
import pytest
from tlfm_rs import controllers, report
from tlfm_rs import provider as provider_module
from tlfm_rs.controllers import PdController
from tlfm_rs.errors import SettingError
from tlfm_rs.report import (
    EXTRA_SCENARIOS,
    PAPER_SCENARIOS,
    Job,
    run_jobs,
    study_jobs,
    write_report,
)
from tlfm_rs.report.markdown import _ranking_lines
from tlfm_rs.scenario import ScenarioResult, run_scenario
from tlfm_rs.sensors import Sensors

#: A short, demanding move: payload differences show within 0.1 s.
SHORT = {"duration": 0.1, "td": 0.05, "target": (0.2, 0.3)}


class _Model:
    """Stand-in identified model: only the ``payload`` field the plumbing is checked by."""

    def __init__(self, payload: float) -> None:
        self.payload = payload


@pytest.fixture
def spy(monkeypatch):
    """Register a ``spy`` controller (a PD) that records what its factory was given."""
    seen: list[dict[str, Any]] = []

    def factory(*, payload_hint, model, **options):
        seen.append({"payload_hint": payload_hint, "model": model, "options": options})
        return PdController(name="spy")

    monkeypatch.setitem(controllers.CONTROLLERS, "spy", factory)
    return seen


@pytest.fixture
def fake_provider(monkeypatch):
    """A fast model provider recording the payloads it is asked to identify at."""
    calls: list[float] = []

    def provider(*, payload_hint, seed, dt, **model_options):
        calls.append(payload_hint)
        return _Model(payload_hint)

    monkeypatch.setattr(provider_module, "_model_provider", [provider])
    return calls


# ---- the study's job list ---------------------------------------------------------------


def test_study_jobs_paper_first_then_extras():
    jobs = study_jobs(("nampc", "stc", "nac"))
    keys = list(dict.fromkeys(j.scenario for j in jobs))
    assert keys == list(PAPER_SCENARIOS) + list(EXTRA_SCENARIOS)
    paper = [j for j in jobs if j.scenario in PAPER_SCENARIOS]
    # 3 scenarios x (3 controllers at their presets + the STC's untuned row)
    assert len(paper) == 12
    assert all(j.model_payload is None for j in paper)
    untuned = [j for j in jobs if j.row.startswith("stc_untuned")]
    assert untuned and all(j.controller == "stc" and j.options == {"preset": False}
                           for j in untuned)
    assert all(not j.options for j in jobs if j not in untuned)
    assert all(not j.label or "@seed" in j.label or j in untuned for j in jobs)
    assert all(j.kwargs == {**PAPER_SCENARIOS[j.scenario], "duration": 8.0} for j in paper)
    assert len(study_jobs(("nampc", "stc", "nac"), extra=False)) == 12

    by_key: dict[str, list[Job]] = {}
    for j in jobs:
        by_key.setdefault(j.scenario, []).append(j)
    switch = by_key["switch_0.157_to_0.457_at_2s"]
    assert [j.row for j in switch] == ["nampc", "stc", "nac", "stc_untuned"]
    assert all(j.kwargs["payload_switch"] == (2.0, 0.457) and j.kwargs["payload"] == 0.157
               for j in switch)
    mismatch = by_key["mismatch_model_0.157_arm_0.457"]
    assert all(j.kwargs["payload"] == 0.457 and j.model_payload == 0.157 for j in mismatch)
    for payload in (0.157, 0.457):
        noisy = by_key[f"realistic_sensors_{payload}"]
        assert sorted({j.kwargs["sensors"].seed for j in noisy}) == [0, 1, 2]
        assert [j.row for j in noisy if j.kwargs["sensors"].seed == 0] == [
            "nampc@seed0", "stc@seed0", "nac@seed0", "stc_untuned@seed0"]
        assert all(j.kwargs["sensors"] == Sensors.realistic(seed=j.kwargs["sensors"].seed)
                   and j.kwargs["payload"] == payload for j in noisy)


def test_study_jobs_variants_need_their_controller_and_switches_scale():
    jobs = study_jobs(("stc", "pd"), duration=2.0)
    assert not any(j.row.startswith("nampc") for j in jobs)
    n_runs = sum(len(spec.seeds) for spec in EXTRA_SCENARIOS.values())
    assert len(jobs) == 3 * (len(PAPER_SCENARIOS) + n_runs)  # stc, pd and the untuned STC
    switches = {j.scenario: j.kwargs["payload_switch"] for j in jobs
                if j.kwargs.get("payload_switch") is not None}
    assert switches["switch_0.157_to_0.457"] == pytest.approx((1.0, 0.457))  # half way
    assert switches["switch_0.157_to_0.457_at_2s"] == pytest.approx((0.5, 0.457))  # a quarter
    assert all(j.kwargs["duration"] == 2.0 for j in jobs)
    # the specs themselves are not modified by scaling
    assert EXTRA_SCENARIOS["switch_0.157_to_0.457_at_2s"].kwargs["payload_switch"] == (2.0, 0.457)


# ---- model payload plumbing -------------------------------------------------------------


def test_job_model_payload_reaches_provider_and_controller_not_plant(spy, fake_provider):
    res = run_jobs([Job("mm", "spy", {"payload": 0.457, **SHORT}, model_payload=0.157),
                    Job("plain", "spy", {"payload": 0.457, **SHORT})], workers=1)
    assert fake_provider == [0.157, 0.457]
    assert [s["payload_hint"] for s in spy] == [0.157, 0.457]
    assert [s["model"].payload for s in spy] == [0.157, 0.457]
    mm, plain = res["mm"]["spy"], res["plain"]["spy"]
    assert mm.scenario["payload"] == 0.457 and mm.scenario["model_payload"] == 0.157
    assert plain.scenario["model_payload"] == 0.457
    # the PD ignores the model: both runs are the same 0.457 kg plant
    np.testing.assert_array_equal(mm.tip_angle, plain.tip_angle)


def test_mismatch_scenario_identifies_at_model_payload_and_runs_plant_at_other(spy):
    """The real model provider: the model's ``payload`` field, and the plant's trajectory."""
    spec = EXTRA_SCENARIOS["mismatch_model_0.157_arm_0.457"]
    kwargs = {**spec.kwargs, **SHORT}
    res = run_jobs([Job("mm", "spy", kwargs, model_payload=spec.model_payload)],
                   workers=1)["mm"]["spy"]
    (seen,) = spy
    assert seen["model"] is not None, "no model provider registered"
    assert float(seen["model"].payload) == pytest.approx(0.157)
    assert seen["payload_hint"] == 0.157
    assert res.scenario["payload"] == 0.457 and res.scenario["model_payload"] == 0.157
    heavy = run_scenario(PdController(), payload=0.457, **SHORT)
    light = run_scenario(PdController(), payload=0.157, **SHORT)
    np.testing.assert_array_equal(res.tip_angle, heavy.tip_angle)
    assert np.abs(res.tip_angle - light.tip_angle).max() > 1e-3


def test_variant_rows_share_a_scenario_and_duplicates_are_refused(fake_provider):
    kw = {"payload": 0.157, **SHORT}
    res = run_jobs([Job("s", "pd", kw),
                    Job("s", "pd", kw, options={"kp": (1.0, 0.1)}, label="pd_soft")],
                   workers=1)["s"]
    assert list(res) == ["pd", "pd_soft"]
    assert res["pd_soft"].scenario["controller_options"] == {"kp": (1.0, 0.1)}
    assert "controller_options" not in res["pd"].scenario
    assert not np.array_equal(res["pd"].torque, res["pd_soft"].torque)
    with pytest.raises(SettingError, match="two jobs"):
        run_jobs([Job("s", "pd", kw), Job("s", "pd", kw)], workers=1)


def test_each_scenario_is_handed_on_once_all_its_rows_are_in(fake_provider):
    kw = {"payload": 0.157, **SHORT}
    jobs = [Job("a", "pd", kw), Job("b", "pd", kw),
            Job("a", "pd", kw, options={"kp": (1.0, 0.1)}, label="pd_soft")]
    seen: list[tuple[str, list[str], bool]] = []
    res = run_jobs(jobs, workers=1, on_scenario=lambda key, rows: seen.append(
        (key, list(rows), all(r is not None for r in rows.values()))))
    # b finished before a's second row: it is handed on first; rows keep the job order
    assert seen == [("b", ["pd"], True), ("a", ["pd", "pd_soft"], True)]
    assert list(res) == ["a", "b"]


# ---- report -----------------------------------------------------------------------------


def test_report_puts_extra_scenarios_after_the_paper_without_paper_values(tmp_path, fake_result):
    mm = {"payload": 0.457, "model_payload": 0.157}
    nz = {"sensors": Sensors.realistic().to_dict()}
    key = "realistic_sensors_0.157"
    specs = {**EXTRA_SCENARIOS,
             key: dataclasses.replace(EXTRA_SCENARIOS[key], variants={
                 "nampc_soft": ("NAMPC (soft)", "nampc", {"r_du": 1.0})})}
    runs = {
        "mismatch_model_0.157_arm_0.457": {n: fake_result(n, s, **mm) for n, s in
                                           (("nampc", 1.0), ("stc", 2.0), ("nac", 3.0))},
        "payload_0.457": {n: fake_result(n, s, payload=0.457) for n, s in
                          (("nampc", 1.0), ("stc", 2.0), ("nac", 3.0))},
        key: {"nampc": fake_result("nampc", 4.0, **nz), "stc": fake_result("stc", 2.0, **nz),
              "nac": fake_result("nac", 3.0, **nz), "nampc_soft": fake_result("nampc", 1.0, **nz)},
    }
    path = write_report(tmp_path, runs, extra_scenarios=specs)
    text = path.read_text()
    paper_at, beyond_at = text.index("## Payload 0.457 kg"), text.index("# Beyond the paper")
    mm_at = text.index("## " + EXTRA_SCENARIOS["mismatch_model_0.157_arm_0.457"].title)
    noise_at = text.index("## " + EXTRA_SCENARIOS[key].title)
    assert paper_at < beyond_at < mm_at < noise_at
    assert EXTRA_SCENARIOS["mismatch_model_0.157_arm_0.457"].description in text
    paper_section, mm_section = text[paper_at:beyond_at], text[mm_at:noise_at]
    assert "(0.2)" in paper_section and "Paper's experiment" in paper_section  # NAMPC 0.457
    assert "(0.2)" not in mm_section and "Paper's experiment" not in mm_section
    noise_section = text[noise_at:]
    assert "(0.2)" not in noise_section
    assert "| NAMPC (soft) | yes |" in noise_section
    assert "NAMPC (soft) < STC < NAC < NAMPC" in noise_section
    assert "NAMPC (soft) against STC and NAC" in noise_section
    assert "the claim holds for it." in noise_section
    assert "The paper's claim (all three) does **not** fully hold" in noise_section
    data = json.loads((tmp_path / "results.json").read_text())
    assert list(data["results"]) == ["payload_0.457", "mismatch_model_0.157_arm_0.457", key]
    assert data["extra_scenarios"] == ["mismatch_model_0.157_arm_0.457", key]
    assert set(data["results"][key]) == {"nampc", "stc", "nac", "nampc_soft"}


def test_report_heading_names_the_sensors_and_drops_paper_values(tmp_path, fake_result):
    sensors = Sensors(noise=1e-4, quantization=4e-4, seed=3)
    runs = {"x": {n: fake_result(n, 1.0, payload=0.157, sensors=sensors.to_dict())
                  for n in ("nampc", "stc", "nac")}}
    text = write_report(tmp_path, runs).read_text()
    assert "## Payload 0.157 kg, sensors: noise 0.1 mrad, step 0.4 mrad" in text
    assert "(0.08)" not in text  # the paper's noise-free NAMPC value is not shown


def test_report_heading_names_a_mismatch_outside_the_extra_specs(tmp_path, fake_result):
    runs = {"x": {n: fake_result(n, 1.0, payload=0.457, model_payload=0.157) for n in ("pd",)}}
    text = write_report(tmp_path, runs).read_text()
    assert "## Payload 0.457 kg, model identified at 0.157 kg" in text
    assert "(0.2)" not in text and "Beyond the paper" not in text


def test_report_states_the_run_length_it_ran(tmp_path, fake_result):
    runs = {"x": {n: fake_result(n, 1.0, duration=2.0) for n in ("nampc", "stc")}}
    text = write_report(tmp_path, runs).read_text()
    assert "2 s runs" in text and "8 s runs" not in text
    runs["y"] = {"nampc": fake_result("nampc", 1.0, duration=8.0)}
    assert "runs of 2-8 s" in write_report(tmp_path, runs).read_text()


def test_claim_needs_a_stable_nampc(fake_result):
    m = {"nampc": fake_result("nampc", 1.0, stable=False).metrics(),
         "stc": fake_result("stc", 2.0).metrics(), "nac": fake_result("nac", 3.0).metrics()}
    m["nampc"]["max_link2_error_mm"] = 0.0  # even with the lowest error it is not a win
    m["nampc"]["rms_tracking_error_mrad"] = [0.0, 0.0]
    lines = "\n".join(_ranking_lines(m))
    assert "NAMPC (unstable) < STC < NAC" in lines
    assert "does **not** fully hold" in lines and "**unstable**" in lines
    reason = m["nampc"]["unstable_because"]
    assert reason and f"- Why unstable: NAMPC: {reason}." in lines
    m["nampc"]["stable"] = True
    lines = "\n".join(_ranking_lines(m))
    assert "holds in this run" in lines and "Why unstable" not in lines


# ---- comparison figures: drawing order, zoom, clipping, switch marks, titles -------------------


def _synthetic(name: str, scale: float, *, stopped: bool = False,
               switch: tuple[float, float] | None = (2.0, 0.457)) -> ScenarioResult:
    t = np.arange(0.0, 4.001, 0.01)
    wave = np.sin(2 * np.pi * t / 4.0)[:, None] * np.array([1.0, 1.0])
    res = ScenarioResult(
        t=t, tip_angle=np.zeros((t.size, 2)), reference=wave * scale * 1e-3 / 0.202,
        torque=wave * scale * 1e-2, tip_deflection=wave * scale * 1e-3,
        controller=name, scenario={"payload": 0.157, "payload_switch": list(switch)
                                   if switch else None},
        stopped_at=3.0 if stopped else None,
    )
    return res


@pytest.fixture
def drawn(monkeypatch):
    """The Figure objects comparison_figures saves, by file name."""
    from matplotlib.figure import Figure

    figs: dict[str, Any] = {}
    original = Figure.savefig

    def spy_save(self, fname, *args, **kwargs):
        figs[str(fname).rsplit("/", 1)[-1]] = self
        return original(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy_save)
    return figs


@pytest.mark.slow
def test_figures_draw_default_last_zoom_clip_and_mark_the_switch(tmp_path, drawn):
    results = {
        "nampc": _synthetic("nampc", 0.01),   # the default: best by far
        "stc": _synthetic("stc", 0.8),
        "nac": _synthetic("nac", 0.4),
        "pd": _synthetic("pd", 500.0, stopped=True),  # diverged
    }
    paths = report.comparison_figures(results, tmp_path, "t", title="payload 0.157 kg",
                                      figure_numbers={"deflection": 14})
    assert set(paths) == {"deflection", "error", "torque1", "torque2"}
    fig = drawn["t_deflection.png"]
    main, zoom = fig.axes[:2]
    # the default controller is drawn last, thicker than the others
    lines = [ln for ln in main.get_lines() if ln.get_label() in {"NAMPC", "STC", "NAC", "PD"}]
    assert lines[-1].get_label() == "NAMPC"
    assert lines[-1].get_linewidth() > max(ln.get_linewidth() for ln in lines[:-1])
    # the diverging curve is off the axis, named with its peak and stop time
    lo, hi = main.get_ylim()
    assert hi < 5.0 and lo > -5.0  # PD reaches 500 mm
    notes = " ".join(t.get_text() for t in main.texts)
    assert "PD off scale: peak 500 mm, stopped at 3 s" in notes
    pd_line = next(ln for ln in main.get_lines() if ln.get_label() == "PD")
    assert pd_line.get_alpha() < 0.5 and pd_line.get_zorder() < lines[-1].get_zorder()
    # scales differ by 40-80x: a zoom panel on the best, with its own axis
    assert [ln.get_label() for ln in zoom.get_lines() if not ln.get_label().startswith("_")] \
        == ["NAMPC"]
    assert zoom.get_ylim()[1] < 0.05
    # the switch time is marked on both panels
    for ax in (main, zoom):
        assert any(np.allclose(ln.get_xdata(), 2.0) for ln in ax.get_lines())
    assert "payload → 0.457 kg" in " ".join(t.get_text() for t in main.texts)
    # units and the paper's figure number in the title
    assert main.get_title() == ("link-2 tip deflection: payload 0.157 kg (cf. paper Fig. 14)")


def test_figures_without_spread_have_one_panel_and_no_clipping(tmp_path, drawn):
    results = {"nampc": _synthetic("nampc", 0.5, switch=None),
               "stc": _synthetic("stc", 0.8, switch=None)}
    report.comparison_figures(results, tmp_path, "u", title="payload 0.457 kg")
    fig = drawn["u_error.png"]
    assert len(fig.axes) == 1
    assert not fig.axes[0].texts
    assert fig.axes[0].get_ylim()[1] > 0.8  # every curve on the axis


def test_plot_order_and_scale_helpers():
    res = {n: _synthetic(n, 1.0) for n in ("nampc", "stc", "nac")}
    assert report.figures._plot_order(res) == ["stc", "nac", "nampc"]
    peaks = {"nampc": 0.01, "stc": 0.8, "nac": 0.4}
    assert report.figures._off_scale(res, peaks) == set()
    assert report.figures._zoomed(list(peaks), peaks) == ["nampc"]
    assert report.figures._zoomed(["stc", "nac"], peaks) == []  # within 10x: no zoom
    peaks["stc"] = 1e3
    assert report.figures._off_scale(res, peaks) == {"stc"}


# ---- the acceptance checks' section ----------------------------------------------------------


def _fake_check_runs(fake_result) -> dict[str, dict[str, ScenarioResult]]:
    """Every scenario of the checks' grid: NAMPC at scale 1, the baselines at scale 2 (a 1 s
    record, so nothing is measured 2 s after the move)."""
    from tlfm_rs.report.checks import BASELINES, CHALLENGER, SEEDS, check_scenarios

    return {key: {name: fake_result(name, 1.0 if name == CHALLENGER else 2.0)
                  for name in (CHALLENGER, *BASELINES)} for key in check_scenarios(SEEDS)}


def test_report_adds_the_checks_section_after_the_claim_check(tmp_path, fake_result):
    from tlfm_rs.report.checks import SEEDS, CheckReport, check_lines, evaluate, measure

    runs = _fake_check_runs(fake_result)
    measurements = {k: {n: measure(r) for n, r in rows.items()} for k, rows in runs.items()}
    checks = CheckReport(evaluate(measurements, check_lines(SEEDS)), measurements, SEEDS,
                         ("nampc", "stc", "nac", "pdff"), elapsed_s=12.0, workers=2)
    study = {"payload_0.157": {n: fake_result(n, s) for n, s in
                               (("nampc", 1.0), ("stc", 2.0), ("nac", 3.0))}}
    path = write_report(tmp_path, study, checks=checks)
    text = path.read_text()
    head = "# Acceptance checks of NAMPC's default"
    assert text.index("# Claim check") < text.index(head)
    section = text[text.index(head):]
    # the payload-change lines fail: a 1 s record has no sample 2 s after the move
    assert "Lines held: **18 of 26**." in section
    assert "baselines (STC, NAC, PD+FF)" in section and "200 runs, 12 s wall time" in section
    row = next(r for r in section.splitlines() if r.startswith("| noise 0.0002 rad, 0.457 kg |"))
    assert "| pass |" in row and "at 3 of 3 seeds" in row
    nampc = measurements["noise 0.0002 rad, 0.457 kg, seed 0"]["nampc"]["link2_max_mm"]
    assert f"NAMPC {nampc:.3g} mm vs STC {2 * nampc:.3g}" in row
    row = next(r for r in section.splitlines() if r.startswith("| model 0.157 kg, arm 1.0 kg |"))
    assert "| **FAIL** |" in row and "late link-2 deflection (from 6 s) nan mm" in row
    doc = json.loads((tmp_path / "results.json").read_text())["checks"]
    assert [line["key"] for line in doc["lines"]] == [x.key for x in check_lines(SEEDS)]
    assert sum(line["passed"] for line in doc["lines"]) == 18
    assert set(doc["measurements"]) == set(runs)
    # without checks: no section, no key
    write_report(tmp_path, study)
    assert head not in (tmp_path / "report.md").read_text()
    assert "checks" not in json.loads((tmp_path / "results.json").read_text())


@pytest.mark.slow
def test_checks_section_from_real_runs(tmp_path):
    """One line run for real (4 runs of 8 s) through run_checks, rendered in the report."""
    from tlfm_rs.report.checks import run_checks

    checks = run_checks(lines=["noise-free 0.157 kg"], workers=1, keep_results=True)
    assert set(checks.measurements) == {"noise-free 0.157 kg"}
    rows = checks.results["noise-free 0.157 kg"]
    assert set(rows) == {"nampc", "stc", "nac", "pdff"}
    assert all(r.scenario["duration"] == 8.0 for r in rows.values())
    text = write_report(tmp_path, checks.results, checks=checks).read_text()
    row = next(r for r in text.splitlines() if r.startswith("| noise-free 0.157 kg |"))
    # a line the default holds (tests/test_nampc_acceptance.py): rendered as held
    assert checks.verdict("noise-free 0.157 kg").passed
    assert "| pass |" in row
    m = checks.measurements["noise-free 0.157 kg"]
    assert f"NAMPC {m['nampc']['link2_max_mm']:.3g} mm vs STC {m['stc']['link2_max_mm']:.3g}" in row


def test_model_options_reach_the_identification_of_their_controller_only(monkeypatch):
    from tlfm_rs.report import Job, with_model_options
    from tlfm_rs.report import checks as checks_module
    from tlfm_rs.report.jobs import _model_spec

    jobs = with_model_options([Job("s", "nampc", {"payload": 0.3}), Job("s", "stc")],
                              {"nampc": {"duration": 80.0, "ny": 10}})
    nampc, stc = (_model_spec(j) for j in jobs)
    # over the controller's own settings (its 20 ms averaged model), the scenario's untouched
    assert (nampc["duration"], nampc["ny"], nampc["decimation"]) == (80.0, 10, 20)
    assert nampc["payload_hint"] == 0.3
    assert stc["duration"] == controllers.IDENTIFICATION_RECORD_S and "ny" not in stc
    assert with_model_options(jobs, None) == jobs
    with pytest.raises(SettingError, match="model options for 'nac', which runs in no job"):
        with_model_options(jobs, {"nac": {"duration": 80.0}})
    with pytest.raises(SettingError, match="model option 'record' of 'stc' is not an "
                                           "identification setting"):
        with_model_options(jobs, {"stc": {"record": 80.0}})
    # the scenario decides the payload, seed, tick and sensors of the experiment
    with pytest.raises(SettingError, match="model option 'sensors'"):
        with_model_options(jobs, {"stc": {"sensors": None}})

    def no_simulation(*args, **kwargs):
        raise AssertionError("a simulation started before the model options were checked")

    monkeypatch.setattr(checks_module, "run_jobs", no_simulation)
    with pytest.raises(SettingError, match="model option 'record'"):
        checks_module.run_checks(controllers=("nampc", "pdff"), lines=["td 1 s"],
                                 model_options={"nampc": {"record": 1.0}})
