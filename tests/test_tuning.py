"""The tuner: a tiny real budget, resume, presets and the wall between tuning and report."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

from tlfm_rs import controllers, tuning
from tlfm_rs.controllers import available, make_controller
from tlfm_rs.errors import SettingError
from tlfm_rs.report import EXTRA_SCENARIOS, PAPER_SCENARIOS

SHORT = 3.3  # s: covers the last switch, at 3.2 s; enough to exercise the machinery


def _report_scenarios() -> list[dict]:
    out = [dict(kw) for kw in PAPER_SCENARIOS.values()]
    out += [dict(spec.kwargs) for spec in EXTRA_SCENARIOS.values()]
    return out


def _same_scenario(a: dict, b: dict) -> bool:
    """Same plant, move and switch (the report's keywords default to the paper's move)."""
    def key(kw: dict) -> tuple:
        sw = kw.get("payload_switch")
        return (float(kw.get("payload", 0.157)),
                tuple(np.round(kw.get("target", (math.pi / 4, math.pi / 6)), 9)),
                float(kw.get("td", 4.0)), None if sw is None else tuple(sw))
    return key(a) == key(b)


def test_tuning_scenarios_are_disjoint_from_the_report():
    for kw in tuning.TUNING_SCENARIOS.values():
        for rep in _report_scenarios():
            assert not _same_scenario(kw, rep)
        assert kw["target"] == (0.6, 0.3) and kw["td"] == 3.0 and kw["payload"] == 0.25
    assert tuning.TUNING_SCENARIOS["switch_0.25_to_0.35"]["payload_switch"] == (1.5, 0.35)
    # the same payload change at rest: after the move, in the first part of the rest
    at_rest, _ = tuning.TUNING_SCENARIOS["rest_switch_0.25_to_0.35"]["payload_switch"]
    assert 3.0 < at_rest <= 3.5 < tuning.TUNING_DURATION - 2.0
    assert tuning.TUNING_SCENARIOS["noise_0.25"]["sensors"].noise == (1e-4, 1e-4)


def test_every_tunable_controller_exposes_its_space_as_data():
    for name in ("pd", "pdff", "stc", "nac", "nampc"):
        assert name in available()
        space = tuning.search_space(name)
        assert space
        for key, (kind, low, high, scale, default) in space.items():
            assert kind in ("float", "int") and scale in ("log", "linear")
            assert low < high and low <= default <= high, (name, key)
            if scale == "log":
                assert low > 0
    with pytest.raises(ValueError, match="no search space"):
        tuning.search_space("nosuch")


def test_options_from_params_builds_pairs():
    opts = tuning.options_from_params({"kp[1]": 0.5, "kp[0]": 4.0, "horizon": 12, "rho": 0.1})
    assert opts == {"kp": (4.0, 0.5), "horizon": 12, "rho": 0.1}
    assert isinstance(opts["horizon"], int)


def test_objective_adds_effort_and_penalty():
    m = {"rms_cartesian_error_mm": 0.2, "stable": True}
    assert tuning.objective_value(m, 0.05) == pytest.approx(0.2 + tuning.EFFORT_WEIGHT * 0.05)
    m["stable"] = False
    assert tuning.objective_value(m, 0.05) == pytest.approx(
        0.2 + tuning.EFFORT_WEIGHT * 0.05 + tuning.UNSTABLE_PENALTY)
    m["rms_cartesian_error_mm"] = float("nan")
    assert tuning.objective_value(m, 0.05) == tuning.FAILED_PENALTY


@pytest.mark.slow
def test_tiny_real_tuning_resumes_and_never_sees_a_report_scenario(tmp_path, monkeypatch):
    from tlfm_rs import report

    seen: list[dict] = []
    real_run = report.jobs.run_scenario

    def spy(ctrl, **kwargs):
        seen.append(dict(kwargs))
        return real_run(ctrl, **kwargs)

    monkeypatch.setattr(report.jobs, "run_scenario", spy)
    out, study = tmp_path / "tuned.json", tmp_path / "pd.journal"
    log = io.StringIO()
    entry = tuning.tune("pd", trials=2, storage=study, out=out, duration=SHORT, progress=log)
    assert "trial 1/2" in log.getvalue() and "trial 2/2" in log.getvalue()
    # per trial: the noise scenario once per noise seed, the others once (the second trial
    # may fail the design check and run nothing)
    runs = len(tuning.TUNING_SCENARIOS) - 1 + len(tuning.NOISE_SEEDS)
    assert len(seen) in (runs, 2 * runs)
    noisy = [kw["sensors"] for kw in seen[:runs] if kw.get("sensors") is not None
             and not kw["sensors"].is_ideal]  # fmt: skip
    assert [s.seed for s in noisy] == list(tuning.NOISE_SEEDS)
    assert {s.noise for s in noisy} == {tuning.TUNING_SCENARIOS["noise_0.25"]["sensors"].noise}
    for kw in seen:
        assert any(_same_scenario(kw, t) for t in tuning.TUNING_SCENARIOS.values())
        assert not any(_same_scenario(kw, rep) for rep in _report_scenarios())
    # the first trial is the shipped default
    first = optuna.load_study(study_name="tlfm-rs-pd", storage=optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(study)))).trials[0]
    assert first.params == {k: v[4] for k, v in tuning.search_space("pd").items()}
    data = json.loads(out.read_text())
    assert data["pd"] == json.loads(json.dumps(entry))
    prov = entry["provenance"]
    assert prov["budget_trials"] == 2 and prov["completed_trials"] == 2
    assert set(prov["scenarios"]) == set(tuning.TUNING_SCENARIOS)
    assert {"objective", "package_version", "date", "sampler"} <= set(prov)
    assert set(entry["options"]) == {"kp", "kd", "rate_filter_s"}
    # resume: one more trial, the first two kept
    log2 = io.StringIO()
    entry2 = tuning.tune("pd", trials=3, storage=study, out=out, duration=SHORT, progress=log2)
    assert "trial 3/3" in log2.getvalue() and "trial 1/" not in log2.getvalue()
    assert entry2["provenance"]["completed_trials"] == 3
    assert entry2["objective_mm"] <= entry["objective_mm"]


def test_make_controller_uses_the_tuned_preset(monkeypatch):
    monkeypatch.setattr(tuning, "_PRESETS", [{"pd": {"options": {"kp": [3.0, 0.3]}}}])
    c = make_controller("pd")
    np.testing.assert_array_equal(c.kp, [3.0, 0.3])
    assert make_controller("pd", kp=1.0).kp.tolist() == [1.0, 1.0]  # options override
    np.testing.assert_array_equal(make_controller("pd", preset=False).kp, [6.0, 0.6])


def test_shipped_presets_carry_their_provenance():
    presets = tuning.tuned_presets()
    for name, entry in presets.items():
        assert name in available()
        prov = entry["provenance"]
        assert set(prov["scenarios"]) == set(tuning.TUNING_SCENARIOS)
        # a model-based controller is tuned on the models the comparisons identify for it
        # (the record length among them); PD and PD + FF take none
        if name in ("nampc", "stc", "nac"):
            assert prov["model_options"] == controllers.model_options(name)
        assert prov["budget_trials"] == tuning.DEFAULT_TRIALS
        assert prov["completed_trials"] >= prov["budget_trials"]
        space = tuning.search_space(name)
        flat = {}
        for k, v in entry["options"].items():
            if isinstance(v, list):
                flat.update({f"{k}[{i}]": x for i, x in enumerate(v)})
            else:
                flat[k] = v
        assert set(flat) == set(space)
        for k, v in flat.items():
            assert space[k][1] <= v <= space[k][2]


def test_cli_tune_rejects_unknown_controller(capsys):
    from tlfm_rs.cli import main

    assert main(["tune", "nosuch", "--trials", "1"]) == 2
    assert "no search space" in capsys.readouterr().err


def test_tune_on_caller_scenarios_runs_only_those_and_records_them(tmp_path):
    seen: list[dict] = []

    def fake_evaluate(name, options, *, duration, scenarios, model_options):
        seen.append({"name": name, "duration": duration, "scenarios": scenarios})
        per = {k: float(kw["payload"]) for k, kw in scenarios.items()}
        return float(np.mean(list(per.values()))), per

    mine = {"heavy": {"payload": 0.25, "target": (0.6, 0.3), "td": 3.0,
                      "payload_switch": (1.8, 0.8)}}
    entry = tuning.tune("pd", trials=2, storage=tmp_path / "s.journal", out=tmp_path / "t.json",
                        duration=2.0, progress=io.StringIO(), evaluate_fn=fake_evaluate,
                        scenarios=mine)
    assert len(seen) == 2
    for call in seen:
        assert set(call["scenarios"]) == {"heavy"}
        assert call["scenarios"]["heavy"]["duration"] == 2.0
        assert call["scenarios"]["heavy"]["payload_switch"] == (1.8, 0.8)
    assert entry["per_scenario_mm"] == {"heavy": 0.25}
    assert set(entry["provenance"]["scenarios"]) == {"heavy"}
    assert entry["provenance"]["scenarios"]["heavy"]["payload_switch"] == [1.8, 0.8]
    # the default set when none is given
    seen.clear()
    tuning.tune("pd", trials=1, storage=tmp_path / "d.journal", out=tmp_path / "t.json",
                duration=3.5, progress=io.StringIO(), evaluate_fn=fake_evaluate)
    assert set(seen[0]["scenarios"]) == set(tuning.TUNING_SCENARIOS)


@pytest.mark.parametrize(("scenarios", "duration", "match"), [
    ({}, 6.0, "non-empty mapping"),
    ([("a", {})], 6.0, "non-empty mapping"),
    ({"a": 0.25}, 6.0, r"scenarios\['a'\] must be a mapping"),
    ({"a": {"payload": 0.25, "duration": 6.0}}, 6.0, r"unknown keyword\(s\) \['duration'\]"),
    ({"a": {"payloads": 0.25}}, 6.0, r"unknown keyword\(s\) \['payloads'\]"),
    ({"a": {"payload": 0.25, "payload_switch": (3.5, 0.8)}}, 3.0, r"last payload switch \(at 3.5"),
    ({"a": {"payload": 0.25}}, float("nan"), "duration must be positive"),
])
def test_tune_rejects_bad_scenarios_before_any_trial(tmp_path, scenarios, duration, match):
    def never(*_a, **_k):
        raise AssertionError("no trial may run")

    with pytest.raises(SettingError, match=match):
        tuning.tune("pd", trials=1, storage=tmp_path / "s.journal", out=tmp_path / "t.json",
                    duration=duration, progress=io.StringIO(), evaluate_fn=never,
                    scenarios=scenarios)
    assert not (tmp_path / "t.json").exists()


def test_a_presets_file_replaces_the_package_presets(tmp_path, capsys, monkeypatch):
    from tlfm_rs import report
    from tlfm_rs.cli import main
    from tlfm_rs.report import Job, with_presets

    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"pd": {"options": {"kp": [2.0, 0.2], "kd": [0.05, 0.01]}}}))
    c = make_controller("pd", preset=path)
    np.testing.assert_array_equal(c.kp, [2.0, 0.2])
    assert make_controller("pd", preset=str(path), kp=3.0).kp.tolist() == [3.0, 3.0]
    assert tuning.tuned_options("pd", path) == {"kp": (2.0, 0.2), "kd": (0.05, 0.01)}
    with pytest.raises(SettingError, match=r"has no preset for 'nac' \(it has: pd\)"):
        make_controller("nac", preset=path)
    with pytest.raises(SettingError, match="not a readable presets file"):
        make_controller("pd", preset=tmp_path / "missing.json")
    jobs = with_presets([Job("s", "pd"), Job("s", "stc", options={"preset": False}),
                         Job("s", "pd", options={"kp": 1.0})], path)
    assert [j.options for j in jobs] == [{"preset": str(path)}, {"preset": False},
                                        {"preset": str(path), "kp": 1.0}]
    assert with_presets(jobs[:1], None) == jobs[:1]

    def no_simulation(*args, **kwargs):
        raise AssertionError("a simulation started before the presets were checked")

    monkeypatch.setattr(report, "run_jobs", no_simulation)
    assert main(["compare", "--controllers", "pd,nac", "--presets", str(path)]) == 2
    assert "has no preset for 'nac'" in capsys.readouterr().err


def test_a_new_study_starts_from_the_defaults_and_the_current_preset(tmp_path):
    seen: list[dict] = []

    def fake_evaluate(name, options, *, duration, scenarios, model_options):
        seen.append(dict(options))
        return float(options["kp"][0]), {k: 0.0 for k in scenarios}

    space = tuning.search_space("pd")
    out = tmp_path / "t.json"
    mine = {"kp": [2.5, 0.5], "kd": [0.05, 0.01], "rate_filter_s": 0.02}
    out.write_text(json.dumps({"pd": {"options": mine, "objective_mm": 0.5}}))
    entry = tuning.tune("pd", trials=2, storage=tmp_path / "a.journal", out=out, duration=3.5,
                        progress=io.StringIO(), evaluate_fn=fake_evaluate)
    defaults = tuning.options_from_params({k: v[4] for k, v in space.items()})
    assert seen == [defaults, {**mine, "kp": (2.5, 0.5), "kd": (0.05, 0.01)}]
    assert entry["options"]["kp"] == (2.5, 0.5)  # the lower J of the two
    assert "then the preset of t.json (J 0.5 mm" in entry["provenance"]["first_trial"]
    # without the warm start, or with a preset outside the space: the defaults only first
    seen.clear()
    tuning.tune("pd", trials=1, storage=tmp_path / "b.journal", out=out, duration=3.5,
                progress=io.StringIO(), evaluate_fn=fake_evaluate, warm_start=False)
    assert seen == [defaults]
    low = space["kp[0]"][1]
    out.write_text(json.dumps({"pd": {"options": {**mine, "kp": [low / 10, 0.5]}}}))
    seen.clear()
    entry = tuning.tune("pd", trials=2, storage=tmp_path / "c.journal", out=out, duration=3.5,
                        progress=io.StringIO(), evaluate_fn=fake_evaluate)
    assert seen[0] == defaults and seen[1] != {**mine, "kp": (low / 10, 0.5)}
    assert "outside the space" in entry["provenance"]["first_trial"]


def test_cli_tune_no_warm_start_starts_from_the_defaults_only(tmp_path, capsys):
    from tlfm_rs.cli import main

    out, study = tmp_path / "t.json", tmp_path / "s.journal"
    assert main(["tune", "pd", "--trials", "1", "--out", str(out), "--study", str(study),
                 "--duration", "3.5", "--no-warm-start"]) == 0  # fmt: skip
    prov = json.loads(out.read_text())["pd"]["provenance"]
    assert prov["first_trial"] == "the shipped default settings"
    assert prov["noise_seeds"] == list(tuning.NOISE_SEEDS)
    assert "pd: best J" in capsys.readouterr().out


@pytest.mark.slow
def test_the_at_rest_switch_rejects_a_preset_the_other_scenarios_rank_best():
    """The NAMPC preset a three-scenario study returned on 80 s records
    (docs/experiments/presets-80s-records.json) grows an oscillation after a payload change at
    rest; the at-rest tuning scenario sees it within the 6 s run, a switch at 4 s would not."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs" / "experiments" / "presets-80s-records.json"
    fragile = json.loads(path.read_text())["nampc"]["options"]
    rest = {"rest": {**tuning.TUNING_SCENARIOS["rest_switch_0.25_to_0.35"],
                     "duration": tuning.TUNING_DURATION}}
    late = {"rest": {**rest["rest"], "payload_switch": (4.0, 0.35)}}
    j_fragile, _ = tuning.evaluate("nampc", fragile, scenarios=rest)
    j_late, _ = tuning.evaluate("nampc", fragile, scenarios=late)
    j_shipped, _ = tuning.evaluate("nampc", tuning.tuned_options("nampc"), scenarios=rest)
    assert j_fragile > tuning.UNSTABLE_PENALTY
    assert j_late < 1.0 and j_shipped < 1.0


def test_tune_on_other_models_passes_them_on_and_records_them(tmp_path, capsys):
    from tlfm_rs.cli import main

    seen: list[dict] = []

    def fake_evaluate(name, options, *, duration, scenarios, model_options):
        seen.append(dict(model_options))
        return 1.0, {k: 1.0 for k in scenarios}

    entry = tuning.tune("nac", trials=1, storage=tmp_path / "m.journal", out=tmp_path / "t.json",
                        progress=io.StringIO(), evaluate_fn=fake_evaluate,
                        model_options={"duration": 40.0, "ny": 6})
    assert seen == [{"duration": 40.0, "ny": 6}]
    # over the controller's own (its record length replaced, nothing else of it lost)
    assert entry["provenance"]["model_options"] == {**controllers.model_options("nac"),
                                                    "duration": 40.0, "ny": 6}
    # a keyword identify_model does not take, or one the scenario decides, stops before a trial
    for bad in ({"record": 40.0}, {"seed": 3}):
        with pytest.raises(SettingError, match="is not an identification setting"):
            tuning.tune("nac", trials=1, storage=tmp_path / "x.journal",
                        out=tmp_path / "x.json", progress=io.StringIO(),
                        evaluate_fn=fake_evaluate, model_options=bad)
    assert len(seen) == 1 and not (tmp_path / "x.json").exists()
    # the real objective identifies the models so: a shorter record changes J
    short = tuning.evaluate("nac", tuning.tuned_options("nac"), duration=3.5,
                            scenarios={"p": {**tuning.TUNING_SCENARIOS["payload_0.25"],
                                             "duration": 3.5}},
                            model_options={"duration": 10.0})
    full = tuning.evaluate("nac", tuning.tuned_options("nac"), duration=3.5,
                           scenarios={"p": {**tuning.TUNING_SCENARIOS["payload_0.25"],
                                            "duration": 3.5}})
    assert short[0] != full[0]
    # the command line: KEY=VALUE, JSON values
    assert main(["tune", "nac", "--trials", "1", "--model-set", "record=1", "--out",
                 str(tmp_path / "y.json"), "--study", str(tmp_path / "y.journal")]) == 2
    assert "is not an identification setting" in capsys.readouterr().err
