"""Tests of the tlfm-rs command, the controller registry and the report writer."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import METRIC_KEYS
from tlfm_rs import controllers
from tlfm_rs import provider as provider_module
from tlfm_rs.cli import main
from tlfm_rs.errors import SettingError


@pytest.mark.parametrize(
    "argv",
    [
        ["compare", "--payload", "-1"],
        ["compare", "--payload", "abc"],
        ["compare", "--target", "1.0"],
        ["compare", "--td", "0"],
        ["compare", "--duration", "nan"],
        ["compare", "--payload-switch", "4"],
        ["compare", "--payload-switch", "4:-0.1"],
        ["compare", "--payload-switch", "9:0.457", "--duration", "1", "--controllers", "pd"],
        ["compare", "--noise", "-0.1"],
        ["compare", "--quantization", "-1e-4"],
        ["compare", "--quantization", "nan"],
        ["compare", "--bias", "1e-4"],
        ["compare", "--bias", "1e-4", "inf"],
        ["compare", "--sensors", "perfect"],
        ["compare", "--sensors", "realistic", "--noise", "1e-4", "--controllers", "pd"],
        ["compare", "--model-payload", "-0.1"],
        ["compare", "--model-payload", "heavy"],
        ["compare", "--model-payload", "inf"],
        ["compare", "--model-payload"],
        ["paper", "--no-extra", "yes"],
        ["compare", "--seed", "1.5"],
        ["compare", "--controllers", "pd,nosuch"],
        ["compare", "--controllers", ","],
        ["compare", "--bogus"],
        ["paper", "--controllers", "nosuch"],
        ["compare", "--controllers", "nampc,,stc"],
        ["compare", "--controllers", "pd,"],
        ["compare", "--jobs", "0"],
        ["compare", "--jobs", "-1"],
        ["paper", "--jobs", "0"],
        ["tune", "pd", "--trials", "0"],
        ["tune", "pd", "--trials", "-1"],
        ["compare", "--payload-switch=-1:0.457"],
        ["compare", "--payload-switch", "-1:0.457"],
        ["compare", "--payload", "1e300"],
        ["compare", "--payload", "10.5"],
        ["compare", "--payload-switch", "0.01:1e30"],
        ["compare", "--model-payload", "1e30"],
        ["compare", "--duration", "1e9"],
        ["paper", "--duration", "1e9"],
        ["compare", "--json", ""],
        ["compare", "--json", "/proc/nosuch/y.json"],
        ["paper", "--out", ""],
        ["paper", "--checks-seeds", "0,1"],
        ["paper", "--checks", "--checks-seeds", "x"],
        ["paper", "--checks", "--checks-seeds", ","],
        ["paper", "--checks", "--checks-seeds=-1"],
        ["paper", "--checks", "yes"],
        ["nosuch"],
        [],
        ["compare", "--controllers", "pd", "--set", "pd"],
        ["compare", "--controllers", "pd", "--set", "pd.kp"],
        ["compare", "--controllers", "pd", "--set", "kp=1"],
        ["compare", "--controllers", "pd", "--set", "pd.bogus=1"],
        ["compare", "--controllers", "pd", "--set", "nac.horizon=5"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, capsys, monkeypatch):
    from tlfm_rs import report

    def no_simulation(*args, **kwargs):
        raise AssertionError("a simulation started before the arguments were checked")

    monkeypatch.setattr(report, "run_jobs", no_simulation)
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "error" in lines[0]
    assert "Traceback" not in captured.err


def test_unknown_controller_message_lists_available(capsys):
    assert main(["compare", "--controllers", "nosuch"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller 'nosuch'" in err and "pd" in err


def test_console_script_bad_argument_subprocess():
    proc = subprocess.run(
        [sys.executable, "-m", "tlfm_rs.cli", "compare", "--payload", "-3"],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "--payload" in proc.stderr and "Traceback" not in proc.stderr


def test_help_exits_zero(capsys):
    assert main(["--help"]) == 0
    assert "compare" in capsys.readouterr().out


def test_compare_pd_writes_json(tmp_path, capsys):
    out = tmp_path / "res" / "cmp.json"
    rc = main(["compare", "--controllers", "pd", "--duration", "0.5", "--json", str(out),
               "--jobs", "1"])
    assert rc == 0
    table = capsys.readouterr().out
    assert "pd" in table and "e2 max mm" in table
    data = json.loads(out.read_text())
    assert set(data) == {"scenario", "results", "worst", "per_seed"}
    assert data["results"] == data["worst"] == data["per_seed"]["0"]  # one seed
    assert set(data["results"]) == {"pd"}
    assert set(data["results"]["pd"]) == METRIC_KEYS
    sc = data["scenario"]
    assert sc["payload"] == 0.157 and sc["duration"] == pytest.approx(0.5)
    assert sc["controllers"] == ["pd"]
    assert sc["target"] == pytest.approx([np.pi / 4, np.pi / 6])


@pytest.mark.slow
def test_compare_with_switch_noise_and_plots(tmp_path, capsys):
    out = tmp_path / "cmp.json"
    rc = main(["compare", "--controllers", "pd", "--duration", "0.3", "--payload", "0.2",
               "--payload-switch", "0.1:0.457", "--noise", "1e-4", "--seed", "7",
               "--target", "0.1", "0.2", "--td", "0.2", "--json", str(out),
               "--plot", str(tmp_path / "plots"), "--jobs", "1"])
    assert rc == 0
    sc = json.loads(out.read_text())["scenario"]
    assert sc["payload_switch"] == [0.1, 0.457]
    assert sc["noise"] == 1e-4 and sc["seeds"] == [7] and sc["td"] == 0.2
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert "compare_error.png" in pngs and "compare_pd.png" in pngs


@pytest.mark.slow
def test_compare_with_quantisation_bias_and_preset(tmp_path):
    out = tmp_path / "q.json"
    rc = main(["compare", "--controllers", "pd", "--duration", "0.1", "--quantization", "4e-4",
               "--bias", "0.0001", "-0.0002", "--noise", "5e-5", "--seed", "3", "--json", str(out),
               "--jobs", "1"])
    assert rc == 0
    sensors = json.loads(out.read_text())["scenario"]["sensors"]
    assert sensors == {"noise": [5e-5, 5e-5], "quantization": [4e-4, 4e-4],
                       "bias": [1e-4, -2e-4], "seed": 3}
    rc = main(["compare", "--controllers", "pd", "--duration", "0.1", "--sensors", "realistic",
               "--json", str(out), "--jobs", "1"])
    assert rc == 0
    sensors = json.loads(out.read_text())["scenario"]["sensors"]
    assert sensors["quantization"] == pytest.approx([2 * np.pi / 2**14] * 2)


# ---- registry ---------------------------------------------------------------------------


def test_compare_set_overrides_a_preset_setting(tmp_path, capsys):
    """--set reaches the controller (the run changes), is recorded, and leaves the others."""
    runs = {}
    for label, extra in (("preset", []), ("set", ["--set", "pd.kp=[5, 0.5]"])):
        out = tmp_path / f"{label}.json"
        assert main(["compare", "--controllers", "pd,pdff", "--duration", "0.3", "--jobs", "1",
                     "--json", str(out), *extra]) == 0
        runs[label] = json.loads(out.read_text())
    assert 'settings over the presets: pd {"kp": [5, 0.5]}' in capsys.readouterr().out
    assert runs["set"]["scenario"]["settings"] == {"pd": {"kp": [5, 0.5]}}
    assert runs["preset"]["scenario"]["settings"] == {}
    pd_preset, pd_set = runs["preset"]["results"]["pd"], runs["set"]["results"]["pd"]
    assert pd_set["max_link2_error_mm"] != pd_preset["max_link2_error_mm"]
    timing = "controller_step_us"  # wall-clock, the one field that differs run to run
    same = {k: v for k, v in runs["preset"]["results"]["pdff"].items() if k != timing}
    assert {k: v for k, v in runs["set"]["results"]["pdff"].items() if k != timing} == same


def test_registry_checks_option_names():
    with pytest.raises(SettingError, match="pd has no setting 'kpp'.*kp"):
        controllers.make_controller("pd", kpp=(1.0, 0.1))
    assert "horizon_start" in controllers.settings_of("nampc")
    assert controllers.settings_of("stc") >= {"bandwidth_hz", "forgetting"}
    # every tuned preset names only settings its controller has
    from tlfm_rs.tuning import tuned_options

    for name in controllers.available():
        assert set(tuned_options(name)) <= controllers.settings_of(name), name


def test_registry_pd_and_unknown():
    ctrl = controllers.make_controller("PD", payload_hint=0.157, kp=(1.0, 0.1))
    assert ctrl.name == "pd"
    np.testing.assert_allclose(ctrl.kp, [1.0, 0.1])
    with pytest.raises(SettingError, match="unknown controller"):
        controllers.make_controller("nosuch")


def test_registry_one_line_lazy_registration_and_model_hook(monkeypatch):
    seen = {}

    def provider(*, payload_hint, seed, dt):
        return {"payload": payload_hint, "seed": seed, "dt": dt}

    monkeypatch.setitem(controllers.CONTROLLERS, "pd2",
                        controllers.lazy("tlfm_rs.controllers:make_pd"))
    monkeypatch.setattr(provider_module, "_model_provider", [provider])
    model = provider_module.identify(payload_hint=0.457, seed=3)
    assert model == {"payload": 0.457, "seed": 3, "dt": 1e-3}

    def factory(*, payload_hint, model, **options):
        seen.update(payload_hint=payload_hint, model=model, options=options)
        return controllers.PdController(name="spy")

    monkeypatch.setitem(controllers.CONTROLLERS, "spy", factory)
    assert controllers.make_controller("pd2").name == "pd"
    c = controllers.make_controller("spy", payload_hint=0.2, model=model, gain=1)
    assert c.name == "spy"
    assert seen == {"payload_hint": 0.2, "model": model, "options": {"gain": 1}}
    assert "spy" in controllers.available()
    with pytest.raises(SettingError):
        controllers.lazy("no_colon")


def test_model_provider_default_is_identification(monkeypatch):
    from tlfm_rs.identification import identify_model

    assert provider_module.model_provider() is identify_model
    monkeypatch.setattr(provider_module, "_model_provider", [identify_model])
    provider_module.set_model_provider(None)
    assert provider_module.identify(payload_hint=0.157) is None
    with pytest.raises(SettingError):
        provider_module.set_model_provider(42)  # type: ignore[arg-type]
    assert provider_module.model_provider() is None


# ---- report -----------------------------------------------------------------------------


def test_report_states_whether_the_paper_claim_holds(tmp_path, fake_result):
    from tlfm_rs.report import PAPER_RESULTS, comparison_figures, write_report

    runs = {"payload_0.157": {"nampc": fake_result("nampc", 1.0), "stc": fake_result("stc", 2.0),
                              "nac": fake_result("nac", 3.0)},
            "flipped": {"nampc": fake_result("nampc", 3.0), "stc": fake_result("stc", 2.0),
                        "nac": fake_result("nac", 1.0)}}
    figs = {"payload_0.157": comparison_figures(runs["payload_0.157"], tmp_path / "fig", "p")}
    path = write_report(tmp_path, runs, figures=figs, elapsed_s=1.0, workers=2)
    text = path.read_text()
    assert "holds in this run" in text
    assert "does **not** fully hold" in text
    assert "NAMPC < STC < NAC" in text and "NAC < STC < NAMPC" in text
    paper = PAPER_RESULTS["simulation"][0.157]["stc"]["max_link2_error_mm"]
    assert f"({paper:.3g})" in text
    assert "figures" not in text or "fig/p_deflection.png" in text
    data = json.loads((tmp_path / "results.json").read_text())
    assert set(data["results"]["flipped"]["nac"]) == METRIC_KEYS
    assert all(p.exists() for p in figs["payload_0.157"].values())


def test_paper_results_constant_matches_design_numbers():
    from tlfm_rs.report import PAPER_RESULTS

    sim = PAPER_RESULTS["simulation"]
    assert [sim[0.457][n]["max_link2_error_mm"] for n in ("nampc", "stc", "nac")] == [
        0.2, 0.7, 1.63]
    assert sim[0.457]["nac"]["max_torque_nm"] == [1.26, 1.75]
    assert PAPER_RESULTS["experiment"][0.157]["nac"]["max_tip_deflection_mm"] == 0.38


@pytest.mark.slow
def test_compare_model_payload_mismatch(tmp_path, capsys):
    out = tmp_path / "cmp.json"
    rc = main(["compare", "--controllers", "pd", "--duration", "0.2", "--payload", "0.457",
               "--model-payload", "0.157", "--json", str(out), "--jobs", "1"])
    assert rc == 0
    sc = json.loads(out.read_text())["scenario"]
    assert sc["payload"] == 0.457 and sc["model_payload"] == 0.157
    rc = main(["compare", "--controllers", "pd", "--duration", "0.2", "--payload", "0.457",
               "--json", str(out), "--jobs", "1"])
    assert rc == 0
    assert json.loads(out.read_text())["scenario"]["model_payload"] == 0.457


@pytest.mark.slow
def test_paper_command_with_pd_short(tmp_path, capsys):
    from tlfm_rs.report import EXTRA_SCENARIOS

    rc = main(["paper", "--controllers", "pd", "--duration", "0.3", "--out", str(tmp_path),
               "--jobs", "2"])
    assert rc == 0
    assert "report:" in capsys.readouterr().out
    text = (tmp_path / "report.md").read_text()
    assert "Payload 0.457 kg" in text and "Payload switch" in text
    assert "Deflection floor" in text
    assert text.index("Payload switch 0.157 → 0.457 kg at 0.15 s") < text.index(
        "# Beyond the paper")
    for spec in EXTRA_SCENARIOS.values():
        assert f"## {spec.title}" in text
    assert "Shortened study: the switch happens at 0.075 s of 0.3 s." in text
    n = 3 + len(EXTRA_SCENARIOS)
    assert len(list((tmp_path / "figures").glob("*.png"))) == 4 * n
    assert not (tmp_path / "runs").exists()  # raw runs only with --save-runs
    mm = json.loads((tmp_path / "results.json").read_text())["scenarios"][
        "mismatch_model_0.157_arm_0.457"]
    assert mm["payload"] == 0.457 and mm["model_payload"] == 0.157


@pytest.mark.slow
def test_paper_command_no_extra(tmp_path, capsys):
    rc = main(["paper", "--controllers", "pd", "--duration", "0.2", "--out", str(tmp_path),
               "--jobs", "1", "--no-extra", "--no-progress", "--save-runs"])
    assert rc == 0
    text = (tmp_path / "report.md").read_text()
    assert "Beyond the paper" not in text
    assert len(list((tmp_path / "figures").glob("*.png"))) == 12
    assert len(list((tmp_path / "runs").glob("*.npz"))) == 3


def _no_simulation(monkeypatch):
    from tlfm_rs import report

    def fail(*args, **kwargs):
        raise AssertionError("a simulation started before the output paths were checked")

    monkeypatch.setattr(report, "run_jobs", fail)


@pytest.mark.parametrize("kind", ["json-dir", "plot-file", "out-file", "json-under-file"])
def test_bad_output_paths_fail_before_any_simulation(kind, tmp_path, capsys, monkeypatch):
    _no_simulation(monkeypatch)
    a_file = tmp_path / "a_file.txt"
    a_file.write_text("x")
    argv = {
        "json-dir": ["compare", "--controllers", "pd", "--json", str(tmp_path)],
        "plot-file": ["compare", "--controllers", "pd", "--plot", str(a_file)],
        "out-file": ["paper", "--controllers", "pd", "--out", str(a_file)],
        "json-under-file": ["compare", "--controllers", "pd", "--json", str(a_file / "r.json")],
    }[kind]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0] and str(tmp_path) in err[0], err
    assert a_file.read_text() == "x"  # nothing overwritten


def test_out_of_range_values_are_named_in_user_terms(capsys, monkeypatch):
    _no_simulation(monkeypatch)
    assert main(["compare", "--payload-switch", "0.01:1e30"]) == 2
    err = capsys.readouterr().err
    assert "payload 1e+30 kg is outside the supported range 0-10 kg" in err
    assert main(["compare", "--payload-switch=-1:0.457"]) == 2
    assert "switch time must be >= 0 s" in capsys.readouterr().err
    assert main(["compare", "--payload-switch", "-1:0.457"]) == 2
    assert "--payload-switch=VALUE" in capsys.readouterr().err
    assert main(["compare", "--duration", "1e9"]) == 2
    assert "outside the supported range 0.001-600 s" in capsys.readouterr().err


def test_library_bounds_the_run_length():
    from tlfm_rs.scenario import MAX_DURATION_S, run_scenario

    with pytest.raises(SettingError, match="duration"):
        run_scenario(controllers.PdController(), duration=MAX_DURATION_S * 10)


def test_help_texts_say_the_real_defaults(capsys, monkeypatch):
    import inspect

    from tlfm_rs.report import run_paper, study_jobs

    monkeypatch.setitem(controllers.CONTROLLERS, "dummy_preset", controllers.make_pd)
    for cmd in ("compare", "paper"):
        assert main([cmd, "--help"]) == 0
        text = " ".join(capsys.readouterr().out.split())
        for name in controllers.available():
            assert name in text
        # the default list is the one run_paper runs (and the study's jobs use)
        defaults = list(inspect.signature(run_paper).parameters["controllers"].default)
        assert f"(default: {','.join(defaults)})" in text
        assert {job.controller for job in study_jobs()} == set(defaults)
    # a registered name is selectable without touching the CLI
    from tlfm_rs.cli import _check_controllers

    _check_controllers(["dummy_preset"])


def test_only_the_librarys_errors_become_usage_errors(monkeypatch, capsys):
    """A plain ValueError from inside a run is a bug: it is not hidden as 'bad input'."""
    from tlfm_rs import report
    from tlfm_rs.errors import SolverError

    def boom(*args, **kwargs):
        raise ValueError("Singular matrix")

    monkeypatch.setattr(report, "run_jobs", boom)
    with pytest.raises(ValueError, match="Singular matrix"):
        main(["compare", "--controllers", "pd", "--duration", "0.01", "--jobs", "1"])

    def setting(*args, **kwargs):
        raise SettingError("bad setting from the library")

    monkeypatch.setattr(report, "run_jobs", setting)
    assert main(["compare", "--controllers", "pd", "--duration", "0.01", "--jobs", "1"]) == 2

    def solver(*args, **kwargs):
        raise SolverError("no solution")

    monkeypatch.setattr(report, "run_jobs", solver)
    assert main(["compare", "--controllers", "pd", "--duration", "0.01", "--jobs", "1"]) == 1


def test_compare_prints_header_and_written_paths(tmp_path, capsys):
    out = tmp_path / "cmp.json"
    rc = main(["compare", "--controllers", "pd", "--duration", "0.2", "--td", "1",
               "--json", str(out), "--plot", str(tmp_path / "p"), "--jobs", "1"])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("scenario: payload 0.157 kg")
    assert "0.2 s run (shorter than the 1 s move" in lines[0]
    assert "controllers: pd" in lines[0]
    wrote = [ln[len("wrote "):] for ln in lines if ln.startswith("wrote ")]
    assert str(out) in wrote
    assert str(tmp_path / "p" / "compare_pd.png") in wrote
    for path in wrote:
        assert Path(path).exists()


def test_controllers_do_not_import_identification():
    """The controllers take the identified model as an argument: importing every controller
    module loads neither the identification nor the provider that wires it in."""
    import subprocess
    import sys

    code = (
        "import sys, tlfm_rs.controllers.nampc, tlfm_rs.controllers.stc, tlfm_rs.controllers.nac;"
        "print(sorted(m for m in sys.modules if m in ('tlfm_rs.identification', 'tlfm_rs.provider')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_paper_checks_add_their_section_with_their_own_grid(tmp_path, capsys, monkeypatch,
                                                            fake_result):
    """``paper --checks`` runs the checks' grid (every baseline, 8 s, tuned presets) whatever
    --controllers and --duration say, and the report gets its section (fake runs)."""
    from tlfm_rs import report
    from tlfm_rs.report import checks

    seen: list[list] = []

    def fake_run_jobs(jobs, *, workers=2, progress=None, scheduler=None, on_scenario=None):
        seen.append(list(jobs))
        out: dict = {}
        for job in jobs:
            out.setdefault(job.scenario, {})[job.row] = fake_result(
                job.controller, 1.0 if job.controller == "nampc" else 2.0)
        return out

    monkeypatch.setattr(report, "run_jobs", fake_run_jobs)
    monkeypatch.setattr(checks, "run_jobs", fake_run_jobs)
    rc = main(["paper", "--controllers", "pd", "--duration", "0.2", "--no-extra", "--jobs", "1",
               "--no-progress", "--checks", "--checks-seeds", "4", "--out", str(tmp_path)])
    assert rc == 0, capsys.readouterr().err
    # a 1 s fake record has no sample 2 s after the move: the eight payload lines fail
    out = capsys.readouterr().out
    assert "acceptance checks: 18 of 26 lines hold; not held: switch 0.157 -> 0.457 kg at 1 s;" \
        in out and out.count("; ") == 8
    study, grid = seen
    assert {j.controller for j in study} == {"pd"}
    assert [j.controller for j in grid[:4]] == ["nampc", "stc", "nac", "pdff"]
    assert all(not j.options and "duration" not in j.kwargs for j in grid)
    assert {j.kwargs["sensors"].seed for j in grid if "sensors" in j.kwargs} == {4}
    text = (tmp_path / "report.md").read_text()
    assert "# Acceptance checks of NAMPC's default" in text and "seeds 4 wherever" in text
    assert "| noise-free 0.157 kg |" in text
    assert len(json.loads((tmp_path / "results.json").read_text())["checks"]["lines"]) == 26
    seen.clear()
    assert main(["paper", "--controllers", "pd", "--duration", "0.2", "--no-extra", "--jobs",
                 "1", "--no-progress", "--out", str(tmp_path)]) == 0
    assert len(seen) == 1  # no --checks: the study only
    assert "acceptance checks" not in capsys.readouterr().out
    assert "Acceptance checks" not in (tmp_path / "report.md").read_text()
