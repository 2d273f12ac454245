"""The paper's open-loop model-validation experiment (Pradhan & Subudhi 2014, Figs. 10-13).

Symmetric bang-bang torques, 0.042 N m on joint 1 and 0.008 N m on joint 2, drive the arm open
loop; the figures show the torques, both joint angles and the link-2 tip deflection.  The paper
gives the amplitudes but not the switching times (its Fig. 10 is not reproduced in the text), so
the timing here is a documented choice: a rest-to-rest doublet ``+ - - +`` (one pulse, two
pulses of opposite sign, one pulse) that swings each joint out and back, followed by its mirror
image ``- + + -`` that swings it the other way.  In the rigid-body limit each doublet returns
the joint to rest where it started, so the open-loop arm does not drift away.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tlfm_rs.errors import SettingError
from tlfm_rs.params import PlantParams
from tlfm_rs.plant import FlexibleArm

__all__ = ["PAPER_AMPLITUDES", "OpenLoopResult", "bang_bang_torques", "openloop_experiment"]

#: Bang-bang torque amplitudes of the paper's validation experiment (N m): joint 1, joint 2.
PAPER_AMPLITUDES = (0.042, 0.008)

# signs of the successive pulses: doublet out and back, then its mirror image
_PATTERN = (1.0, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0)


def bang_bang_torques(
    t: float | np.ndarray,
    amplitude: Sequence[float] = PAPER_AMPLITUDES,
    *,
    pulse: float = 0.5,
    start: float = 0.5,
    pattern: Sequence[float] = _PATTERN,
) -> np.ndarray:
    """Symmetric bang-bang joint torques (N m).

    Parameters
    ----------
    t : float or numpy.ndarray
        Time(s) (s).
    amplitude : sequence of 2 floats
        Torque amplitude of joint 1 and joint 2 (N m); the paper's 0.042 and 0.008 N m.
    pulse : float
        Duration of one pulse (s).
    start : float
        Time of the first switch (s); the torque is zero before it and after the last pulse.
    pattern : sequence of float
        Sign (or relative level) of each successive pulse; the default ``+ - - + - + + -`` is
        two mirrored rest-to-rest doublets.

    Returns
    -------
    numpy.ndarray
        Shape (2,) for scalar ``t``, (len(t), 2) otherwise.
    """
    if not pulse > 0.0:
        raise SettingError(f"pulse must be > 0, got {pulse}")
    amp = np.asarray(amplitude, dtype=float)
    if amp.shape != (2,):
        raise SettingError(f"amplitude must have two entries, got shape {amp.shape}")
    levels = np.concatenate(([0.0], np.asarray(pattern, dtype=float), [0.0]))
    tt = np.asarray(t, dtype=float)
    k = np.floor((tt - start) / pulse).astype(int) + 1
    k = np.clip(k, 0, len(levels) - 1)
    out = levels[k][..., None] * amp
    return out


@dataclass
class OpenLoopResult:
    """Record of an open-loop run.

    Attributes
    ----------
    t : numpy.ndarray
        Times (s), shape (K+1,).
    tau : numpy.ndarray
        Applied joint torques (N m), shape (K+1, 2) (the last sample repeats the held value).
    theta : numpy.ndarray
        Joint angles (rad), shape (K+1, 2).
    tip_angle : numpy.ndarray
        Tip angles ``theta_i + d_i(l_i)/l_i`` (rad), shape (K+1, 2).
    tip_deflection : numpy.ndarray
        Tip deflections ``d_i(l_i)`` (m), shape (K+1, 2).
    states : numpy.ndarray
        Full plant states ``[q, q']``, shape (K+1, 2N).
    params : PlantParams
        Parameters of the run.
    files : list of pathlib.Path
        PNG files written (empty if no output directory was given).
    """

    t: np.ndarray
    tau: np.ndarray
    theta: np.ndarray
    tip_angle: np.ndarray
    tip_deflection: np.ndarray
    states: np.ndarray
    params: PlantParams
    files: list[Path] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        """Extremes of the responses: joint angles in degrees, link-2 deflection in mm."""
        deg = np.degrees(self.theta)
        d2 = self.tip_deflection[:, 1] * 1e3
        return {
            "theta1_max_deg": float(deg[:, 0].max()),
            "theta1_min_deg": float(deg[:, 0].min()),
            "theta2_max_deg": float(deg[:, 1].max()),
            "theta2_min_deg": float(deg[:, 1].min()),
            "d2_max_abs_mm": float(np.abs(d2).max()),
        }


def openloop_experiment(
    params: PlantParams | None = None,
    *,
    duration: float = 6.0,
    dt: float = 1e-3,
    amplitude: Sequence[float] = PAPER_AMPLITUDES,
    pulse: float = 0.5,
    start: float = 0.5,
    modes_per_link: int = 2,
    substeps: int = 1,
    out_dir: str | os.PathLike[str] | None = None,
) -> OpenLoopResult:
    """Run the open-loop bang-bang validation experiment and optionally save its figures.

    Parameters
    ----------
    params : PlantParams, optional
        Plant parameters; default the Quanser 2DSFL with the 0.157 kg payload.
    duration : float
        Simulated time (s).
    dt : float
        Integration step (s); torques are held over each step.
    amplitude, pulse, start
        Torque profile, see :func:`bang_bang_torques`.
    modes_per_link : int
        Assumed modes per link.
    substeps : int
        RK4 sub-steps per ``dt``.
    out_dir : path-like, optional
        If given, the directory (created if needed) where the figures are saved as PNG:
        ``fig10_torques.png``, ``fig11_joint1.png``, ``fig12_joint2.png``,
        ``fig13_link2_tip_deflection.png`` and the four panels together in
        ``openloop_validation.png``.

    Returns
    -------
    OpenLoopResult
    """
    if not duration > 0.0 or not dt > 0.0:
        raise SettingError("duration and dt must be positive")
    arm = FlexibleArm(params, modes_per_link)
    steps = math.ceil(duration / dt - 1e-9)
    t = dt * np.arange(steps + 1)
    tau = bang_bang_torques(t, amplitude, pulse=pulse, start=start)
    states = np.empty((steps + 1, 2 * arm.n_coords))
    states[0] = arm.state
    for k in range(steps):
        states[k + 1] = arm.step(tau[k], dt, substeps)
    tau[-1] = tau[-2] if steps > 0 else tau[-1]
    result = OpenLoopResult(
        t=t,
        tau=tau,
        theta=arm.joint_angles(states),
        tip_angle=arm.tip_angles(states),
        tip_deflection=arm.tip_deflections(states),
        states=states,
        params=arm.params,
    )
    if out_dir is not None:
        result.files = save_openloop_figures(result, out_dir)
    return result


def save_openloop_figures(result: OpenLoopResult, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Save the four figures of the open-loop experiment as PNG files in ``out_dir``."""
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = result.t
    payload = result.params.payload
    panels = [
        (
            "fig10_torques.png",
            "Torque profile (joints 1 and 2)",
            "torque (N m)",
            [(result.tau[:, 0], "joint 1"), (result.tau[:, 1], "joint 2")],
        ),
        (
            "fig11_joint1.png",
            "Joint 1 position",
            "angle (deg)",
            [
                (np.degrees(result.theta[:, 0]), "joint angle"),
                (np.degrees(result.tip_angle[:, 0]), "tip angle"),
            ],
        ),
        (
            "fig12_joint2.png",
            "Joint 2 position",
            "angle (deg)",
            [
                (np.degrees(result.theta[:, 1]), "joint angle"),
                (np.degrees(result.tip_angle[:, 1]), "tip angle"),
            ],
        ),
        (
            "fig13_link2_tip_deflection.png",
            "Link 2 tip deflection",
            "deflection (mm)",
            [(result.tip_deflection[:, 1] * 1e3, "link 2")],
        ),
    ]
    files: list[Path] = []
    for name, title, ylabel, curves in panels:
        fig = Figure(figsize=(6.4, 3.6), layout="constrained")
        ax = fig.add_subplot()
        for y, label in curves:
            ax.plot(t, y, label=label, lw=1.2)
        ax.set_title(f"{title} (simulation, payload {payload:.3f} kg)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if len(curves) > 1:
            ax.legend()
        path = out / name
        fig.savefig(path, dpi=120)
        files.append(path)
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for ax, (_, title, ylabel, curves) in zip(axes, panels):
        for y, label in curves:
            ax.plot(t, y, label=label, lw=1.0)
        ax.set_title(title)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if len(curves) > 1:
            ax.legend(fontsize="small")
    for ax in axes[2:]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"Open-loop bang-bang validation, payload {payload:.3f} kg")
    path = out / "openloop_validation.png"
    fig.savefig(path, dpi=110)
    files.append(path)
    return files
