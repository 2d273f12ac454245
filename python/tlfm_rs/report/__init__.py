"""The paper study: parallel scenario runs, comparison figures and the Markdown report.

:func:`run_paper` is what ``tlfm-rs paper`` does: the paper's scenario (eq. 62 reference, 8 s,
1 ms) at 0.157 kg and 0.457 kg and with an unannounced payload switch 0.157 → 0.457 kg at 4 s,
for every requested controller, in parallel worker processes; then PNG figures in the style of
the paper's Figs. 14-21 and ``report.md`` with our metrics beside the paper's published values
(:data:`PAPER_RESULTS`).

After the paper's three scenarios come the extra scenarios of :data:`EXTRA_SCENARIOS`, labelled
as going beyond the paper: an unannounced payload switch during the move (2 s), a model
mismatch (every controller starts from the model identified at 0.157 kg while the arm carries
0.457 kg from t = 0) and realistic sensors (:meth:`tlfm_rs.Sensors.realistic`: encoder
quantisation and strain-gauge noise), under which every model is identified through the same
sensors.  The paper's switch at 4 s comes after the move, when the arm needs no torque, so it
tests little; these make the adaptation do work.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tlfm_rs.scenario import ScenarioResult, paper_reference, run_scenario
from tlfm_rs.scenario.result import _scenario_label
from tlfm_rs.sensors import Sensors, resolve

__all__ = [
    "CLAIM_METRICS",
    "DEFAULT_CONTROLLERS",
    "EXTRA_SCENARIOS",
    "PAPER_FIGURES",
    "PAPER_RESULTS",
    "PAPER_SCENARIOS",
    "SEED_TAG",
    "TIE_FACTOR",
    "ExtraScenario",
    "Job",
    "Progress",
    "aggregate_metrics",
    "claim_check_lines",
    "claim_verdict",
    "comparison_figures",
    "deflection_floor",
    "json_ready",
    "run_jobs",
    "run_paper",
    "study_jobs",
    "write_report",
]

#: Values the paper publishes (Pradhan & Subudhi 2014, Section V-C/D simulation, Section VI
#: experiment; tabulated in ``docs/model.md``, "Published results").  Keys: ``"simulation"`` /
#: ``"experiment"`` → payload (kg) → controller → metric, with the metric names of
#: :meth:`ScenarioResult.metrics`: ``max_tip_deflection_mm`` (link 2), ``max_link2_error_mm``
#: (link 2 tip) and ``max_torque_nm`` ([joint 1, joint 2]; the experiment section gives no torques).
PAPER_RESULTS: dict[str, dict[float, dict[str, dict[str, Any]]]] = {
    "simulation": {
        0.157: {
            "nampc": {"max_tip_deflection_mm": 0.01, "max_link2_error_mm": 0.08,
                      "max_torque_nm": [0.32, 0.32]},
            "stc": {"max_tip_deflection_mm": 0.09, "max_link2_error_mm": 0.21,
                    "max_torque_nm": [0.86, 0.9]},
            "nac": {"max_tip_deflection_mm": 0.12, "max_link2_error_mm": 0.6,
                    "max_torque_nm": [1.03, 1.29]},
        },
        0.457: {
            "nampc": {"max_tip_deflection_mm": 0.01, "max_link2_error_mm": 0.2,
                      "max_torque_nm": [0.4, 0.46]},
            "stc": {"max_tip_deflection_mm": 0.08, "max_link2_error_mm": 0.7,
                    "max_torque_nm": [1.05, 1.6]},
            "nac": {"max_tip_deflection_mm": 0.16, "max_link2_error_mm": 1.63,
                    "max_torque_nm": [1.26, 1.75]},
        },
    },
    "experiment": {
        0.157: {
            "nampc": {"max_tip_deflection_mm": 0.13, "max_link2_error_mm": 0.11},
            "stc": {"max_tip_deflection_mm": 0.32, "max_link2_error_mm": 0.25},
            "nac": {"max_tip_deflection_mm": 0.38, "max_link2_error_mm": 0.66},
        },
        0.457: {
            "nampc": {"max_tip_deflection_mm": 0.3, "max_link2_error_mm": 0.27},
            "stc": {"max_tip_deflection_mm": 0.45, "max_link2_error_mm": 1.0},
            "nac": {"max_tip_deflection_mm": 0.55, "max_link2_error_mm": 1.95},
        },
    },
}

#: The paper's simulation figure numbers per payload: link-2 deflection, link-2 tracking error,
#: joint-1 torque, joint-2 torque.
PAPER_FIGURES: dict[float, dict[str, int]] = {
    0.157: {"deflection": 14, "error": 15, "torque1": 16, "torque2": 17},
    0.457: {"deflection": 18, "error": 19, "torque1": 20, "torque2": 21},
}

#: The scenarios of ``tlfm-rs paper``: key -> keyword arguments of :func:`run_scenario`.
PAPER_SCENARIOS: dict[str, dict[str, Any]] = {
    "payload_0.157": {"payload": 0.157},
    "payload_0.457": {"payload": 0.457},
    "switch_0.157_to_0.457": {"payload": 0.157, "payload_switch": (4.0, 0.457)},
}

#: The controllers of ``tlfm-rs compare`` and ``tlfm-rs paper`` by default: the paper's three
#: and the two practitioner's baselines (joint PD, PD + rigid inverse-dynamics feedforward).
DEFAULT_CONTROLLERS: tuple[str, ...] = ("nampc", "stc", "nac", "pd", "pdff")

#: Length of the paper's runs, s; shorter studies scale switch times by ``duration / 8``.
PAPER_DURATION = 8.0


@dataclass(frozen=True)
class ExtraScenario:
    """A scenario of the report beyond the paper's three.

    Attributes
    ----------
    title : str
        Section heading in the report.
    short : str
        Short name for figure titles.
    description : str
        One paragraph: what the scenario tests and why.
    kwargs : dict
        Keyword arguments of :func:`run_scenario` (the plant side: payload, switch, noise, ...).
    model_payload : float or None
        Payload (kg) at which the shared model is identified and which the controllers are
        told (``payload_hint``); None: the scenario's starting ``payload``, as in the paper's
        scenarios.  A value different from ``kwargs["payload"]`` is a model mismatch.
    variants : dict
        Extra rows: row label -> ``(display name, controller name, factory options)``; a row
        is added when its controller is among the requested ones.
    seeds : tuple of int
        Seeds to run (the noise and the identification record); with more than one, the
        report gives the median and the worst of each metric over them.
    """

    title: str
    short: str
    description: str
    kwargs: dict[str, Any]
    model_payload: float | None = None
    variants: dict[str, tuple[str, str, dict[str, Any]]] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0,)


#: Scenarios beyond the paper, run after :data:`PAPER_SCENARIOS` by ``tlfm-rs paper``.
EXTRA_SCENARIOS: dict[str, ExtraScenario] = {
    "switch_0.157_to_0.457_at_2s": ExtraScenario(
        title="Payload switch 0.157 → 0.457 kg at 2.0 s, during the move (unannounced)",
        short="switch 0.157 -> 0.457 kg at 2 s",
        description=(
            "The payload triples half way through the 4 s move, at its peak speed and just "
            "before the arm has to decelerate, and no controller is told: the identified model (0.157 kg) is "
            "wrong for the second half of the move, so the online adaptation has to do the "
            "work. The paper's own switch at 4 s comes after the move, when no torque is needed."
        ),
        kwargs={"payload": 0.157, "payload_switch": (2.0, 0.457)},
    ),
    "mismatch_model_0.157_arm_0.457": ExtraScenario(
        title="Model mismatch: model identified at 0.157 kg, arm carries 0.457 kg from t = 0",
        short="model 0.157 kg, arm 0.457 kg",
        description=(
            "Every controller starts from the model identified at 0.157 kg (and is told "
            "0.157 kg) while the plant carries 0.457 kg for the whole run: the adaptation has "
            "to correct a wrong model from the first tick, during the whole move."
        ),
        kwargs={"payload": 0.457},
        model_payload=0.157,
    ),
    "realistic_sensors_0.157": ExtraScenario(
        title="Realistic sensors at 0.157 kg (2^14-count encoder quantisation, strain-gauge noise)",
        short="realistic sensors, 0.157 kg",
        description=(
            "The measured tip angles come from the realistic sensor preset "
            "(`Sensors.realistic()`: quantised in steps of 2π/2^14 = 0.383 mrad, plus 0.05 mrad "
            "of white noise; seeds 0, 1, 2, with the median and the worst of each metric); the "
            "identification experiment measures through the same sensors, so every model is identified from a noisy, quantised record. Every "
            "controller runs at its default settings; the metrics use the true angles."
        ),
        kwargs={"payload": 0.157, "sensors": Sensors.realistic(seed=0)},
        seeds=(0, 1, 2),
    ),
    "realistic_sensors_0.457": ExtraScenario(
        title="Realistic sensors at 0.457 kg",
        short="realistic sensors, 0.457 kg",
        description=(
            "As above with the heavier payload (identified at 0.457 kg through the same "
            "sensors)."
        ),
        kwargs={"payload": 0.457, "sensors": Sensors.realistic(seed=0)},
        seeds=(0, 1, 2),
    ),
}

#: Rows added to every scenario (paper and extra): row label -> (display name, controller,
#: factory options).  The STC's tuned preset grows an oscillation at 0.157 kg after the move
#: (a payload lighter than its tuning scenarios'), so its untuned class defaults are shown
#: beside it, and the claim check counts both.
COMMON_VARIANTS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "stc_untuned": ("STC (untuned class defaults)", "stc", {"preset": False}),
}

_COLORS = {"nampc": "C0", "stc": "C1", "nac": "C2", "pd": "C3", "pdff": "C6", "stc_untuned": "C7",
           "nampc_calm": "C4",
           "nampc_balanced": "C5"}


# --------------------------------------------------------------------------------------------
# Parallel runs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """One closed-loop run: a scenario key, a controller name and run_scenario keywords.

    Attributes
    ----------
    scenario : str
        Scenario key (groups the results).
    controller : str
        Registered controller name.
    kwargs : dict
        Keyword arguments of :func:`run_scenario`.
    options : dict
        Controller factory options.
    model_payload : float or None
        Payload (kg) at which the shared model is identified and which the controller is told
        as ``payload_hint``; None: ``kwargs["payload"]`` (the plant's starting payload).
    label : str
        Row label of the result (default: ``controller``); lets one scenario hold several
        settings of the same controller.
    """

    scenario: str
    controller: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)  # controller factory options
    model_payload: float | None = None
    label: str = ""

    @property
    def row(self) -> str:
        """The result's row label: ``label`` or, when empty, the controller name."""
        return self.label or self.controller


def _model_spec(job: Job) -> dict[str, Any]:
    """Identification keywords of a job's shared model (one identification per distinct spec).

    The experiment measures through the job's sensors (``kwargs["sensors"]`` or the
    ``noise``/``seed`` shorthand), as the scenario does; the controller's identification
    settings (:func:`tlfm_rs.controllers.model_options`) are part of the spec.
    """
    from tlfm_rs.controllers import model_options

    payload = job.kwargs.get("payload", 0.157)
    model_payload = payload if job.model_payload is None else job.model_payload
    sensors = resolve(job.kwargs.get("sensors"), job.kwargs.get("noise", 0.0),
                      job.kwargs.get("seed", 0))
    meter = None if sensors.is_ideal else sensors
    return {"payload_hint": model_payload, "seed": sensors.seed,
            "dt": float(job.kwargs.get("dt", 1e-3)), "sensors": meter,
            **model_options(job.controller)}


def _run_job(spec: dict[str, Any], model: Any) -> tuple[Job, ScenarioResult, float]:
    """Engine task: build the controller from the job and run it (top level: importable on
    the workers).  ``model`` is the job's own copy of the shared identified model."""
    from tlfm_rs.controllers import make_controller

    job: Job = spec["job"]
    start = time.perf_counter()
    model_payload = _model_spec(job)["payload_hint"]
    ctrl = make_controller(job.controller, payload_hint=model_payload, model=model,
                           **job.options)
    result = run_scenario(ctrl, **job.kwargs)
    # the run records the plant side; add what the controller was built from
    result.scenario["model_payload"] = float(model_payload)
    if job.options:
        result.scenario["controller_options"] = dict(job.options)
    return job, result, time.perf_counter() - start


class Progress:
    """A dependency-free progress bar on a text stream (stderr by default).

    On a terminal the bar redraws in place; otherwise one line is printed per completed item.
    """

    def __init__(self, total: int, *, stream: TextIO | None = None, enabled: bool = True,
                 width: int = 24) -> None:
        self.total = max(int(total), 1)
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.width = width
        self.start = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, label: str = "") -> None:
        """Count one completed item and redraw."""
        self.done += 1
        if not self.enabled:
            return
        filled = round(self.width * self.done / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        text = (f"[{bar}] {self.done}/{self.total} {time.perf_counter() - self.start:6.1f} s"
                f"  {label}")
        if self._tty:
            end = "\n" if self.done >= self.total else ""
            self.stream.write("\r" + text.ljust(78) + end)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def run_jobs(
    jobs: Sequence[Job], *, workers: int = 2, progress: Progress | None = None,
    scheduler: str | None = None,
    on_scenario: Callable[[str, dict[str, ScenarioResult]], None] | None = None,
) -> dict[str, dict[str, ScenarioResult]]:
    """Run jobs through :func:`tlfm_rs.engine.execute` and collect the results.

    Parameters
    ----------
    jobs : sequence of Job
    workers : int
        Worker processes of a local Dask cluster (``1``: run in this process, in order).
    progress : Progress, optional
        Updated once per finished job.
    scheduler : str, optional
        Address of an existing Dask scheduler to run on instead.
    on_scenario : callable, optional
        ``on_scenario(key, {row label: ScenarioResult})`` as soon as every job of scenario
        ``key`` has finished (rows in job order), in this process, while the workers go on
        with the other jobs (e.g. to draw that scenario's figures).

    Returns
    -------
    dict
        ``{scenario key: {row label: ScenarioResult}}`` in job order (the row label is
        :attr:`Job.row`, the controller name unless the job sets ``label``).

    Raises
    ------
    SettingError
        If two jobs share a scenario key and row label.
    SolverError
        If a job raised (the message names the job and the error).
    """
    from tlfm_rs.engine import Task, TaskError, execute
    from tlfm_rs.errors import SettingError, SolverError

    out: dict[str, dict[str, ScenarioResult]] = {}
    for job in jobs:
        rows = out.setdefault(job.scenario, {})
        if job.row in rows:
            raise SettingError(f"two jobs for scenario {job.scenario!r} and row {job.row!r}")
        rows[job.row] = None  # type: ignore[assignment]

    failures: list[tuple[str, TaskError]] = []

    def on_result(task: Any, result: Any) -> None:
        if isinstance(result, TaskError):
            failures.append((f"{task.spec['job'].row} / {task.spec['job'].scenario}", result))
            return
        job, res, elapsed = result
        out[job.scenario][job.row] = res
        if progress is not None:
            progress.update(f"{job.row} / {job.scenario} ({elapsed:.1f} s)")
        rows = out[job.scenario]
        if on_scenario is not None and all(r is not None for r in rows.values()):
            on_scenario(job.scenario, rows)

    tasks = [Task(key=f"job-{i}-{job.scenario}-{job.row}", fn=_run_job, spec={"job": job},
                  model_spec=_model_spec(job)) for i, job in enumerate(jobs)]
    local = workers <= 1 or len(jobs) <= 1
    execute(tasks, on_result, workers=0 if local and scheduler is None else workers,
            scheduler=scheduler, progress=False)
    if failures:
        where, first = failures[0]
        if first.exception is not None:  # the job's own error, e.g. a SettingError
            raise first.exception
        raise SolverError(f"{len(failures)} of {len(jobs)} runs failed; first: {where}: "
                          f"{first.error}")
    return out


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


#: The study's default controller: drawn last and thickest in every comparison figure.
DEFAULT_CONTROLLER = "nampc"

#: A curve whose peak exceeds this multiple of the median peak (or whose run stopped) is
#: clipped off the axis with an annotation; zoom panels gather curves within this factor.
_SCALE_FACTOR = 10.0


def _legend(name: str, labels: dict[str, str] | None) -> str:
    return (labels or {}).get(name, name.upper())


def _plot_order(results: dict[str, ScenarioResult]) -> list[str]:
    """Row names in drawing order: the default controller's own row last (on top)."""
    names = list(results)
    return [n for n in names if n != DEFAULT_CONTROLLER] + [
        n for n in names if n == DEFAULT_CONTROLLER]


def _peak(y: np.ndarray) -> float:
    finite = np.abs(y[np.isfinite(y)])
    return float(finite.max()) if finite.size else 0.0


def _off_scale(results: dict[str, ScenarioResult], peaks: dict[str, float]) -> set[str]:
    """Rows to clip off the axis: stopped (diverged) runs and peaks far above the rest."""
    if len(peaks) < 2:
        return set()
    median = float(np.median(list(peaks.values())))
    off = {n for n, p in peaks.items()
           if results[n].stopped_at is not None or (median > 0 and p > _SCALE_FACTOR * median)}
    return off if len(off) < len(peaks) else set()


def _zoomed(shown: list[str], peaks: dict[str, float]) -> list[str]:
    """Rows of a zoom panel: when the shown peaks span more than 10x, the ones near the smallest."""
    positive = [peaks[n] for n in shown if peaks[n] > 0]
    if len(positive) < 2 or max(positive) <= _SCALE_FACTOR * min(positive):
        return []
    floor = min(positive)
    return [n for n in shown if 0 < peaks[n] <= _SCALE_FACTOR * floor]


def _draw(ax: Any, res: ScenarioResult, y: np.ndarray, name: str,
          labels: dict[str, str] | None, *, off: bool = False) -> None:
    """One curve: the default row thick and on top; an off-scale row faint and underneath."""
    default = name == DEFAULT_CONTROLLER
    variant = name != res.controller  # a variant row of a controller (its own label)
    if off:
        lw, alpha, zorder = 0.6, 0.35, 1
    else:
        lw, alpha, zorder = (2.0, 1.0, 5) if default else (1.0, 0.85, 2)
    ax.plot(res.t, y, color=_COLORS.get(name), label=_legend(name, labels), lw=lw,
            ls="--" if variant else "-", alpha=alpha, zorder=zorder)


def _limit(ax: Any, ys: list[np.ndarray]) -> None:
    """y limits that hold the given curves (the on-scale ones) with a margin."""
    values = [y[np.isfinite(y)] for y in ys]
    values = [v for v in values if v.size]
    if not values:
        return
    lo = min(float(v.min()) for v in values)
    hi = max(float(v.max()) for v in values)
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1e-12)
    ax.set_ylim(lo - pad, hi + pad)


def comparison_figures(
    results: dict[str, ScenarioResult], out_dir: str | Path, tag: str, *,
    title: str = "", figure_numbers: dict[str, int] | None = None,
    labels: dict[str, str] | None = None,
) -> dict[str, Path]:
    """PNG figures in the style of the paper's Figs. 14-21, all controllers on each plot.

    Parameters
    ----------
    results : dict
        Controller name -> result of one scenario.
    out_dir : str or Path
        Directory (created).
    tag : str
        File-name prefix, e.g. ``"payload_0.157"``.
    title : str
        Appended to every plot title.
    figure_numbers : dict, optional
        The paper's figure numbers (keys as in :data:`PAPER_FIGURES`) to cite in titles.
    labels : dict, optional
        Row label -> legend text (default: the upper-cased label).

    Returns
    -------
    dict
        ``{"deflection", "error", "torque1", "torque2"}`` -> PNG path.
    """
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    panels = {
        "deflection": ("link-2 tip deflection (mm)", lambda r: r.tip_deflection[:, 1] * 1e3),
        "error": ("link-2 tip tracking error (mm)",
                  lambda r: r.tracking_error[:, 1] * float(r.link_lengths[1]) * 1e3),
        "torque1": ("joint-1 torque (N m)", lambda r: r.torque[:, 0]),
        "torque2": ("joint-2 torque (N m)", lambda r: r.torque[:, 1]),
    }
    paths: dict[str, Path] = {}
    names = _plot_order(results)
    switches = sorted({(float(sw[0]), float(sw[1])) for res in results.values()
                       if (sw := res.scenario.get("payload_switch"))})
    for key, (ylabel, signal) in panels.items():
        unit = ylabel[ylabel.index("(") + 1 : ylabel.index(")")]
        curves = {name: np.asarray(signal(results[name]), dtype=float) for name in names}
        peaks = {name: _peak(y) for name, y in curves.items()}
        off = _off_scale(results, peaks)
        shown = [n for n in names if n not in off]
        zoom = _zoomed(shown, peaks)
        fig = Figure(figsize=(7, 5.4 if zoom else 3.6), constrained_layout=True)
        axes = (fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]}) if zoom
                else [fig.subplots()])
        for ax, members in zip(axes, [names, zoom] if zoom else [names]):
            for name in members:
                _draw(ax, results[name], curves[name], name, labels, off=name in off)
            _limit(ax, [curves[n] for n in members if n not in off])
            for t_s, kg in switches:
                ax.axvline(t_s, color="0.3", ls=":", lw=1.0, zorder=0)
                ax.text(t_s, 0.98, f" payload → {kg:g} kg", transform=ax.get_xaxis_transform(),
                        fontsize="x-small", va="top", ha="left", color="0.3")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right" if key == "error" else "best", fontsize="small")
        for i, name in enumerate(n for n in names if n in off):
            axes[0].text(0.01, 0.97 - 0.08 * i,
                         f"{_legend(name, labels)} off scale: peak {peaks[name]:.3g} {unit}"
                         + (f", stopped at {results[name].stopped_at:g} s"
                            if results[name].stopped_at is not None else ""),
                         transform=axes[0].transAxes, va="top", fontsize="small",
                         color=_COLORS.get(name, "0.2"), zorder=20,
                         bbox={"facecolor": "white", "alpha": 0.9, "lw": 0})
        if zoom:
            axes[1].set_title(f"zoom on {', '.join(_legend(n, labels) for n in zoom)} "
                              f"(peaks within {_SCALE_FACTOR:g}x of the smallest)",
                              fontsize="small")
        axes[-1].set_xlabel("time (s)")
        cite = ""
        if figure_numbers and key in figure_numbers:
            cite = f" (cf. paper Fig. {figure_numbers[key]})"
        axes[0].set_title(f"{ylabel.split(' (')[0]}{': ' + title if title else ''}{cite}",
                          fontsize="medium")
        path = out / f"{tag}_{key}.png"
        fig.savefig(str(path), dpi=110)
        paths[key] = path
    return paths


# --------------------------------------------------------------------------------------------
# Deflection floor
# --------------------------------------------------------------------------------------------


def deflection_floor(
    payload: float,
    *,
    target: Sequence[float] = (math.pi / 4, math.pi / 6),
    td: float = 4.0,
    duration: float = 8.0,
    grid_s: float = 5e-3,
) -> float | None:
    """Smallest link-2 peak tip deflection (mm) that following the reference forces.

    The plant's quasi-static estimate (:meth:`tlfm_rs.plant.FlexibleArm.deflection_floor`) along
    the eq. 62 reference on a ``grid_s`` time grid (the reference is smooth, so 5 ms is ample).
    Free vibration is excluded, so no controller that tracks the reference can bend link 2 less.

    Returns
    -------
    float or None
        The floor in mm, or None when the plant does not provide the estimate.
    """
    try:
        from tlfm_rs.params import PlantParams
        from tlfm_rs.plant import FlexibleArm
    except ImportError:
        return None
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=payload))
    fn = getattr(arm, "deflection_floor", None)
    if not callable(fn):
        return None
    tt = np.arange(round(duration / grid_s) + 1) * grid_s
    return float(fn(tt, paper_reference(tt, target=target, td=td))) * 1e3


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def json_ready(obj: Any) -> Any:
    """Replace NaN/inf floats by None, recursively, so ``json.dumps(allow_nan=False)`` works."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, (list, tuple)):
        return " / ".join(_fmt(x, digits) for x in v)
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return f"{v:.{digits}g}"


def _paper_value(payload: float, name: str, key: str, source: str = "simulation") -> Any:
    return PAPER_RESULTS.get(source, {}).get(payload, {}).get(name, {}).get(key)


def _sort_error(m: dict[str, Any]) -> float:
    """Sort key: link-2 max tracking error, non-finite values last."""
    v = float(m["max_link2_error_mm"])
    return v if math.isfinite(v) else math.inf


def _claim(m: dict[str, dict[str, Any]], challenger: str) -> tuple[bool, bool, bool]:
    """(lower link-2 max error, lower RMS error on both links, no more peak torque) vs STC, NAC."""
    others = ("stc", "nac")
    c = m[challenger]
    err = all(c["max_link2_error_mm"] < m[o]["max_link2_error_mm"] for o in others)
    rms = all(a < b for o in others
              for a, b in zip(c["rms_tracking_error_mrad"], m[o]["rms_tracking_error_mrad"]))
    tq = all(max(c["max_torque_nm"]) <= max(m[o]["max_torque_nm"]) for o in others)
    return err, rms, tq


def _ranking_lines(
    metrics: dict[str, dict[str, Any]],
    *,
    challengers: Sequence[str] = (),
    display: dict[str, str] | None = None,
) -> list[str]:
    """Whether this run reproduces the paper's claim about NAMPC, stated plainly.

    Parameters
    ----------
    metrics : dict
        Row label -> :meth:`ScenarioResult.metrics`; needs ``nampc``, ``stc`` and ``nac``.
    challengers : sequence of str
        Further rows (e.g. NAMPC at another setting) ranked too and checked against STC and
        NAC the same way, each on its own line.
    display : dict, optional
        Row label -> display name (default: the upper-cased label).

    Returns
    -------
    list of str
        Markdown bullet lines (empty without all three paper controllers).
    """
    names = [n for n in ("nampc", "stc", "nac") if n in metrics]
    if len(names) < 3:
        return []
    m = metrics
    extra = [c for c in challengers if c in m and c not in names]

    def disp(n: str) -> str:
        text = (display or {}).get(n, n.upper())
        return text if m[n]["stable"] else f"{text} (unstable)"

    order = sorted(names + extra, key=lambda n: _sort_error(m[n]))
    yes_no = {True: "yes", False: "**no**"}
    err, rms, tq = _claim(m, "nampc")
    stable = bool(m["nampc"]["stable"])
    lines = [
        f"- Ranking by link-2 max tracking error: {' < '.join(disp(n) for n in order)}.",
        (f"- NAMPC lower link-2 max error than STC and NAC: {yes_no[err]}; lower RMS error on "
        f"both links: {yes_no[rms]}; no more peak torque (larger joint peak): {yes_no[tq]}"
        + ("." if stable else "; NAMPC run **unstable**.")),
        "- The paper's claim (all three) "
        + ("holds in this run." if err and rms and tq and stable
           else "does **not** fully hold in this run."),
    ]
    for c in extra:
        e2, r2, t2 = _claim(m, c)
        ok = e2 and r2 and t2 and bool(m[c]["stable"])
        lines.append(
            f"- {disp(c)} against STC and NAC: lower link-2 max error {yes_no[e2]}; lower RMS "
            f"error on both links {yes_no[r2]}; no more peak torque {yes_no[t2]} → the claim "
            + ("holds for it." if ok else "does **not** fully hold for it.")
        )
    return lines


def _heading(sc: dict[str, Any]) -> str:
    """Section heading of a scenario not described by an :class:`ExtraScenario`."""
    payload = float(sc.get("payload", 0.157))
    switch = sc.get("payload_switch")
    head = f"Payload {payload} kg" if switch is None else (
        f"Payload switch {payload} → {switch[1]} kg at {switch[0]} s (unannounced)")
    model_payload = sc.get("model_payload")
    if model_payload is not None and float(model_payload) != payload:
        head += f", model identified at {float(model_payload)} kg"
    meter = Sensors(**sc["sensors"]) if sc.get("sensors") else None
    if meter is not None and not meter.is_ideal:
        head += f", sensors: {meter.label()}"
    elif sc.get("noise"):
        head += f", measurement noise {float(sc['noise']) * 1e3:.3g} mrad"
    return head


def _is_paper_like(sc: dict[str, Any]) -> bool:
    """True when the paper publishes values for this scenario (no switch, noise or mismatch)."""
    model_payload = sc.get("model_payload")
    ideal = not sc.get("sensors") or Sensors(**sc["sensors"]).is_ideal
    return (sc.get("payload_switch") is None and not sc.get("noise") and ideal
            and (model_payload is None or float(model_payload) == float(sc.get("payload", 0.157))))


#: The claim check's metrics: key -> (label, value of a metrics dict).
CLAIM_METRICS: dict[str, tuple[str, Any]] = {
    "link2": ("link-2 arc error (max, mm)", lambda m: m["max_link2_error_mm"]),
    "cartesian": ("Cartesian error (RMS, mm)", lambda m: m["rms_cartesian_error_mm"]),
    "link1": ("link-1 error (max, mm)", lambda m: m["max_tracking_error_mm"][0]),
    "torque": ("peak torque (N m)", lambda m: max(m["max_torque_nm"])),
    "deflection": ("peak link-2 deflection (mm)", lambda m: m["max_tip_deflection_mm"]),
}

#: NAMPC ties another controller on a metric when their values are within this factor.
TIE_FACTOR = 1.1


def claim_verdict(nampc: float, other: float) -> str:
    """``"wins"``, ``"ties"`` or ``"loses"``: NAMPC's value against another's (lower is better).

    Ties are within a factor :data:`TIE_FACTOR` either way; a non-finite value loses.
    """
    a, b = float(nampc), float(other)
    if not math.isfinite(a):
        return "loses" if math.isfinite(b) else "ties"
    if not math.isfinite(b):
        return "wins"
    if a * TIE_FACTOR < b:
        return "wins"
    if b * TIE_FACTOR < a:
        return "loses"
    return "ties"


def claim_check_lines(
    all_metrics: dict[str, dict[str, dict[str, Any]]], *, titles: dict[str, str] | None = None,
) -> list[str]:
    """The paper's claim checked per metric and scenario: where NAMPC wins, ties and loses.

    For every scenario with an ``nampc`` row and every metric of :data:`CLAIM_METRICS`, NAMPC
    (the median row when the scenario ran several seeds) against each other controller's row
    (``@worst`` rows and NAMPC's own variants excluded): a win is a value lower by more than
    :data:`TIE_FACTOR`, a loss higher by more, a tie in between.  An unstable run of the
    opponent counts as a win, an unstable NAMPC as a loss.
    """
    lines = ["# Claim check: NAMPC against every other controller", "",
             ("The paper claims NAMPC tracks better than STC and NAC with less deflection and "
              "no more torque. Per scenario and metric, NAMPC against each other controller: "
              f"**win** = NAMPC lower by more than a factor {TIE_FACTOR}, **loss** = higher by "
              "more, tie in between (an unstable run loses). Noise scenarios compare the "
              "median over their seeds. Every controller runs at its tuned preset; no "
              "controller was tuned on any scenario of this report (docs/tuning.md)."), "",
             "| scenario | " + " | ".join(v[0] for v in CLAIM_METRICS.values()) + " |",
             "|---|" + "---|" * len(CLAIM_METRICS)]
    totals = {k: {"wins": 0, "ties": 0, "loses": 0} for k in CLAIM_METRICS}
    any_row = False
    for key, metrics in all_metrics.items():
        if "nampc" not in metrics:
            continue
        others = [n for n in metrics if n != "nampc" and not n.endswith("@worst")
                  and not n.startswith("nampc")]
        if not others:
            continue
        any_row = True
        me = metrics["nampc"]
        cells = []
        for mkey, (_, value) in CLAIM_METRICS.items():
            groups: dict[str, list[str]] = {"wins": [], "ties": [], "loses": []}
            for o in others:
                a = value(me) if me["stable"] else math.inf
                b = value(metrics[o]) if metrics[o]["stable"] else math.inf
                verdict = claim_verdict(a, b)
                groups[verdict].append(o.upper())
                totals[mkey][verdict] += 1
            cells.append("; ".join(f"{v} vs {', '.join(names)}" for v, names in groups.items()
                                   if names))
        lines.append(f"| {(titles or {}).get(key, key)} | " + " | ".join(cells) + " |")
    if not any_row:
        return []
    lines += ["", "Over all scenarios and opponents: " + "; ".join(
        f"{CLAIM_METRICS[k][0]}: {t['wins']} wins, {t['ties']} ties, {t['loses']} losses"
        for k, t in totals.items()) + ".", ""]
    return lines


def _titles(runs: dict[str, dict[str, ScenarioResult]],
            extras: dict[str, ExtraScenario]) -> dict[str, str]:
    out = {}
    for key, per in runs.items():
        spec = extras.get(key)
        out[key] = spec.short if spec is not None else _heading(next(iter(per.values())).scenario)
    return out


#: Row-label suffix of a run at one of several seeds: ``"<row>@seed<N>"``.
SEED_TAG = "@seed"


def aggregate_metrics(runs: Sequence[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Median and worst of each metric over several runs (e.g. seeds) of one controller.

    Parameters
    ----------
    runs : sequence of dict
        :meth:`ScenarioResult.metrics` of each run.

    Returns
    -------
    (median, worst) : (dict, dict)
        Same keys as the inputs.  Numbers and per-link lists: the median and the largest value
        (element-wise; NaN ignored unless every value is NaN); ``stable`` and ``settled``: the
        share of runs holding (median dict: True when every run holds; the worst dict as well);
        ``deflection_settling_s``: None in both when any run did not settle.
    """
    if not runs:
        raise ValueError("aggregate_metrics needs at least one run")
    median: dict[str, Any] = {}
    worst: dict[str, Any] = {}
    for key, first in runs[0].items():
        vals = [r[key] for r in runs]
        if isinstance(first, bool):
            median[key] = worst[key] = all(bool(v) for v in vals)
        elif key == "deflection_settling_s":
            if any(v is None for v in vals):
                median[key] = worst[key] = None
            else:
                median[key] = float(np.median(vals))
                worst[key] = float(max(vals))
        elif isinstance(first, dict):
            med, wst = aggregate_metrics([dict(v) for v in vals])
            median[key], worst[key] = med, wst
        else:
            arr = np.asarray([np.nan if v is None else v for v in vals], dtype=float)
            with np.errstate(all="ignore"):
                if np.all(np.isnan(arr)):
                    med_v = wst_v = np.full(arr.shape[1:], np.nan)
                else:
                    import warnings

                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RuntimeWarning)
                        med_v = np.nanmedian(arr, axis=0)
                        wst_v = np.nanmax(arr, axis=0)
            if arr.ndim == 1:
                median[key], worst[key] = float(med_v), float(wst_v)
            else:
                median[key] = [float(v) for v in med_v]
                worst[key] = [float(v) for v in wst_v]
    return median, worst


def _seeded_metrics(
    per_ctrl: dict[str, ScenarioResult],
) -> tuple[dict[str, dict[str, Any]], dict[str, tuple[str, str]], list[int]]:
    """Metrics per row, with rows ``"<row>@seed<N>"`` folded into median and worst rows.

    Returns the metrics (``"<row>"`` holds the median, ``"<row>@worst"`` the worst), the display
    hints ``{label: (row, "median of N seeds" | "worst of N seeds")}`` and the seeds.
    """
    metrics: dict[str, dict[str, Any]] = {}
    groups: dict[str, list[dict[str, Any]]] = {}
    seeds: list[int] = []
    for name, res in per_ctrl.items():
        base, tag, seed = name.partition(SEED_TAG)
        if tag:
            groups.setdefault(base, []).append(res.metrics())
            if int(seed) not in seeds:
                seeds.append(int(seed))
        else:
            metrics[name] = res.metrics()
    display: dict[str, tuple[str, str]] = {}
    for base, runs in groups.items():
        med, wst = aggregate_metrics(runs)
        metrics[base] = med
        metrics[base + "@worst"] = wst
        display[base] = (base, f"median of {len(runs)} seeds")
        display[base + "@worst"] = (base, f"worst of {len(runs)} seeds")
    return metrics, display, sorted(seeds)


def write_report(
    out_dir: str | Path,
    runs: dict[str, dict[str, ScenarioResult]],
    *,
    figures: dict[str, dict[str, Path]] | None = None,
    elapsed_s: float | None = None,
    workers: int | None = None,
    extra_scenarios: dict[str, ExtraScenario] | None = None,
) -> Path:
    """Write ``report.md`` (and ``results.json``) for a set of scenario runs.

    Parameters
    ----------
    out_dir : str or Path
        Output directory (created).
    runs : dict
        ``{scenario key: {row label: ScenarioResult}}``.
    figures : dict, optional
        ``{scenario key: {figure key: path}}`` from :func:`comparison_figures`.
    elapsed_s : float, optional
        Wall time of the whole study, s.
    workers : int, optional
        Number of worker processes used.
    extra_scenarios : dict, optional
        Scenario key -> :class:`ExtraScenario` for the keys of ``runs`` that go beyond the
        paper: they are written after the others under "Beyond the paper", with their title
        and description, without the paper's values, and with their variant rows named and
        checked against the paper's claim too.

    Returns
    -------
    Path
        The report path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    extras = {k: v for k, v in (extra_scenarios or {}).items() if k in runs}
    lines = [
        "# tlfm-rs: the paper study",
        "",
        ("Reproduction of Pradhan & Subudhi (2014), simulation section: quintic reference "
        "(eq. 62) to (π/4, π/6) rad in 4 s, 8 s runs, 1 ms tick, on the assumed-modes plant "
        "with the Quanser 2DSFL parameters. Our values come first in each cell, the paper's "
        "published simulation value (`docs/model.md`, \"Published results\") second where it "
        "gives one. Tracking error is "
        "e = reference − tip angle; metric definitions are in `docs/study.md`."),
        "",
        ("Every controller runs at its tuned preset: the same tuning procedure and budget for "
         "each (Optuna TPE, 60 trials), on tuning scenarios disjoint from this report (0.25 kg, "
         "target (0.6, 0.3) rad in 3 s, with noise, with a mid-move switch to 0.35 kg; "
         "`docs/tuning.md`). No controller was tuned on a scenario it is evaluated on here."),
        "",
    ]
    if extras:
        lines += [("The paper's three scenarios come first; the scenarios under \"Beyond the "
                   "paper\" are our additions (the paper publishes no values for them)."), ""]
    if elapsed_s is not None:
        lines += [f"Whole study: {elapsed_s:.1f} s wall time"
                  + (f" with {workers} worker processes." if workers else "."), ""]
    all_metrics: dict[str, dict[str, dict[str, Any]]] = {}
    ordered = [k for k in runs if k not in extras] + [k for k in runs if k in extras]
    beyond_started = False
    for key in ordered:
        per_ctrl = runs[key]
        spec = extras.get(key)
        metrics, seed_display, seeds = _seeded_metrics(per_ctrl)
        all_metrics[key] = metrics
        first = next(iter(per_ctrl.values()))
        sc = first.scenario
        payload = float(sc.get("payload", 0.157))
        switch = sc.get("payload_switch")
        paper_payload = payload if spec is None and _is_paper_like(sc) else None
        display = {k: v[0] for k, v in _variants(spec).items() if k in metrics}
        base_names = dict(display)
        for k, (base, kind) in seed_display.items():
            display[k] = f"{base_names.get(base, base.upper())} ({kind})"
        if spec is not None and not beyond_started:
            beyond_started = True
            lines += ["# Beyond the paper", "",
                      ("Extra scenarios that make the adaptation work: the same table, ranking "
                       "and claim check as above, no published values to compare with."), ""]
        if spec is None:
            lines += [f"## {_heading(sc)}", ""]
        else:
            lines += [f"## {spec.title}", "", spec.description, ""]
            planned = spec.kwargs.get("payload_switch")
            if switch is not None and planned is not None and float(switch[0]) != planned[0]:
                lines += [(f"Shortened study: the switch happens at {float(switch[0]):.3g} s "
                           f"of {float(sc.get('duration', 0.0)):.3g} s."), ""]
        heavy = max(payload, switch[1]) if switch else payload
        floor = deflection_floor(heavy,
                                 target=sc.get("target", (math.pi / 4, math.pi / 6)),
                                 td=float(sc.get("td", 4.0)),
                                 duration=float(sc.get("duration", 8.0)))
        if floor is not None:
            lines += [(f"Deflection floor (quasi-static link-2 deflection needed to follow the "
                      f"reference{' with the heavier payload throughout' if switch else ''}): "
                      f"{floor:.3g} mm. Peak deflections below it are not reachable on this arm."),
                      ""]
        if seeds:
            lines += [(f"Seeds {', '.join(str(v) for v in seeds)}: each controller runs once "
                       "per seed (noise and identification record); the rows give the median "
                       "and the worst of each metric over the seeds (worst = largest error, "
                       "deflection, torque and settling time; stable and settled only if every "
                       "seed is)."), ""]
        lines += [
            ("| controller | stable | link-2 max error (mm) | Cartesian max / RMS (mm) | "
            "max error l1 / l2 (mm) | RMS error l1 / l2 (mrad) | final error l1 / l2 (mrad) "
            "| link-2 max deflection (mm) | peak torque j1 / j2 (N m) | deflection settling (s) "
            "| step median / p99 (µs) |"),
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, m in metrics.items():
            def ours_paper(metric: str, ours: Any, _name: str = name,
                           _payload: float | None = paper_payload) -> str:
                pv = None if _payload is None else _paper_value(_payload, _name, metric)
                return _fmt(ours) if pv is None else f"{_fmt(ours)} ({_fmt(pv)})"

            step = m["controller_step_us"]
            settle = m["deflection_settling_s"]
            lines.append(
                f"| {display.get(name, name.upper())} | {_fmt(m['stable'])} "
                f"| {ours_paper('max_link2_error_mm', m['max_link2_error_mm'])} "
                f"| {_fmt(m['max_cartesian_error_mm'])} / {_fmt(m['rms_cartesian_error_mm'])} "
                f"| {_fmt(m['max_tracking_error_mm'])} | {_fmt(m['rms_tracking_error_mrad'])} "
                f"| {_fmt(m['final_tracking_error_mrad'])} "
                f"| {ours_paper('max_tip_deflection_mm', m['max_tip_deflection_mm'])} "
                f"| {ours_paper('max_torque_nm', m['max_torque_nm'])} "
                f"| {'not settled' if settle is None else _fmt(settle)} "
                f"| {_fmt(step['median'])} / {_fmt(step['p99'])} |"
            )
        lines.append("")
        if paper_payload is not None:
            exp = PAPER_RESULTS["experiment"].get(paper_payload, {})
            if exp:
                lines += ["Paper's experiment at this payload (deflection / error, mm): "
                          + "; ".join(f"{n.upper()} {_fmt(v['max_tip_deflection_mm'])} / "
                                      f"{_fmt(v['max_link2_error_mm'])}"
                                      for n, v in exp.items()) + ".", ""]
        lines += _ranking_lines(metrics, display=display,
                                challengers=[k for k in display if not k.endswith("@worst")])
        lines.append("")
        for fkey, path in (figures or {}).get(key, {}).items():
            rel = os.path.relpath(path, out)
            lines.append(f"![{key} {fkey}]({rel})")
        lines.append("")
    lines += claim_check_lines(all_metrics, titles=_titles(runs, extras))
    lines += [
        "## Reading the numbers",
        "",
        ("- The paper's 0.01 mm deflection needs a stiffer arm than the Quanser set: compare "
        "controllers by ratios and rankings, and against the deflection floor "
        "(`docs/plant.md`, \"Deflection floor\")."),
        ("- Peak torques are after the runner's actuator clip; step times are wall-clock "
        "per-tick controller cost measured while worker processes share the machine."),
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    scenarios = {key: next(iter(runs[key].values())).scenario for key in ordered}
    (out / "results.json").write_text(
        json.dumps(json_ready({"scenarios": scenarios,
                               "results": {k: all_metrics[k] for k in ordered},
                               "extra_scenarios": list(extras)}),
                   indent=2, allow_nan=False),
        encoding="utf-8",
    )
    return path


def _scaled_switch(kwargs: dict[str, Any], duration: float) -> dict[str, Any]:
    """Scenario keywords with ``duration`` set; a shortened study scales the switch time."""
    kw = {**kwargs, "duration": duration}
    sw = kw.get("payload_switch")
    if sw is not None and duration < PAPER_DURATION:
        # shortened study: keep the switch's share of the run (4 s of 8 s -> half way)
        kw["payload_switch"] = (sw[0] * duration / PAPER_DURATION, sw[1])
    return kw


def _variants(spec: ExtraScenario | None) -> dict[str, tuple[str, str, dict[str, Any]]]:
    """Variant rows of a scenario: its own (extra scenarios) and :data:`COMMON_VARIANTS`."""
    return {**(spec.variants if spec is not None else {}), **COMMON_VARIANTS}


def study_jobs(
    controllers: Iterable[str] = DEFAULT_CONTROLLERS,
    *,
    duration: float = PAPER_DURATION,
    extra: bool = True,
) -> list[Job]:
    """The jobs of :func:`run_paper`: the paper's scenarios, then (``extra``) the extra ones.

    Parameters
    ----------
    controllers : iterable of str
        Registered controller names.
    duration : float
        Run length, s; below 8 s every payload-switch time is scaled by ``duration / 8``.
    extra : bool
        Include :data:`EXTRA_SCENARIOS` (with their variant rows for requested controllers).

    Returns
    -------
    list of Job
    """
    names = list(dict.fromkeys(controllers))
    jobs = []
    for key, kwargs in PAPER_SCENARIOS.items():
        kw = _scaled_switch(kwargs, duration)
        jobs += [Job(key, name, kw) for name in names]
        jobs += [Job(key, ctrl, kw, options=dict(opts), label=label)
                 for label, (_, ctrl, opts) in COMMON_VARIANTS.items() if ctrl in names]
    if extra:
        for key, spec in EXTRA_SCENARIOS.items():
            base_kw = _scaled_switch(spec.kwargs, duration)
            many = len(spec.seeds) > 1
            for seed in spec.seeds:
                if base_kw.get("sensors") is not None:
                    kw = {**base_kw, "sensors": dataclasses.replace(base_kw["sensors"], seed=seed)}
                else:
                    kw = {**base_kw, "seed": seed}
                tag = f"{SEED_TAG}{seed}" if many else ""
                jobs += [Job(key, name, kw, model_payload=spec.model_payload,
                             label=name + tag if tag else "")
                         for name in names]
                jobs += [Job(key, ctrl, kw, options=dict(opts), model_payload=spec.model_payload,
                             label=label + tag)
                         for label, (_, ctrl, opts) in _variants(spec).items() if ctrl in names]
    return jobs


def run_paper(
    out_dir: str | Path = "out/paper",
    *,
    controllers: Iterable[str] = DEFAULT_CONTROLLERS,
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = True,
    duration: float = PAPER_DURATION,
    save_runs: bool = False,
    stream: TextIO | None = None,
    extra: bool = True,
) -> Path:
    """Run the paper study and write report, figures, results.json (and, on request, runs).

    Parameters
    ----------
    out_dir : str or Path
        Output directory.
    controllers : iterable of str
        Registered controller names (see :mod:`tlfm_rs.controllers`).
    workers : int
        Worker processes of the local Dask cluster (2 on the reference 2-core machine; 1
        runs in this process).
    scheduler : str, optional
        Address of an existing Dask scheduler to run the jobs on instead.
    progress : bool
        Show a progress bar on ``stream`` (stderr).
    duration : float
        Run length, s (the paper: 8 s; shorter only for quick checks, in which case every
        payload-switch time is scaled by ``duration / 8``: the paper's 4 s switch moves half
        way, the 2 s one a quarter of the way).
    save_runs : bool
        Also write every run as ``runs/<scenario>_<row>.npz/.csv`` (default: only the report,
        its figures and ``results.json``).
    stream : TextIO, optional
        Progress stream (default stderr).
    extra : bool
        Also run the scenarios beyond the paper (:data:`EXTRA_SCENARIOS`), reported after the
        paper's three.

    Returns
    -------
    Path
        The ``report.md`` path.
    """
    from tlfm_rs.controllers import make_controller  # noqa: F401 - fail early on import errors

    jobs = study_jobs(controllers, duration=duration, extra=extra)
    start = time.perf_counter()
    bar = Progress(len(jobs), stream=stream, enabled=progress)
    out = Path(out_dir)
    extras = {k: v for k, v in EXTRA_SCENARIOS.items() if k in {j.scenario for j in jobs}}
    figures: dict[str, dict[str, Path]] = {}

    def draw(key: str, per_ctrl: dict[str, ScenarioResult]) -> None:
        """A finished scenario's figures (and runs), while the workers run the others."""
        spec = extras.get(key)
        if spec is None:
            sc = PAPER_SCENARIOS[key]
            numbers = PAPER_FIGURES.get(sc["payload"]) if "payload_switch" not in sc else None
            # the run's own settings, with units ("payload 0.157 kg -> 0.457 kg at 4 s")
            title = _scenario_label(next(iter(per_ctrl.values())).scenario)
        else:
            numbers = None
            title = spec.short
        labels = {k: v[0] for k, v in _variants(spec).items()}
        first_seed = f"{SEED_TAG}{spec.seeds[0]}" if spec is not None else ""
        shown = {name.partition(SEED_TAG)[0]: res for name, res in per_ctrl.items()
                 if SEED_TAG not in name or name.endswith(first_seed)}
        if first_seed and len(spec.seeds) > 1:  # type: ignore[union-attr]
            title += f", seed {spec.seeds[0]}"  # type: ignore[union-attr]
        figures[key] = comparison_figures(shown, out / "figures", key, title=title,
                                          figure_numbers=numbers, labels=labels)
        if save_runs:
            for name, res in per_ctrl.items():
                res.save(out / "runs" / f"{key}_{name}")

    runs = run_jobs(jobs, workers=workers, progress=bar, scheduler=scheduler, on_scenario=draw)
    return write_report(out, runs, figures=figures, elapsed_s=time.perf_counter() - start,
                        workers=workers, extra_scenarios=extras)
