"""Controllers for the scenario runner, looked up by name.

Every controller follows :class:`tlfm_rs.scenario.Controller`.  The command line and the report
build them through :func:`make_controller`, which looks the name up in :data:`CONTROLLERS`.

Adding a controller is one line: map its name to a *factory*, a callable
``factory(*, payload_hint, model, **options) -> Controller``.  To keep ``import tlfm_rs`` cheap,
register it lazily by ``"module:attribute"`` path::

    CONTROLLERS["stc"] = lazy("tlfm_rs.controllers.stc:make_stc")

Arguments a factory receives:

``payload_hint``
    The payload (kg) the scenario *starts* with, or None.  A controller may use it the way a
    user who weighed the payload would; it is never told about a later switch.
``model``
    The identified model shared by all controllers of one comparison, produced once by the
    caller (the commands use :func:`tlfm_rs.provider.identify`), or None when the caller has
    none.  Factories that need a model should raise :class:`~tlfm_rs.errors.SettingError` with
    a clear message when it is None.  This package never identifies a model itself.
``**options``
    Controller-specific settings.  A factory whose return annotation names the class it
    builds gets them checked by name, against that class's constructor keywords, before it
    runs: an unknown one is a :class:`~tlfm_rs.errors.SettingError` listing the others
    (:func:`settings_of` reads them).
"""

from __future__ import annotations

import importlib
import inspect
import os
from typing import Any, Callable

from tlfm_rs._validate import non_negative
from tlfm_rs.controllers.pd import PdController, PdffController
from tlfm_rs.errors import SettingError, SettingTypeError

__all__ = [
    "CONTROLLERS",
    "IDENTIFICATION_RECORD_S",
    "MODEL_OPTIONS",
    "ControllerFactory",
    "PdController",
    "PdffController",
    "available",
    "built_by",
    "check_settings",
    "lazy",
    "make_controller",
    "make_pd",
    "make_pdff",
    "model_options",
    "settings_of",
]

ControllerFactory = Callable[..., Any]


def lazy(path: str) -> ControllerFactory:
    """A factory that imports ``"package.module:attribute"`` on first call and delegates to it."""
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr:
        raise SettingError(f"lazy factory path must look like 'module:attribute', got {path!r}")
    target: list[ControllerFactory] = []

    def factory(**kwargs: Any) -> Any:
        if not target:
            target.append(getattr(importlib.import_module(module_name), attr))
        return target[0](**kwargs)

    factory.__name__ = attr
    factory.__qualname__ = f"lazy({path!r})"
    factory.target_path = path  # type: ignore[attr-defined]  # read by tlfm_rs.sweep's keys
    return factory


def _keywords(cls: type) -> frozenset[str]:
    """The keyword settings of a controller class's constructor (not ``self``, ``model``)."""
    params = inspect.signature(cls).parameters.values()
    return frozenset(p.name for p in params
                     if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
                     and p.name not in ("self", "model"))


def built_by(factory: Any) -> tuple[Any, type | None]:
    """(the function behind a registry factory, the class it builds or None).

    A lazy factory (:func:`lazy`) is resolved to its target; the class is the target's return
    annotation when that names a class of its module."""
    path = getattr(factory, "target_path", None)
    if path:
        module, _, attr = path.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    annotation = getattr(factory, "__annotations__", {}).get("return")
    if isinstance(annotation, str):
        annotation = getattr(factory, "__globals__", {}).get(annotation)
    return factory, annotation if isinstance(annotation, type) else None


def make_pd(
    *, payload_hint: float | None = None, model: Any = None, **options: Any
) -> PdController:
    """Factory of the joint PD baseline; ignores ``payload_hint`` and ``model``."""
    return PdController(**options)


def make_pdff(
    *, payload_hint: float | None = None, model: Any = None, **options: Any
) -> PdffController:
    """Factory of the PD + rigid inverse-dynamics feedforward baseline; ignores ``model``.

    The feedforward's nominal model carries ``payload_hint`` (the payload a user weighed before
    the run; 0.157 kg when None), unless ``options`` give ``params`` or ``payload``.
    """
    if "params" not in options and "payload" not in options:
        options["payload"] = 0.157 if payload_hint is None else float(payload_hint)
    return PdffController(**options)


#: Registry: controller name -> factory.
CONTROLLERS: dict[str, ControllerFactory] = {
    "pd": make_pd,
    "pdff": make_pdff,
}
CONTROLLERS["nampc"] = lazy("tlfm_rs.controllers.nampc:make_nampc")
CONTROLLERS["stc"] = lazy("tlfm_rs.controllers.stc:make_stc")
CONTROLLERS["nac"] = lazy("tlfm_rs.controllers.nac:make_nac")

#: Length of the identification experiment of every model-based controller in a comparison, s:
#: the noise in a shorter record limits NAMPC's loop more than the noise in the loop does
#: (docs/nampc.md, "Identification"); the baselines get the same experiment time.
IDENTIFICATION_RECORD_S = 80.0

#: Identification settings a controller's model needs beyond the provider's defaults
#: (keyword arguments of :func:`tlfm_rs.identification.identify_model`), by controller name.
#: A comparison identifies one model per distinct setting, from the same kind of experiment and
#: through the scenario's sensors; a controller absent here takes the default model.
MODEL_OPTIONS: dict[str, dict[str, Any]] = {
    # NAMPC: 20 ms model period on 20-tick averages (tlfm_rs.controllers.nampc.MODEL_OPTIONS)
    "nampc": {"decimation": 20, "sampling": "mean", "duration": IDENTIFICATION_RECORD_S},
    # the baselines on the default 10 ms point model; PD and PD + FF use none, but sharing the
    # baselines' spec keeps one identification per scenario for all four
    **{name: {"duration": IDENTIFICATION_RECORD_S} for name in ("stc", "nac", "pd", "pdff")},
}


def model_options(name: str) -> dict[str, Any]:
    """The identification settings controller ``name`` asks for (a copy; ``{}`` = defaults)."""
    return dict(MODEL_OPTIONS.get(str(name).strip().lower(), {}))


def available() -> list[str]:
    """Registered controller names, sorted."""
    return sorted(CONTROLLERS)


def settings_of(name: str) -> frozenset[str] | None:
    """The settings controller ``name`` takes (keyword options of :func:`make_controller`): the
    constructor keywords of the class its factory builds (:func:`built_by`), or None when the
    factory names no class (its options are then not checked up front).

    Raises
    ------
    SettingError
        If no controller is registered under ``name``.
    """
    key = str(name).strip().lower()
    factory = CONTROLLERS.get(key)
    if factory is None:
        raise SettingError(
            f"unknown controller {name!r} (available: {', '.join(available())})"
        )
    cls = built_by(factory)[1]
    return None if cls is None else _keywords(cls)


def check_settings(name: str, keys: Any) -> None:
    """Raise a SettingError naming the first of ``keys`` that is not a setting of controller
    ``name`` (:func:`settings_of`; nothing is checked when its factory names no class)."""
    accepted = settings_of(name)
    if accepted is None:
        return
    unknown = sorted(set(keys) - accepted)
    if unknown:
        raise SettingError(f"{str(name).strip().lower()} has no setting {unknown[0]!r} "
                           f"(its settings: {', '.join(sorted(accepted))})")


def make_controller(
    name: str, /, *, payload_hint: float | None = None, model: Any = None,
    preset: bool | str | os.PathLike[str] = True, **options: Any,
) -> Any:
    """Build the controller registered as ``name``, at its tuned preset unless told otherwise.

    Parameters
    ----------
    name : str
        A key of :data:`CONTROLLERS` (case-insensitive); positional, so that a controller's
        own ``name`` setting (its label) can be passed among ``options``.
    payload_hint : float, optional
        Payload the scenario starts with, kg (finite, ``>= 0``).
    model : object, optional
        The identified model (from :func:`tlfm_rs.identification.identify_model`), shared by every
        controller of a comparison.
    preset : bool or path
        Start from the controller's tuned preset (:func:`tlfm_rs.tuning.tuned_options`, the
        package's ``tuned.json``); ``options`` override single settings.  False: the factory's
        own defaults.  A path: the preset of a presets file written by ``tlfm-rs tune --out``
        (it must hold one for this controller).
    **options
        Passed to the factory.

    Raises
    ------
    SettingError
        If no controller is registered under ``name``, or an option is not one of its
        settings (:func:`settings_of`).
    """
    key = str(name).strip().lower()
    check_settings(key, options)
    if payload_hint is not None:
        payload_hint = non_negative(payload_hint, "payload_hint")
    if not isinstance(preset, (bool, str, os.PathLike)):
        raise SettingTypeError(f"preset must be True, False or a presets file, got {preset!r}")
    factory = CONTROLLERS[key]
    if preset is not False:
        from tlfm_rs.tuning import tuned_options

        path = None if preset is True else preset
        options = {**tuned_options(key, path), **options}
    return factory(payload_hint=payload_hint, model=model, **options)
