"""Identification workflow: excitation experiment, offline least-squares fit, validation.

:func:`identify_model` produces the :class:`IdentifiedModel` every controller of a comparison
starts from; the method is described in :mod:`tlfm_rs.identification.fit`.
"""

from __future__ import annotations

from tlfm_rs.identification.fit import (
    CENTRING_KD,
    CENTRING_KP,
    DEFAULT_PAYLOAD,
    EXCITATION_AMPLITUDE,
    SAMPLINGS,
    IdentifiedModel,
    LinearPart,
    excitation_signal,
    identify_model,
    run_experiment,
)

__all__ = [
    "CENTRING_KD",
    "CENTRING_KP",
    "DEFAULT_PAYLOAD",
    "EXCITATION_AMPLITUDE",
    "SAMPLINGS",
    "IdentifiedModel",
    "LinearPart",
    "excitation_signal",
    "identify_model",
    "run_experiment",
]
