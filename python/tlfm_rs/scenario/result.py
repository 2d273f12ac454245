"""Results of a closed-loop run: the recorded signals, the metrics and the stability verdict.

Times are in s, angles in rad, torques in N m and tip deflections in m; the metrics convert to
mm / mrad where their names say so (``docs/study.md`` defines them).
"""

from __future__ import annotations

import csv
import json
import math
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tlfm_rs.errors import FileFormatError, ShapeError, TlfmError

__all__ = [
    "GROWTH_ALPHA",
    "GROWTH_LIMIT",
    "GROWTH_MIN_SAMPLES",
    "GROWTH_STARTS",
    "GROWTH_WINDOWS",
    "SATURATION_FRACTION",
    "SETTLING_FRACTION",
    "SETTLING_HOLD_S",
    "STABLE_ERROR_RAD",
    "TORQUE_LIMIT_NM",
    "GrowthTest",
    "ScenarioResult",
    "growth_ratio",
    "growth_test",
    "rigid_tip_position",
]

#: Default actuator limits (N m) per joint.  The paper's published torque peaks are 0.32-1.75 N m
#: (``docs/model.md``, "Published results"), so 2 N m leaves every controller the headroom it
#: used in the paper.
TORQUE_LIMIT_NM: tuple[float, float] = (2.0, 2.0)

#: A run is *stable* when every sample is finite and every tracking error stays below this (rad).
STABLE_ERROR_RAD = 0.5

#: Deflection settling threshold, as a fraction of the peak link-2 tip deflection.
SETTLING_FRACTION = 0.05

#: A run has *settled* when its link-2 deflection stays inside the settling band for at least
#: this long (s) before the end of the run (or for the last 10 % of a shorter run).
SETTLING_HOLD_S = 0.5

#: A run is unstable when a torque sits at its limit for more than this share of the samples.
SATURATION_FRACTION = 0.01

#: A run is unstable when, after the move, the link-2 deflection or a tracking error grows by
#: more than this fraction over the judged span (a growing oscillation, whatever its
#: amplitude), significantly against its own fluctuation: see :func:`growth_test`.
GROWTH_LIMIT = 0.2

#: Sub-windows of the judged span whose log-RMS the growth test follows.
GROWTH_WINDOWS = 8

#: The growth test tries segments starting at each of the first this many sub-windows, so a
#: transient at the start of the span (a payload switch as the move ends) does not hide the
#: growth after it.
GROWTH_STARTS = 4

#: Significance level of the growth test (over the segments tried and per signal).
GROWTH_ALPHA = 0.01

#: Fewest samples per sub-window for the growth test (shorter post-move records are not judged).
GROWTH_MIN_SAMPLES = 20


def rigid_tip_position(
    angles: np.ndarray, link_lengths: Sequence[float] | np.ndarray
) -> np.ndarray:
    """End-point position (m) of a rigid two-link arm at tip angles ``angles`` (rad).

    Parameters
    ----------
    angles : (N, 2) array_like
        Relative angles ``(θ1, θ2)`` in rad (link 2's angle relative to link 1).
    link_lengths : (2,) sequence of float
        ``l1, l2`` in m.

    Returns
    -------
    numpy.ndarray
        Shape ``(N, 2)``: ``[l1 cos θ1 + l2 cos(θ1 + θ2), l1 sin θ1 + l2 sin(θ1 + θ2)]``.
    """
    a = np.atleast_2d(np.asarray(angles, dtype=float))
    l1, l2 = (float(v) for v in np.asarray(link_lengths, dtype=float))
    g = a[:, 0] + a[:, 1]
    return np.column_stack([l1 * np.cos(a[:, 0]) + l2 * np.cos(g),
                            l1 * np.sin(a[:, 0]) + l2 * np.sin(g)])


@dataclass(frozen=True)
class GrowthTest:
    """Outcome of :func:`growth_test`.

    Attributes
    ----------
    ratio : float
        Fitted growth factor over the judged span (``exp(b·L)``, ``b`` the fitted slope of the
        log-RMS in 1/s, ``L`` the span in s) of the decisive signal and segment (see
        :func:`growth_test`); ``inf`` when a signal grows from exactly zero; NaN when not judged.
    p_value : float
        Significance of that growth (one-sided, adjusted for the segments tried): small means
        the rise of the log-RMS is consistent from sub-window to sub-window; 1.0 when no
        segment grows by more than :data:`GROWTH_LIMIT`; NaN when not judged.
    growing : bool
        ``ratio > 1 + GROWTH_LIMIT`` and ``p_value < GROWTH_ALPHA`` (False when not judged).
    """

    ratio: float
    p_value: float
    growing: bool


def _subwindow_log_rms(t: np.ndarray, x: np.ndarray, start: float, end: float,
                       k: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Centres (s) and log-RMS (Hann-weighted) of ``k`` equal sub-windows of ``[start, end]``."""
    edges = np.linspace(start, end, k + 1)
    cuts = np.searchsorted(t, edges, side="left")
    cuts[-1] = t.size
    centres = 0.5 * (edges[:-1] + edges[1:])
    ms = np.empty((k, x.shape[1]))
    for i in range(k):
        seg = x[cuts[i]:cuts[i + 1]]
        n = seg.shape[0]
        if n < GROWTH_MIN_SAMPLES:
            return None
        # a Hann taper: the mean square of a sinusoid no longer depends on where its periods
        # fall in the window (the rectangular window's ripple would read as scatter)
        w = np.sin(np.pi * (np.arange(n) + 0.5) / n) ** 2
        ms[i] = (w @ seg**2) / w.sum()
    return centres, ms


def growth_test(t: np.ndarray, signals: np.ndarray, *, move_end: float) -> GrowthTest:
    """Does a signal grow after the move, beyond what its own fluctuation explains?

    The judged span is ``[s, T]`` with ``T = t[-1]`` and ``s = max(T/2, move_end)``: the last
    half of the run, or all of the record after the move when the move ends later.  It is cut
    into :data:`GROWTH_WINDOWS` equal sub-windows; ``y_i`` is the log of the RMS of a signal
    over sub-window ``i`` (Hann-weighted), ``t_i`` its centre.  For each segment of
    sub-windows ``i0 .. K-1``, ``i0 < GROWTH_STARTS``:

    - the fitted growth is ``G = exp(b·L)``, ``b`` the least-squares slope of ``y_i`` on
      ``t_i`` over the segment and ``L = T - s`` (the growth that rate gives over the span);
    - its significance is the one-sided t-test of the mean of the ``n = K - i0 - 1``
      increments ``d_i = y_{i+1} - y_i`` (``n - 1`` degrees of freedom), their scatter
      the smaller of ``std(d_i)`` and ``std(d_{i+1} - d_i) / √2``, so that the smooth
      curvature of a deterministic record (a decaying transient beside the growth) does not
      count as scatter.  Testing increments rather than the residuals of the fit keeps the
      level when the sub-window values are strongly correlated, as for the slowly wandering
      envelope of a lightly damped mode driven by noise (sub-windows shorter than its
      correlation time are few effective samples: at worst a random walk, whose increments
      are independent); for less correlated values it is conservative.  The p-value is
      multiplied by the number of segments tried (Bonferroni).

    A signal is growing when some segment has ``G > 1 + GROWTH_LIMIT`` and an adjusted p-value
    below :data:`GROWTH_ALPHA`.  A signal exactly zero over a sub-window and not over a later
    one grows from rest (``ratio = inf``, ``p_value = 0``); a signal zero throughout does not
    grow.  Measured false-alarm and detection rates are in ``docs/study.md``.

    Parameters
    ----------
    t : (N,) ndarray
        Sample times, s.
    signals : (N, m) ndarray
        The signals judged (any units; each column on its own).
    move_end : float
        End of the reference move, s.

    Returns
    -------
    GrowthTest
        The decisive signal's result: the segment with the smallest adjusted p-value among
        those growing by more than :data:`GROWTH_LIMIT`, over every column; when none does,
        ``ratio`` is the largest full-span fitted growth and ``p_value`` 1.0.  Not judged
        (NaN, NaN, False) when a sub-window holds fewer than :data:`GROWTH_MIN_SAMPLES` samples
        or a value is non-finite.
    """
    from scipy.special import stdtr

    nan = GrowthTest(float("nan"), float("nan"), False)
    t = np.asarray(t, dtype=float)
    x = np.asarray(signals, dtype=float).reshape(t.size, -1)
    if t.size == 0:
        return nan
    end = float(t[-1])
    start = max(0.5 * end, float(move_end))
    judged = t >= start
    if not np.all(np.isfinite(x[judged])):
        return nan
    sub = _subwindow_log_rms(t[judged], x[judged], start, end, GROWTH_WINDOWS)
    if sub is None:
        return nan
    centres, ms = sub
    span = end - start
    limit = math.log1p(GROWTH_LIMIT)
    n_starts = min(GROWTH_STARTS, GROWTH_WINDOWS - 2)
    best: tuple[float, float] | None = None  # (p, ratio) of the decisive segment
    full = 0.0
    for col in ms.T:
        nonzero = col > 0
        if not nonzero.any():
            continue
        if not nonzero.all() and nonzero[int(np.argmin(nonzero)):].any():
            return GrowthTest(math.inf, 0.0, True)  # zero, then not: grows from rest
        y = 0.5 * np.log(col)
        for i0 in range(n_starts):
            tc, yc = centres[i0:], y[i0:]
            dt = tc - tc.mean()
            slope = float(dt @ yc / (dt @ dt))
            log_g = slope * span
            if i0 == 0:
                full = max(full, math.exp(log_g))
            if log_g <= limit:
                continue
            d = np.diff(yc)
            # the increments' scatter, or the scatter of their differences when smaller: a
            # smooth curvature (a decaying transient beside the growth) is not scatter
            sd = min(float(np.std(np.diff(d), ddof=1)) / math.sqrt(2.0), float(np.std(d, ddof=1)))
            if sd == 0.0:
                p = 0.0 if d.mean() > 0 else 1.0
            else:
                t_stat = float(d.mean()) / (sd / math.sqrt(d.size))
                p = float(1.0 - stdtr(d.size - 1, t_stat))
            p = min(1.0, p * n_starts)
            if best is None or p < best[0]:
                best = (p, math.exp(log_g))
    if best is None:
        return GrowthTest(full, 1.0, False)
    p, ratio = best
    return GrowthTest(ratio, p, bool(p < GROWTH_ALPHA))


def growth_ratio(t: np.ndarray, signals: np.ndarray, *, move_end: float) -> float:
    """The fitted growth factor of :func:`growth_test` (NaN when the record is not judged)."""
    return growth_test(t, signals, move_end=move_end).ratio


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------


@dataclass
class ScenarioResult:
    """Recorded closed-loop run.

    Attributes
    ----------
    t : (N,) ndarray
        Sample times in s (``k·dt``).
    tip_angle : (N, 2) ndarray
        True (noise-free) tip angles in rad.
    reference : (N, 2) ndarray
        Reference tip angles in rad.
    torque : (N, 2) ndarray
        Applied (clipped) joint torques in N m, held from ``t[k]`` to ``t[k+1]``.
    tip_deflection : (N, 2) ndarray
        Elastic tip deflections ``d_i(l_i)`` in m.
    joint_angle : (N, 2) ndarray or None
        Joint (hub) angles in rad, when the plant reports them.
    controller : str
        The controller's ``name``.
    scenario : dict
        The scenario settings (JSON-serialisable).
    link_lengths : (2,) ndarray
        ``l1, l2`` in m (converts link-2 angle error to tip error in mm).
    step_time_ns : (N,) ndarray of int64
        Wall-clock duration of each ``controller.step`` call in ns (0 after an early stop).
    stopped_at : float or None
        For a run the runner stopped because it diverged: the time (s) of the last valid
        sample; every row after it is NaN.  None for a complete run.
    tip_position : (N, 2) ndarray or None
        True Cartesian end-point position in m (deflections included), when the plant
        reports it (``FlexibleArm.tip_position``).
    """

    t: np.ndarray
    tip_angle: np.ndarray
    reference: np.ndarray
    torque: np.ndarray
    tip_deflection: np.ndarray
    joint_angle: np.ndarray | None = None
    controller: str = ""
    scenario: dict = field(default_factory=dict)
    link_lengths: np.ndarray = field(default_factory=lambda: np.array([0.202, 0.202]))
    step_time_ns: np.ndarray | None = None
    stopped_at: float | None = None
    tip_position: np.ndarray | None = None

    def __repr__(self) -> str:
        # a summary, not the arrays (a default dataclass repr prints every sample)
        n = int(np.asarray(self.t).shape[0])
        span = float(self.t[-1] - self.t[0]) if n > 1 else 0.0
        stop = "" if self.stopped_at is None else f", stopped at {self.stopped_at:g} s"
        label = _scenario_label(self.scenario)
        return (f"ScenarioResult(controller={self.controller!r}, {n} samples over {span:g} s"
                f"{', ' + label if label else ''}{stop})")

    # ---- derived signals ------------------------------------------------------------------

    @property
    def tracking_error(self) -> np.ndarray:
        """``e = reference − tip_angle`` in rad, shape (N, 2)."""
        return self.reference - self.tip_angle

    def reference_position(self) -> np.ndarray:
        """Rigid forward kinematics of the reference tip angles, m, shape (N, 2).

        ``p_r = [l1 cos r1 + l2 cos(r1 + r2), l1 sin r1 + l2 sin(r1 + r2)]``: where the end
        effector is when both links are straight and at their reference tip angles.
        """
        return rigid_tip_position(self.reference, self.link_lengths)

    @property
    def cartesian_error(self) -> np.ndarray:
        """Distance between the true end point and :meth:`reference_position`, m, shape (N,).

        The true end point is ``tip_position`` (deflections included) when the plant reported
        it, otherwise the rigid forward kinematics of the true tip angles.
        """
        tip = self.tip_position
        if tip is None:
            tip = rigid_tip_position(self.tip_angle, self.link_lengths)
        return np.linalg.norm(tip - self.reference_position(), axis=1)

    def metrics(self) -> dict[str, Any]:
        """Scalar summary of the run (plain Python types, JSON-ready; None where a key has no
        value, as listed below).

        Returns
        -------
        dict
            ``max_cartesian_error_mm`` and ``rms_cartesian_error_mm`` (float: max and RMS of
            :attr:`cartesian_error`, mm),
            ``max_tracking_error_mm`` ([link 1, link 2], ``l_i·max|e_i|``, mm),
            ``max_link2_error_mm`` (float, the link-2 tip arc ``l2·max|e2|``, mm: the paper's
            metric),
            ``max_tip_deflection_mm`` (float, link 2, max |d2|),
            ``max_tracking_error_mrad`` ([link 1, link 2]),
            ``rms_tracking_error_mrad`` ([link 1, link 2], over the whole run),
            ``final_tracking_error_mrad`` ([link 1, link 2], |e| at the last sample),
            ``max_torque_nm`` ([joint 1, joint 2], max |τ|),
            ``torque_at_limit_fraction`` (float, share of the samples with a torque at its
            limit),
            ``deflection_settling_s`` (float or None: time of the last sample at which |d2|
            exceeds 5 % of its peak, 0.0 if the deflection is identically zero; None when the
            run never settles),
            ``settled`` (bool: the deflection stays inside the 5 % band for the last
            :data:`SETTLING_HOLD_S` s of the run, or the last 10 % of it if shorter),
            ``growth_ratio`` (float or None: the fitted growth factor over the judged span of
            the growth test, :func:`growth_test`; None when the record after the move is too
            short to judge),
            ``growth_p`` (float or None: that growth's significance, the test's adjusted
            one-sided p-value; 1.0 when nothing grows by more than 20 %),
            ``controller_step_us`` ({``median``, ``p99``} wall time of ``controller.step``),
            ``stable`` (bool: see Notes),
            ``unstable_because`` (str: each criterion of ``stable`` the run fails, in words,
            joined by ``"; "``; empty when stable).

        Notes
        -----
        ``stable`` is False when any of these holds (``docs/study.md``):

        - a sample is non-finite or the run stopped early, or an ``|e_i|`` reaches
          :data:`STABLE_ERROR_RAD`;
        - a torque sits at its limit (``scenario["torque_limit"]``, default
          :data:`TORQUE_LIMIT_NM`) for more than :data:`SATURATION_FRACTION` of the samples;
        - an oscillation grows (:func:`growth_test`): after the move (``scenario["td"]``; a
          result without it is not judged on growth), over the judged span ``[s, T]``,
          ``s = max(T/2, td)``, the log-RMS of the link-2 deflection or of either tracking
          error over :data:`GROWTH_WINDOWS` (8) sub-windows, fitted by a straight line in time,
          gives a growth of more than :data:`GROWTH_LIMIT` (20 %) over the span, and the rise
          is significant against the scatter of the sub-window values: the one-sided t-test
          of the mean increment between consecutive sub-windows, which holds its level for
          the strongly correlated values of a noise-driven, lightly damped mode, gives an
          adjusted p-value below :data:`GROWTH_ALPHA` (0.01).  The segment judged may start
          at any of the first :data:`GROWTH_STARTS` (4) sub-windows (p-values multiplied by 4),
          so a transient after the move does not hide a growth after it.  A growing
          oscillation is flagged whatever its amplitude; stationary fluctuation is flagged in
          at most about 1 % of runs per signal (measured, ``docs/study.md``).

        On a run stopped early (``stopped_at`` set) the extrema, RMS and final values are taken
        over the samples recorded before the stop.
        """
        n_valid = self._n_valid()
        sl = slice(0, max(n_valid, 1))
        e = self.tracking_error[sl]
        d2 = np.abs(self.tip_deflection[sl, 1])
        tau = self.torque[sl]
        lengths = np.asarray(self.link_lengths, dtype=float)
        abs_e = np.abs(e)
        t_valid = self.t[sl]

        def _max(x: np.ndarray, axis: int | None = None) -> Any:
            with np.errstate(all="ignore"):
                return np.nanmax(x, axis=axis) if np.any(np.isfinite(x)) else np.nan

        peak = _max(d2)
        settling: float | None = 0.0
        settled = True
        if np.isfinite(peak) and peak > 0:
            above = np.flatnonzero(d2 > SETTLING_FRACTION * peak)
            settling = float(t_valid[above[-1]]) if above.size else 0.0
            t_end = float(t_valid[-1])
            hold = min(SETTLING_HOLD_S, 0.1 * t_end)
            settled = bool(self.stopped_at is None and t_end - settling >= hold - 1e-12)
        elif not np.isfinite(peak):
            settled = False
        if not settled:
            settling = None

        if self.step_time_ns is not None and n_valid > 0:
            us = np.asarray(self.step_time_ns[:n_valid], dtype=float) / 1e3
            step_us = {"median": float(np.median(us)), "p99": float(np.percentile(us, 99))}
        else:
            step_us = {"median": float("nan"), "p99": float("nan")}

        finite = bool(
            self.stopped_at is None
            and np.all(np.isfinite(self.tip_angle))
            and np.all(np.isfinite(self.torque))
            and np.all(np.isfinite(self.tip_deflection))
        )
        limit = np.asarray(self.scenario.get("torque_limit", TORQUE_LIMIT_NM), dtype=float)
        with np.errstate(invalid="ignore"):
            at_limit = np.any(np.abs(tau) >= limit * (1.0 - 1e-9), axis=1)
        sat_fraction = float(np.mean(at_limit)) if at_limit.size else 0.0
        td = self.scenario.get("td")
        growth = GrowthTest(float("nan"), float("nan"), False) if td is None else growth_test(
            t_valid, np.column_stack([self.tip_deflection[sl, 1], e]), move_end=float(td)
        )
        # each failed criterion of `stable`, in words (the checks and tables quote them)
        reasons: list[str] = []
        if self.stopped_at is not None:
            reasons.append(f"run stopped at {self.stopped_at:g} s (divergence)")
        elif not finite:
            reasons.append("a non-finite sample")
        with np.errstate(invalid="ignore"):
            worst_e = float(_max(abs_e))
        if math.isfinite(worst_e) and worst_e >= STABLE_ERROR_RAD:
            reasons.append(f"tracking error {worst_e * 1e3:.4g} mrad "
                           f"(bound {STABLE_ERROR_RAD * 1e3:g})")
        if sat_fraction > SATURATION_FRACTION:
            reasons.append(f"torque at its limit {100 * sat_fraction:.3g} % of the run "
                           f"(bound {100 * SATURATION_FRACTION:g} %)")
        if growth.growing:
            reasons.append(f"growth {growth.ratio:.3g} after the move, p {growth.p_value:.2g}")
        stable = not reasons
        with np.errstate(all="ignore"):
            rms = np.sqrt(np.nanmean(e**2, axis=0))
            cart = self.cartesian_error[sl]
            cart_rms = float(np.sqrt(np.nanmean(cart**2)))
        per_link = [float(v * 1e3) for v in lengths * _max(abs_e, axis=0)]
        return {
            "max_cartesian_error_mm": float(_max(cart) * 1e3),
            "rms_cartesian_error_mm": cart_rms * 1e3,
            "max_tracking_error_mm": per_link,
            "max_link2_error_mm": per_link[1],
            "max_tip_deflection_mm": float(peak * 1e3),
            "max_tracking_error_mrad": [float(v * 1e3) for v in _max(abs_e, axis=0)],
            "rms_tracking_error_mrad": [float(v * 1e3) for v in rms],
            "final_tracking_error_mrad": [float(v * 1e3) for v in abs_e[-1]],
            "max_torque_nm": [float(v) for v in _max(np.abs(tau), axis=0)],
            "torque_at_limit_fraction": sat_fraction,
            "deflection_settling_s": settling,
            "settled": settled,
            "growth_ratio": None if math.isnan(growth.ratio) else float(growth.ratio),
            "growth_p": None if math.isnan(growth.p_value) else float(growth.p_value),
            "controller_step_us": step_us,
            "stable": stable,
            "unstable_because": "; ".join(reasons),
        }

    def _n_valid(self) -> int:
        if self.stopped_at is None:
            return int(self.t.size)
        return int(np.searchsorted(self.t, self.stopped_at, side="right"))

    # ---- plotting -------------------------------------------------------------------------

    def plot(self, ax: Any = None, path: str | Path | None = None) -> Any:
        """Plot tip angles vs reference, link-2 error and deflection, and the torques.

        Parameters
        ----------
        ax : sequence of three matplotlib Axes, optional
            Where to draw (angles, link-2 error/deflection, torques).  Default: a new
            three-panel :class:`matplotlib.figure.Figure` (no pyplot, safe without a display).
        path : str or Path, optional
            Save the figure there (format from the suffix, e.g. ``.png``).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from matplotlib.figure import Figure

        if ax is None:
            fig = Figure(figsize=(8, 8), constrained_layout=True)
            axes = fig.subplots(3, 1, sharex=True)
        else:
            axes = list(ax)
            if len(axes) != 3:
                raise ShapeError(f"ax must hold 3 Axes, got {len(axes)}")
            fig = axes[0].figure
        a0, a1, a2 = axes
        for i, color in enumerate(("C0", "C1")):
            a0.plot(self.t, self.tip_angle[:, i], color=color, label=f"tip angle {i + 1}")
            a0.plot(self.t, self.reference[:, i], color=color, ls="--", lw=1,
                    label=f"reference {i + 1}")
        a0.set_ylabel("angle (rad)")
        a0.legend(loc="best", fontsize="small")
        a0.set_title(f"{self.controller}: {_scenario_label(self.scenario)}")
        l2 = float(self.link_lengths[1])
        a1.plot(self.t, self.tracking_error[:, 1] * l2 * 1e3, label="link-2 tip error")
        a1.plot(self.t, self.tip_deflection[:, 1] * 1e3, label="link-2 tip deflection")
        a1.set_ylabel("link 2 (mm)")
        a1.legend(loc="best", fontsize="small")
        a2.plot(self.t, self.torque[:, 0], label="joint 1")
        a2.plot(self.t, self.torque[:, 1], label="joint 2")
        a2.set_ylabel("torque (N m)")
        a2.set_xlabel("time (s)")
        a2.legend(loc="best", fontsize="small")
        switch = self.scenario.get("payload_switch") if self.scenario else None
        if switch:
            for a in axes:
                a.axvline(float(switch[0]), color="0.3", ls=":", lw=1.0, zorder=0)
            a0.text(float(switch[0]), 0.02, f" payload → {float(switch[1]):g} kg",
                    transform=a0.get_xaxis_transform(), fontsize="x-small", color="0.3")
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)  # as save() does
            fig.savefig(str(path), dpi=120)
        return fig

    # ---- persistence ----------------------------------------------------------------------

    #: CSV header: every column name ends in its unit, and quantities that :meth:`metrics`
    #: reports use its units (deflection and tip error in mm, tracking error in mrad, torque
    #: in N m, spelled ``nm`` as in ``max_torque_nm``).
    _CSV_COLUMNS = (
        "t_s",
        "tip_angle1_rad", "tip_angle2_rad",
        "reference1_rad", "reference2_rad",
        "tracking_error1_mrad", "tracking_error2_mrad",
        "tip_tracking_error2_mm",
        "torque1_nm", "torque2_nm",
        "tip_deflection1_mm", "tip_deflection2_mm",
        "joint_angle1_rad", "joint_angle2_rad",
        "controller_step_us",
    )

    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write the run as ``<path>.npz`` (everything, SI units) and ``<path>.csv`` (time series).

        The CSV's columns carry their units in their names (``docs/study.md``): angles in rad,
        tracking errors in mrad and the link-2 tip error in mm as in :meth:`metrics`, torques in
        N m (``_nm``), tip deflections in mm, controller step time in µs.

        Parameters
        ----------
        path : str or Path
            Base path; a ``.npz`` or ``.csv`` suffix is replaced.  Parent directories are
            created.

        Returns
        -------
        (Path, Path)
            The ``.npz`` and ``.csv`` paths.  :meth:`load` reads the ``.npz`` back.
        """
        base = Path(path)
        if base.suffix in (".npz", ".csv"):
            base = base.with_suffix("")
        base.parent.mkdir(parents=True, exist_ok=True)
        npz, csv_path = base.with_name(base.name + ".npz"), base.with_name(base.name + ".csv")
        n = self.t.size
        joint = self.joint_angle if self.joint_angle is not None else np.full((n, 2), np.nan)
        steps = (
            np.asarray(self.step_time_ns, dtype=np.int64)
            if self.step_time_ns is not None
            else np.zeros(n, dtype=np.int64)
        )
        np.savez(
            npz,
            t=self.t,
            tip_angle=self.tip_angle,
            reference=self.reference,
            torque=self.torque,
            tip_deflection=self.tip_deflection,
            joint_angle=joint,
            has_joint_angle=np.array(self.joint_angle is not None),
            tip_position=(self.tip_position if self.tip_position is not None
                          else np.full((n, 2), np.nan)),
            has_tip_position=np.array(self.tip_position is not None),
            link_lengths=np.asarray(self.link_lengths, dtype=float),
            step_time_ns=steps,
            stopped_at=np.array(np.nan if self.stopped_at is None else self.stopped_at),
            controller=np.array(self.controller),
            scenario_json=np.array(json.dumps(self.scenario)),
        )
        err = self.tracking_error
        table = np.column_stack(
            [self.t, self.tip_angle, self.reference, err * 1e3,
             err[:, 1] * float(self.link_lengths[1]) * 1e3, self.torque,
             self.tip_deflection * 1e3, joint, steps / 1e3]
        )
        with open(csv_path, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(self._CSV_COLUMNS)
            for row in table:
                writer.writerow([repr(float(v)) for v in row])
        return npz, csv_path

    @classmethod
    def load(cls, path: str | Path) -> ScenarioResult:
        """Read a result written by :meth:`save` (give the ``.npz`` path or the base path).

        Raises
        ------
        FileNotFoundError
            If the file does not exist.
        FileFormatError
            If it is not a result :meth:`save` wrote (another or a damaged ``.npz``).
        """
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_name(p.name + ".npz") if p.suffix != ".csv" else p.with_suffix(".npz")
        try:
            return cls._from_npz(p)
        except (KeyError, ValueError, TypeError, zipfile.BadZipFile, EOFError) as exc:
            if isinstance(exc, TlfmError):
                raise
            raise FileFormatError(f"{p} is not a ScenarioResult written by save(): "
                                  f"{type(exc).__name__}: {exc}") from None

    @classmethod
    def _from_npz(cls, p: Path) -> ScenarioResult:
        with np.load(p, allow_pickle=False) as z:
            stopped = float(z["stopped_at"])
            return cls(
                t=z["t"],
                tip_angle=z["tip_angle"],
                reference=z["reference"],
                torque=z["torque"],
                tip_deflection=z["tip_deflection"],
                joint_angle=z["joint_angle"] if bool(z["has_joint_angle"]) else None,
                controller=str(z["controller"]),
                scenario=json.loads(str(z["scenario_json"])),
                link_lengths=z["link_lengths"],
                step_time_ns=z["step_time_ns"],
                stopped_at=None if math.isnan(stopped) else stopped,
                tip_position=(z["tip_position"] if "has_tip_position" in z.files
                              and bool(z["has_tip_position"]) else None),
            )


def _scenario_label(s: dict) -> str:
    if not s:
        return ""
    label = f"payload {s.get('payload', '?')} kg"
    if s.get("payload_switch"):
        ts, kg = s["payload_switch"]
        label += f" -> {kg} kg at {ts} s"
    sensors = s.get("sensors")
    if sensors:
        from tlfm_rs.sensors import Sensors

        meter = Sensors(**sensors)
        if not meter.is_ideal:
            label += f", {meter.label()}"
    elif s.get("noise"):
        label += f", noise {s['noise']} rad"
    return label
