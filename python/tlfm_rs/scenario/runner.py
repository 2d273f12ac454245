"""The scenario runner and the protocols it runs: one controller on the flexible-arm plant.

A scenario drives the flexible-arm plant at a fixed tick (1 ms by default) with one controller:

1. measure the tip angles through the scenario's sensor model (:class:`tlfm_rs.Sensors`:
   noise, quantisation, bias),
2. ask the controller for the two joint torques, giving it a preview of the reference,
3. clip the torques to the actuator limits and record what was applied,
4. advance the plant one tick (zero-order hold).

Times are in s, angles in rad, torques in N m and tip deflections in m throughout; the metrics
convert to mm / mrad where their names say so.  See ``docs/study.md`` for the metric definitions.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tlfm_rs._validate import integer, non_negative, pair, positive, real
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError
from tlfm_rs.scenario.result import TORQUE_LIMIT_NM, ScenarioResult
from tlfm_rs.trajectory import paper_reference

__all__ = [
    "DIVERGENCE_DEFLECTION",
    "DIVERGENCE_RAD",
    "MAX_DURATION_S",
    "REFERENCE_PREVIEW_S",
    "Controller",
    "Plant",
    "run_scenario",
]

#: The runner stops early (and marks the run unstable) once any tracking error exceeds this (rad)
#: or the plant state goes non-finite, so a diverging loop never fills a long run with garbage.
DIVERGENCE_RAD = 2.0

#: The runner also stops once a tip deflection exceeds this fraction of its link's length: far
#: outside the small-deflection regime the assumed-modes plant describes.
DIVERGENCE_DEFLECTION = 0.2

#: Longest run :func:`run_scenario` accepts, s: 600 000 ticks at 1 ms, about 50 MB of records.
MAX_DURATION_S = 600.0

#: The reference window (s) the runner offers every controller at every tick: the longest
#: horizon any controller's tuning range allows (NAMPC and NAC up to 50 model periods of 10 ms),
#: so no controller sees more of the future than another may use.
REFERENCE_PREVIEW_S = 0.5


# --------------------------------------------------------------------------------------------
# Protocols
# --------------------------------------------------------------------------------------------


@runtime_checkable
class Controller(Protocol):
    """What the scenario runner needs from a controller (one call per tick).

    Attributes
    ----------
    name : str
        Short label used in tables, plots and JSON (e.g. ``"nampc"``).
    preview : int
        Number of future reference samples the controller needs at every tick (``≥ 0``, at
        most :data:`MAX_DURATION_S` worth of ticks).

    Notes
    -----
    Tick ``k`` is time ``k·dt``.  At tick ``k`` the runner calls ``step(k, y, reference)`` with
    the measured tip angles ``y`` (rad, shape ``(2,)``, noisy if the scenario says so) and
    ``reference[i] = r(k + 1 + i)``, ``i = 0 … P−1`` (rad, shape ``(P, 2)``), where
    ``P = max(preview, round(REFERENCE_PREVIEW_S / dt))``: every controller is offered the
    same window of the reference (:data:`REFERENCE_PREVIEW_S`), and more if it asks for more;
    beyond the end of the run the preview continues the analytic reference, so a short run
    sees the same preview as the same window of a long one).  The returned torques
    (N m, shape ``(2,)``) are held over ``[k·dt, (k+1)·dt)``; the runner clips them to its
    ``torque_limit`` and records the clipped values.  The controller is never told about a
    payload change.  ``reset`` is called once before tick 0.
    """

    name: str
    preview: int

    def reset(self, y0: np.ndarray, *, dt: float) -> None:
        """Prepare a new run from the measured initial tip angles ``y0`` (rad); tick ``dt`` s."""
        ...

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Joint torques (N m, shape (2,)) for tick ``k`` given measurement and preview."""
        ...


@runtime_checkable
class Plant(Protocol):
    """The part of :class:`tlfm_rs.plant.FlexibleArm` the runner uses (tests may stand in)."""

    def reset(self) -> None: ...

    def step(self, tau: np.ndarray, dt: float, substeps: int = 1) -> Any: ...

    def tip_angles(self) -> np.ndarray: ...

    def tip_deflections(self) -> np.ndarray: ...

    def set_payload(self, kg: float) -> None: ...


def _link_lengths(params: Any) -> np.ndarray:
    """Link lengths (m) from a parameter object, trying the usual attribute spellings."""
    for names in (("l1", "l2"),):
        if all(hasattr(params, n) for n in names):
            return np.array([float(getattr(params, n)) for n in names])
    for name in ("lengths", "link_lengths", "l"):
        val = getattr(params, name, None)
        if val is not None:
            arr = np.asarray(val, dtype=float).ravel()
            if arr.size == 2:
                return arr
    links = getattr(params, "links", None)
    if links is not None and len(links) == 2:
        return np.array([float(getattr(lk, "length", getattr(lk, "l", np.nan))) for lk in links])
    raise SettingError("params does not expose the link lengths (expected attributes l1, l2)")


def _joint_angles(arm: Any) -> np.ndarray | None:
    fn = getattr(arm, "joint_angles", None)
    if callable(fn):
        return np.asarray(fn(), dtype=float)
    return None


# --------------------------------------------------------------------------------------------
# Runner
# --------------------------------------------------------------------------------------------


def run_scenario(
    controller: Controller,
    *,
    payload: float = 0.157,
    target: Sequence[float] = (math.pi / 4, math.pi / 6),
    td: float = 4.0,
    duration: float = 8.0,
    payload_switch: tuple[float, float] | None = None,
    noise: float | Sequence[float] = 0.0,
    seed: int = 0,
    sensors: Any = None,
    dt: float = 1e-3,
    params: Any = None,
    torque_limit: float | Sequence[float] = TORQUE_LIMIT_NM,
    substeps: int = 1,
    modes_per_link: int = 2,
    plant: Plant | None = None,
) -> ScenarioResult:
    """Run one closed-loop scenario of the paper (eq. 62 reference) and record it.

    Parameters
    ----------
    controller : Controller
        Any object following :class:`Controller`.
    payload : float
        Payload mass at the start, kg (``≥ 0``; paper: 0.157 and 0.457).
    target : (2,) sequence of float
        Final reference tip angles, rad.
    td : float
        Duration of the reference move, s (``> 0``).
    duration : float
        Length of the run, s (``dt ≤ duration ≤`` :data:`MAX_DURATION_S`); the last sample is
        at ``round(duration/dt)·dt``.  It may end before the move does (``duration < td``).
    payload_switch : (t_s, kg), optional
        Change the payload to ``kg`` at the first tick with ``t ≥ t_s`` (``0 ≤ t_s ≤
        duration``), without telling the controller.
    noise : float or (2,) sequence of float
        Shorthand for ``sensors=Sensors(noise=noise, seed=seed)``: standard deviation (rad) of
        Gaussian noise added to the measured tip angles the controller sees (the recorded
        ``tip_angle`` stays true).
    seed : int
        Shorthand: seed of the noise generator (``≥ 0``).
    sensors : Sensors, optional
        The sensor model of the measured tip angles (noise, quantisation, bias, seed; see
        :class:`tlfm_rs.Sensors`).  Default: ``noise`` / ``seed`` above (ideal sensors when
        both are left at 0).  Giving ``sensors`` together with a non-zero ``noise`` or
        ``seed`` is an error.
    dt : float
        Control tick, s (``0 < dt ≤ 0.1``).
    params : PlantParams, optional
        Plant parameters (default: ``PlantParams.quanser_2dsfl``); ``payload`` always wins
        over the payload inside ``params``.
    torque_limit : float or (2,) sequence of float
        Symmetric actuator limits, N m (``> 0``); default :data:`TORQUE_LIMIT_NM`.
    substeps : int
        Integrator sub-steps of the plant per tick (``≥ 1``).
    modes_per_link : int
        Assumed modes per link of the plant (``≥ 1``).
    plant : Plant, optional
        A ready plant object to use instead of building a ``FlexibleArm`` (``params`` is then
        only used for the link lengths; ``reset`` and ``set_payload(payload)`` are called).

    Returns
    -------
    ScenarioResult

    Raises
    ------
    SettingError
        If a keyword is out of range (the message names it).
    ShapeError
        If the controller returns something other than two torques.

    Notes
    -----
    The run stops early, marks itself unstable and pads the remaining rows with NaN when the
    plant state or the controller output goes non-finite, a tracking error exceeds
    :data:`DIVERGENCE_RAD` or a tip deflection exceeds :data:`DIVERGENCE_DEFLECTION` times its
    link length.
    """
    # ---- validate every keyword -----------------------------------------------------------
    for attr in ("reset", "step"):
        if not callable(getattr(controller, attr, None)):
            raise SettingError(f"controller must have a callable {attr}() (see Controller)")
    name = getattr(controller, "name", None)
    if not isinstance(name, str) or not name:
        raise SettingError("controller.name must be a non-empty string")
    preview = integer(getattr(controller, "preview", None), "controller.preview", 0)
    payload = non_negative(payload, "payload")
    target_arr = pair(target, "target")
    td = positive(td, "td")
    dt = positive(dt, "dt")
    if dt > 0.1:
        raise SettingError(f"dt must be <= 0.1 s, got {dt!r}")
    if preview * dt > MAX_DURATION_S:  # the reference array holds the run plus the preview
        raise SettingError(f"controller.preview must cover at most {MAX_DURATION_S:g} s "
                           f"({round(MAX_DURATION_S / dt)} ticks of {dt:g} s), got {preview}")
    duration = positive(duration, "duration")
    if duration < dt:
        raise SettingError(f"duration must be >= dt ({dt} s), got {duration!r}")
    if duration > MAX_DURATION_S:
        raise SettingError(
            f"duration {duration:g} s is outside the supported range (at most "
            f"{MAX_DURATION_S:g} s)"
        )
    switch: tuple[float, float] | None = None
    if payload_switch is not None:
        try:
            ts_raw, kg_raw = payload_switch
        except (TypeError, ValueError):
            raise SettingError(
                f"payload_switch must be (time_s, kg) or None, got {payload_switch!r}"
            ) from None
        ts = non_negative(ts_raw, "payload_switch time")
        kg = non_negative(kg_raw, "payload_switch mass")
        if ts > duration:
            raise SettingError(
                f"payload_switch time must be within the run (<= {duration} s), got {ts!r}"
            )
        switch = (ts, kg)
    from tlfm_rs.sensors import resolve

    if sensors is None:
        seed = integer(seed, "seed", 0)
    meter = resolve(sensors, noise, seed)
    substeps = integer(substeps, "substeps", 1)
    modes_per_link = integer(modes_per_link, "modes_per_link", 1)
    if np.ndim(torque_limit) == 0:
        limit = np.full(2, real(torque_limit, "torque_limit"))
    else:
        limit = pair(torque_limit, "torque_limit")
    if not np.all(np.isfinite(limit)) or np.any(limit <= 0):
        raise SettingError(f"torque_limit must be finite and > 0, got {torque_limit!r}")

    # ---- plant ----------------------------------------------------------------------------
    if plant is None:
        from tlfm_rs.params import PlantParams
        from tlfm_rs.plant import FlexibleArm

        base = PlantParams.quanser_2dsfl(payload=payload) if params is None else params
        if params is not None:
            base = base.with_payload(payload)
        arm: Any = FlexibleArm(base, modes_per_link=modes_per_link)
        lengths = _link_lengths(base)
    else:
        if not isinstance(plant, Plant):
            raise SettingError("plant must provide reset, step, tip_angles, tip_deflections, "
                               "set_payload")
        arm = plant
        src = params if params is not None else getattr(plant, "params", None)
        lengths = _link_lengths(src) if src is not None else np.array([0.202, 0.202])
    arm.reset()
    if plant is not None:
        arm.set_payload(payload)

    # ---- reference, buffers ---------------------------------------------------------------
    n_ticks = round(duration / dt)
    n = n_ticks + 1
    t = np.arange(n) * dt
    preview = max(preview, round(REFERENCE_PREVIEW_S / dt))  # the same window for everyone
    # The reference is analytic: the preview past the run's last tick continues it, so a run
    # shorter than the move is not told to stop where the run happens to end.
    ref_all = paper_reference(np.arange(n + preview) * dt, target=target_arr, td=td)
    tip = np.full((n, 2), np.nan)
    defl = np.full((n, 2), np.nan)
    tau_rec = np.full((n, 2), np.nan)
    joint0 = _joint_angles(arm)
    joint = np.full((n, 2), np.nan) if joint0 is not None else None
    pos_fn = getattr(arm, "tip_position", None)
    pos = np.full((n, 2), np.nan) if callable(pos_fn) else None
    step_ns = np.zeros(n, dtype=np.int64)
    rng = meter.generator("run")
    switch_tick = None if switch is None else math.ceil(switch[0] / dt - 1e-9)

    y0 = np.asarray(arm.tip_angles(), dtype=float)
    for what, value in (("tip_angles", y0), ("tip_deflections", arm.tip_deflections())):
        if np.shape(value) != (2,):
            raise ShapeError(f"plant.{what}() must return 2 values, got shape "
                             f"{np.shape(value)}")
    y0_meas = meter.measure(y0, rng)
    controller.reset(y0_meas, dt=dt)

    stopped_at: float | None = None
    # The per-tick checks run on Python floats: numpy's reductions on two-element arrays cost
    # more than the rest of the runner's tick.  A NaN fails every comparison, so the bounds
    # below also stop the run on a non-finite angle or deflection.
    defl_bound = DIVERGENCE_DEFLECTION * lengths
    bound_d1, bound_d2 = float(defl_bound[0]), float(defl_bound[1])
    lim1, lim2 = float(limit[0]), float(limit[1])
    ref_rows = ref_all[:n].tolist()
    joint_fn = getattr(arm, "joint_angles", None) if joint is not None else None
    perf = time.perf_counter_ns
    for k in range(n):
        y = np.asarray(arm.tip_angles(), dtype=float)
        d = np.asarray(arm.tip_deflections(), dtype=float)
        y_meas = y0_meas if k == 0 else meter.measure(y, rng)
        (y1, y2), (d1, d2), (r1, r2) = y.tolist(), d.tolist(), ref_rows[k]
        if not (abs(r1 - y1) <= DIVERGENCE_RAD and abs(r2 - y2) <= DIVERGENCE_RAD
                and abs(d1) <= bound_d1 and abs(d2) <= bound_d2):
            stopped_at = float(t[k])
            break
        tip[k] = y
        defl[k] = d
        if joint is not None:
            joint[k] = joint_fn()  # type: ignore[misc]
        if pos is not None:
            pos[k] = pos_fn()  # type: ignore[misc]
        window = ref_all[k + 1 : k + 1 + preview]
        t0 = perf()
        u = controller.step(k, y_meas, window)
        step_ns[k] = perf() - t0
        u = np.asarray(u, dtype=float)
        if u.shape != (2,):
            raise ShapeError(f"controller {name!r} returned torques of shape {u.shape}, "
                             "expected (2,)")
        u1, u2 = u.tolist()
        if not (math.isfinite(u1) and math.isfinite(u2)):
            stopped_at = float(t[k])
            break
        tau = (min(max(u1, -lim1), lim1), min(max(u2, -lim2), lim2))
        tau_rec[k] = tau
        if k == n - 1:
            break
        if switch_tick is not None and k == switch_tick:
            arm.set_payload(switch[1])  # type: ignore[index]
        try:
            arm.step(np.array(tau), dt, substeps=substeps)
        except (NonFiniteError, FloatingPointError, OverflowError):
            stopped_at = float(t[k + 1])
            break

    scenario: dict[str, Any] = {
        "payload": payload,
        "target": [float(v) for v in target_arr],
        "td": td,
        "duration": float(t[-1]),
        "payload_switch": None if switch is None else [switch[0], switch[1]],
        "noise": max(meter.noise),
        "seed": meter.seed,
        "sensors": meter.to_dict(),
        "dt": dt,
        "torque_limit": [float(v) for v in limit],
        "substeps": substeps,
        "modes_per_link": modes_per_link,
    }
    if stopped_at is not None:
        # rows from the stop on are NaN; the tick at which the stop happened has no torque
        k_stop = int(np.searchsorted(t, stopped_at))
        tip[k_stop:] = np.nan
        defl[k_stop:] = np.nan
        tau_rec[k_stop:] = np.nan
        if joint is not None:
            joint[k_stop:] = np.nan
        if pos is not None:
            pos[k_stop:] = np.nan
        step_ns[k_stop:] = 0
        stopped_at = float(t[k_stop - 1]) if k_stop > 0 else 0.0
    return ScenarioResult(
        t=t,
        tip_angle=tip,
        reference=ref_all[:n].copy(),
        torque=tau_rec,
        tip_deflection=defl,
        joint_angle=joint,
        controller=name,
        scenario=scenario,
        link_lengths=lengths,
        step_time_ns=step_ns,
        stopped_at=stopped_at,
        tip_position=pos,
    )
