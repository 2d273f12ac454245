"""The paper study: parallel scenario runs, comparison figures and the Markdown report.

:func:`run_paper` is what ``tlfm-rs paper`` does: the paper's scenario (eq. 62 reference, 8 s,
1 ms) at 0.157 kg and 0.457 kg and with an unannounced payload switch 0.157 → 0.457 kg at 4 s,
for every requested controller, in parallel worker processes; then PNG figures in the style of
the paper's Figs. 14-21 and ``report.md`` with our metrics beside the paper's published values
(:data:`PAPER_RESULTS`).
"""

from __future__ import annotations

import copy
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tlfm_rs.scenario import ScenarioResult, paper_reference, run_scenario

__all__ = [
    "PAPER_FIGURES",
    "PAPER_RESULTS",
    "PAPER_SCENARIOS",
    "Job",
    "Progress",
    "comparison_figures",
    "deflection_floor",
    "json_ready",
    "run_jobs",
    "run_paper",
    "write_report",
]

#: Values the paper publishes (Pradhan & Subudhi 2014, Section V-C/D simulation, Section VI
#: experiment; restated in DESIGN §6).  Keys: ``"simulation"`` / ``"experiment"`` → payload (kg)
#: → controller → metric, with the metric names of :meth:`ScenarioResult.metrics`:
#: ``max_tip_deflection_mm`` (link 2), ``max_tracking_error_mm`` (link 2 tip) and
#: ``max_torque_nm`` ([joint 1, joint 2]; the experiment section gives no torques).
PAPER_RESULTS: dict[str, dict[float, dict[str, dict[str, Any]]]] = {
    "simulation": {
        0.157: {
            "nampc": {"max_tip_deflection_mm": 0.01, "max_tracking_error_mm": 0.08,
                      "max_torque_nm": [0.32, 0.32]},
            "stc": {"max_tip_deflection_mm": 0.09, "max_tracking_error_mm": 0.21,
                    "max_torque_nm": [0.86, 0.9]},
            "nac": {"max_tip_deflection_mm": 0.12, "max_tracking_error_mm": 0.6,
                    "max_torque_nm": [1.03, 1.29]},
        },
        0.457: {
            "nampc": {"max_tip_deflection_mm": 0.01, "max_tracking_error_mm": 0.2,
                      "max_torque_nm": [0.4, 0.46]},
            "stc": {"max_tip_deflection_mm": 0.08, "max_tracking_error_mm": 0.7,
                    "max_torque_nm": [1.05, 1.6]},
            "nac": {"max_tip_deflection_mm": 0.16, "max_tracking_error_mm": 1.63,
                    "max_torque_nm": [1.26, 1.75]},
        },
    },
    "experiment": {
        0.157: {
            "nampc": {"max_tip_deflection_mm": 0.13, "max_tracking_error_mm": 0.11},
            "stc": {"max_tip_deflection_mm": 0.32, "max_tracking_error_mm": 0.25},
            "nac": {"max_tip_deflection_mm": 0.38, "max_tracking_error_mm": 0.66},
        },
        0.457: {
            "nampc": {"max_tip_deflection_mm": 0.3, "max_tracking_error_mm": 0.27},
            "stc": {"max_tip_deflection_mm": 0.45, "max_tracking_error_mm": 1.0},
            "nac": {"max_tip_deflection_mm": 0.55, "max_tracking_error_mm": 1.95},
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

_COLORS = {"nampc": "C0", "stc": "C1", "nac": "C2", "pd": "C3"}


# --------------------------------------------------------------------------------------------
# Parallel runs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """One closed-loop run: a scenario key, a controller name and run_scenario keywords."""

    scenario: str
    controller: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)  # controller factory options


_MODEL_CACHE: dict[tuple[Any, int, float], Any] = {}


def _shared_model(payload_hint: Any, seed: int, dt: float) -> Any:
    """The identified model for a scenario, identified once per process and copied per use."""
    from tlfm_rs.controllers import identify

    key = (payload_hint, seed, dt)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = identify(payload_hint=payload_hint, seed=seed, dt=dt)
    model = _MODEL_CACHE[key]
    if model is None:
        return None
    try:
        return copy.deepcopy(model)  # each controller adapts its own copy online
    except Exception:  # noqa: BLE001 - objects without deepcopy support: identify afresh
        return identify(payload_hint=payload_hint, seed=seed, dt=dt)


def _run_job(job: Job) -> tuple[Job, ScenarioResult, float]:
    """Build the controller and run the job (top level so worker processes can pickle it)."""
    from tlfm_rs.controllers import make_controller

    start = time.perf_counter()
    payload = job.kwargs.get("payload", 0.157)
    model = _shared_model(payload, int(job.kwargs.get("seed", 0)), float(job.kwargs.get("dt", 1e-3)))
    ctrl = make_controller(job.controller, payload_hint=payload, model=model, **job.options)
    result = run_scenario(ctrl, **job.kwargs)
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
    jobs: Sequence[Job], *, workers: int = 2, progress: Progress | None = None
) -> dict[str, dict[str, ScenarioResult]]:
    """Run jobs, in ``workers`` processes when more than one, and collect the results.

    Parameters
    ----------
    jobs : sequence of Job
    workers : int
        Worker processes (``1``: run in this process, in order).
    progress : Progress, optional
        Updated once per finished job.

    Returns
    -------
    dict
        ``{scenario key: {controller name: ScenarioResult}}`` in job order.
    """
    out: dict[str, dict[str, ScenarioResult]] = {}
    for job in jobs:
        out.setdefault(job.scenario, {})[job.controller] = None  # type: ignore[assignment]

    def _label(job: Job, elapsed: float) -> str:
        return f"{job.controller} / {job.scenario} ({elapsed:.1f} s)"

    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            _, res, elapsed = _run_job(job)
            out[job.scenario][job.controller] = res
            if progress is not None:
                progress.update(_label(job, elapsed))
        return out
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        futures = [pool.submit(_run_job, job) for job in jobs]
        for fut in as_completed(futures):
            job, res, elapsed = fut.result()
            out[job.scenario][job.controller] = res
            if progress is not None:
                progress.update(_label(job, elapsed))
    return out


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def comparison_figures(
    results: dict[str, ScenarioResult], out_dir: str | Path, tag: str, *,
    title: str = "", figure_numbers: dict[str, int] | None = None,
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
    for key, (ylabel, signal) in panels.items():
        fig = Figure(figsize=(7, 3.6), constrained_layout=True)
        ax = fig.subplots()
        for name, res in results.items():
            ax.plot(res.t, signal(res), lw=1.1, color=_COLORS.get(name), label=name.upper())
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        cite = ""
        if figure_numbers and key in figure_numbers:
            cite = f" (cf. paper Fig. {figure_numbers[key]})"
        ax.set_title(f"{ylabel.split(' (')[0]}{': ' + title if title else ''}{cite}",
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


def _ranking_lines(metrics: dict[str, dict[str, Any]]) -> list[str]:
    """Whether this run reproduces the paper's claim about NAMPC, stated plainly."""
    names = [n for n in ("nampc", "stc", "nac") if n in metrics]
    if len(names) < 3:
        return []
    m = metrics
    others = ("stc", "nac")
    err = all(m["nampc"]["max_tracking_error_mm"] < m[o]["max_tracking_error_mm"] for o in others)
    rms = all(a < b for o in others
              for a, b in zip(m["nampc"]["rms_tracking_error_mrad"], m[o]["rms_tracking_error_mrad"]))
    tq = all(max(m["nampc"]["max_torque_nm"]) <= max(m[o]["max_torque_nm"]) for o in others)
    order = sorted(names, key=lambda n: m[n]["max_tracking_error_mm"])
    yes_no = {True: "yes", False: "**no**"}
    return [
        f"- Ranking by link-2 max tracking error: {' < '.join(n.upper() for n in order)}.",
        (f"- NAMPC lower link-2 max error than STC and NAC: {yes_no[err]}; lower RMS error on "
        f"both links: {yes_no[rms]}; no more peak torque (larger joint peak): {yes_no[tq]}."),
        "- The paper's claim (all three) "
        + ("holds in this run." if err and rms and tq else "does **not** fully hold in this run."),
    ]


def write_report(
    out_dir: str | Path,
    runs: dict[str, dict[str, ScenarioResult]],
    *,
    figures: dict[str, dict[str, Path]] | None = None,
    elapsed_s: float | None = None,
    workers: int | None = None,
) -> Path:
    """Write ``report.md`` (and ``results.json``) for a set of scenario runs.

    Parameters
    ----------
    out_dir : str or Path
        Output directory (created).
    runs : dict
        ``{scenario key: {controller: ScenarioResult}}``.
    figures : dict, optional
        ``{scenario key: {figure key: path}}`` from :func:`comparison_figures`.
    elapsed_s : float, optional
        Wall time of the whole study, s.
    workers : int, optional
        Number of worker processes used.

    Returns
    -------
    Path
        The report path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# tlfm-rs: the paper study",
        "",
        ("Reproduction of Pradhan & Subudhi (2014), simulation section: quintic reference "
        "(eq. 62) to (π/4, π/6) rad in 4 s, 8 s runs, 1 ms tick, on the assumed-modes plant "
        "with the Quanser 2DSFL parameters. Our values come first in each cell, the paper's "
        "published simulation value (DESIGN §6) second where it gives one. Tracking error is "
        "e = reference − tip angle; metric definitions are in `docs/study.md`."),
        "",
    ]
    if elapsed_s is not None:
        lines += [f"Whole study: {elapsed_s:.1f} s wall time"
                  + (f" with {workers} worker processes." if workers else "."), ""]
    all_metrics: dict[str, dict[str, dict[str, Any]]] = {}
    for key, per_ctrl in runs.items():
        metrics = {name: res.metrics() for name, res in per_ctrl.items()}
        all_metrics[key] = metrics
        first = next(iter(per_ctrl.values()))
        sc = first.scenario
        payload = float(sc.get("payload", 0.157))
        switch = sc.get("payload_switch")
        paper_payload = payload if switch is None else None
        head = f"## Payload {payload} kg" if switch is None else (
            f"## Payload switch {payload} → {switch[1]} kg at {switch[0]} s (unannounced)")
        lines += [head, ""]
        floor = deflection_floor(max(payload, switch[1]) if switch else payload,
                                 target=sc.get("target", (math.pi / 4, math.pi / 6)),
                                 td=float(sc.get("td", 4.0)),
                                 duration=float(sc.get("duration", 8.0)))
        if floor is not None:
            lines += [(f"Deflection floor (quasi-static link-2 deflection needed to follow the "
                      f"reference{' with the heavier payload throughout' if switch else ''}): "
                      f"{floor:.3g} mm. Peak deflections below it are not reachable on this arm."),
                      ""]
        lines += [
            ("| controller | stable | link-2 max deflection (mm) | link-2 max error (mm) | "
            "max error l1 / l2 (mrad) | RMS error l1 / l2 (mrad) | final error l1 / l2 (mrad) "
            "| peak torque j1 / j2 (N m) | deflection settling (s) | step median / p99 (µs) |"),
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, m in metrics.items():
            def ours_paper(metric: str, ours: Any, _name: str = name,
                           _payload: float | None = paper_payload) -> str:
                pv = None if _payload is None else _paper_value(_payload, _name, metric)
                return _fmt(ours) if pv is None else f"{_fmt(ours)} ({_fmt(pv)})"

            step = m["controller_step_us"]
            lines.append(
                f"| {name.upper()} | {_fmt(m['stable'])} "
                f"| {ours_paper('max_tip_deflection_mm', m['max_tip_deflection_mm'])} "
                f"| {ours_paper('max_tracking_error_mm', m['max_tracking_error_mm'])} "
                f"| {_fmt(m['max_tracking_error_mrad'])} | {_fmt(m['rms_tracking_error_mrad'])} "
                f"| {_fmt(m['final_tracking_error_mrad'])} "
                f"| {ours_paper('max_torque_nm', m['max_torque_nm'])} "
                f"| {_fmt(m['deflection_settling_s'])} "
                f"| {_fmt(step['median'])} / {_fmt(step['p99'])} |"
            )
        lines.append("")
        if paper_payload is not None:
            exp = PAPER_RESULTS["experiment"].get(paper_payload, {})
            if exp:
                lines += ["Paper's experiment at this payload (deflection / error, mm): "
                          + "; ".join(f"{n.upper()} {_fmt(v['max_tip_deflection_mm'])} / "
                                      f"{_fmt(v['max_tracking_error_mm'])}"
                                      for n, v in exp.items()) + ".", ""]
        lines += _ranking_lines(metrics)
        lines.append("")
        for fkey, path in (figures or {}).get(key, {}).items():
            rel = os.path.relpath(path, out)
            lines.append(f"![{key} {fkey}]({rel})")
        lines.append("")
    lines += [
        "## Reading the numbers",
        "",
        ("- The paper's 0.01 mm deflection needs a stiffer arm than the Quanser set: compare "
        "controllers by ratios and rankings, and against the deflection floor (DESIGN §5)."),
        ("- Peak torques are after the runner's actuator clip; step times are wall-clock "
        "per-tick controller cost measured while worker processes share the machine."),
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    scenarios = {key: next(iter(per.values())).scenario for key, per in runs.items()}
    (out / "results.json").write_text(
        json.dumps(json_ready({"scenarios": scenarios, "results": all_metrics}), indent=2,
                   allow_nan=False),
        encoding="utf-8",
    )
    return path


def run_paper(
    out_dir: str | Path = "out/paper",
    *,
    controllers: Iterable[str] = ("nampc", "stc", "nac"),
    workers: int = 2,
    progress: bool = True,
    duration: float = 8.0,
    save_runs: bool = True,
    stream: TextIO | None = None,
) -> Path:
    """Run the paper study and write report, figures, results.json and per-run data.

    Parameters
    ----------
    out_dir : str or Path
        Output directory.
    controllers : iterable of str
        Registered controller names (see :mod:`tlfm_rs.controllers`).
    workers : int
        Worker processes (2 on the reference 2-core machine).
    progress : bool
        Show a progress bar on ``stream`` (stderr).
    duration : float
        Run length, s (the paper: 8 s; shorter only for quick checks, in which case the payload
        switch moves to ``duration/2`` if 4 s is later than that).
    save_runs : bool
        Also write every run as ``runs/<scenario>_<controller>.npz/.csv``.

    Returns
    -------
    Path
        The ``report.md`` path.
    """
    from tlfm_rs.controllers import make_controller  # noqa: F401 - fail early on import errors

    names = list(dict.fromkeys(controllers))
    jobs = []
    for key, kwargs in PAPER_SCENARIOS.items():
        kw = {**kwargs, "duration": duration}
        if kw.get("payload_switch") is not None and kw["payload_switch"][0] > duration / 2:
            # shortened study: switch half way, as the paper's 4 s of 8 s
            kw["payload_switch"] = (duration / 2, kw["payload_switch"][1])
        jobs += [Job(key, name, kw) for name in names]
    start = time.perf_counter()
    bar = Progress(len(jobs), stream=stream, enabled=progress)
    runs = run_jobs(jobs, workers=workers, progress=bar)
    out = Path(out_dir)
    figures: dict[str, dict[str, Path]] = {}
    for key, per_ctrl in runs.items():
        payload = PAPER_SCENARIOS[key]["payload"]
        numbers = PAPER_FIGURES.get(payload) if "payload_switch" not in PAPER_SCENARIOS[key] \
            else None
        figures[key] = comparison_figures(per_ctrl, out / "figures", key,
                                          title=key.replace("_", " "), figure_numbers=numbers)
        if save_runs:
            for name, res in per_ctrl.items():
                res.save(out / "runs" / f"{key}_{name}")
    return write_report(out, runs, figures=figures, elapsed_s=time.perf_counter() - start,
                        workers=workers)
