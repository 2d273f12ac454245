"""Identification workflow: excitation experiment, offline least-squares fit, validation.

Every controller of a comparison starts from the same :class:`IdentifiedModel`, produced by
:func:`identify_model` (the default model provider of the commands, :mod:`tlfm_rs.provider`).
The workflow follows what a prototype of the design found to work (``docs/model.md``,
"Prototype findings"):

1. **Experiment.**  The plant runs at the loop tick (1 ms) with the input held over each
   *model period* of ``decimation`` ticks (zero-order hold).  The torque is the excitation plus
   a weak joint PD *centring loop* on the measured tip angles (also at the model period), so the
   arm does not drift away as it would fully open loop.  The excitation is the paper's
   bang-bang validation signal (:func:`tlfm_rs.experiments.bang_bang_torques`, 0.042 / 0.008 N m)
   for its first ``5 s``, followed by a random binary signal of the same amplitudes whose hold
   times are drawn from 2, 4, 8, 16 and 32 model periods (20-320 ms at 10 ms), independently
   per joint, from ``numpy.random.default_rng(seed)``.  The two joints switch independently, so
   the MISO models see both inputs apart.
2. **Sampling.**  The tip angles are sampled at the start of each model period
   (``sampling="point"``, the default) or averaged over the ``decimation`` loop ticks that end
   there (``sampling="mean"``, an anti-alias boxcar that cuts white measurement noise by
   ``sqrt(decimation)``; the NAMPC loop then feeds its model the same averages); the applied
   (total) torque of that period is the input sample.
3. **Fit.**  Each output gets a MISO polynomial NARMAX structure (default: the increment form
   with ``ny`` own and cross output increments and ``nu`` lags of both torques, ``ny = 8``,
   ``nu = 6``: enough order to carry the first flexible mode of each link at a 10 ms period);
   the first ``1 - holdout`` of the record is stacked with ``regressor_matrix`` and solved by
   ridge least squares (``batch_least_squares``).
4. **Validation** on the held-out tail: the one-step RMS error of each model and the RMS /
   max error of ``validation_horizon``-step free-run predictions (the NAMPC preview length)
   started every model period from measured histories and driven by the recorded inputs.

The payload of the experiment is ``payload_hint`` when given (a user who weighed the payload
identifies with it on the arm), else the paper's nominal 0.157 kg.  A later payload change is
left to the online RLS adaptation of each controller.
"""

from __future__ import annotations

from tlfm_rs.identification.experiment import (
    CENTRING_KD,
    CENTRING_KP,
    DEFAULT_PAYLOAD,
    EXCITATION_AMPLITUDE,
    SAMPLINGS,
    excitation_signal,
    run_experiment,
)
from tlfm_rs.identification.fit import identify_model
from tlfm_rs.identification.model import IdentifiedModel, LinearPart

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
