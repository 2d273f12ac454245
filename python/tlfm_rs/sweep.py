"""Robustness sweeps: a grid of scenarios as data, run on Dask, stored as Parquet.

A :class:`Grid` lists values per *axis*; its :meth:`Grid.jobs` is the Cartesian product, one
:class:`SweepJob` per combination.  Every job is plain data (controller name and factory
options, the scenario keywords of :func:`tlfm_rs.scenario.run_scenario`, the payload the shared
model is identified at) plus the package version and the controller's preset and defaults
(:func:`controller_defaults`), and its key is a stable hash of all of it: the same job has the
same key in every process, on every machine, in every re-run; a new package version, other
controller options, another preset or a changed default give new keys.

:func:`run_sweep` runs the jobs that are not yet in the output directory (see
:mod:`tlfm_rs.engine`: a LocalCluster with one worker process per core by default, or any Dask
cluster by address), writes one Parquet row per job as it finishes, and compacts the rows into
``results.parquet`` at the end.  A killed sweep keeps every finished row; running the same grid
again runs only the missing jobs.  :func:`write_summary` draws the robustness maps, box plots
and the ranking table (``summary.md``).

Axes
----
``controllers``
    Registered controller names.
``payload``, ``model_payload``, ``noise``, ``td``, ``duration``
    Numbers: the plant's payload at the start (kg, 0-10), the payload the shared model is
    identified at and the controllers are told (kg; ``None`` = the job's ``payload``; a
    different value is a model mismatch), the standard deviation of the tip-angle measurement
    noise (rad), the move time of the reference (s) and the run length (s).
``sensors``
    ``"white"`` (white Gaussian noise of ``noise`` rad std on both tip angles) or
    ``"quantized"`` (the same, then rounded to the 2^14-count encoder step ``2π/2^14`` rad of
    :meth:`tlfm_rs.Sensors.realistic`; with ``noise = 5e-5`` it is that preset).  The
    identification experiment of the job's model measures through the same sensors.
``payload_switch``
    ``None`` or ``(t_s, kg)``: an unannounced payload change.
``target``
    ``(rad, rad)`` final tip angles.
``seeds``
    Non-negative integers: the noise seed and the seed of the identification experiment.

Each axis is a list, or a string: ``"a,b,c"`` or the range ``"start:stop:num"`` (``num``
evenly spaced values from ``start`` to ``stop`` inclusive).  Pair axes take ``"x:y"`` entries,
``"a:b,c:d"``; ``payload_switch`` and ``model_payload`` also take ``none``.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tlfm_rs.engine import Task, TaskError, execute, stable_hash
from tlfm_rs.errors import SettingError

__all__ = [
    "AXES",
    "DEFAULT_METRIC",
    "SENSOR_MODELS",
    "Grid",
    "SweepJob",
    "controller_defaults",
    "load_results",
    "metric_names",
    "parse_axis",
    "run_job",
    "run_sweep",
    "sensors_of",
    "stored_keys",
    "write_summary",
]

#: Axes of a grid, in the order of the job expansion (controllers vary fastest).
AXES = ("payload", "payload_switch", "model_payload", "noise", "sensors", "target", "td",
        "duration", "seeds", "controllers")

#: Sensor models of the ``sensors`` axis (the ``noise`` axis sets their white noise).
SENSOR_MODELS = ("white", "quantized")

#: Metric of the maps and the ranking by default (link-2 tip tracking error, mm).
DEFAULT_METRIC = "max_link2_error_mm"

#: Largest payload (kg) a grid may hold (the plant's limit).
_MAX_PAYLOAD = 10.0

_RESULTS = "results.parquet"
_ROWS = "rows"

# columns that hold wall-clock measurements (excluded when comparing two datasets)
TIMING_COLUMNS = ("wall_s", "worker", "controller_step_us_median", "controller_step_us_p99")


# --------------------------------------------------------------------------------------------
# Axes
# --------------------------------------------------------------------------------------------


def _number(text: Any, axis: str) -> float:
    if isinstance(text, bool):
        raise SettingError(f"{axis}: not a number: {text!r}")
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise SettingError(f"{axis}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise SettingError(f"{axis}: not a finite number: {text!r}")
    return value


def _range(text: str, axis: str) -> list[float]:
    parts = text.split(":")
    start, stop = _number(parts[0], axis), _number(parts[1], axis)
    num_text = parts[2].strip()
    try:
        num = int(num_text)
    except ValueError:
        raise SettingError(f"{axis}: range count must be an integer, got {num_text!r}") from None
    if num < 1:
        raise SettingError(f"{axis}: range {text!r} needs num >= 1, got {num}")
    # 15 significant digits: 0:3e-4:4 gives exactly 1e-4, not 9.999999999999999e-05
    return [float(f"{v:.15g}") for v in np.linspace(start, stop, num)]


def _entries(value: Any, axis: str) -> list[Any]:
    """Split an axis value (string or sequence) into its entries."""
    if isinstance(value, str):
        if not value.strip():
            raise SettingError(f"{axis}: no values")
        items = [v.strip() for v in value.split(",")]
        if any(not v for v in items):
            raise SettingError(f"{axis}: empty entry in {value!r}")
        return items
    if value is None or isinstance(value, (int, float)):
        return [value]
    return list(value)


def parse_axis(axis: str, value: Any) -> list[Any]:
    """Values of ``axis`` from a list or a string (``"a,b"`` or ``"start:stop:num"``).

    Parameters
    ----------
    axis : str
        One of :data:`AXES`.
    value : str or sequence
        The axis values.

    Returns
    -------
    list
        Checked values: floats, ints (``seeds``), str (``controllers``), ``(float, float)``
        pairs or None (``payload_switch``, ``target``), float or None (``model_payload``).

    Raises
    ------
    SettingError
        On an unknown axis, an empty axis, a NaN or infinite value, a negative value where
        none is possible, a range with ``num < 1`` or a malformed entry; the message starts
        with the axis name.
    """
    if axis not in AXES:
        raise SettingError(f"unknown axis {axis!r} (axes: {', '.join(AXES)})")
    entries = _entries(value, axis)
    if not entries:
        raise SettingError(f"{axis}: no values")
    out: list[Any] = []
    if axis == "sensors":
        for e in entries:
            name = str(e).strip().lower()
            if name not in SENSOR_MODELS:
                raise SettingError(f"sensors: expected one of {', '.join(SENSOR_MODELS)}, "
                                   f"got {e!r}")
            out.append(name)
        return list(dict.fromkeys(out))
    if axis == "controllers":
        for e in entries:
            name = str(e).strip().lower()
            if not name:
                raise SettingError("controllers: empty name")
            out.append(name)
        return list(dict.fromkeys(out))
    if axis in ("payload_switch", "target"):
        for e in entries:
            if e is None or (isinstance(e, str) and e.lower() == "none"):
                if axis == "target":
                    raise SettingError("target: entries are RAD:RAD pairs, got none")
                out.append(None)
                continue
            pair = e.split(":") if isinstance(e, str) else list(e)
            if len(pair) != 2:
                form = "T:KG" if axis == "payload_switch" else "RAD:RAD"
                raise SettingError(f"{axis}: entries are {form} pairs, got {e!r}")
            a, b = _number(pair[0], axis), _number(pair[1], axis)
            if axis == "payload_switch":
                if a < 0 or b < 0:
                    raise SettingError(f"{axis}: time and mass must be >= 0, got {e!r}")
                if b > _MAX_PAYLOAD:
                    raise SettingError(f"{axis}: payload {b:g} kg is outside 0-{_MAX_PAYLOAD:g} kg")
            out.append((a, b))
        return out
    # scalar axes: a list of numbers, or one start:stop:num range
    values: list[Any] = []
    for e in entries:
        if isinstance(e, str) and e.count(":") == 2:
            values += _range(e, axis)
        elif isinstance(e, str) and ":" in e:
            raise SettingError(f"{axis}: expected a number or start:stop:num, got {e!r}")
        elif axis == "model_payload" and (
            e is None or (isinstance(e, str) and e.lower() in ("none", "same"))
        ):
            values.append(None)
        else:
            values.append(_number(e, axis))
    for v in values:
        if v is None:
            continue
        if axis in ("td", "duration") and v <= 0:
            raise SettingError(f"{axis}: values must be > 0, got {v:g}")
        if v < 0:
            raise SettingError(f"{axis}: values must be >= 0, got {v:g}")
        if axis in ("payload", "model_payload") and v > _MAX_PAYLOAD:
            raise SettingError(f"{axis}: payload {v:g} kg is outside 0-{_MAX_PAYLOAD:g} kg")
    if axis == "seeds":
        seeds = []
        for v in values:
            if v != int(v):
                raise SettingError(f"seeds: values must be integers, got {v:g}")
            seeds.append(int(v))
        return list(dict.fromkeys(seeds))
    return list(dict.fromkeys(values))


# --------------------------------------------------------------------------------------------
# Grid and jobs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepJob:
    """One run of a sweep: plain data only (workers build the controller and plant from it).

    Attributes
    ----------
    spec : dict
        ``controller``, ``options`` (factory options), ``payload``, ``payload_switch``
        (``[t_s, kg]`` or None), ``model_payload`` (kg), ``noise``, ``sensors`` (a
        :data:`SENSOR_MODELS` name), ``seed``, ``target``,
        ``td``, ``duration``, ``dt``, ``version`` (the package version) and, for a
        controller with its own identification settings
        (:func:`tlfm_rs.controllers.model_options`), ``identification``.
    key : str
        ``"job-"`` + stable hash of ``spec``.
    """

    spec: dict[str, Any]
    key: str

    @property
    def model_spec(self) -> dict[str, Any]:
        """Keywords of the identification of the job's shared model: through the job's
        sensors, with the controller's identification settings."""
        from tlfm_rs.controllers import model_options

        s = self.spec
        sensors = sensors_of(s)
        return {"payload_hint": s["model_payload"], "seed": s["seed"], "dt": s["dt"],
                "sensors": None if sensors.is_ideal else sensors,
                **model_options(s["controller"])}


def sensors_of(spec: dict[str, Any]) -> Any:
    """The :class:`tlfm_rs.Sensors` of a job specification."""
    from tlfm_rs.sensors import Sensors

    noise, seed = spec["noise"], spec["seed"]
    if spec.get("sensors", "white") == "quantized":
        step = Sensors.realistic().quantization
        return Sensors(noise=(noise, noise), quantization=step, seed=seed)
    return Sensors.from_noise(noise, seed)


def _plain(value: Any) -> bool:
    """True if ``value`` is plain data (what a key may hash)."""
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def _built_by(factory: Any) -> tuple[Any, Any]:
    """(the function behind a registry factory, the class it builds or None).

    A lazy factory (:func:`tlfm_rs.controllers.lazy`) is resolved to its target; the class is
    the target's return annotation when that names a class of its module."""
    import importlib

    path = getattr(factory, "target_path", None)
    if path:
        module, _, attr = path.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    annotation = getattr(factory, "__annotations__", {}).get("return")
    if isinstance(annotation, str):
        annotation = getattr(factory, "__globals__", {}).get(annotation)
    return factory, annotation if isinstance(annotation, type) else None


def _keyword_defaults(fn: Any) -> dict[str, Any]:
    import inspect

    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return {}
    return {p.name: p.default for p in params
            if p.default is not inspect.Parameter.empty and _plain(p.default)}


def _module_constants(module_name: str) -> dict[str, Any]:
    """Upper-case plain-data constants of a module (search spaces excepted: only the tuner
    reads them)."""
    import re
    import sys

    module = sys.modules.get(module_name)
    if module is None:
        return {}
    return {k: v for k, v in sorted(vars(module).items())
            if re.fullmatch(r"[A-Z][A-Z0-9_]*", k) and not k.endswith("SEARCH_SPACE")
            and not isinstance(v, type) and _plain(v)}


def controller_defaults(name: str) -> dict[str, Any]:
    """What controller ``name`` runs with besides a job's options, as plain data.

    Part of every job's specification, so its key changes when any of it changes:

    ``preset``
        The tuned preset (:func:`tlfm_rs.tuning.tuned_options`): the options a job starts
        from (the job's own options override them).  The worker builds the controller from
        this copy, so the preset that was hashed is the preset that runs.
    ``defaults``
        The keyword defaults of the registered factory and of the class it builds (its return
        annotation), and the upper-case plain-data constants of that class's module (e.g.
        NAMPC's ``DEFAULT_SETTINGS``, ``HORIZON_S``, ``NOISE_WINDOW``; search spaces
        excepted).
    ``identification``
        The keyword defaults of the registered identification step (model structure, orders,
        record length, ...), beside the controller's own identification settings.

    Parameters
    ----------
    name : str
        A registered controller name.

    Raises
    ------
    SettingError
        If no controller is registered under ``name``.
    """
    from tlfm_rs import controllers, tuning

    key = str(name).strip().lower()
    factory = controllers.CONTROLLERS.get(key)
    if factory is None:
        raise SettingError(f"unknown controller {name!r} "
                           f"(available: {', '.join(controllers.available())})")
    fn, cls = _built_by(factory)
    defaults = _keyword_defaults(fn)
    if cls is not None:
        defaults.update(_keyword_defaults(cls))
        defaults.update(_module_constants(cls.__module__))
    else:
        defaults.update(_module_constants(getattr(fn, "__module__", "")))
    provider = controllers._model_provider[0]
    identification = {} if provider is None else _keyword_defaults(_built_by(provider)[0])
    return _canonical({"preset": tuning.tuned_options(key), "defaults": defaults,
                       "identification": identification})


def _canonical(obj: Any) -> Any:
    """Plain JSON types (tuples become lists), as the spec travels and is hashed."""
    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def job_spec(
    controller: str,
    *,
    options: dict[str, Any] | None = None,
    payload: float = 0.157,
    payload_switch: Sequence[float] | None = None,
    model_payload: float | None = None,
    noise: float = 0.0,
    sensors: str = "white",
    seed: int = 0,
    target: Sequence[float] = (math.pi / 4, math.pi / 6),
    td: float = 4.0,
    duration: float = 8.0,
    dt: float = 1e-3,
    defaults: dict[str, Any] | None = None,
) -> SweepJob:
    """One job from its settings (``model_payload=None``: the job's ``payload``).

    ``defaults`` is :func:`controller_defaults` of ``controller`` (computed when None; a grid
    computes it once per controller)."""
    from tlfm_rs import __version__
    from tlfm_rs.controllers import model_options

    spec = {
        "controller": str(controller),
        "options": json.loads(json.dumps(options or {}, sort_keys=True)),
        "payload": float(payload),
        "payload_switch": None if payload_switch is None else [float(v) for v in payload_switch],
        "model_payload": float(payload if model_payload is None else model_payload),
        "noise": float(noise),
        "sensors": str(sensors),
        "seed": int(seed),
        "target": [float(v) for v in target],
        "td": float(td),
        "duration": float(duration),
        "dt": float(dt),
        "version": str(__version__),
        # the tuned preset, the factory's defaults and the identification defaults
        "controller_defaults": controller_defaults(controller) if defaults is None else defaults,
    }
    identification = model_options(controller)
    if identification:  # the controller's model settings are part of what the job runs
        spec["identification"] = json.loads(json.dumps(identification, sort_keys=True,
                                                       default=str))
    return SweepJob(spec=spec, key="job-" + stable_hash(spec))


@dataclass(frozen=True)
class Grid:
    """A sweep as data: the values of every axis (see the module docstring).

    Attributes
    ----------
    controllers : tuple of str
    payload, noise, td, duration : tuple of float
    sensors : tuple of str
    payload_switch : tuple of (float, float) or None
    model_payload : tuple of float or None
    target : tuple of (float, float)
    seeds : tuple of int
    options : dict
        Factory options per controller name (e.g. ``{"nampc": {"horizon": 20}}``); part of
        every job's key.
    dt : float
        Control tick (s).
    """

    controllers: tuple[str, ...] = ("nampc", "stc", "nac")
    payload: tuple[float, ...] = (0.157,)
    payload_switch: tuple[tuple[float, float] | None, ...] = (None,)
    model_payload: tuple[float | None, ...] = (None,)
    noise: tuple[float, ...] = (0.0,)
    sensors: tuple[str, ...] = ("white",)
    target: tuple[tuple[float, float], ...] = ((math.pi / 4, math.pi / 6),)
    td: tuple[float, ...] = (4.0,)
    duration: tuple[float, ...] = (8.0,)
    seeds: tuple[int, ...] = (0,)
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    dt: float = 1e-3

    @classmethod
    def from_axes(cls, *, options: dict[str, dict[str, Any]] | None = None, dt: float = 1e-3,
                  **axes: Any) -> Grid:
        """A grid from axis values (lists or strings, see :func:`parse_axis`); the others
        keep their defaults.  Checks every job (e.g. a switch after the end of a run)."""
        values = {name: tuple(parse_axis(name, v)) for name, v in axes.items()}
        grid = cls(**values, options=dict(options or {}), dt=float(dt))
        grid.check()
        return grid

    def check(self) -> None:
        """Raise SettingError if a combination of axis values is impossible."""
        from tlfm_rs.controllers import available

        for name in AXES:
            if not getattr(self, name):
                raise SettingError(f"{name}: no values")
        unknown = [c for c in self.controllers if c not in available()]
        if unknown:
            raise SettingError(f"controllers: unknown controller {unknown[0]!r} "
                               f"(available: {', '.join(available())})")
        if not (math.isfinite(self.dt) and 0 < self.dt <= 0.1):
            raise SettingError(f"dt must be in (0, 0.1] s, got {self.dt!r}")
        shortest = min(self.duration)
        if shortest < self.dt:
            raise SettingError(f"duration: {shortest:g} s is shorter than one tick ({self.dt} s)")
        switches = [sw[0] for sw in self.payload_switch if sw is not None]
        if switches and max(switches) > shortest:
            raise SettingError(f"payload_switch: time {max(switches):g} s is after the end of "
                               f"the shortest run ({shortest:g} s)")

    def axes(self) -> dict[str, list[Any]]:
        """Axis name -> values."""
        return {name: list(getattr(self, name)) for name in AXES}

    def jobs(self) -> list[SweepJob]:
        """The Cartesian product of the axes, one job per combination (stable order)."""
        out = []
        defaults = {c: controller_defaults(c) for c in self.controllers}
        for payload in self.payload:
            for switch in self.payload_switch:
                for model_payload in self.model_payload:
                    for noise in self.noise:
                        for sensors in self.sensors:
                            for target in self.target:
                                for td in self.td:
                                    for duration in self.duration:
                                        for seed in self.seeds:
                                            out += [
                                                job_spec(
                                                    ctrl, options=self.options.get(ctrl, {}),
                                                    payload=payload, payload_switch=switch,
                                                    model_payload=model_payload, noise=noise,
                                                    sensors=sensors, seed=seed,
                                                    target=target, td=td, duration=duration,
                                                    dt=self.dt, defaults=defaults[ctrl])
                                                for ctrl in self.controllers
                                            ]
        return out

    def to_json(self) -> dict[str, Any]:
        """Plain-data form (written to ``grid.json`` beside the results)."""
        return {**self.axes(), "options": self.options, "dt": self.dt}


# --------------------------------------------------------------------------------------------
# One job (runs on a worker)
# --------------------------------------------------------------------------------------------


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}_{k}" if prefix else str(k), v, out)
    elif isinstance(value, (list, tuple)) and value and all(
        isinstance(v, (int, float, bool, np.number, np.bool_)) or v is None for v in value
    ):
        for i, v in enumerate(value):
            out[f"{prefix}_{i + 1}"] = _scalar(v)
    else:
        out[prefix] = _scalar(value)


def _scalar(v: Any) -> Any:
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, np.number):
        return v.item()
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def _spec_columns(job_key: str, spec: dict[str, Any]) -> dict[str, Any]:
    sw = spec["payload_switch"]
    return {
        "key": job_key,
        "controller": spec["controller"],
        "options": json.dumps(spec["options"], sort_keys=True),
        "payload": spec["payload"],
        "switch_time": float("nan") if sw is None else sw[0],
        "switch_kg": float("nan") if sw is None else sw[1],
        "model_payload": spec["model_payload"],
        "noise": spec["noise"],
        "sensors": spec["sensors"],
        "seed": spec["seed"],
        "target_1": spec["target"][0],
        "target_2": spec["target"][1],
        "td": spec["td"],
        "duration": spec["duration"],
        "dt": spec["dt"],
        "version": spec["version"],
    }


def run_job(spec: dict[str, Any], model: Any) -> dict[str, Any]:
    """Run one sweep job from its specification; returns its row (plain columns).

    The row holds every specification field, every metric of
    :meth:`tlfm_rs.scenario.ScenarioResult.metrics` (lists and dicts flattened to ``name_1``,
    ``name_2``, ``name_sub`` columns), ``stopped_at`` (s, NaN for a complete run), ``wall_s``
    (s, building the controller and the run), ``worker`` (host:pid) and ``error`` (None).
    """
    from tlfm_rs.controllers import make_controller
    from tlfm_rs.scenario import run_scenario

    start = time.perf_counter()
    # the preset of the job's key (not whatever presets file this worker has), then the options
    preset = spec.get("controller_defaults", {}).get("preset", {})
    options = {**{k: tuple(v) if isinstance(v, list) else v for k, v in preset.items()},
               **spec["options"]}
    ctrl = make_controller(spec["controller"], payload_hint=spec["model_payload"], model=model,
                           preset=False, **options)
    sw = spec["payload_switch"]
    result = run_scenario(ctrl, payload=spec["payload"], target=tuple(spec["target"]),
                          td=spec["td"], duration=spec["duration"],
                          payload_switch=None if sw is None else (sw[0], sw[1]),
                          sensors=sensors_of(spec), dt=spec["dt"])
    row: dict[str, Any] = {}
    _flatten("", result.metrics(), row)
    row["stopped_at"] = float("nan") if result.stopped_at is None else float(result.stopped_at)
    row["wall_s"] = time.perf_counter() - start
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["error"] = None
    return row


def metric_names() -> list[str]:
    """Numeric result columns of the metrics (what ``--metric`` may name), in row order."""
    from tlfm_rs.scenario import ScenarioResult

    n = 5
    t = np.arange(n) * 1e-3
    z = np.zeros((n, 2))
    res = ScenarioResult(t=t, tip_angle=z, reference=z + 1e-3, torque=z, tip_deflection=z,
                         step_time_ns=np.zeros(n, dtype=np.int64))
    row: dict[str, Any] = {}
    _flatten("", res.metrics(), row)
    return [k for k, v in row.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)]


# --------------------------------------------------------------------------------------------
# Storage
# --------------------------------------------------------------------------------------------


class _RowLog:
    """Append-only log of the rows this process stores: ``rows/rows-<host>-<pid>-<ns>.jsonl``,
    one JSON object per line.

    Each row is written with one ``write`` and flushed before :meth:`write` returns, so it is
    in the operating system's hands as soon as its job is reported: a sweep killed at any
    moment (SIGKILL, Ctrl-C) loses no finished row.  A kill during the write itself leaves at
    most one unterminated last line, which readers skip (that job is run again on resume).
    Floats round-trip exactly (``repr``), NaN and infinities included.
    """

    def __init__(self, out: Path) -> None:
        self.dir = out / _ROWS
        self.path = self.dir / f"rows-{socket.gethostname()}-{os.getpid()}-{time.time_ns()}.jsonl"
        self._fh: Any = None

    def write(self, row: dict[str, Any]) -> None:
        line = json.dumps(row, separators=(",", ":"), allow_nan=True) + "\n"
        if self._fh is None:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._fh.write(line)
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _logged_rows(path: Path) -> list[dict[str, Any]]:
    """The complete lines of one row log (an unterminated last line is skipped)."""
    rows = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if not line.endswith("\n"):
                break  # cut by a kill during the write: that row was never stored
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    return rows


def _table(rows: list[dict[str, Any]]) -> Any:
    """A pyarrow Table of ``rows`` with the union of their columns (first-seen order)."""
    import pyarrow as pa

    names = list(dict.fromkeys(k for r in rows for k in r))
    return pa.table({k: pa.array([r.get(k) for r in rows]) for k in names})


def _concat(tables: list[Any]) -> Any:
    import pyarrow as pa

    if not tables:
        return pa.table({"key": pa.array([], pa.string())})
    return pa.concat_tables(tables, promote_options="permissive")


def _stored_files(out: Path) -> tuple[list[Path], list[Path]]:
    """Row logs and single-row Parquet files (written before the logs) not yet compacted."""
    rows_dir = out / _ROWS
    if not rows_dir.is_dir():
        return [], []
    return sorted(rows_dir.glob("rows-*.jsonl")), sorted(rows_dir.glob("job-*.parquet"))


def _load(out: Path) -> tuple[Any, list[Path]]:
    import pyarrow.parquet as pq

    tables = []
    if (out / _RESULTS).exists():
        tables.append(pq.read_table(out / _RESULTS))
    logs, singles = _stored_files(out)
    tables += [pq.read_table(p) for p in singles]
    logged = [r for p in logs for r in _logged_rows(p)]
    if logged:
        tables.append(_table(logged))
    table = _concat(tables)
    keys = table.column("key").to_pylist()
    seen: set[str] = set()
    keep = []
    for i, k in enumerate(keys):
        if k not in seen:
            seen.add(k)
            keep.append(i)
    return (table.take(keep) if len(keep) != len(keys) else table), logs + singles


def load_results(out_dir: str | os.PathLike[str]) -> Any:
    """All rows of a sweep directory (compacted and not yet compacted) as a pyarrow Table,
    one row per key (the first one found)."""
    return _load(Path(out_dir))[0]


def stored_keys(out_dir: str | os.PathLike[str]) -> list[str]:
    """Keys of the rows stored in a sweep directory so far (e.g. while a sweep runs)."""
    return load_results(out_dir).column("key").to_pylist()


def _compact(out: Path, order: Sequence[str]) -> Any:
    """Merge every row into ``results.parquet`` (grid order first), drop the merged row logs."""
    import pyarrow.parquet as pq

    table, merged = _load(out)
    keys = table.column("key").to_pylist()
    rank = {k: i for i, k in enumerate(order)}
    idx = sorted(range(len(keys)), key=lambda i: (rank.get(keys[i], len(rank)), keys[i]))
    table = table.take(idx)
    tmp = out / f".{_RESULTS}.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, out / _RESULTS)
    for p in merged:  # only what was read: a log another process is writing stays
        p.unlink(missing_ok=True)
    return table


# --------------------------------------------------------------------------------------------
# Sweep
# --------------------------------------------------------------------------------------------


def _error_row(err: TaskError) -> dict[str, Any]:
    return {"stable": False, "wall_s": err.wall_s, "worker": None, "error": err.error}


def run_sweep(
    grid: Grid | Sequence[SweepJob],
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    progress: bool = True,
    retry_errors: bool = False,
    max_jobs: int | None = None,
) -> dict[str, Any]:
    """Run every job of ``grid`` not yet in ``out_dir`` and store one row per job.

    Parameters
    ----------
    grid : Grid or sequence of SweepJob
        The jobs.
    out_dir : path-like
        Sweep directory: ``results.parquet`` (every row), ``rows/`` (rows written since the
        last compaction), ``grid.json``.  Created if needed.
    workers, scheduler, client, progress
        Where and how to run, see :func:`tlfm_rs.engine.execute` (``workers=0``: in this
        process, without Dask).
    retry_errors : bool
        Also re-run jobs whose stored row is an error.
    max_jobs : int, optional
        Run at most this many of the missing jobs (the rest stay missing; a later call
        resumes).

    Returns
    -------
    dict
        ``jobs`` (in the grid), ``skipped`` (already stored), ``ran``, ``errors`` (rows with
        an error, all stored), ``unstable`` (stored rows with ``stable`` False), ``models``
        (identifications), ``workers``, ``wall_s``, ``out``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = list({j.key: j for j in (grid.jobs() if isinstance(grid, Grid) else grid)}.values())
    if isinstance(grid, Grid):
        (out / "grid.json").write_text(json.dumps(grid.to_json(), indent=2) + "\n")
    done_table = load_results(out)
    done: set[str] = set()
    if done_table.num_rows:
        keys = done_table.column("key").to_pylist()
        errs = (done_table.column("error").to_pylist() if "error" in done_table.column_names
                else [None] * len(keys))
        done = {k for k, e in zip(keys, errs) if not (retry_errors and e)}
    pending = [j for j in jobs if j.key not in done]
    if max_jobs is not None:
        pending = pending[: max(int(max_jobs), 0)]
    if retry_errors and pending:  # compact first, then drop the old error rows
        _compact(out, [j.key for j in jobs])
        _drop_keys(out, {j.key for j in pending})

    by_key = {j.key: j for j in pending}
    log = _RowLog(out)

    def on_result(task: Task, result: Any) -> None:
        job = by_key[task.key]
        row = _error_row(result) if isinstance(result, TaskError) else dict(result)
        log.write({**_spec_columns(job.key, job.spec), **row})

    tasks = [Task(key=j.key, fn=run_job, spec=j.spec, model_spec=j.model_spec)
             for j in pending]
    try:
        stats = execute(tasks, on_result, workers=workers, scheduler=scheduler, client=client,
                        progress=progress, desc="sweep")
    finally:
        log.close()
    table = _compact(out, [j.key for j in jobs])
    keys = {j.key for j in jobs}
    rows = [r for r in table.select(_present(table, ["key", "stable", "error"])).to_pylist()
            if r["key"] in keys]
    return {
        "jobs": len(jobs),
        "skipped": len(jobs) - len(pending),
        "ran": len(pending),
        "stored": len(rows),
        "errors": sum(1 for r in rows if r.get("error")),
        "unstable": sum(1 for r in rows if not r.get("stable")),
        "models": stats["models"],
        "workers": stats["workers"],
        "wall_s": stats["wall_s"],
        "out": str(out),
    }


def _present(table: Any, names: Iterable[str]) -> list[str]:
    return [n for n in names if n in table.column_names]


def _drop_keys(out: Path, keys: set[str]) -> None:
    import pyarrow.parquet as pq

    path = out / _RESULTS
    if not path.exists():
        return
    table = pq.read_table(path)
    keep = [i for i, k in enumerate(table.column("key").to_pylist()) if k not in keys]
    tmp = out / f".{_RESULTS}.tmp"
    pq.write_table(table.take(keep), tmp)
    os.replace(tmp, path)




# --------------------------------------------------------------------------------------------
# Figures and summary
# --------------------------------------------------------------------------------------------

#: Axis name -> column of a row that holds its value (pair axes become text labels).
AXIS_COLUMNS = {
    "payload": "payload",
    "model_payload": "model_payload",
    "noise": "noise",
    "sensors": "sensors",
    "td": "td",
    "duration": "duration",
    "seeds": "seed",
    "payload_switch": "switch",
    "target": "target",
}

#: Axis name -> label with unit.
AXIS_LABELS = {
    "payload": "payload (kg)",
    "model_payload": "model payload (kg)",
    "noise": "noise std (rad)",
    "sensors": "sensors",
    "td": "move time td (s)",
    "duration": "run length (s)",
    "seeds": "seed",
    "payload_switch": "payload switch (s:kg)",
    "target": "target (rad:rad)",
}


def _axis_value(row: dict[str, Any], axis: str) -> Any:
    if axis == "payload_switch":
        t, kg = row.get("switch_time"), row.get("switch_kg")
        return "none" if t is None or (isinstance(t, float) and math.isnan(t)) else f"{t:g}:{kg:g}"
    if axis == "target":
        return f"{row['target_1']:.4g}:{row['target_2']:.4g}"
    return row.get(AXIS_COLUMNS[axis])


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for v in values:
        if v is not None and isinstance(v, (int, float)) and math.isfinite(v):
            out.append(float(v))
    return out


def _stats(rows: list[dict[str, Any]], metric: str) -> dict[str, Any]:
    """Median, worst (max) and counts of ``metric`` over ``rows``; unstable and failed runs
    count as worst = inf."""
    vals = _finite(r.get(metric) for r in rows)
    unstable = sum(1 for r in rows if not r.get("stable"))
    errors = sum(1 for r in rows if r.get("error"))
    return {
        "n": len(rows),
        "median": float(np.median(vals)) if vals else float("nan"),
        "worst": float("inf") if unstable else (max(vals) if vals else float("nan")),
        "worst_finite": max(vals) if vals else float("nan"),
        "unstable": unstable,
        "errors": errors,
    }


def _varying_axes(rows: list[dict[str, Any]]) -> list[str]:
    out = []
    mismatch = any(r.get("model_payload") != r.get("payload") for r in rows)
    for axis in AXIS_COLUMNS:
        if axis == "model_payload" and not mismatch:
            continue  # the model follows the payload: not an axis of its own
        vals = {_axis_value(r, axis) for r in rows}
        if len(vals) > 1:
            out.append(axis)
    return out


def _sorted_values(rows: list[dict[str, Any]], axis: str) -> list[Any]:
    vals = {_axis_value(r, axis) for r in rows}
    try:
        return sorted(vals)
    except TypeError:
        return sorted(vals, key=str)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isinf(v):
            return "unstable"
        if math.isnan(v):
            return "-"
        return f"{v:.3g}"
    return str(v)


def heatmaps(rows: list[dict[str, Any]], path: Path, *, metric: str, x_axis: str,
             y_axis: str) -> Path:
    """One robustness map per controller over ``x_axis`` x ``y_axis`` (PNG at ``path``).

    Each cell is the median of ``metric`` over the cell's runs (the seeds, and every value of
    the other axes); a cell with an unstable or failed run is hatched and marked with the
    number of such runs.  All panels share one colour scale (logarithmic when the values span
    more than a decade).
    """
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.figure import Figure

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    xs, ys = _sorted_values(rows, x_axis), _sorted_values(rows, y_axis)
    grids, marks = {}, {}
    for c in controllers:
        z = np.full((len(ys), len(xs)), np.nan)
        bad = np.zeros((len(ys), len(xs)), dtype=int)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                cell = [r for r in rows if r["controller"] == c and _axis_value(r, x_axis) == xv
                        and _axis_value(r, y_axis) == yv]
                if cell:
                    st = _stats(cell, metric)
                    z[i, j] = st["median"]
                    bad[i, j] = st["unstable"]
        grids[c], marks[c] = z, bad
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()] or [np.zeros(0)])
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 10:
        norm: Any = LogNorm(vmin=finite.min(), vmax=finite.max())
    elif finite.size:
        norm = Normalize(vmin=finite.min(), vmax=max(finite.max(), finite.min() + 1e-12))
    else:
        norm = Normalize(0, 1)
    n = len(controllers)
    fig = Figure(figsize=(3.6 * n + 1.2, 3.4), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    image = None
    for ax, c in zip(axes, controllers):
        z, bad = grids[c], marks[c]
        image = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis", norm=norm)
        for i in range(len(ys)):
            for j in range(len(xs)):
                if bad[i, j]:
                    ax.add_patch(_hatch(j, i))
                    ax.text(j, i, f"{bad[i, j]} unst.", ha="center", va="center",
                            color="red", fontsize=7, fontweight="bold")
                elif np.isfinite(z[i, j]):
                    light = float(norm(z[i, j])) > 0.6  # viridis is light at the top
                    ax.text(j, i, f"{z[i, j]:.3g}", ha="center", va="center", fontsize=7,
                            color="black" if light else "white")
        ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=45, fontsize=7)
        ax.set_yticks(range(len(ys)), [_fmt(v) for v in ys], fontsize=7)
        ax.set_xlabel(AXIS_LABELS[x_axis])
        ax.set_title(c)
    axes[0].set_ylabel(AXIS_LABELS[y_axis])
    if image is not None:
        fig.colorbar(image, ax=list(axes), label=f"median {metric}")
    fig.suptitle(f"Robustness map: median over seeds of {metric} (hatched: unstable runs)",
                 fontsize=9)
    fig.savefig(path, dpi=120)
    return path


def _hatch(j: int, i: int) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="xx", edgecolor="red", lw=0)


def boxplots(rows: list[dict[str, Any]], path: Path, *, metric: str, x_axis: str) -> Path:
    """Box plots of ``metric`` across seeds (and the other axes) per controller, one group of
    boxes per value of ``x_axis``."""
    from matplotlib.figure import Figure

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    xs = _sorted_values(rows, x_axis)
    fig = Figure(figsize=(max(6.0, 1.2 * len(xs) * len(controllers) / 2), 3.8),
                 layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(len(controllers), 1)
    for k, c in enumerate(controllers):
        data, pos = [], []
        for j, xv in enumerate(xs):
            vals = _finite(r.get(metric) for r in rows
                           if r["controller"] == c and _axis_value(r, x_axis) == xv
                           and r.get("stable"))
            if vals:
                data.append(vals)
                pos.append(j - 0.4 + width * (k + 0.5))
        if data:
            color = f"C{k}"
            ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True,
                       manage_ticks=False,
                       boxprops={"facecolor": color, "edgecolor": color, "alpha": 0.6},
                       medianprops={"color": color, "lw": 2},
                       whiskerprops={"color": color}, capprops={"color": color},
                       flierprops={"markeredgecolor": color, "marker": "."})
            ax.plot([], [], color=f"C{k}", lw=6, alpha=0.6, label=c)
    ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs])
    ax.set_xlabel(AXIS_LABELS[x_axis])
    ax.set_ylabel(metric)
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize="small")
    ax.set_title(f"{metric} across seeds (stable runs only)", fontsize=9)
    fig.savefig(path, dpi=120)
    return path


def ranking(rows: list[dict[str, Any]], metric: str) -> dict[str, Any]:
    """Median and worst of ``metric`` per controller, overall and per value of every axis
    that varies; controllers ranked by median (an unstable run makes the worst ``inf``)."""
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    overall = {c: _stats([r for r in rows if r["controller"] == c], metric) for c in controllers}
    per_axis: dict[str, list[dict[str, Any]]] = {}
    for axis in _varying_axes(rows):
        entries = []
        for v in _sorted_values(rows, axis):
            sel = [r for r in rows if _axis_value(r, axis) == v]
            stats = {c: _stats([r for r in sel if r["controller"] == c], metric)
                     for c in controllers}
            order = sorted(controllers, key=lambda c: (stats[c]["unstable"] > 0,
                                                        _nan_last(stats[c]["median"])))
            entries.append({"value": v, "stats": stats, "rank": order})
        per_axis[axis] = entries
    order = sorted(controllers, key=lambda c: (overall[c]["unstable"] > 0,
                                               _nan_last(overall[c]["median"])))
    return {"metric": metric, "overall": overall, "rank": order, "per_axis": per_axis}


def _nan_last(v: float) -> float:
    return float("inf") if math.isnan(v) else v


def write_summary(
    out_dir: str | os.PathLike[str],
    *,
    metric: str = DEFAULT_METRIC,
    x_axis: str | None = None,
    y_axis: str | None = None,
    stats: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Robustness maps, box plots, ranking table and ``summary.md`` of a sweep directory.

    Parameters
    ----------
    out_dir : path-like
        The sweep directory (``results.parquet``).
    metric : str
        Column of the maps, boxes and ranking (default :data:`DEFAULT_METRIC`).
    x_axis, y_axis : str, optional
        Axes of the maps (:data:`AXIS_COLUMNS` names); default the first two axes that vary
        (payload and noise when both do).
    stats : dict, optional
        The return value of :func:`run_sweep`, quoted in the summary.

    Returns
    -------
    dict
        JSON-ready summary: ``metric``, ``rows``, ``errors``, ``unstable``, ``ranking`` (per
        controller: median, worst, unstable, errors), ``figures`` and ``summary_md`` paths.

    Raises
    ------
    SettingError
        If ``metric`` is not a numeric column of the results or an axis is unknown.
    """
    out = Path(out_dir)
    rows = load_results(out).to_pylist()
    if not rows:
        raise SettingError(f"no results in {out}")
    numeric = {k for r in rows for k, v in r.items()
               if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if metric not in numeric:
        raise SettingError(f"metric {metric!r} is not a numeric result column "
                           f"(e.g. {', '.join(sorted(numeric)[:8])}, ...)")
    varying = [a for a in _varying_axes(rows) if a != "seeds"]
    for name, axis in (("x_axis", x_axis), ("y_axis", y_axis)):
        if axis is not None and axis not in AXIS_COLUMNS:
            raise SettingError(f"{name} must be one of {', '.join(AXIS_COLUMNS)}, got {axis!r}")
    preferred = [a for a in ("payload", "noise") if a in varying] + \
        [a for a in varying if a not in ("payload", "noise")]
    x_axis = x_axis or (preferred[0] if preferred else "payload")
    y_axis = y_axis or next((a for a in preferred if a != x_axis), "noise")
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    figures = {
        "map": str(heatmaps(rows, figdir / f"map_{x_axis}_{y_axis}.png", metric=metric,
                            x_axis=x_axis, y_axis=y_axis)),
        "boxes": str(boxplots(rows, figdir / f"boxes_{x_axis}.png", metric=metric,
                              x_axis=x_axis)),
    }
    rank = ranking(rows, metric)
    md = _summary_md(rows, rank, figures, out, metric, x_axis, y_axis, stats)
    (out / "summary.md").write_text(md, encoding="utf-8")
    return {
        "metric": metric,
        "rows": len(rows),
        "errors": sum(1 for r in rows if r.get("error")),
        "unstable": sum(1 for r in rows if not r.get("stable")),
        "axes": {"x": x_axis, "y": y_axis},
        "ranking": {c: {k: rank["overall"][c][k] for k in ("median", "worst", "unstable",
                                                            "errors", "n")}
                    for c in rank["rank"]},
        "figures": figures,
        "summary_md": str(out / "summary.md"),
    }


def _summary_md(rows: list[dict[str, Any]], rank: dict[str, Any], figures: dict[str, str],
                out: Path, metric: str, x_axis: str, y_axis: str,
                stats: dict[str, Any] | None) -> str:
    controllers = rank["rank"]
    versions = sorted({str(r.get("version")) for r in rows})
    lines = [
        "# Robustness sweep", "",
        (f"{len(rows)} runs ({len(controllers)} controllers), tlfm-rs {', '.join(versions)}; "
        f"metric `{metric}`."),
    ]
    if stats:
        lines.append(f"This invocation ran {stats.get('ran', 0)} jobs and skipped "
                     f"{stats.get('skipped', 0)} already stored, on {stats.get('workers', 0)} "
                     f"workers in {stats.get('wall_s', 0.0):.1f} s.")
    errors = [r for r in rows if r.get("error")]
    if errors:
        lines.append(f"{len(errors)} runs raised (their rows hold the error), e.g. "
                     f"`{errors[0]['controller']}`: {errors[0]['error']}.")
    lines += ["", "## Overall", "",
              ("Median and worst over every run of the controller; *unstable* counts runs "
              "that diverged or raised (they make the worst value `unstable`)."), "",
              "| rank | controller | median | worst | unstable | runs |",
              "|---:|---|---:|---:|---:|---:|"]
    for i, c in enumerate(controllers, 1):
        st = rank["overall"][c]
        lines.append(f"| {i} | {c} | {_fmt(st['median'])} | {_fmt(st['worst'])} | "
                     f"{st['unstable']} | {st['n']} |")
    for axis, entries in rank["per_axis"].items():
        lines += ["", f"## By {AXIS_LABELS[axis]}", "",
                  ("Per value: median / worst per controller, and the ranking by median "
                  "(unstable controllers last)."), "",
                  "| " + AXIS_LABELS[axis] + " | " + " | ".join(controllers) + " | ranking |",
                  "|---" * (len(controllers) + 2) + "|"]
        for e in entries:
            cells = [f"{_fmt(e['stats'][c]['median'])} / {_fmt(e['stats'][c]['worst'])}"
                     for c in controllers]
            lines.append(f"| {_fmt(e['value'])} | " + " | ".join(cells) + " | "
                         + " > ".join(e["rank"]) + " |")
    lines += ["", "## Figures", ""]
    for label, path in figures.items():
        rel = Path(path).relative_to(out)
        lines.append(f"![{label}]({rel.as_posix()})")
    lines += ["", (f"Maps: median of `{metric}` over the seeds of each cell "
              f"({AXIS_LABELS[x_axis]} x {AXIS_LABELS[y_axis]}; the other axes pooled), "
              "hatched cells had unstable runs."), ""]
    return "\n".join(lines)
