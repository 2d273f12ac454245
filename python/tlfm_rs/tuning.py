"""One tuning procedure for every controller: Optuna TPE on scenarios kept apart from the report.

Every registered controller that can be tuned exposes its settings and their ranges as data
(``SEARCH_SPACE`` in its module, collected in :data:`SEARCH_SPACES`).  :func:`tune` searches
that space with Optuna's TPE sampler (seeded) for the same budget of trials whatever the
controller, on the four :data:`TUNING_SCENARIOS`, none of which is a scenario of the report
(``tlfm-rs paper``):

- ``payload_0.25``: 0.25 kg, target (0.6, 0.3) rad, move of 3 s;
- ``noise_0.25``: the same with 1e-4 rad white noise on the measured tip angles
  (``Sensors(noise=1e-4)``; the model is identified through the same sensors), judged by the
  mean over the noise realisations of :data:`NOISE_SEEDS` (one run per seed);
- ``switch_0.25_to_0.35``: the same move, the payload switched 0.25 → 0.35 kg at 1.5 s
  (mid-move, unannounced);
- ``rest_switch_0.25_to_0.35``: the same switch at 3.2 s, just after the move (at rest, as the
  paper's), early enough in the 6 s run for the growth test to see an oscillation it starts.

Each scenario's model is identified once (it does not depend on the controller's settings) and
every trial gets a fresh copy.  The objective of a trial (:func:`objective_value`) is the mean
over the scenarios of

``J = rms_cartesian_error_mm + EFFORT_WEIGHT · rms_torque_nm + UNSTABLE_PENALTY · (not stable)``

with ``rms_torque_nm = sqrt(mean(τ1² + τ2²))`` of the applied torque and ``stable`` the verdict
of :meth:`tlfm_rs.scenario.ScenarioResult.metrics`; a run that raises a library error counts
as ``FAILED_PENALTY``.  A controller may add a design check (``design_check``: PD and PD+FF
require a stable closed loop linearised about the target at 0-1 kg in steps of 0.1 kg); a
trial failing it scores ``UNSTABLE_PENALTY`` per scenario without running.  The first trials
of every study are the controller's class defaults and its current preset (``warm_start``),
so a tuned preset is never worse than either on the tuning objective.

The study lives in a file (Optuna journal storage), so an interrupted ``tlfm-rs tune`` resumes
where it stopped.  The best settings go to a presets file (the package's ``tuned.json`` by
default) with their provenance; :func:`tuned_options` reads them, and
:func:`tlfm_rs.controllers.make_controller` uses them as every controller's defaults.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Callable, TextIO

import numpy as np

from tlfm_rs.errors import SettingError, TlfmError
from tlfm_rs.sensors import Sensors

__all__ = [
    "DEFAULT_TRIALS",
    "EFFORT_WEIGHT",
    "FAILED_PENALTY",
    "NOISE_SEEDS",
    "PRESETS_PATH",
    "SEARCH_SPACES",
    "TUNING_SCENARIOS",
    "UNSTABLE_PENALTY",
    "objective_value",
    "options_from_params",
    "search_space",
    "tune",
    "tuned_options",
    "tuned_presets",
]

#: Trials per controller (the same budget for every controller).
DEFAULT_TRIALS = 60
#: Weight of the torque effort in the objective, mm per N m of RMS torque.
EFFORT_WEIGHT = 1.0
#: Added to a scenario's objective when its run is not stable, mm.
UNSTABLE_PENALTY = 100.0
#: A scenario's objective when its run raised a library error, mm.
FAILED_PENALTY = 1000.0
#: Seed of the TPE sampler.
SAMPLER_SEED = 0

#: The package's presets file.
PRESETS_PATH = Path(__file__).with_name("tuned.json")

_MOVE = {"target": (0.6, 0.3), "td": 3.0}

#: Tuning scenarios: key -> ``run_scenario`` keywords (``duration`` is set by :func:`tune`).
#: Disjoint from every scenario of the report (other payloads, target and move time).
TUNING_SCENARIOS: dict[str, dict[str, Any]] = {
    "payload_0.25": {"payload": 0.25, **_MOVE},
    "noise_0.25": {"payload": 0.25, **_MOVE, "sensors": Sensors(noise=(1e-4, 1e-4), seed=0)},
    "switch_0.25_to_0.35": {"payload": 0.25, **_MOVE, "payload_switch": (1.5, 0.35)},
    # at rest; a switch later than ~3.5 s leaves the growth test too little of a 6 s run
    "rest_switch_0.25_to_0.35": {"payload": 0.25, **_MOVE, "payload_switch": (3.2, 0.35)},
}

#: Noise realisations of a tuning scenario with non-ideal sensors: its objective is the mean of
#: one run per seed (the sensors' seed replaced), so a trial is not judged on one draw.
NOISE_SEEDS = (0, 1, 2)

#: Length of a tuning run, s (the move of 3 s and 3 s at rest, where a growing oscillation
#: shows; see the growth test of ``ScenarioResult.metrics``).
TUNING_DURATION = 6.0

#: Where each controller's ``SEARCH_SPACE`` (and optional ``design_check``) lives.
_SPACE_MODULES: dict[str, str] = {
    "pd": "tlfm_rs.controllers.pd:PD_SEARCH_SPACE",
    "pdff": "tlfm_rs.controllers.pd:PDFF_SEARCH_SPACE",
    "stc": "tlfm_rs.controllers.stc:SEARCH_SPACE",
    "nac": "tlfm_rs.controllers.nac:SEARCH_SPACE",
    "nampc": "tlfm_rs.controllers.nampc:SEARCH_SPACE",
}
_CHECKS: dict[str, str] = {
    "pd": "tlfm_rs.controllers.pd:design_check",
    "pdff": "tlfm_rs.controllers.pd:design_check",
}


def _load(path: str) -> Any:
    import importlib

    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


class _Spaces(Mapping):
    """Read-only view ``name -> search space`` that imports each controller module lazily."""

    def __getitem__(self, key: str) -> dict[str, tuple]:
        return dict(_load(_SPACE_MODULES[key]))

    def __iter__(self):
        return iter(_SPACE_MODULES)

    def __len__(self) -> int:
        return len(_SPACE_MODULES)


#: ``controller name -> {setting: (kind, low, high, scale, default)}``: ``kind`` is
#: ``"float"`` or ``"int"``, ``scale`` ``"log"`` or ``"linear"``, ``default`` the value of the
#: shipped default's trial.  A setting ``"name[i]"`` is element ``i`` of a per-link pair.
SEARCH_SPACES: Mapping[str, dict[str, tuple]] = _Spaces()


def search_space(name: str) -> dict[str, tuple]:
    """The search space of controller ``name`` (see :data:`SEARCH_SPACES`).

    Raises
    ------
    SettingError
        If the controller exposes none.
    """
    key = str(name).strip().lower()
    if key not in _SPACE_MODULES:
        raise SettingError(
            f"controller {name!r} has no search space (tunable: {', '.join(sorted(_SPACE_MODULES))})"
        )
    return dict(SEARCH_SPACES[key])


def options_from_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """Factory options from flat trial parameters: ``"kp[0]", "kp[1]"`` become ``kp=(…, …)``."""
    out: dict[str, Any] = {}
    pairs: dict[str, dict[int, Any]] = {}
    for key, value in params.items():
        base, bracket, rest = key.partition("[")
        v = int(value) if isinstance(value, (int, np.integer)) and not isinstance(value, bool) \
            else float(value)
        if bracket:
            pairs.setdefault(base, {})[int(rest.rstrip("]"))] = v
        else:
            out[key] = v
    for base, items in pairs.items():
        out[base] = tuple(items[i] for i in sorted(items))
    return out


def objective_value(metrics: Mapping[str, Any], rms_torque_nm: float) -> float:
    """A tuning scenario's objective (mm): Cartesian RMS + effort + penalty if unstable."""
    cart = float(metrics["rms_cartesian_error_mm"])
    if not math.isfinite(cart) or not math.isfinite(rms_torque_nm):
        return FAILED_PENALTY
    j = cart + EFFORT_WEIGHT * float(rms_torque_nm)
    if not metrics["stable"]:
        j += UNSTABLE_PENALTY
    return min(j, FAILED_PENALTY)


def _rms_torque(torque: np.ndarray) -> float:
    tau = np.asarray(torque, dtype=float)
    tau = tau[np.all(np.isfinite(tau), axis=1)]
    return float(np.sqrt(np.mean(np.sum(tau**2, axis=1)))) if tau.size else math.nan


_MODELS: dict[str, Any] = {}


def _scenario_model(spec: dict[str, Any]) -> Any:
    """A fresh copy of the identified model of ``spec``, identified once per process.

    The model does not depend on the controller's settings, so every trial of a study starts
    from the same identified model of its scenario.
    """
    from tlfm_rs.engine import model_key
    from tlfm_rs.provider import identify

    key = model_key(spec)
    if key not in _MODELS:
        _MODELS[key] = identify(**spec)
    model = _MODELS[key]
    return None if model is None else copy.deepcopy(model)


def _scenario_kwargs(duration: float) -> dict[str, dict[str, Any]]:
    return {k: {**v, "duration": float(duration)} for k, v in TUNING_SCENARIOS.items()}


def evaluate(
    name: str, options: Mapping[str, Any], *, duration: float = TUNING_DURATION,
    scenarios: Mapping[str, Mapping[str, Any]] | None = None,
    model_options: Mapping[str, Any] | None = None,
) -> tuple[float, dict[str, float]]:
    """Objective of controller ``name`` at factory ``options`` on the tuning scenarios.

    A scenario with non-ideal sensors runs once per seed of :data:`NOISE_SEEDS` (its model
    identified through those sensors each time); its objective is the mean of those runs.
    ``model_options``: identification keywords over the controller's own
    (:func:`tlfm_rs.controllers.model_options`), e.g. ``{"duration": 40.0}``.

    Returns
    -------
    (float, dict)
        The mean objective (mm) and the per-scenario values.
    """
    kw_all = scenarios if scenarios is not None else _scenario_kwargs(duration)
    check_path = _CHECKS.get(name)
    if check_path is not None and not _load(check_path)(dict(options)):
        rejected = {key: UNSTABLE_PENALTY for key in kw_all}
        return float(np.mean(list(rejected.values()))), rejected
    per: dict[str, float] = {}
    for key, kw in kw_all.items():
        sensors = kw.get("sensors")
        if isinstance(sensors, Sensors) and not sensors.is_ideal:
            draws = [dataclasses.replace(sensors, seed=seed) for seed in NOISE_SEEDS]
            per[key] = float(np.mean([_run_objective(key, name, {**kw, "sensors": d}, options,
                                                     model_options) for d in draws]))
        else:
            per[key] = _run_objective(key, name, kw, options, model_options)
    return float(np.mean(list(per.values()))), per


def _run_objective(key: str, name: str, kw: Mapping[str, Any], options: Mapping[str, Any],
                   model_options: Mapping[str, Any] | None = None) -> float:
    """One tuning run's objective (mm)."""
    from tlfm_rs.report.jobs import Job, _model_spec, _run_job

    job = Job(key, name, dict(kw), options={"preset": False, **options},
              model_options=dict(model_options or {}))
    try:
        _, res, _ = _run_job({"job": job}, _scenario_model(_model_spec(job)))
    except (TlfmError, np.linalg.LinAlgError, FloatingPointError, OverflowError):
        return FAILED_PENALTY
    return objective_value(res.metrics(), _rms_torque(res.torque))


def tune(
    name: str,
    *,
    trials: int = DEFAULT_TRIALS,
    storage: str | Path | None = None,
    out: str | Path | None = None,
    duration: float = TUNING_DURATION,
    progress: TextIO | None = None,
    note: str = "",
    evaluate_fn: Callable[..., tuple[float, dict[str, float]]] | None = None,
    scenarios: Mapping[str, Mapping[str, Any]] | None = None,
    warm_start: bool = True,
    model_options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Tune controller ``name`` on the tuning scenarios and store the best settings.

    A new study's first trials are the class defaults and (``warm_start``) the controller's
    current preset, so a re-tune never returns settings its objective ranks below the ones it
    replaces (after a change of the method, say).

    Parameters
    ----------
    name : str
        A controller with a search space (:data:`SEARCH_SPACES`).
    trials : int
        Total trial budget of the study (``≥ 1``); trials already in ``storage`` count, so a
        resumed study runs only the rest.
    storage : str or Path, optional
        The study's journal file (default ``tune-<name>.journal`` in the current directory).
    out : str or Path, optional
        Presets file to update with the result (default ``tuned.json`` in the current
        directory: tuning never edits an installed package; use the file with
        ``make_controller(name, preset=FILE)`` or ``--presets FILE``, or give the package's
        :data:`PRESETS_PATH` to change the shipped presets).
    duration : float
        Length of each tuning run, s (the move takes 3 s; shorter runs are for tests).
    progress : TextIO, optional
        Where to print one line per trial (default stderr; pass ``io.StringIO()`` to silence).
    note : str
        Free text stored with the provenance (e.g. why the runs were shortened).
    evaluate_fn : callable, optional
        Stand-in for :func:`evaluate` (tests).
    scenarios : mapping, optional
        Scenarios to tune on instead of :data:`TUNING_SCENARIOS`: key -> keywords of
        :func:`tlfm_rs.run_scenario` without ``duration`` (set by ``duration``).  They are
        stored in the provenance; comparing presets tuned on different sets is not comparing
        controllers by one procedure.
    warm_start : bool
        Also start from the current preset: ``out``'s entry for the controller if it has one,
        else the package's (skipped when the preset has a setting outside the search space).
    model_options : mapping, optional
        Identification keywords over the controller's own
        (:func:`tlfm_rs.controllers.model_options`), e.g. ``{"duration": 40.0}``: the
        scenarios' models are identified so (checked before any trial; recorded in the
        provenance).  Compare the result only with presets tuned on the same models.

    Returns
    -------
    dict
        The preset entry written: ``options``, ``objective_mm``, ``per_scenario_mm`` and the
        provenance.
    """
    try:
        import optuna
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend
    except ImportError:  # pragma: no cover - the optional extra is missing
        raise SettingError("tuning needs Optuna: pip install 'tlfm-rs[tune]'") from None
    from tlfm_rs import __version__
    from tlfm_rs.controllers import model_options as own_model_options
    from tlfm_rs.report.jobs import check_model_options

    key = str(name).strip().lower()
    space = search_space(key)
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise SettingError(f"trials must be an integer >= 1, got {trials!r}")
    chosen = _checked_scenarios(TUNING_SCENARIOS if scenarios is None else scenarios)
    last_switch = max((float(kw["payload_switch"][0]) for kw in chosen.values()
                       if kw.get("payload_switch") is not None), default=0.0)
    if not (isinstance(duration, (int, float)) and not isinstance(duration, bool)
            and math.isfinite(duration) and duration > 0 and duration >= last_switch):
        raise SettingError(f"duration must be positive and cover the last payload switch "
                           f"(at {last_switch:g} s), got {duration!r}")
    runs = {k: {**v, "duration": float(duration)} for k, v in chosen.items()}
    extra_model = check_model_options(key, model_options) if model_options else {}
    stream = sys.stderr if progress is None else progress
    path = Path(storage) if storage is not None else Path(f"tune-{key}.journal")
    path.parent.mkdir(parents=True, exist_ok=True)
    store = JournalStorage(JournalFileBackend(str(path)))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=SAMPLER_SEED)
    study = optuna.create_study(study_name=f"tlfm-rs-{key}", storage=store, sampler=sampler,
                                direction="minimize", load_if_exists=True)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    out_path = Path(out) if out is not None else Path("tuned.json")
    first = "the shipped default settings"
    if not study.trials:
        study.enqueue_trial({k: spec[4] for k, spec in space.items()})
        if warm_start:
            params, source = _current_preset_params(key, space, out_path)
            if params is not None:
                study.enqueue_trial(params)
            first += f", then {source}"
    evaluate_impl = evaluate if evaluate_fn is None else evaluate_fn
    start = time.perf_counter()
    todo = trials - len(done)

    def objective(trial: Any) -> float:
        params = {}
        for k, (kind, low, high, scale, _default) in space.items():
            if kind == "int":
                params[k] = trial.suggest_int(k, int(low), int(high), log=scale == "log")
            else:
                params[k] = trial.suggest_float(k, float(low), float(high), log=scale == "log")
        value, per = evaluate_impl(key, options_from_params(params), duration=duration,
                                   scenarios=runs, model_options=extra_model)
        trial.set_user_attr("per_scenario_mm", per)
        return value

    def report(study_: Any, trial: Any) -> None:
        n = len([t for t in study_.trials if t.state == optuna.trial.TrialState.COMPLETE])
        best = study_.best_value if n else float("nan")
        stream.write(f"tune {key}: trial {n}/{trials}  J = {trial.value:.4g} mm  "
                     f"best = {best:.4g} mm  ({time.perf_counter() - start:.0f} s)\n")
        stream.flush()

    if todo > 0:
        study.optimize(objective, n_trials=todo, callbacks=[report], catch=())
    best = study.best_trial
    completed = len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE])
    entry = {
        "options": options_from_params(best.params),
        "objective_mm": float(study.best_value),
        "per_scenario_mm": dict(best.user_attrs.get("per_scenario_mm", {})),
        "provenance": {
            "scenarios": {k: json.loads(json.dumps(v, default=_jsonable))
                          for k, v in runs.items()},
            "budget_trials": int(trials),
            "noise_seeds": list(NOISE_SEEDS),
            # what the controller's model is identified with (the record length among it)
            "model_options": {**own_model_options(key), **extra_model},
            "completed_trials": int(completed),
            "best_trial": int(best.number),
            "sampler": f"optuna TPESampler(seed={SAMPLER_SEED}), optuna {optuna.__version__}",
            "first_trial": first,
            "objective": ("mean over the scenarios of rms_cartesian_error_mm + "
                          f"{EFFORT_WEIGHT} * rms_torque_nm + {UNSTABLE_PENALTY} if not stable "
                          f"({FAILED_PENALTY} if the run fails)"),
            "search_space": {k: list(v) for k, v in space.items()},
            "package_version": __version__,
            "date": datetime.date.today().isoformat(),
            "note": note,
        },
    }
    _write_preset(out_path, key, entry)
    return entry


def _current_preset_params(key: str, space: Mapping[str, tuple[Any, ...]],
                           out: Path) -> tuple[dict[str, Any] | None, str]:
    """The controller's current preset as trial parameters of ``space`` (``None`` when it has
    none or a setting outside the space), and a description of where it came from."""
    try:
        entry, where = tuned_presets(out).get(key), f"the preset of {out.name}"
    except (OSError, ValueError, AttributeError):  # unreadable: tune writes a fresh one
        entry = None
    if not isinstance(entry, dict):
        entry, where = tuned_presets().get(key), "the shipped preset"
    if not isinstance(entry, dict) or not isinstance(entry.get("options"), dict):
        return None, "no current preset"
    options = entry["options"]
    params: dict[str, Any] = {}
    for k, (kind, low, high, _scale, _default) in space.items():
        base, bracket, rest = k.partition("[")
        value = options.get(base)
        if bracket:
            index = int(rest.rstrip("]"))
            value = value[index] if isinstance(value, (list, tuple)) and len(value) > index \
                else None
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not low <= value <= high or (kind == "int" and value != int(value)):
            return None, f"not {where} ({k} = {value!r} is outside the space)"
        params[k] = int(value) if kind == "int" else float(value)
    objective = entry.get("objective_mm")
    told = f" (J {objective:.4g} mm when it was tuned)" if isinstance(objective, float) else ""
    return params, f"{where}{told}"


def _checked_scenarios(scenarios: Any) -> dict[str, dict[str, Any]]:
    """``scenarios`` as a dict of dicts, each key a keyword of ``run_scenario``."""
    import inspect

    from tlfm_rs.scenario import run_scenario

    allowed = set(inspect.signature(run_scenario).parameters) - {"controller", "duration",
                                                                 "plant"}
    if not isinstance(scenarios, Mapping) or not scenarios:
        raise SettingError(f"scenarios must be a non-empty mapping of name -> run_scenario "
                           f"keywords, got {scenarios!r}")
    out: dict[str, dict[str, Any]] = {}
    for k, kw in scenarios.items():
        if not isinstance(k, str) or not k:
            raise SettingError(f"scenarios: each name must be a non-empty string, got {k!r}")
        if not isinstance(kw, Mapping):
            raise SettingError(f"scenarios[{k!r}] must be a mapping of run_scenario keywords, "
                               f"got {kw!r}")
        unknown = sorted(set(kw) - allowed)
        if unknown:
            raise SettingError(f"scenarios[{k!r}]: unknown keyword(s) {unknown} (allowed: "
                               f"{sorted(allowed)}; the duration is tune's)")
        out[k] = dict(kw)
    return out


def _jsonable(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return dataclasses.asdict(v)
    return list(v)


def _write_preset(path: Path, name: str, entry: dict[str, Any]) -> None:
    data = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    data[name] = entry
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    tmp.replace(path)


_PRESETS: list[dict[str, Any]] = []


def tuned_presets(path: str | Path | None = None) -> dict[str, Any]:
    """All tuned presets with their provenance (the package's ``tuned.json`` by default)."""
    if path is not None:
        p = Path(path)
        return json.loads(p.read_text(encoding="utf-8")) if p.exists() else {}
    if not _PRESETS:
        _PRESETS.append(json.loads(PRESETS_PATH.read_text(encoding="utf-8"))
                        if PRESETS_PATH.exists() else {})
    return copy.deepcopy(_PRESETS[0])


def tuned_options(name: str, path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Factory options of controller ``name``'s tuned preset (``{}`` when it has none).

    Per-link pairs come back as tuples.

    Parameters
    ----------
    name : str
        A registered controller.
    path : str or path-like, optional
        A presets file written by :func:`tune` (``out=``) instead of the package's; it must
        hold an entry for ``name``.

    Raises
    ------
    SettingError
        If ``path`` is not a readable presets file or has no entry for ``name``.
    """
    key = str(name).strip().lower()
    if path is None:
        entry = tuned_presets().get(key)
    else:
        p = Path(path)
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise SettingError(f"preset file {str(p)!r} is not a readable presets file: "
                               f"{exc}") from None
        entry = data.get(key) if isinstance(data, dict) else None
        if not isinstance(entry, dict) or not isinstance(entry.get("options"), dict):
            have = sorted(data) if isinstance(data, dict) else []
            raise SettingError(f"preset file {str(p)!r} has no preset for {key!r} "
                               f"(it has: {', '.join(have) or 'none'}); tune it with "
                               f"tlfm-rs tune {key} --out {p}")
    if not entry:
        return {}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in entry["options"].items()}
