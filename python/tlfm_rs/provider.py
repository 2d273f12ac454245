"""Where a comparison's identified model comes from: identification wired to the controllers.

Every controller factory takes the identified model as an argument
(:func:`tlfm_rs.controllers.make_controller`); the controllers never identify one, and the
identification never builds a controller from the registry.  This module joins the two for the
commands (``compare``, ``paper``, ``sweep``, ``tune``): :func:`identify` runs the *model
provider*, by default :func:`tlfm_rs.identification.identify_model`, on a model specification
(payload, seed, tick, the scenario's sensors and the controller's identification settings,
:func:`tlfm_rs.controllers.model_options`).

The default is set here, at import, rather than by the caller, because the job engine identifies
models in worker processes that import this module themselves (:mod:`tlfm_rs.engine`).
"""

from __future__ import annotations

from typing import Any, Callable

from tlfm_rs.errors import SettingError
from tlfm_rs.identification import identify_model

__all__ = ["ModelProvider", "identify", "model_provider", "set_model_provider"]

#: ``provider(*, payload_hint: float | None, seed: int, dt: float, sensors: Sensors | None,
#: **model_options) -> model`` (any object the factories understand, e.g. identified NARMAX
#: models); must be deterministic in its arguments because parallel runs call it once per
#: worker process.  ``sensors`` is the scenario's sensor model: the identification experiment
#: measures through it.
ModelProvider = Callable[..., Any]

_model_provider: list[ModelProvider | None] = [identify_model]


def set_model_provider(provider: ModelProvider | None) -> None:
    """Register (or clear, with None) the identification step that produces the shared model.

    The setting holds for this process only (worker processes start from the default).

    Raises
    ------
    SettingError
        If ``provider`` is neither callable nor None.
    """
    if provider is not None and not callable(provider):
        raise SettingError("model provider must be callable or None")
    _model_provider[0] = provider


def model_provider() -> ModelProvider | None:
    """The registered model provider (None when cleared)."""
    return _model_provider[0]


def identify(
    *,
    payload_hint: float | None = None,
    seed: int = 0,
    dt: float = 1e-3,
    sensors: Any = None,
    **options: Any,
) -> Any:
    """Run the registered model provider, or return None if it was cleared.

    Parameters
    ----------
    payload_hint : float, optional
        Payload on the arm during the experiment, kg.
    seed : int
        Seed of the excitation.
    dt : float
        Loop tick, s.
    sensors : Sensors, optional
        The scenario's sensor model; the experiment measures through it (passed on only when
        given, so providers without sensor support keep working for ideal sensors).
    **options
        Identification settings of the controller (see
        :func:`tlfm_rs.controllers.model_options`).
    """
    provider = _model_provider[0]
    if provider is None:
        return None
    if sensors is not None:
        options["sensors"] = sensors
    return provider(payload_hint=payload_hint, seed=seed, dt=dt, **options)
