"""Sweep grids as data: axes, jobs and their keys (see :mod:`tlfm_rs.sweep`)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tlfm_rs.engine import stable_hash
from tlfm_rs.errors import SettingError

#: Axes of a grid, in the order of the job expansion (controllers vary fastest).
AXES = ("payload", "payload_switch", "model_payload", "noise", "sensors", "target", "td",
        "duration", "seeds", "controllers")

#: Sensor models of the ``sensors`` axis (the ``noise`` axis sets their white noise).
SENSOR_MODELS = ("white", "quantized")

#: Largest payload (kg) a grid may hold (the plant's limit).
_MAX_PAYLOAD = 10.0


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


#: Most jobs a grid may hold: a larger grid is refused rather than started; split it into
#: several sweeps into the same directory.  At the README's sweep (300 runs of 8 s, 153-156 s
#: of CPU with their identifications) it is about 14 h of CPU.
MAX_JOBS = 100_000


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
    if num > MAX_JOBS:
        raise SettingError(f"{axis}: range {text!r} has {num} values, above the "
                           f"{MAX_JOBS} jobs a grid may hold")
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
    fn, cls = controllers.built_by(factory)
    defaults = _keyword_defaults(fn)
    if cls is not None:
        defaults.update(_keyword_defaults(cls))
        defaults.update(_module_constants(cls.__module__))
    else:
        defaults.update(_module_constants(getattr(fn, "__module__", "")))
    from tlfm_rs.provider import model_provider

    provider = model_provider()
    identification = {} if provider is None else _keyword_defaults(controllers.built_by(provider)[0])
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
        n_jobs = math.prod(len(getattr(self, name)) for name in AXES)
        if n_jobs > MAX_JOBS:
            sizes = ", ".join(f"{name} {len(getattr(self, name))}" for name in AXES
                              if len(getattr(self, name)) > 1)
            raise SettingError(f"the grid has {n_jobs} jobs ({sizes}), above MAX_JOBS = "
                               f"{MAX_JOBS}: split it into sweeps of at most {MAX_JOBS} jobs "
                               "into the same directory")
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
