"""The acceptance checks of NAMPC's one default (:mod:`tlfm_rs.report.checks`), one test per line.

The grid runs once per module (:func:`tlfm_rs.report.checks.run_checks`, 2 worker processes):
NAMPC and every baseline (STC, NAC, PD+FF) at its tuned preset, 8 s runs, every model
identified through the scenario's sensors, seeds 0, 1, 2 wherever there is noise, the full
``stable`` verdict of the metrics.  A line the default holds asserts it; a line it does not
hold today is a strict expected failure whose reason is the measured shortfall, so a method
that comes to hold it turns the test into a failure until :data:`SHORTFALLS` is updated.

The tests not marked ``slow`` hold the lines to the specification and the verdicts to made-up
numbers, so a wrong ordering or bound in the checks fails without a simulation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from tlfm_rs.report.checks import (
    BASELINES,
    CHALLENGER,
    CONDITIONS,
    FINAL_ERROR_MRAD,
    LATE_DEFLECTION_MM,
    PEAK_TORQUE_NM,
    SEEDS,
    CheckReport,
    check_jobs,
    check_lines,
    check_scenarios,
    evaluate,
    measure,
    run_checks,
)
from tlfm_rs.sensors import Sensors

LINES = check_lines(SEEDS)

#: Lines the default does not hold today -> the measured shortfall (scripts/nampc_checks.py
#: --seeds 0,1,2; docs/nampc.md, "Acceptance checks").  A line that comes to hold
#: fails its strict expected failure: remove it here and update the table there.
SHORTFALLS: dict[str, str] = {
    "switch 0.157 -> 1.0 kg at 2 s": (
        "late link-2 deflection 0.112 mm > 0.05 mm (NAC 0.0159); stable, decaying"),
    "switch 0.157 -> 1.0 kg at 2.5 s": (
        "late link-2 deflection 0.193 mm > 0.05 mm (NAC 4.4e-4); stable, decaying"),
}


@pytest.fixture(scope="module")
def grid() -> CheckReport:
    """The whole grid, run once for the module (about 200 runs)."""
    return run_checks(seeds=SEEDS, workers=2)


def _line_param(key: str) -> Any:
    reason = SHORTFALLS.get(key)
    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
    return pytest.param(key, marks=marks, id=key)


def _direct(line_key: str, measurements: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    """The line's conditions by plain comparisons of the measured numbers: what fails."""
    line = next(x for x in LINES if x.key == line_key)
    failed = []
    for key in line.scenarios:
        runs = measurements[key]
        me = runs[CHALLENGER]
        base = {b: runs[b] for b in BASELINES}

        def above(b: str, k: str, _base: dict[str, Any] = base, _me: dict[str, Any] = me) -> bool:
            v = _base[b][k]
            return not math.isfinite(v) or v > _me[k]

        checks = {
            "stable": me["stable"],
            "final_error": me["final_error_mrad"] < FINAL_ERROR_MRAD,
            "peak_torque": me["peak_torque_nm"] < PEAK_TORQUE_NM,
            "link2_max_below": all(above(b, "link2_max_mm") for b in BASELINES),
            "link2_rms_below": all(above(b, "link2_rms_mrad") for b in BASELINES),
            "late_deflection": me["late_deflection_mm"] < LATE_DEFLECTION_MM,
        }
        failed += [f"{key}: {c}" for c in line.conditions if not checks[c]]
    return failed


# ---- the lines, on the simulated grid -------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("key", [_line_param(line.key) for line in LINES])
def test_acceptance_line(grid: CheckReport, key: str) -> None:
    """Every condition of the line on every run of it (every seed)."""
    verdict = grid.verdict(key)
    assert not _direct(key, grid.measurements), verdict.summary()
    assert verdict.passed, verdict.summary()


@pytest.mark.slow
def test_verdicts_agree_with_plain_comparisons_and_ran_every_controller(grid: CheckReport
                                                                       ) -> None:
    """The verdicts say what the plain comparisons of the numbers say, on every line (also
    the expected failures), and every scenario ran NAMPC and every baseline."""
    assert grid.controllers == (CHALLENGER, *BASELINES)
    assert set(grid.measurements) == set(check_scenarios(SEEDS))
    for rows in grid.measurements.values():
        assert set(rows) == {CHALLENGER, *BASELINES}
    for v in grid.verdicts:
        assert v.passed == (not _direct(v.line.key, grid.measurements)), v.summary()
    assert {k for k in SHORTFALLS} == {v.line.key for v in grid.verdicts if not v.passed}


# ---- the lines as specified (no simulation) ---------------------------------------------------


def test_lines_cover_the_specification() -> None:
    keys = [line.key for line in LINES]
    assert len(keys) == len(set(keys)) == 26
    assert SHORTFALLS.keys() <= set(keys)
    by_group: dict[str, list[Any]] = {}
    for line in LINES:
        by_group.setdefault(line.group, []).append(line)
    assert [len(by_group[g]) for g in ("noise-free", "noise", "payload change", "harder move")
            ] == [3, 12, 8, 3]
    assert all(line.conditions == ("stable", "final_error", "link2_max_below",
                                   "link2_rms_below") for line in by_group["noise-free"])
    assert all(line.conditions == ("stable", "peak_torque", "link2_max_below")
               for line in by_group["noise"])
    assert all(line.conditions == ("stable", "late_deflection")
               for line in by_group["payload change"])
    assert all(line.conditions == ("stable",) for line in by_group["harder move"])
    scenarios = check_scenarios(SEEDS)
    sensors = [scenarios[k].kwargs["sensors"] for line in by_group["noise"]
               for k in line.scenarios]
    assert sorted({s.seed for s in sensors}) == [0, 1, 2]
    assert {(s.noise[0], s.quantization[0]) for s in sensors} == {
        (v, 0.0) for v in (5e-5, 1e-4, 2e-4, 3e-4)} | {(0.0, v) for v in (1e-4, 4e-4)}
    assert {scenarios[k].kwargs["payload"] for line in by_group["noise"]
            for k in line.scenarios} == {0.157, 0.457}
    changes = {(sc.kwargs.get("payload_switch"), sc.kwargs["payload"], sc.model_payload)
               for line in by_group["payload change"] for sc in [scenarios[line.scenarios[0]]]}
    assert changes == ({((ts, kg), 0.157, None) for ts in (1.0, 2.0, 2.5) for kg in (0.457, 1.0)}
                       | {(None, kg, 0.157) for kg in (0.457, 1.0)})
    harder = [scenarios[line.scenarios[0]].kwargs for line in by_group["harder move"]]
    assert {h.get("td") for h in harder} == {1.0, None}
    assert {h.get("target") for h in harder} == {None, (1.0, -0.5), (-math.pi / 3, math.pi / 2)}
    # every run is 8 s (the runner's default) and each controller at its registry default
    jobs = check_jobs(scenarios.values())
    assert len(jobs) == 4 * len(scenarios) == 200
    assert all(not j.options and "duration" not in j.kwargs for j in jobs)
    assert [j.controller for j in jobs[:4]] == [CHALLENGER, *BASELINES]


# ---- the verdicts on made-up numbers ----------------------------------------------------------


def _m(**over: Any) -> dict[str, Any]:
    base = {"stable": True, "unstable_because": "", "growth_ratio": 1.0, "growth_p": 1.0,
            "torque_at_limit_fraction": 0.0, "max_error_mrad": 1.0, "link2_max_mm": 0.1,
            "link2_rms_mrad": 0.1, "final_error_mrad": 0.01, "peak_torque_nm": 0.1,
            "late_deflection_mm": 0.01, "late_from_s": 6.0}
    return {**base, **over}


def _fake_measurements(**nampc: Any) -> dict[str, dict[str, dict[str, Any]]]:
    """Every scenario of the grid: NAMPC with ``nampc`` numbers, baselines at twice its error."""
    out = {}
    for key in check_scenarios(SEEDS):
        worse = {"link2_max_mm": 0.2, "link2_rms_mrad": 0.2}
        out[key] = {CHALLENGER: _m(**nampc), **{b: _m(**worse) for b in BASELINES}}
    return out


def test_verdicts_hold_on_good_numbers_and_fail_on_each_bad_one() -> None:
    assert all(v.passed for v in evaluate(_fake_measurements(), LINES))
    one = "noise 0.0001 rad, 0.457 kg"
    line = [x for x in LINES if x.key == one]
    cases = {
        "stable": ({"stable": False, "growth_ratio": 3.0, "growth_p": 1e-6,
                    "unstable_because": "growth 3 after the move, p 1e-06"},
                   "(growth 3 after the move, p 1e-06)"),
        "peak_torque": ({"peak_torque_nm": PEAK_TORQUE_NM}, "peak torque 1 N m"),
        "link2_max_below": ({"link2_max_mm": 0.2}, "not above NAMPC: STC, NAC, PD+FF"),
    }
    for cond, (bad, text) in cases.items():
        ms = _fake_measurements()
        ms[f"{one}, seed 1"][CHALLENGER].update(bad)  # one seed of three
        (v,) = evaluate(ms, line)
        assert not v.passed
        c = next(c for c in v.conditions if c.name == cond)
        assert (c.passed, c.held, c.total) == (False, 2, 3)
        assert text in c.detail and "seed 1" in c.detail, c.detail
        assert all(o.passed for o in v.conditions if o.name != cond)
    for key, bad in (("noise-free 0.157 kg", {"final_error_mrad": 1.5}),
                     ("noise-free 0.457 kg", {"link2_rms_mrad": 0.25}),
                     ("switch 0.157 -> 1.0 kg at 2 s", {"late_deflection_mm": 0.06}),
                     ("switch 0.157 -> 1.0 kg at 2 s", {"late_deflection_mm": math.nan}),
                     ("td 1 s", {"stable": False})):
        ms = _fake_measurements()
        ms[key][CHALLENGER].update(bad)
        (v,) = evaluate(ms, [x for x in LINES if x.key == key])
        assert not v.passed, (key, bad)


def test_ordering_is_strict_and_a_diverged_baseline_is_above() -> None:
    key = "noise-free 0.157 kg"
    line = [x for x in LINES if x.key == key]
    ms = _fake_measurements()
    ms[key]["nac"]["link2_max_mm"] = 0.1  # equal to NAMPC's: not below
    (v,) = evaluate(ms, line)
    assert not v.passed and "not above NAMPC: NAC" in v.summary()
    ms[key]["nac"]["link2_max_mm"] = math.nan  # a diverged baseline
    ms[key]["stc"]["link2_max_mm"] = math.inf
    (v,) = evaluate(ms, line)
    assert v.passed, v.summary()
    ms[key][CHALLENGER]["link2_max_mm"] = math.nan  # a diverged NAMPC is below nothing
    (v,) = evaluate(ms, line)
    assert not v.passed
    # the baselines judged are the ones given: PD+FF lower than NAMPC matters only when listed
    ms = _fake_measurements()
    ms[key]["pdff"]["link2_max_mm"] = 0.05
    assert not evaluate(ms, line)[0].passed
    assert evaluate(ms, line, baselines=("stc", "nac"))[0].passed
    with pytest.raises(KeyError, match="pd"):
        evaluate(ms, line, baselines=("pd",))


def test_measure_takes_the_late_deflection_from_two_seconds_after_the_move(fake_result) -> None:
    res = fake_result("nampc", 1.0, td=0.3)
    m = measure(res)
    late = np.abs(res.tip_deflection[res.t >= 0.3 + 2.0 - 1e-9, 1])
    assert m["late_from_s"] == pytest.approx(2.3)
    assert late.size == 0 and math.isnan(m["late_deflection_mm"])  # a 1 s record: nothing late
    res = fake_result("nampc", 1.0, td=0.0)
    res.t[:] = res.t * 3.0  # a 3 s record
    m = measure(res)
    d2 = res.tip_deflection[:, 1]
    assert m["late_deflection_mm"] == pytest.approx(np.abs(d2[res.t >= 2.0 - 1e-9]).max() * 1e3)
    assert m["peak_torque_nm"] == pytest.approx(0.1)
    assert m["link2_max_mm"] == pytest.approx(res.metrics()["max_link2_error_mm"])


def test_run_checks_refuses_bad_settings_before_running() -> None:
    from tlfm_rs.errors import SettingError

    with pytest.raises(SettingError, match="seeds"):
        run_checks(seeds=())
    with pytest.raises(SettingError, match="unknown controller 'nosuch'"):
        run_checks(controllers=("nampc", "nosuch"))
    with pytest.raises(SettingError, match="baseline"):
        run_checks(controllers=("nampc",))
    with pytest.raises(SettingError, match="unknown check line 'nosuch'"):
        run_checks(lines=["nosuch"])


def test_the_conditions_are_those_the_lines_judge() -> None:
    assert set(CONDITIONS) == {c for line in LINES for c in line.conditions}
    assert Sensors(noise=1e-4, seed=1) == check_scenarios(SEEDS)[
        "noise 0.0001 rad, 0.157 kg, seed 1"].kwargs["sensors"]
