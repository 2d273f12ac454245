"""The acceptance checks of NAMPC's one default (the registry's, its tuned preset), as data:
the grid, its lines and their verdicts.

One definition, used by ``tlfm-rs paper --checks`` (a section of ``report.md``),
``scripts/nampc_checks.py`` (the measured table of ``docs/nampc.md``) and
``tests/test_nampc_acceptance.py`` (one test per line).

The grid (:func:`check_scenarios`): 8 s runs of the paper's move (eq. 62) unless a scenario
says otherwise,

- the noise-free paper scenarios: 0.157 kg, 0.457 kg, the unannounced switch 0.157 → 0.457 kg
  at 4 s;
- white measurement noise of 5e-5, 1e-4, 2e-4 and 3e-4 rad and quantisation steps of 1e-4 and
  4e-4 rad, at 0.157 and 0.457 kg, once per seed;
- payload changes: unannounced switches 0.157 → 0.457 and → 1.0 kg at 1, 2 and 2.5 s, and the
  model identified at 0.157 kg on an arm carrying 0.457 and 1.0 kg from t = 0;
- harder moves at 0.157 kg: td = 1 s, targets (1.0, −0.5) and (−π/3, π/2) rad.

Every scenario runs NAMPC and every baseline (:data:`BASELINES`: STC, NAC, PD + rigid
inverse-dynamics feedforward), each at its tuned preset (the registry default), through
:func:`tlfm_rs.report.run_jobs`, the harness of ``compare`` and ``paper``: every model is
identified through the scenario's sensors with the controller's identification settings.

The lines (:func:`check_lines`) are what NAMPC has to hold there, each a set of conditions
(:data:`CONDITIONS`) judged on every run of the line (every seed):

- noise-free: ``stable`` (the full verdict of :meth:`ScenarioResult.metrics`, growth test
  included), final error < 1 mrad on both links, link-2 max error and link-2 RMS error below
  every baseline's;
- noise and quantisation (one line per kind, level and payload over the seeds): stable, peak
  torque < 1 N m, link-2 max error below every baseline's;
- payload changes: stable, link-2 deflection below 0.05 mm from 2 s after the move ends
  (``max |d2|`` over ``t ≥ td + 2 s``);
- harder moves: stable.

The plain joint PD is not a baseline here: the specification names STC, NAC and PD+FF, and
PD+FF is the same practitioner's loop with the reference's feedforward added.
:func:`run_checks` takes other controller lists (``scripts/nampc_checks.py --controllers``);
"every baseline" is then every controller run besides NAMPC.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Callable, TextIO

import numpy as np

from tlfm_rs.report.jobs import Job, Progress, run_jobs, with_model_options, with_presets
from tlfm_rs.scenario import (
    ScenarioResult,
)
from tlfm_rs.sensors import Sensors

__all__ = [
    "BASELINES",
    "CHALLENGER",
    "CONDITIONS",
    "FINAL_ERROR_MRAD",
    "LATE_AFTER_S",
    "LATE_DEFLECTION_MM",
    "PEAK_TORQUE_NM",
    "SEEDS",
    "CheckLine",
    "CheckReport",
    "CheckScenario",
    "ConditionVerdict",
    "LineVerdict",
    "check_jobs",
    "check_lines",
    "check_scenarios",
    "checks_markdown",
    "evaluate",
    "measure",
    "run_checks",
]

#: The controller under test.
CHALLENGER = "nampc"
#: The baselines NAMPC is held against, each at its tuned preset.
BASELINES: tuple[str, ...] = ("stc", "nac", "pdff")
#: Seeds of every scenario with noise (the noise stream and the identification record).
SEEDS: tuple[int, ...] = (0, 1, 2)
#: Bound on the final tracking error of each link, mrad.
FINAL_ERROR_MRAD = 1.0
#: Bound on the peak torque of each joint under noise, N m (the clip is at 2 N m).
PEAK_TORQUE_NM = 1.0
#: Bound on the late link-2 deflection after a payload change, mm.
LATE_DEFLECTION_MM = 0.05
#: The late deflection is ``max |d2|`` from this long after the move ends, s.
LATE_AFTER_S = 2.0

_DISPLAY = {"nampc": "NAMPC", "stc": "STC", "nac": "NAC", "pd": "PD", "pdff": "PD+FF"}


def _display(name: str) -> str:
    return _DISPLAY.get(name, name.upper())


@dataclass(frozen=True)
class CheckScenario:
    """One scenario of the grid.

    Attributes
    ----------
    key : str
        Unique label (the job's scenario key), e.g. ``"noise 5e-05 rad, 0.157 kg, seed 1"``.
    kwargs : dict
        Keyword arguments of :func:`tlfm_rs.run_scenario` (payload, switch, sensors, move).
    model_payload : float or None
        Payload (kg) the model is identified at; None: the scenario's starting payload.
    """

    key: str
    kwargs: dict[str, Any]
    model_payload: float | None = None


@dataclass(frozen=True)
class CheckLine:
    """One line of the acceptance checks: conditions NAMPC must hold on some scenarios.

    Attributes
    ----------
    key : str
        Unique label, e.g. ``"quantisation 0.0004 rad, 0.457 kg"`` (the test id).
    group : str
        The group of the specification it belongs to (``"noise-free"``, ``"noise"``,
        ``"payload change"``, ``"harder move"``).
    conditions : tuple of str
        Names in :data:`CONDITIONS`; every one must hold on every scenario of the line.
    scenarios : tuple of str
        Keys of the :class:`CheckScenario` s judged (one per seed where there is noise).
    """

    key: str
    group: str
    conditions: tuple[str, ...]
    scenarios: tuple[str, ...]

    def requirement(self) -> str:
        """The conditions in words, e.g. ``"stable, peak torque < 1 N m, ..."``."""
        return ", ".join(CONDITIONS[c][0] for c in self.conditions)


def check_scenarios(seeds: Sequence[int] = SEEDS) -> dict[str, CheckScenario]:
    """The grid's scenarios, keyed by label, in the order the report lists them.

    Parameters
    ----------
    seeds : sequence of int
        Seeds of the noise and quantisation scenarios (the others are noise-free and run once).

    Returns
    -------
    dict
        ``{key: CheckScenario}``.
    """
    out: list[CheckScenario] = [
        CheckScenario("noise-free 0.157 kg", {"payload": 0.157}),
        CheckScenario("noise-free 0.457 kg", {"payload": 0.457}),
        CheckScenario("noise-free switch 0.157 -> 0.457 kg at 4 s",
                      {"payload": 0.157, "payload_switch": (4.0, 0.457)}),
    ]
    for payload in (0.157, 0.457):
        for level in (5e-5, 1e-4, 2e-4, 3e-4):
            out += [CheckScenario(f"noise {level:g} rad, {payload} kg, seed {seed}",
                                  {"payload": payload, "sensors": Sensors(noise=(level, level), seed=seed)})
                    for seed in seeds]
        for step in (1e-4, 4e-4):
            out += [CheckScenario(f"quantisation {step:g} rad, {payload} kg, seed {seed}",
                                  {"payload": payload,
                                   "sensors": Sensors(quantization=(step, step),
                                                     seed=seed)})
                    for seed in seeds]
    for ts in (1.0, 2.0, 2.5):
        for kg in (0.457, 1.0):
            out.append(CheckScenario(f"switch 0.157 -> {kg} kg at {ts:g} s",
                                     {"payload": 0.157, "payload_switch": (ts, kg)}))
    for kg in (0.457, 1.0):
        out.append(CheckScenario(f"model 0.157 kg, arm {kg} kg", {"payload": kg},
                                 model_payload=0.157))
    out += [
        CheckScenario("td 1 s", {"payload": 0.157, "td": 1.0}),
        CheckScenario("target (1.0, -0.5) rad", {"payload": 0.157, "target": (1.0, -0.5)}),
        CheckScenario("target (-pi/3, pi/2) rad",
                      {"payload": 0.157, "target": (-math.pi / 3, math.pi / 2)}),
    ]
    return {s.key: s for s in out}


_NOISE_FREE = ("stable", "final_error", "link2_max_below", "link2_rms_below")
_NOISY = ("stable", "peak_torque", "link2_max_below")
_PAYLOAD = ("stable", "late_deflection")
_HARDER = ("stable",)


def check_lines(seeds: Sequence[int] = SEEDS) -> list[CheckLine]:
    """The lines of the acceptance checks over :func:`check_scenarios` (same ``seeds``).

    Returns
    -------
    list of CheckLine
        Noise-free paper scenarios (3), noise and quantisation per kind, level and payload over
        the seeds (12), payload changes (8), harder moves (3).
    """
    keys = list(check_scenarios(seeds))
    lines = [CheckLine(k, "noise-free", _NOISE_FREE, (k,))
             for k in keys if k.startswith("noise-free")]
    for prefix in ("noise", "quantisation"):
        for payload in (0.157, 0.457):
            levels = (5e-5, 1e-4, 2e-4, 3e-4) if prefix == "noise" else (1e-4, 4e-4)
            for level in levels:
                name = f"{prefix} {level:g} rad, {payload} kg"
                lines.append(CheckLine(name, "noise", _NOISY,
                                       tuple(f"{name}, seed {s}" for s in seeds)))
    lines += [CheckLine(k, "payload change", _PAYLOAD, (k,))
              for k in keys if k.startswith(("switch", "model"))]
    lines += [CheckLine(k, "harder move", _HARDER, (k,))
              for k in keys if k.startswith(("td", "target"))]
    return lines


def check_jobs(
    scenarios: Iterable[CheckScenario],
    controllers: Sequence[str] = (CHALLENGER, *BASELINES),
) -> list[Job]:
    """One :class:`~tlfm_rs.report.Job` per scenario and controller (registry defaults: the
    tuned presets)."""
    return [Job(s.key, name, dict(s.kwargs), model_payload=s.model_payload)
            for s in scenarios for name in controllers]


def _worst(values: Iterable[float]) -> float:
    """The largest of per-link values; NaN when any is NaN (a broken run is not hidden)."""
    vals = [float(v) for v in values]
    return math.nan if any(math.isnan(v) for v in vals) else max(vals)


def measure(result: ScenarioResult) -> dict[str, Any]:
    """The numbers the checks judge, from one run (plain floats and bools, JSON-ready).

    Returns
    -------
    dict
        ``stable``, ``unstable_because``, ``growth_ratio``, ``growth_p``,
        ``torque_at_limit_fraction`` (from
        :meth:`ScenarioResult.metrics`), ``max_error_mrad`` (the larger link's max |e|,
        mrad), ``link2_max_mm`` (``l2·max|e2|``, mm),
        ``link2_rms_mrad`` (RMS of e2, mrad), ``final_error_mrad`` (the larger link's |e| at
        the end, mrad), ``peak_torque_nm`` (the larger joint's max |τ|, N m),
        ``late_deflection_mm`` (max |d2| over ``t ≥ td + LATE_AFTER_S``, mm; NaN when the run
        has no finite sample there) and ``late_from_s``.
    """
    m = result.metrics()
    late_from = float(result.scenario.get("td", 4.0)) + LATE_AFTER_S
    d2 = np.abs(np.asarray(result.tip_deflection, dtype=float)[result.t >= late_from - 1e-9, 1])
    finite = d2[np.isfinite(d2)]
    late = float(finite.max()) * 1e3 if finite.size and finite.size == d2.size else math.nan
    return {
        "stable": bool(m["stable"]),
        "unstable_because": str(m["unstable_because"]),
        "growth_ratio": m["growth_ratio"],
        "growth_p": m["growth_p"],
        "torque_at_limit_fraction": float(m["torque_at_limit_fraction"]),
        "max_error_mrad": _worst(m["max_tracking_error_mrad"]),
        "link2_max_mm": float(m["max_link2_error_mm"]),
        "link2_rms_mrad": float(m["rms_tracking_error_mrad"][1]),
        "final_error_mrad": _worst(m["final_tracking_error_mrad"]),
        "peak_torque_nm": _worst(m["max_torque_nm"]),
        "late_deflection_mm": late,
        "late_from_s": late_from,
    }


@dataclass(frozen=True)
class ConditionVerdict:
    """One condition of a line judged over its scenarios.

    Attributes
    ----------
    name : str
        Key of :data:`CONDITIONS`.
    passed : bool
        True when the condition holds on every scenario of the line.
    held : int
        Scenarios (seeds) on which it holds.
    total : int
        Scenarios judged.
    detail : str
        The numbers: NAMPC's value (the worst scenario's where there are several) against its
        bound or the baselines'.
    """

    name: str
    passed: bool
    held: int
    total: int
    detail: str


@dataclass(frozen=True)
class LineVerdict:
    """A line's verdict: every condition's, with the numbers."""

    line: CheckLine
    conditions: tuple[ConditionVerdict, ...]

    @property
    def passed(self) -> bool:
        """True when every condition holds on every scenario of the line."""
        return all(c.passed for c in self.conditions)

    def summary(self) -> str:
        """One line of text: the verdict and each condition's numbers."""
        return (f"{self.line.key}: {'pass' if self.passed else 'FAIL'}; "
                + "; ".join(c.detail for c in self.conditions))


def _g(v: float) -> str:
    return f"{float(v):.3g}"


def _seed_of(key: str) -> str:
    return key.rpartition(", ")[2] if ", seed " in key else ""


def _judge_stable(runs: list[dict[str, dict[str, Any]]], keys: Sequence[str],
                  baselines: Sequence[str]) -> ConditionVerdict:
    ok = [bool(r[CHALLENGER]["stable"]) for r in runs]
    bad = [(k, r[CHALLENGER]) for k, r, o in zip(keys, runs, ok) if not o]
    if not bad:
        detail = "stable" + (f" at {len(ok)} of {len(ok)} seeds" if len(ok) > 1 else "")
    else:
        k, m = bad[0]
        reason = f" ({m['unstable_because']})" if m["unstable_because"] else ""
        where = f" at {len(bad)} of {len(ok)} seeds, e.g. {_seed_of(k)}" if len(ok) > 1 else ""
        detail = f"**unstable**{where}{reason}"
    return ConditionVerdict("stable", not bad, sum(ok), len(ok), detail)


def _bounded(key: str, label: str, unit: str, bound: float
             ) -> Callable[[list[dict[str, dict[str, Any]]], Sequence[str], Sequence[str]],
                           ConditionVerdict]:
    """A condition ``NAMPC's <key> < bound`` on every run, the worst run's value shown."""

    def judge(runs: list[dict[str, dict[str, Any]]], keys: Sequence[str],
              baselines: Sequence[str]) -> ConditionVerdict:
        vals = [float(r[CHALLENGER][key]) for r in runs]
        ok = [math.isfinite(v) and v < bound for v in vals]
        worst = max(range(len(vals)), key=lambda i: vals[i] if math.isfinite(vals[i]) else math.inf)
        where = f" (worst of {len(vals)} seeds: {_seed_of(keys[worst])})" if len(vals) > 1 else ""
        detail = f"{label} {_g(vals[worst])} {unit}{where}, bound {bound:g}"
        if key == "late_deflection_mm":
            detail = (f"{label} (from {_g(float(runs[worst][CHALLENGER]['late_from_s']))} s) "
                      f"{_g(vals[worst])} {unit}, bound {bound:g}")
            others = [f"{_display(b)} {_g(float(runs[worst][b][key]))}" for b in baselines
                      if b in runs[worst]]
            if others:
                detail += f" (baselines: {', '.join(others)})"
        return ConditionVerdict(key, all(ok), sum(ok), len(ok), detail)

    return judge


def _below(key: str, label: str, unit: str
           ) -> Callable[[list[dict[str, dict[str, Any]]], Sequence[str], Sequence[str]],
                         ConditionVerdict]:
    """A condition ``NAMPC's <key> below every baseline's`` on every run.

    A baseline's non-finite value (a diverged run) counts as above NAMPC's finite one; a
    non-finite NAMPC value is below nothing.
    """

    def judge(runs: list[dict[str, dict[str, Any]]], keys: Sequence[str],
              baselines: Sequence[str]) -> ConditionVerdict:
        def val(m: dict[str, Any]) -> float:
            v = float(m[key])
            return v if math.isfinite(v) else math.inf

        if not baselines:
            raise ValueError("an ordering against the baselines needs at least one baseline")
        margins = []  # lowest baseline value / NAMPC's, per run: > 1 holds
        for r in runs:
            me = val(r[CHALLENGER])
            low = min(val(r[b]) for b in baselines)
            margins.append(low / me if me > 0 and math.isfinite(me) else
                           (math.inf if me == 0 and low > 0 else 0.0))
        ok = [g > 1.0 for g in margins]
        worst = min(range(len(runs)), key=lambda i: margins[i])
        r = runs[worst]
        against = ", ".join(f"{_display(b)} {_g(float(r[b][key]))}" for b in baselines)
        lower = [_display(b) for b in baselines if not val(r[b]) > val(r[CHALLENGER])]
        head = (f"{label} below every baseline at {sum(ok)} of {len(ok)} seeds; worst "
                f"{_seed_of(keys[worst])}: " if len(runs) > 1 else f"{label}: ")
        detail = f"{head}NAMPC {_g(float(r[CHALLENGER][key]))} {unit} vs {against}"
        if lower:
            detail += f" (not above NAMPC: {', '.join(lower)})"
        return ConditionVerdict(key, all(ok), sum(ok), len(ok), detail)

    return judge


#: Condition name -> (requirement in words, judge(runs, scenario keys, baselines)).  ``runs``
#: holds, per scenario of the line, ``{controller: measure(result)}``.
CONDITIONS: dict[str, tuple[str, Callable[..., ConditionVerdict]]] = {
    "stable": ("stable", _judge_stable),
    "final_error": (f"final error < {FINAL_ERROR_MRAD:g} mrad",
                    _bounded("final_error_mrad", "final error", "mrad", FINAL_ERROR_MRAD)),
    "peak_torque": (f"peak torque < {PEAK_TORQUE_NM:g} N m",
                    _bounded("peak_torque_nm", "peak torque", "N m", PEAK_TORQUE_NM)),
    "link2_max_below": ("link-2 max error below every baseline",
                        _below("link2_max_mm", "link-2 max error", "mm")),
    "link2_rms_below": ("link-2 RMS error below every baseline",
                        _below("link2_rms_mrad", "link-2 RMS error", "mrad")),
    "late_deflection": ((f"link-2 deflection < {LATE_DEFLECTION_MM:g} mm from "
                         f"{LATE_AFTER_S:g} s after the move"),
                        _bounded("late_deflection_mm", "late link-2 deflection", "mm",
                                 LATE_DEFLECTION_MM)),
}


def evaluate(
    measurements: dict[str, dict[str, dict[str, Any]]],
    lines: Sequence[CheckLine],
    *,
    baselines: Sequence[str] | None = None,
) -> list[LineVerdict]:
    """Judge every line on measured runs.

    Parameters
    ----------
    measurements : dict
        ``{scenario key: {controller: measure(result)}}``; every scenario of every line must be
        there with NAMPC and the baselines.
    lines : sequence of CheckLine
    baselines : sequence of str, optional
        The controllers NAMPC must be below (default: every controller measured besides it,
        per scenario).

    Returns
    -------
    list of LineVerdict
        In the order of ``lines``.

    Raises
    ------
    KeyError
        If a line's scenario or a controller is missing from ``measurements``.
    """
    out = []
    for line in lines:
        runs = [measurements[k] for k in line.scenarios]
        names = (list(baselines) if baselines is not None else
                 [n for n in runs[0] if n != CHALLENGER])
        for k, r in zip(line.scenarios, runs):
            for n in (CHALLENGER, *names):
                if n not in r:
                    raise KeyError(f"no {n!r} run in scenario {k!r}")
        verdicts = tuple(replace(CONDITIONS[c][1](runs, line.scenarios, names), name=c)
                         for c in line.conditions)
        out.append(LineVerdict(line, verdicts))
    return out


@dataclass
class CheckReport:
    """The checks run once: the verdicts, the numbers behind them and how they were run.

    Attributes
    ----------
    verdicts : list of LineVerdict
    measurements : dict
        ``{scenario key: {controller: measure(result)}}``.
    seeds : tuple of int
    controllers : tuple of str
        NAMPC first, then the baselines.
    elapsed_s : float
        Wall time of the runs, s.
    workers : int
    """

    verdicts: list[LineVerdict]
    measurements: dict[str, dict[str, dict[str, Any]]]
    seeds: tuple[int, ...]
    controllers: tuple[str, ...]
    elapsed_s: float = 0.0
    workers: int = 1
    results: dict[str, dict[str, ScenarioResult]] = field(default_factory=dict, repr=False)

    def verdict(self, key: str) -> LineVerdict:
        """The verdict of the line ``key``."""
        for v in self.verdicts:
            if v.line.key == key:
                return v
        raise KeyError(f"no check line {key!r}")

    def to_json(self) -> dict[str, Any]:
        """Lines, verdicts and measurements as plain data (``results.json``)."""
        return {
            "seeds": list(self.seeds), "controllers": list(self.controllers),
            "elapsed_s": self.elapsed_s, "workers": self.workers,
            "lines": [{"key": v.line.key, "group": v.line.group,
                       "requirement": v.line.requirement(), "passed": v.passed,
                       "scenarios": list(v.line.scenarios),
                       "conditions": [{"name": c.name, "passed": c.passed, "held": c.held,
                                       "total": c.total, "detail": c.detail}
                                      for c in v.conditions]} for v in self.verdicts],
            "measurements": self.measurements,
        }


def run_checks(
    *,
    seeds: Sequence[int] = SEEDS,
    controllers: Sequence[str] = (CHALLENGER, *BASELINES),
    lines: Sequence[str] | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = False,
    stream: TextIO | None = None,
    keep_results: bool = False,
    presets: str | os.PathLike[str] | None = None,
    model_options: Mapping[str, Mapping[str, Any]] | None = None,
) -> CheckReport:
    """Run the grid through :func:`tlfm_rs.report.run_jobs` and judge every line.

    Parameters
    ----------
    seeds : sequence of int
        Seeds of the noise and quantisation scenarios (default 0, 1, 2).
    controllers : sequence of str
        NAMPC and the baselines (default :data:`BASELINES`), each at its tuned preset; NAMPC is
        added first when missing.
    lines : sequence of str, optional
        Keys of the lines to run (only their scenarios run); default every line.
    workers : int
        Worker processes of the local Dask cluster (1: in this process).
    scheduler : str, optional
        Address of an existing Dask scheduler instead.
    progress : bool
        Show a progress bar (one update per run) on ``stream``.
    stream : TextIO, optional
        Progress stream (default stderr).
    keep_results : bool
        Keep every :class:`ScenarioResult` in :attr:`CheckReport.results`.
    presets : str or path, optional
        A presets file (``tlfm-rs tune --out``) for every controller instead of the package's.
    model_options : mapping, optional
        Identification keywords by controller over its own
        (:func:`tlfm_rs.report.jobs.with_model_options`), e.g. ``{"nampc": {"duration": 80.0}}``.

    Returns
    -------
    CheckReport

    Raises
    ------
    SettingError
        On an empty seed list, a controller list with no baseline, an unknown line key, or
        model options for a controller not in the run or with an unknown keyword.
    """
    from tlfm_rs.controllers import available
    from tlfm_rs.errors import SettingError

    seeds = tuple(dict.fromkeys(int(s) for s in seeds))
    if not seeds or any(s < 0 for s in seeds):
        raise SettingError(f"seeds must be one or more integers >= 0, got {seeds!r}")
    names = tuple(dict.fromkeys((CHALLENGER, *(str(n).strip().lower() for n in controllers))))
    unknown = [n for n in names if n not in available()]
    if unknown:
        raise SettingError(f"unknown controller {unknown[0]!r}; available: "
                           f"{', '.join(available())}")
    if len(names) < 2:
        raise SettingError("the checks need at least one baseline besides nampc")
    every = check_lines(seeds)
    if lines is not None:
        known = {line.key for line in every}
        missing = [k for k in lines if k not in known]
        if missing:
            raise SettingError(f"unknown check line {missing[0]!r}")
        every = [line for line in every if line.key in set(lines)]
    needed = {k for line in every for k in line.scenarios}
    scenarios = [s for k, s in check_scenarios(seeds).items() if k in needed]
    jobs = with_model_options(with_presets(check_jobs(scenarios, names), presets),
                              model_options)
    bar = Progress(len(jobs), stream=stream, enabled=progress)
    start = time.perf_counter()
    runs = run_jobs(jobs, workers=workers, scheduler=scheduler, progress=bar)
    elapsed = time.perf_counter() - start
    measurements = {k: {n: measure(r) for n, r in rows.items()} for k, rows in runs.items()}
    return CheckReport(verdicts=evaluate(measurements, every, baselines=names[1:]),
                       measurements=measurements, seeds=seeds, controllers=names,
                       elapsed_s=elapsed, workers=workers,
                       results=runs if keep_results else {})


def checks_markdown(report: CheckReport) -> list[str]:
    """The report's section on the acceptance checks: one table row per line.

    Returns
    -------
    list of str
        Markdown lines.
    """
    baselines = ", ".join(_display(n) for n in report.controllers[1:])
    n_runs = sum(len(rows) for rows in report.measurements.values())
    held = sum(v.passed for v in report.verdicts)
    seeds = ", ".join(str(s) for s in report.seeds)
    lines = [
        "# Acceptance checks of NAMPC's default", "",
        ("What NAMPC's one default has to hold (`docs/nampc.md`, \"Acceptance checks\"): NAMPC "
         f"and the baselines ({baselines}) at their tuned presets, 8 s runs of the paper's move "
         "unless the check says otherwise, every model identified through the scenario's "
         f"sensors; seeds {seeds} wherever there is noise, every seed judged. `stable` is the "
         "full verdict of the metrics (growth test included). "
         f"{n_runs} runs, {report.elapsed_s:.0f} s wall time with {report.workers} worker "
         "process" + ("es." if report.workers != 1 else ".")),
        "",
        f"Lines held: **{held} of {len(report.verdicts)}**.",
        "",
        "| check | requirement | verdict | numbers |",
        "|---|---|---|---|",
    ]
    for v in report.verdicts:
        lines.append(f"| {v.line.key} | {v.line.requirement()} | "
                     f"{'pass' if v.passed else '**FAIL**'} | "
                     + "; ".join(c.detail for c in v.conditions) + " |")
    lines.append("")
    return lines
