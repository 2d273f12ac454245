"""Prototype changes of NAMPC's online adaptation, on the 1.0 kg switch lines and the tuning
objective (docs/nampc.md, "Adaptation while the reference moves" and "Known limits").

Each prototype is a subclass of :class:`tlfm_rs.controllers.nampc.NampcController` at the
shipped preset, kept here and not in the package (none is the default):

- ``rest=W``: the updates go on for ``W`` s after the reference comes to rest, then the
  estimates return to the identified ones (covariance ``p0 I``) and no update runs until the
  reference moves again (``rest=0``: the RLS adapts only while the reference moves);
- ``restore=W``: ``W`` s after the reference comes to rest the estimates return to the
  identified ones once, and the updates go on (the dead zone decides);

- ``window=W``: no RLS update more than ``W`` s after the reference last moved (closed-loop
  data at rest carries no excitation but the loop's own);
- ``leak=S``: after every model step the estimates move back towards the identified ones,
  ``theta <- theta0 + (1 - S) (theta - theta0)`` (leakage, sigma-modification);
- ``fallback=W``: the estimates return to the identified ones (and the covariance to
  ``p0 I``) when, over the last ``W`` model steps, the adapted models' squared a-priori
  errors sum to more than the identified models' on the same samples (a falsification test
  of the adapted model);
- ``select=S``: at rest (the reference not moving), back to the identified estimates (and
  ``p0 I``) when their free-run predictions over the controller's horizon, started at each of
  the last ``S`` model samples with the applied torques, fit those samples better than the
  adapted estimates' (the test of ``fallback`` on the predictions the controller uses);
- ``probe=A``: for 1 s from the first RLS update, a multisine of amplitude ``A`` rad per
  component (6, 8 and 10 Hz, around the flexible modes) is added to the link-2 reference the
  controller tracks, so that its own torques excite the modes the RLS has to learn
  (excitation through the set point; the torques stay the kernel's own, so its input
  history is the applied one);
- ``torque=A1,A2``: for 1 s from the first RLS update, a multisine of amplitude ``A1`` /
  ``A2`` N m per component (6, 7.5, 9 and 10.5 Hz) is added to each joint's torque and to the
  kernel's input history (written into its state: the RLS regresses on the applied torque);
- ``record[=K]``: the RLS starts from the information of the identification record,
  ``P0 = K (Phi' Phi)^-1`` of the model's own training rows (``K = 1``, the default: it
  continues the batch least squares exactly; ``K > 1`` trusts the record as ``1/K`` of its
  samples) instead of from ``p0 I``;
- ``directional[=L]``: directional forgetting: before each update the information
  ``P^-1`` loses the share ``1 - L`` of what it holds along the update's regressor only
  (default ``L``: the preset's forgetting factor), the kernel's uniform forgetting off
  (closed-loop data at rest excite few directions; uniform forgetting inflates the others);
- ``hold=F1[,F2...]``: the RLS confined to the estimate changes that keep the identified
  models' linear frequency response at the frequencies ``F`` (Hz) exactly, so the adaptation
  can move the response below the modes but not at them (``hold=modes``: at the model's own
  two lowest lightly damped modes and their midpoint).

For the preset and each prototype it prints the three 1.0 kg mid-move switch lines (late link-2 deflection, bound
0.05 mm; link-2 max error; stability) and the tuning objective ``J`` of
:mod:`tlfm_rs.tuning` (the four tuning scenarios, the noise one over its three seeds).

``--survey`` runs the preset and the prototypes instead on :data:`SURVEY`, payload changes
beyond the acceptance grid, up and down (late link-2 deflection from 2 s after the move,
link-2 max error, stability): in the middle of a move, on a model identified at the payload
the run starts with, and from the start, on a model identified at a heavier payload; the
baselines NAC, PD+FF and STC at their presets beside them.

``--tune VARIANT --out FILE`` runs the tuning procedure of :mod:`tlfm_rs.tuning` (60 trials,
warm start, the four tuning scenarios) for NAMPC as the prototype ``VARIANT`` (registered in
this process as ``nampc``; ``FILE`` starts as a copy of the package's presets, so it holds
every controller); ``--checks VARIANT --presets FILE`` runs the acceptance grid of
``scripts/nampc_checks.py`` (seeds 0, 1, 2, in this process) with NAMPC as the prototype.

``--modes`` prints instead the lightly damped modes (damping ratio below 0.3) of the models'
linear part, and its joint-2 to tip-2 gain ``|y2/u2|`` at 0.5 Hz (where the move's torques
are) and at the 1.0 kg arm's second flexible mode (8.7 Hz, where its loop rings): identified at 0.157 kg, as the preset's RLS has adapted it by the end of the move
(4 s) and of the run (8 s) of each 1.0 kg switch line, and identified at 1.0 kg (a diagnostic
no rig has before the switch).

    PYTHONPATH=python python scripts/adaptation_variants.py rest=0.5 restore=0.5 leak=0.1 record
    PYTHONPATH=python python scripts/adaptation_variants.py --survey rest=0
    PYTHONPATH=python python scripts/adaptation_variants.py --modes
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
from typing import Any

import numpy as np
from tlfm_rs.backend import kernels
from tlfm_rs.controllers import make_controller
from tlfm_rs.controllers.nampc import DEFAULT_SETTINGS, NampcController
from tlfm_rs.provider import identify
from tlfm_rs.report import Job
from tlfm_rs.report.checks import check_lines, check_scenarios, measure
from tlfm_rs.report.jobs import _model_spec
from tlfm_rs.scenario import run_scenario
from tlfm_rs.sensors import Sensors
from tlfm_rs.terms import parse_term
from tlfm_rs.tuning import (
    NOISE_SEEDS,
    TUNING_DURATION,
    TUNING_SCENARIOS,
    _rms_torque,
    objective_value,
    tuned_options,
)

_PAPER_MOVE = {"td": 4.0, "duration": 8.0}  # the paper's target, (pi/4, pi/6) rad
_TUNING_MOVE = {"target": (0.6, 0.3), "td": 3.0, "duration": 7.0}

#: Label -> ``run_scenario`` keywords (and ``model_payload``, the payload the model is
#: identified at when not the one the run starts with): payload changes beyond the acceptance
#: grid (whose changes are all increases from 0.157 kg), ideal sensors.
SURVEY: dict[str, dict[str, Any]] = {
    "0.157 -> 0.8 kg at 3 s": {"payload": 0.157, "payload_switch": (3.0, 0.8), **_PAPER_MOVE},
    "0.157 -> 1.0 kg at 3.5 s": {"payload": 0.157, "payload_switch": (3.5, 1.0), **_PAPER_MOVE},
    "0.457 -> 0.157 kg at 2 s": {"payload": 0.457, "payload_switch": (2.0, 0.157),
                                 **_PAPER_MOVE},
    "1.0 -> 0.157 kg at 2 s": {"payload": 1.0, "payload_switch": (2.0, 0.157), **_PAPER_MOVE},
    "0.457 -> 0.05 kg at 1 s": {"payload": 0.457, "payload_switch": (1.0, 0.05), **_PAPER_MOVE},
    "0.25 -> 0.6 kg at 1 s, tuning move": {"payload": 0.25, "payload_switch": (1.0, 0.6),
                                           **_TUNING_MOVE},
    "0.25 -> 0.9 kg at 2.2 s, tuning move": {"payload": 0.25, "payload_switch": (2.2, 0.9),
                                             **_TUNING_MOVE},
    "0.3 -> 0.05 kg at 1.5 s, tuning move": {"payload": 0.3, "payload_switch": (1.5, 0.05),
                                             **_TUNING_MOVE},
    "model 0.457 kg, arm 0.157 kg": {"payload": 0.157, "model_payload": 0.457, **_PAPER_MOVE},
    "model 1.0 kg, arm 0.157 kg": {"payload": 0.157, "model_payload": 1.0, **_PAPER_MOVE},
}


def survey_run(key: str, name: str) -> tuple[Any, dict[str, Any], float]:
    """The identified model, the ``run_scenario`` keywords and the payload hint of
    :data:`SURVEY` case ``key`` for controller ``name``."""
    kw = dict(SURVEY[key])
    hint = kw.pop("model_payload", kw["payload"])
    model = identify(**_model_spec(Job(key, name, kw, model_payload=hint)))
    return model, kw, hint


class _Prototype(NampcController):
    """What several prototypes share: the model sample a tick makes, when the model-step
    reference last moved, the histories of model samples and held torques, and a return to
    the identified estimates (``self.model.thetas``: the controller's own copy never moves)."""

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        self._last_r: tuple[float, ...] | None = None
        self._moved_at = 0  # loop tick of the last change of the model-step reference
        self._ys: list[np.ndarray] = []  # model samples, oldest first
        self._us: list[np.ndarray] = []  # the torque held after each

    def _sample(self, y: np.ndarray) -> np.ndarray:
        """The model sample the kernel gets at this tick (a model step)."""
        window = self._window.copy()
        window[self._slot] = y
        return window.mean(axis=0) if self.filter == "mean" else np.asarray(y, dtype=float)

    def _reference_moves(self, reference: np.ndarray) -> bool:
        """At a model step: whether the (averaged) model-step reference differs from the last
        one; the first model step is not a move."""
        r = tuple(np.asarray(reference, dtype=float)[:self.decimation].mean(axis=0).tolist())
        moves = self._last_r is not None and r != self._last_r
        self._last_r = r
        if moves:
            self._moved_at = self._counter
        return moves

    def _keep_history(self, y0: np.ndarray, rows: int) -> None:
        self._ys = [np.asarray(y0, dtype=float)] * rows
        self._us = [np.zeros(2)] * rows

    def _record(self, sample: np.ndarray, u: np.ndarray) -> None:
        self._ys = [*self._ys[1:], sample]
        self._us = [*self._us[1:], np.asarray(u, dtype=float)]

    def _adapted(self) -> bool:
        """Whether the kernel's estimates differ from the identified ones."""
        return any(not np.array_equal(t, t0)
                   for t, t0 in zip(self._kernel.thetas, self.model.thetas))

    def _restore(self) -> None:
        """The identified estimates and ``p0 I`` again; the histories are kept."""
        self._kernel.set_thetas(self.model.thetas, p0=self.rls_settings["p0"])

    def _skip_update(self) -> None:
        self._kernel.adapt = False
        self.skipped += 1


class RestWindow(_Prototype):
    """Updates for ``window`` s after the reference comes to rest; then the identified
    estimates (``p0 I``) and no update until the reference moves again (with
    ``restore_only``: the identified estimates once, and the updates go on)."""

    def __init__(self, model: Any, *, window: float, restore_only: bool = False,
                 **options: Any) -> None:
        self.window, self.restore_only = float(window), bool(restore_only)
        super().__init__(model, **options)

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        self._resting = True  # past the window since the reference last moved
        self._updates_at_restore = 0  # `updates` when the estimates were last identified
        self.restores = 0

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if self._counter % self.decimation == 0:
            if self._reference_moves(reference):
                self._resting = False
            if not self._resting and (self._counter - self._moved_at) * self._dt > self.window:
                self._resting = True
                if self.updates > self._updates_at_restore:
                    self._restore()
                    self._updates_at_restore = self.updates
                    self.restores += 1
        return super().step(k, y, reference)

    def _gate(self, errors: np.ndarray) -> None:
        if self._resting and not self.restore_only:
            self._skip_update()
            return
        super()._gate(errors)


class ExcitationWindow(_Prototype):
    """No RLS update more than ``window`` s after the (averaged) reference last moved."""

    def __init__(self, model: Any, *, window: float, **options: Any) -> None:
        self.window = float(window)
        super().__init__(model, **options)

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if self._counter % self.decimation == 0:
            self._reference_moves(reference)
        return super().step(k, y, reference)

    def _gate(self, errors: np.ndarray) -> None:
        if (self._counter - self._moved_at) * self._dt > self.window:
            self._skip_update()
            return
        super()._gate(errors)


class Leakage(NampcController):
    """Estimates pulled back towards the identified ones by ``leak`` per model step."""

    def __init__(self, model: Any, *, leak: float, **options: Any) -> None:
        self.leak = float(leak)
        super().__init__(model, **options)

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        model_step = self._counter % self.decimation == 0
        u = super().step(k, y, reference)
        if model_step:
            keep = 1.0 - self.leak
            self._kernel.set_thetas([t0 + keep * (np.asarray(t) - t0)
                                     for t, t0 in zip(self._kernel.thetas, self.model.thetas)])
        return u


class Fallback(_Prototype):
    """Back to the identified estimates when they predicted the last ``window`` model
    samples better than the adapted ones (one-step a-priori errors, both outputs)."""

    def __init__(self, model: Any, *, window: int, **options: Any) -> None:
        self.window = int(window)
        super().__init__(model, **options)

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        # the regressors' reach: the last max_lag model samples and torques
        self._keep_history(y0, max(int(s.max_lag) for s in self._structures))
        self._errors: list[tuple[float, float]] = []  # (adapted, identified) squared errors
        self.error_log: list[tuple[np.ndarray, np.ndarray]] = []  # both errors, every step
        self.fallbacks = 0

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        model_step = self._counter % self.decimation == 0
        sample = self._sample(y) if model_step else None
        if sample is not None and self._counter > 0:
            adapted = np.asarray(self._kernel.prediction_errors(sample))
            ys, us = np.asarray(self._ys), np.asarray(self._us)
            es = np.zeros_like(ys)
            identified = np.array([
                sample[i] - ys[-1, i] - float(np.asarray(s.regressor(ys, us, es)) @ theta)
                for i, (s, theta) in enumerate(zip(self._structures, self.model.thetas))])
            self.error_log.append((adapted, identified))
            self._errors = [*self._errors[-(self.window - 1):],
                            (float(adapted @ adapted), float(identified @ identified))]
            if (self._adapted() and len(self._errors) == self.window
                    and sum(a for a, _ in self._errors) > sum(b for _, b in self._errors)):
                self._restore()
                self.fallbacks += 1
                self._errors = []
        u = super().step(k, y, reference)
        if sample is not None:
            self._record(sample, u)
        return u


class HorizonFallback(_Prototype):
    """At rest, back to the identified estimates when they predict the last ``starts`` model
    samples better over the horizon (free runs on the applied torques) than the adapted ones."""

    def __init__(self, model: Any, *, starts: int, **options: Any) -> None:
        self.starts = int(starts)
        super().__init__(model, **options)
        self._system = self.model.system()

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        self._lags = max(int(s.max_lag) for s in self._structures)
        # the free runs reach back `lags` samples before the first start and `horizon` after
        self._keep = self._lags + self.starts + int(self.settings["horizon"]) + 1
        self._keep_history(y0, self._keep)
        self.restores = 0

    def _misfit(self, thetas: list[np.ndarray], ys: np.ndarray, us: np.ndarray) -> float:
        lags, h = self._lags, int(self.settings["horizon"])
        total = 0.0
        for j in range(len(ys) - h - self.starts, len(ys) - h):
            pred = np.asarray(self._system.predict(thetas, ys[j - lags + 1:j + 1], us[j - lags:j],
                                                   np.zeros((lags, 2)), us[j:j + h]))
            total += float(np.sum((pred - ys[j + 1:j + h + 1]) ** 2))
        return total

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        m = self.decimation
        sample = self._sample(y) if self._counter % m == 0 else None
        moving = self._reference_moves(reference) if sample is not None else False
        u = super().step(k, y, reference)
        if sample is not None:
            self._record(sample, u)
            if not moving and self._adapted() and self._counter > self._keep * m:
                ys, us = np.asarray(self._ys), np.asarray(self._us)
                thetas = [np.asarray(t) for t in self._kernel.thetas]
                if self._misfit(self.model.thetas, ys, us) < self._misfit(thetas, ys, us):
                    self._restore()
                    self.restores += 1
        return u


class ReferenceProbe(NampcController):
    """A multisine on the link-2 reference for ``duration`` s from the first RLS update."""

    FREQUENCIES_HZ = (6.0, 8.0, 10.0)

    def __init__(self, model: Any, *, amplitude: float, duration: float = 1.0,
                 **options: Any) -> None:
        self.amplitude, self.duration = float(amplitude), float(duration)
        super().__init__(model, **options)

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        self._probe_from: int | None = None

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if self._probe_from is None and self.updates > 0:
            self._probe_from = self._counter
        ref = np.asarray(reference, dtype=float)
        if self._probe_from is not None:
            # reference[i] is r(t_{k+1+i}); the probe's time runs from its start
            t = (self._counter + 1 + np.arange(ref.shape[0]) - self._probe_from) * self._dt
            on = t < self.duration
            if on.any():
                probe = sum(np.sin(2 * np.pi * f * t + i)
                            for i, f in enumerate(self.FREQUENCIES_HZ))
                ref = ref.copy()
                ref[:, 1] += self.amplitude * probe * on
        return super().step(k, y, ref)


class TorqueProbe(NampcController):
    """A multisine added to the torques for ``duration`` s from the first RLS update."""

    FREQUENCIES_HZ = (6.0, 7.5, 9.0, 10.5)

    def __init__(self, model: Any, *, amplitude: tuple[float, float], duration: float = 1.0,
                 **options: Any) -> None:
        self.amplitude = np.asarray(amplitude, dtype=float)
        self.duration = float(duration)
        super().__init__(model, **options)

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        self._probe_from: int | None = None

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        model_step = self._counter % self.decimation == 0
        u = super().step(k, y, reference)
        if not model_step:
            return u
        if self._probe_from is None and self.updates > 0:
            self._probe_from = self._counter - 1
        if self._probe_from is None:
            return u
        t = (self._counter - 1 - self._probe_from) * self._dt
        if t >= self.duration:
            return u
        probe = np.array([sum(np.sin(2 * np.pi * f * t + i + 1.3 * j)
                              for i, f in enumerate(self.FREQUENCIES_HZ)) for j in range(2)])
        applied = [float(v) for v in np.asarray(u) + self.amplitude * probe]
        # the kernel holds `applied` until the next model step and regresses on it: both are
        # in its state (`held`, and the newest row of the input ring)
        state = self._kernel.__reduce__()[1][0]
        state["held"] = applied
        ring = state["u_ring"]
        width = len(applied)
        row = (ring["head"] - 1) % (len(ring["data"]) // width)
        ring["data"] = [*ring["data"][:row * width], *applied, *ring["data"][(row + 1) * width:]]
        self._kernel = type(self._kernel)._from_state(state)
        return np.asarray(applied)


class _StartCovariance(NampcController):
    """What the prototypes that start the RLS from their own covariance share: the kernel
    built, the identified estimates set with ``self._p0_start`` (one matrix per output)."""

    _p0_start: list[np.ndarray]

    def _build(self) -> Any:
        kernel = super()._build()
        kernel.set_thetas([np.asarray(t, dtype=float) for t in self.model.thetas],
                          p0=self._p0_start)
        return kernel


class RecordPrior(_StartCovariance):
    """RLS started from the identification record's information, ``P0 = scale (Phi' Phi)^-1``."""

    def __init__(self, model: Any, *, scale: float = 1.0, **options: Any) -> None:
        n = int(model.diagnostics["n_train"])
        self._p0_start = []
        for s in model._structures(kernels("core")):
            phi = np.asarray(s.regressor_matrix(model.y_data[:n], model.u_data[:n])[0])
            info = phi.T @ phi
            # the fit's own ridge (relative to the regressor scale) keeps it invertible
            info += float(model.diagnostics.get("ridge", 0.0)) * np.trace(info) / len(info) \
                * np.eye(len(info))
            p = float(scale) * np.linalg.inv(info)
            self._p0_start.append(0.5 * (p + p.T))
        super().__init__(model, **options)


class DirectionalForgetting(_Prototype):
    """The preset's forgetting factor applied only along this update's regressor (Kulhavý's
    directional forgetting): before each RLS update the information ``R = P^-1`` loses the
    share ``1 - lambda`` of what it holds in the direction of ``phi``,
    ``R <- R - (1 - lambda) R phi phi' R / (phi' R phi)``, i.e. ``P <- P + (1 - lambda) /
    (lambda phi' R phi) phi phi'``, and the kernel's own forgetting is 1.  Directions the
    closed loop does not excite keep what the record taught them.  ``phi`` is rebuilt from the
    model samples and held torques (no noise terms: the default structure has none)."""

    def __init__(self, model: Any, **options: Any) -> None:
        if any(name.startswith("e") for names in model.structures for name in names):
            raise SystemExit("directional forgetting rebuilds regressors without noise terms")
        self.directional = float(options.get("forgetting", DEFAULT_SETTINGS["forgetting"]))
        super().__init__(model, **{**options, "forgetting": 1.0})

    def _start(self, y0: np.ndarray) -> None:
        super()._start(y0)
        self._keep_history(y0, max(int(s.max_lag) for s in self._structures))
        self.discounts = 0

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        model_step = self._counter % self.decimation == 0
        sample = self._sample(y) if model_step else None
        u = super().step(k, y, reference)
        if sample is not None:
            self._record(sample, u)
        return u

    def _gate(self, errors: np.ndarray) -> None:
        super()._gate(errors)
        if not self._kernel.adapt or self.directional >= 1.0 or self._counter == 0:
            return
        ys, us = np.asarray(self._ys), np.asarray(self._us)
        es = np.zeros_like(ys)
        covariances = []
        for s, p in zip(self._structures, self._kernel.covariances):
            p = np.asarray(p, dtype=float)
            phi = np.asarray(s.regressor(ys, us, es), dtype=float)
            c = float(phi @ np.linalg.solve(p, phi))
            if c > 0.0 and math.isfinite(c):
                p = p + ((1.0 - self.directional) / (self.directional * c)) * np.outer(phi, phi)
            covariances.append(0.5 * (p + p.T))
        self._kernel.set_thetas([np.asarray(t) for t in self._kernel.thetas], p0=covariances)
        self.discounts += 1


class HeldResponse(_StartCovariance):
    """RLS confined to the parameter changes that keep the identified models' linear frequency
    response at ``hold_hz``: for each output's model and each frequency, the four polynomial
    values ``sum_l theta_l z^-l`` of its dy1, dy2, u1 and u2 terms (which fix the response
    there) are linear in the estimates, so the RLS starting from ``P0 = p0 N N'`` (``N`` an
    orthonormal basis of the changes that leave them unchanged) stays in that subspace (to
    ``1e-9 p0`` in the held directions, which keeps the covariance positive definite)."""

    def __init__(self, model: Any, *, hold_hz: tuple[float, ...] | str, **options: Any) -> None:
        if hold_hz == "modes":
            # from the model itself: its two lowest lightly damped modes and their midpoint
            (f1, _), (f2, _) = _mode_list(model, model.thetas)[:2]
            hold_hz = (f1, 0.5 * (f1 + f2), f2)
        self.hold_hz = tuple(float(f) for f in hold_hz)
        self.free_dims: list[int] = []
        self._p0_start = []
        n_out, n_in = int(model.n_outputs), int(model.n_inputs)
        period = float(model.model_period)
        p0 = float(options.get("p0", DEFAULT_SETTINGS["p0"]))
        for names in model.structures:
            factors = [parse_term(name, n_out, n_in) for name in names]
            rows = []
            for hz in self.hold_hz:
                z = np.exp(2j * np.pi * hz * period)
                groups: dict[tuple[str, int], np.ndarray] = {}
                for k, term in enumerate(factors):
                    if len(term) != 1 or term[0].power != 1:
                        continue  # a product's response is not a polynomial value
                    f = term[0]
                    row = groups.setdefault((f.kind, f.channel), np.zeros(len(names), complex))
                    row[k] = z ** (-f.lag)
                for row in groups.values():
                    rows += [row.real, row.imag]
            c = np.asarray(rows)
            _, sv, vt = np.linalg.svd(c)
            rank = int(np.sum(sv > 1e-9 * sv[0]))
            null = vt[rank:].T
            self.free_dims.append(null.shape[1])
            # the kernel takes a positive definite covariance: 1e-9 of p0 in the held directions
            self._p0_start.append(p0 * (null @ null.T + 1e-9 * np.eye(len(names))))
        super().__init__(model, **options)


def _variant(text: str) -> tuple[str, type[NampcController], dict[str, Any]]:
    name, _, value = text.partition("=")
    if name == "rest":
        return text, RestWindow, {"window": float(value)}
    if name == "restore":
        return text, RestWindow, {"window": float(value), "restore_only": True}
    if name == "window":
        return text, ExcitationWindow, {"window": float(value)}
    if name == "leak":
        return text, Leakage, {"leak": float(value)}
    if name == "fallback":
        return text, Fallback, {"window": int(value)}
    if name == "select":
        return text, HorizonFallback, {"starts": int(value)}
    if name == "probe":
        return text, ReferenceProbe, {"amplitude": float(value)}
    if name == "torque":
        a1, a2 = (float(v) for v in value.split(","))
        return text, TorqueProbe, {"amplitude": (a1, a2)}
    if name == "directional":
        extra: dict[str, Any] = {} if not value else {"forgetting": float(value)}
        return text, DirectionalForgetting, extra
    if name == "hold":
        held: tuple[float, ...] | str = ("modes" if value == "modes"
                                         else tuple(float(v) for v in value.split(",")))
        return text, HeldResponse, {"hold_hz": held}
    if name == "record":
        return text, RecordPrior, {"scale": float(value)} if value else {}
    raise argparse.ArgumentTypeError(
        "expected rest=S, restore=S, window=S, leak=S, fallback=W, select=S, probe=A, "
        "torque=A1,A2, record[=K], directional[=L] or hold=F1[,F2...], "
        f"got {text!r}")


def _tuning_objective(cls: type[NampcController], options: dict[str, Any]) -> float:
    """``J`` of :mod:`tlfm_rs.tuning` (mm) for the prototype ``cls`` at ``options``: the loop of
    :func:`tlfm_rs.tuning.evaluate`, which builds its controllers from the registry, with the
    prototype built here instead."""
    values = []
    for key, kw in TUNING_SCENARIOS.items():
        kw = {**kw, "duration": TUNING_DURATION}
        sensors = kw.get("sensors")
        draws = ([dataclasses.replace(sensors, seed=s) for s in NOISE_SEEDS]
                 if isinstance(sensors, Sensors) and not sensors.is_ideal else [sensors])
        per = []
        for draw in draws:
            run_kw = kw if draw is None else {**kw, "sensors": draw}
            spec = _model_spec(Job(key, "nampc", run_kw))
            result = run_scenario(cls(identify(**spec), **options), **run_kw)
            per.append(objective_value(result.metrics(), _rms_torque(result.torque)))
        values.append(float(np.mean(per)))
    return float(np.mean(values))


def _linear_terms(model: Any, thetas: Any) -> list[list[tuple[Any, float]]]:
    """Per output, the linear terms (factor, value) of the increment models at ``thetas``
    (products and powers left out)."""
    if any(target != "increment" for target in model.targets):
        raise SystemExit("--modes reads increment models (the default structure) only")
    n_out = int(model.n_outputs)
    terms = [[(parse_term(name, n_out, int(model.n_inputs)), float(v))
              for name, v in zip(names, theta)]
             for names, theta in zip(model.structures, thetas)]
    return [[(t[0], v) for t, v in p if len(t) == 1 and t[0].power == 1] for p in terms]


def _mode_list(model: Any, thetas: Any) -> list[tuple[float, float]]:
    """Lightly damped modes (frequency Hz, damping ratio) of the increment models' linear
    autoregression ``dy(k) = sum_l A_l dy(k - l) + ...`` at ``thetas``, over both outputs."""
    n_out = int(model.n_outputs)
    parts = _linear_terms(model, thetas)
    lags = max((f.lag for p in parts for f, _ in p if f.kind == "dy"), default=1)
    companion = np.zeros((n_out * lags, n_out * lags))
    for i, p in enumerate(parts):
        for f, v in p:
            if f.kind == "dy":
                companion[i, (f.lag - 1) * n_out + f.channel] += v
    companion[n_out:, :-n_out] = np.eye(n_out * (lags - 1))
    s = np.log(np.linalg.eigvals(companion).astype(complex)) / float(model.model_period)
    modes = sorted((abs(x.imag) / (2 * np.pi), -x.real / abs(x)) for x in s if x.imag > 1e-9)
    # below 0.1 Hz: real poles near z = 1 split by rounding, not oscillations
    return [(f, z) for f, z in modes if z < 0.3 and f > 0.1]


def _modes(model: Any, thetas: Any) -> str:
    """:func:`_mode_list` as "f Hz (zeta)"."""
    return ", ".join(f"{f:.2f} Hz ({z:.3f})" for f, z in _mode_list(model, thetas))


def _gain(model: Any, thetas: Any, hz: float) -> float:
    """|y2 / u2| (rad per N m) of the models' linear part at ``hz``: ``A(z) dy = B(z) u``,
    ``y = dy / (1 - z^-1)``, ``z = exp(2 pi j hz T)``."""
    n_out, n_in = int(model.n_outputs), int(model.n_inputs)
    z = np.exp(2j * np.pi * hz * float(model.model_period))
    a = np.zeros((n_out, n_out), dtype=complex)
    b = np.zeros((n_out, n_in), dtype=complex)
    for i, p in enumerate(_linear_terms(model, thetas)):
        for f, v in p:
            if f.kind == "dy":
                a[i, f.channel] += v * z ** (-f.lag)
            elif f.kind == "u":
                b[i, f.channel] += v * z ** (-f.lag)
    return float(abs(np.linalg.solve(np.eye(n_out) - a, b)[1, 1] / (1.0 - 1.0 / z)))


def _print_modes() -> None:
    preset = tuned_options("nampc")
    scenarios = check_scenarios((0,))
    keys = [key for line in check_lines((0,)) if "-> 1.0 kg" in line.key
            for key in line.scenarios]
    first = scenarios[keys[0]]
    spec = _model_spec(Job(keys[0], "nampc", dict(first.kwargs)))
    model = identify(**spec)
    heavy = identify(**{**spec, "payload_hint": 1.0})
    # where the heavier arm's loop rings (8.5 Hz): its second lightly damped mode
    ring = _mode_list(heavy, heavy.thetas)[1][0]

    def row(label: str, m: Any, thetas: Any) -> str:
        return (f"| {label} | {_modes(m, thetas)} | {_gain(m, thetas, 0.5):.3g} | "
                f"{_gain(m, thetas, ring):.3g} |")

    print("| model | lightly damped modes: frequency (damping ratio) | |y2/u2| at 0.5 Hz "
          f"(rad/(N m)) | at {ring:.2f} Hz |")
    print("|---|---|---|---|")
    print(row("identified at 0.157 kg", model, model.thetas))
    for key in keys:
        ctrl = NampcController(copy.deepcopy(model), **preset)
        taken: dict[int, list[np.ndarray]] = {}
        step = ctrl.step

        def taking_step(k: int, y: np.ndarray, reference: np.ndarray,
                        ctrl: NampcController = ctrl, taken: dict = taken,
                        step: Any = step) -> np.ndarray:
            if k in (3999, 7999):
                taken[k] = ctrl.thetas
            return step(k, y, reference)

        ctrl.step = taking_step  # type: ignore[method-assign]
        run_scenario(ctrl, **scenarios[key].kwargs)
        for k, when in ((3999, "4 s (the move's end)"), (7999, "8 s")):
            print(row(f"{key}: adapted by {when}", model, taken[k]))
    print(row("identified at 1.0 kg (diagnostic)", heavy, heavy.thetas))


def _cell(m: dict[str, Any]) -> str:
    """A run's late deflection / link-2 max error (mm) and, if so, its instability."""
    late = "n/a" if math.isnan(m["late_deflection_mm"]) else f"{m['late_deflection_mm']:.3g}"
    return (f"{late} / {m['link2_max_mm']:.3g}"
            + ("" if m["stable"] else f", UNSTABLE (growth {_number(m['growth_ratio'])})"))


def _print_survey(variants: list[tuple[str, type[NampcController], dict[str, Any]]],
                  presets: str | None = None) -> None:
    preset = tuned_options("nampc", presets)
    print("| variant | " + " | ".join(SURVEY) + " |")
    print("|---|" + "---|" * len(SURVEY))
    for label, cls, extra in variants:
        cells = []
        for key in SURVEY:
            model, kw, _ = survey_run(key, "nampc")
            ctrl = cls(copy.deepcopy(model), **{**preset, **extra})
            cells.append(_cell(measure(run_scenario(ctrl, **kw))))
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
    for name in ("nac", "pdff", "stc"):
        cells = []
        for key in SURVEY:
            model, kw, hint = survey_run(key, name)
            ctrl = make_controller(name, model=model, payload_hint=hint, preset=presets or True)
            cells.append(_cell(measure(run_scenario(ctrl, **kw))))
        print(f"| {name.upper().replace('PDFF', 'PD+FF')} (preset) | " + " | ".join(cells) + " |",
              flush=True)


def _number(value: Any) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def _register(variant: tuple[str, type[NampcController], dict[str, Any]]) -> None:
    """Make the registry's ``nampc`` (in this process) build the prototype ``variant``."""
    import tlfm_rs.controllers as registry

    _, cls, extra = variant

    def factory(*, payload_hint: float | None = None, model: Any = None,
                **options: Any) -> NampcController:
        return cls(model, **{**extra, **options})

    registry.CONTROLLERS["nampc"] = factory


def _run_procedure(args: argparse.Namespace) -> None:
    """``--tune`` / ``--checks``: the tuning procedure or the acceptance grid for a prototype."""
    if args.tune is not None:
        if args.out is None:
            raise SystemExit("--tune needs --out FILE")
        import shutil

        from tlfm_rs.tuning import PRESETS_PATH, tune

        _register(args.tune)
        shutil.copy(PRESETS_PATH, args.out)
        tune("nampc", out=args.out, storage=f"{args.out}.journal",
             note=f"prototype {args.tune[0]} (scripts/adaptation_variants.py)")
        return
    _register(args.checks)
    import runpy
    import sys
    from pathlib import Path

    # one process: worker processes would build the registry's own nampc
    path = str(Path(__file__).with_name("nampc_checks.py"))
    sys.argv = [path, "--seeds", "0,1,2", "--jobs", "1",
                *(["--presets", args.presets] if args.presets else [])]
    runpy.run_path(path, run_name="__main__")


def main() -> None:
    """Run the preset and every prototype; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("variants", nargs="*", type=_variant,
                        help="rest=S, restore=S, window=S, leak=S, fallback=W, select=S, "
                             "probe=A, "
                             "torque=A1,A2, record[=K], directional[=L] or hold=F1[,F2...] "
                             "(repeat)")
    parser.add_argument("--survey", action="store_true",
                        help="run the payload changes of SURVEY instead (no tuning objective)")
    parser.add_argument("--presets", metavar="FILE",
                        help="with --survey: every controller's preset from FILE (a presets "
                             "file written by tlfm_rs.tuning.tune)")
    parser.add_argument("--modes", action="store_true",
                        help="print the models' lightly damped modes instead")
    parser.add_argument("--tune", metavar="VARIANT", type=_variant,
                        help="run the tuning procedure for NAMPC as this prototype")
    parser.add_argument("--checks", metavar="VARIANT", type=_variant,
                        help="run the acceptance grid with NAMPC as this prototype")
    parser.add_argument("--out", metavar="FILE", help="with --tune: the presets file written")
    args = parser.parse_args()
    if args.modes:
        _print_modes()
        return
    if args.tune is not None or args.checks is not None:
        _run_procedure(args)
        return
    preset = tuned_options("nampc")
    variants: list[tuple[str, type[NampcController], dict[str, Any]]] = [
        ("preset", NampcController, {}), *args.variants]
    if args.survey:
        _print_survey(variants, args.presets)
        return
    scenarios = check_scenarios((0,))
    keys = [key for line in check_lines((0,)) if "-> 1.0 kg" in line.key
            for key in line.scenarios]
    print("| variant | tuning J (mm) | " + " | ".join(keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for label, cls, extra in variants:
        options = {**preset, **extra}
        cells = []
        for key in keys:
            s = scenarios[key]
            spec = _model_spec(Job(key, "nampc", dict(s.kwargs), model_payload=s.model_payload))
            model = copy.deepcopy(identify(**spec))
            m = measure(run_scenario(cls(model, **options), **s.kwargs))
            cells.append(f"{m['late_deflection_mm']:.3g} mm late, {m['link2_max_mm']:.3g} mm max"
                         + ("" if m["stable"] else f", UNSTABLE (growth {_number(m['growth_ratio'])})"))
        print(f"| {label} | {_tuning_objective(cls, options):.5f} | " + " | ".join(cells) + " |",
              flush=True)


if __name__ == "__main__":
    main()
