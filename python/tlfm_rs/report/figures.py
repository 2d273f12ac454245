"""Comparison figures in the style of the paper's Figs. 14-21, all controllers on each plot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tlfm_rs.scenario import ScenarioResult

_COLORS = {"nampc": "C0", "stc": "C1", "nac": "C2", "pd": "C3", "pdff": "C6", "stc_untuned": "C7",
           "nampc_calm": "C4",
           "nampc_balanced": "C5"}





#: The study's default controller: drawn last and thickest in every comparison figure.
DEFAULT_CONTROLLER = "nampc"

#: A curve whose peak exceeds this multiple of the median peak (or whose run stopped) is
#: clipped off the axis with an annotation; zoom panels gather curves within this factor.
_SCALE_FACTOR = 10.0


def _legend(name: str, labels: dict[str, str] | None) -> str:
    return (labels or {}).get(name, name.upper())


def _plot_order(results: dict[str, ScenarioResult]) -> list[str]:
    """Row names in drawing order: the default controller's own row last (on top)."""
    names = list(results)
    return [n for n in names if n != DEFAULT_CONTROLLER] + [
        n for n in names if n == DEFAULT_CONTROLLER]


def _peak(y: np.ndarray) -> float:
    finite = np.abs(y[np.isfinite(y)])
    return float(finite.max()) if finite.size else 0.0


def _off_scale(results: dict[str, ScenarioResult], peaks: dict[str, float]) -> set[str]:
    """Rows to clip off the axis: stopped (diverged) runs and peaks far above the rest."""
    if len(peaks) < 2:
        return set()
    median = float(np.median(list(peaks.values())))
    off = {n for n, p in peaks.items()
           if results[n].stopped_at is not None or (median > 0 and p > _SCALE_FACTOR * median)}
    return off if len(off) < len(peaks) else set()


def _zoomed(shown: list[str], peaks: dict[str, float]) -> list[str]:
    """Rows of a zoom panel: when the shown peaks span more than 10x, the ones near the smallest."""
    positive = [peaks[n] for n in shown if peaks[n] > 0]
    if len(positive) < 2 or max(positive) <= _SCALE_FACTOR * min(positive):
        return []
    floor = min(positive)
    return [n for n in shown if 0 < peaks[n] <= _SCALE_FACTOR * floor]


def _draw(ax: Any, res: ScenarioResult, y: np.ndarray, name: str,
          labels: dict[str, str] | None, *, off: bool = False) -> None:
    """One curve: the default row thick and on top; an off-scale row faint and underneath."""
    default = name == DEFAULT_CONTROLLER
    variant = name != res.controller  # a variant row of a controller (its own label)
    if off:
        lw, alpha, zorder = 0.6, 0.35, 1
    else:
        lw, alpha, zorder = (2.0, 1.0, 5) if default else (1.0, 0.85, 2)
    ax.plot(res.t, y, color=_COLORS.get(name), label=_legend(name, labels), lw=lw,
            ls="--" if variant else "-", alpha=alpha, zorder=zorder)


def _limit(ax: Any, ys: list[np.ndarray]) -> None:
    """y limits that hold the given curves (the on-scale ones) with a margin."""
    values = [y[np.isfinite(y)] for y in ys]
    values = [v for v in values if v.size]
    if not values:
        return
    lo = min(float(v.min()) for v in values)
    hi = max(float(v.max()) for v in values)
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1e-12)
    ax.set_ylim(lo - pad, hi + pad)


def comparison_figures(
    results: dict[str, ScenarioResult], out_dir: str | Path, tag: str, *,
    title: str = "", figure_numbers: dict[str, int] | None = None,
    labels: dict[str, str] | None = None,
) -> dict[str, Path]:
    """PNG figures in the style of the paper's Figs. 14-21, all controllers on each plot.

    Parameters
    ----------
    results : dict
        Controller name -> result of one scenario.
    out_dir : str or Path
        Directory (created).
    tag : str
        File-name prefix, e.g. ``"payload_0.157"``.
    title : str
        Appended to every plot title.
    figure_numbers : dict, optional
        The paper's figure numbers (keys as in :data:`PAPER_FIGURES`) to cite in titles.
    labels : dict, optional
        Row label -> legend text (default: the upper-cased label).

    Returns
    -------
    dict
        ``{"deflection", "error", "torque1", "torque2"}`` -> PNG path.
    """
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    panels = {
        "deflection": ("link-2 tip deflection (mm)", lambda r: r.tip_deflection[:, 1] * 1e3),
        "error": ("link-2 tip tracking error (mm)",
                  lambda r: r.tracking_error[:, 1] * float(r.link_lengths[1]) * 1e3),
        "torque1": ("joint-1 torque (N m)", lambda r: r.torque[:, 0]),
        "torque2": ("joint-2 torque (N m)", lambda r: r.torque[:, 1]),
    }
    paths: dict[str, Path] = {}
    names = _plot_order(results)
    switches = sorted({(float(sw[0]), float(sw[1])) for res in results.values()
                       if (sw := res.scenario.get("payload_switch"))})
    for key, (ylabel, signal) in panels.items():
        unit = ylabel[ylabel.index("(") + 1 : ylabel.index(")")]
        curves = {name: np.asarray(signal(results[name]), dtype=float) for name in names}
        peaks = {name: _peak(y) for name, y in curves.items()}
        off = _off_scale(results, peaks)
        shown = [n for n in names if n not in off]
        zoom = _zoomed(shown, peaks)
        fig = Figure(figsize=(7, 5.4 if zoom else 3.6), constrained_layout=True)
        axes = (fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]}) if zoom
                else [fig.subplots()])
        for ax, members in zip(axes, [names, zoom] if zoom else [names]):
            for name in members:
                _draw(ax, results[name], curves[name], name, labels, off=name in off)
            _limit(ax, [curves[n] for n in members if n not in off])
            for t_s, kg in switches:
                ax.axvline(t_s, color="0.3", ls=":", lw=1.0, zorder=0)
                ax.text(t_s, 0.98, f" payload → {kg:g} kg", transform=ax.get_xaxis_transform(),
                        fontsize="x-small", va="top", ha="left", color="0.3")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right" if key == "error" else "best", fontsize="small")
        for i, name in enumerate(n for n in names if n in off):
            axes[0].text(0.01, 0.97 - 0.08 * i,
                         f"{_legend(name, labels)} off scale: peak {peaks[name]:.3g} {unit}"
                         + (f", stopped at {results[name].stopped_at:g} s"
                            if results[name].stopped_at is not None else ""),
                         transform=axes[0].transAxes, va="top", fontsize="small",
                         color=_COLORS.get(name, "0.2"), zorder=20,
                         bbox={"facecolor": "white", "alpha": 0.9, "lw": 0})
        if zoom:
            axes[1].set_title(f"zoom on {', '.join(_legend(n, labels) for n in zoom)} "
                              f"(peaks within {_SCALE_FACTOR:g}x of the smallest)",
                              fontsize="small")
        axes[-1].set_xlabel("time (s)")
        cite = ""
        if figure_numbers and key in figure_numbers:
            cite = f" (cf. paper Fig. {figure_numbers[key]})"
        axes[0].set_title(f"{ylabel.split(' (')[0]}{': ' + title if title else ''}{cite}",
                          fontsize="medium")
        path = out / f"{tag}_{key}.png"
        fig.savefig(str(path), dpi=110)
        paths[key] = path
    return paths
