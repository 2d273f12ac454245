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

With ``checks=True`` (``tlfm-rs paper --checks``) the acceptance checks of NAMPC's default
(:mod:`tlfm_rs.report.checks`) run after the study and get their own section of the report.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TextIO

from tlfm_rs.report.checks import SEEDS as CHECK_SEEDS
from tlfm_rs.report.checks import CheckReport, run_checks
from tlfm_rs.report.figures import DEFAULT_CONTROLLER, comparison_figures
from tlfm_rs.report.jobs import (
    COMMON_VARIANTS,
    DEFAULT_CONTROLLERS,
    EXTRA_SCENARIOS,
    SEED_TAG,
    ExtraScenario,
    Job,
    Progress,
    _variants,
    run_jobs,
    study_jobs,
    with_model_options,
    with_presets,
)
from tlfm_rs.report.markdown import (
    CLAIM_METRICS,
    TIE_FACTOR,
    aggregate_metrics,
    claim_check_lines,
    claim_verdict,
    deflection_floor,
    json_ready,
    write_report,
)
from tlfm_rs.report.paper import PAPER_DURATION, PAPER_FIGURES, PAPER_RESULTS, PAPER_SCENARIOS
from tlfm_rs.scenario import ScenarioResult
from tlfm_rs.scenario.result import _scenario_label

__all__ = [
    "CHECK_SEEDS",
    "CLAIM_METRICS",
    "COMMON_VARIANTS",
    "DEFAULT_CONTROLLER",
    "DEFAULT_CONTROLLERS",
    "EXTRA_SCENARIOS",
    "PAPER_DURATION",
    "PAPER_FIGURES",
    "PAPER_RESULTS",
    "PAPER_SCENARIOS",
    "SEED_TAG",
    "TIE_FACTOR",
    "CheckReport",
    "ExtraScenario",
    "Job",
    "Progress",
    "aggregate_metrics",
    "claim_check_lines",
    "claim_verdict",
    "comparison_figures",
    "deflection_floor",
    "json_ready",
    "run_checks",
    "run_jobs",
    "run_paper",
    "study_jobs",
    "with_model_options",
    "with_presets",
    "write_report",
]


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
    checks: bool = False,
    check_seeds: Sequence[int] = CHECK_SEEDS,
    presets: str | os.PathLike[str] | None = None,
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
    checks : bool
        Also run the acceptance checks of NAMPC's default (:mod:`tlfm_rs.report.checks`:
        their own grid of 8 s runs of NAMPC and every baseline at its tuned preset, whatever
        ``controllers`` and ``duration`` are) after the study, and add their section to the
        report and ``"checks"`` to ``results.json``.
    check_seeds : sequence of int
        Seeds of the checks' noise scenarios (default 0, 1, 2).
    presets : str or path, optional
        A presets file (``tlfm-rs tune --out``) for every controller instead of the package's
        (rows that choose their own, such as the class-default STC, keep theirs).

    Returns
    -------
    Path
        The ``report.md`` path.
    """
    from tlfm_rs.controllers import make_controller  # noqa: F401 - fail early on import errors

    jobs = with_presets(study_jobs(controllers, duration=duration, extra=extra), presets)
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
    elapsed = time.perf_counter() - start
    found = None
    if checks:
        found = run_checks(seeds=check_seeds, workers=workers, scheduler=scheduler,
                           progress=progress, stream=stream, presets=presets)
    return write_report(out, runs, figures=figures, elapsed_s=elapsed,
                        workers=workers, extra_scenarios=extras, checks=found)
