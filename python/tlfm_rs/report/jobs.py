"""The study's jobs: the scenarios beyond the paper, one run per job, in parallel."""

from __future__ import annotations

import dataclasses
import inspect
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from tlfm_rs.errors import SettingError
from tlfm_rs.report.paper import PAPER_DURATION, PAPER_SCENARIOS
from tlfm_rs.scenario import ScenarioResult, run_scenario
from tlfm_rs.sensors import Sensors, resolve

#: The controllers of ``tlfm-rs compare`` and ``tlfm-rs paper`` by default: the paper's three
#: and the two practitioner's baselines (joint PD, PD + rigid inverse-dynamics feedforward).
DEFAULT_CONTROLLERS: tuple[str, ...] = ("nampc", "stc", "nac", "pd", "pdff")


#: Suffix of a row label run at one of several seeds (``"nampc@seed1"``).
SEED_TAG = "@seed"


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
#: beside it (they grow one there too, more slowly: docs/tuning.md), and the claim check counts
#: both.
COMMON_VARIANTS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "stc_untuned": ("STC (untuned class defaults)", "stc", {"preset": False}),
}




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
    model_options : dict
        Identification keywords over the controller's own
        (:func:`tlfm_rs.controllers.model_options`), e.g. ``{"duration": 80.0}``.
    """

    scenario: str
    controller: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)  # controller factory options
    model_payload: float | None = None
    label: str = ""
    model_options: dict[str, Any] = field(default_factory=dict)

    @property
    def row(self) -> str:
        """The result's row label: ``label`` or, when empty, the controller name."""
        return self.label or self.controller


def _model_spec(job: Job) -> dict[str, Any]:
    """Identification keywords of a job's shared model (one identification per distinct spec).

    The experiment measures through the job's sensors (``kwargs["sensors"]`` or the
    ``noise``/``seed`` shorthand), as the scenario does; the controller's identification
    settings (:func:`tlfm_rs.controllers.model_options`, with the job's ``model_options`` over
    them) are part of the spec.
    """
    from tlfm_rs.controllers import model_options

    payload = job.kwargs.get("payload", 0.157)
    model_payload = payload if job.model_payload is None else job.model_payload
    sensors = resolve(job.kwargs.get("sensors"), job.kwargs.get("noise", 0.0),
                      job.kwargs.get("seed", 0))
    meter = None if sensors.is_ideal else sensors
    return {"payload_hint": model_payload, "seed": sensors.seed,
            "dt": float(job.kwargs.get("dt", 1e-3)), "sensors": meter,
            **model_options(job.controller), **job.model_options}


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


def with_presets(jobs: Iterable[Job], presets: str | os.PathLike[str] | None) -> list[Job]:
    """``jobs`` with their controllers at the presets of file ``presets`` (written by
    ``tlfm-rs tune --out``) instead of the package's; a job whose options choose a preset
    (e.g. ``preset=False``, a class-default row) keeps its choice.  None: ``jobs`` unchanged."""
    if presets is None:
        return list(jobs)
    path = os.fspath(presets)
    return [j if "preset" in j.options else dataclasses.replace(
        j, options={"preset": path, **j.options}) for j in jobs]


def check_model_options(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` (identification keywords for controller ``name``'s model) as a dict.

    Raises
    ------
    SettingError
        On a non-mapping, or a keyword :func:`identify_model` does not take or the scenario
        decides (payload, seed, tick, sensors).
    """
    if not isinstance(options, Mapping):
        raise SettingError(f"model options of {name!r} must be a mapping of identify_model "
                           f"keywords, got {options!r}")
    from tlfm_rs.identification import identify_model

    accepted = set(inspect.signature(identify_model).parameters) - {"payload_hint", "seed", "dt",
                                                                    "sensors", "noise"}
    unknown = sorted(set(options) - accepted)
    if unknown:
        raise SettingError(f"model option {unknown[0]!r} of {name!r} is not an "
                           f"identification setting (settings: {', '.join(sorted(accepted))})")
    return dict(options)


def with_model_options(jobs: Iterable[Job],
                       model_options: Mapping[str, Mapping[str, Any]] | None) -> list[Job]:
    """``jobs`` with identification keywords over their controllers' own, by controller name
    (``{"nampc": {"duration": 80.0}}``); a controller not named keeps its model.

    Raises
    ------
    SettingError
        On a name that is no job's controller or a keyword :func:`identify_model` does not take.
    """
    jobs = list(jobs)
    if not model_options:
        return jobs
    names = {j.controller for j in jobs}
    for name, opts in model_options.items():
        if name not in names:
            raise SettingError(f"model options for {name!r}, which runs in no job "
                               f"(controllers: {', '.join(sorted(names))})")
        check_model_options(name, opts)
    return [dataclasses.replace(j, model_options={**j.model_options,
                                                  **model_options.get(j.controller, {})})
            for j in jobs]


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
