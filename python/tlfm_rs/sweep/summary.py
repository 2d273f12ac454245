"""Robustness maps, box plots, the ranking table and ``summary.md`` of a sweep."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from tlfm_rs.errors import SettingError
from tlfm_rs.sweep.store import load_results

#: Metric of the maps and the ranking by default (link-2 tip tracking error, mm).
DEFAULT_METRIC = "max_link2_error_mm"


# --------------------------------------------------------------------------------------------
# Figures and summary
# --------------------------------------------------------------------------------------------

#: Axis name -> column of a row that holds its value (pair axes become text labels).
AXIS_COLUMNS = {
    "payload": "payload",
    "model_payload": "model_payload",
    "noise": "noise",
    "sensors": "sensors",
    "td": "td",
    "duration": "duration",
    "seeds": "seed",
    "payload_switch": "switch",
    "target": "target",
}

#: Axis name -> label with unit.
AXIS_LABELS = {
    "payload": "payload (kg)",
    "model_payload": "model payload (kg)",
    "noise": "noise std (rad)",
    "sensors": "sensors",
    "td": "move time td (s)",
    "duration": "run length (s)",
    "seeds": "seed",
    "payload_switch": "payload switch (s:kg)",
    "target": "target (rad:rad)",
}


def _axis_value(row: dict[str, Any], axis: str) -> Any:
    if axis == "payload_switch":
        t, kg = row.get("switch_time"), row.get("switch_kg")
        return "none" if t is None or (isinstance(t, float) and math.isnan(t)) else f"{t:g}:{kg:g}"
    if axis == "target":
        return f"{row['target_1']:.4g}:{row['target_2']:.4g}"
    return row.get(AXIS_COLUMNS[axis])


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for v in values:
        if v is not None and isinstance(v, (int, float)) and math.isfinite(v):
            out.append(float(v))
    return out


def _stats(rows: list[dict[str, Any]], metric: str) -> dict[str, Any]:
    """Median, worst (max) and counts of ``metric`` over ``rows``; unstable and failed runs
    count as worst = inf."""
    vals = _finite(r.get(metric) for r in rows)
    unstable = sum(1 for r in rows if not r.get("stable"))
    errors = sum(1 for r in rows if r.get("error"))
    return {
        "n": len(rows),
        "median": float(np.median(vals)) if vals else float("nan"),
        "worst": float("inf") if unstable else (max(vals) if vals else float("nan")),
        "worst_finite": max(vals) if vals else float("nan"),
        "unstable": unstable,
        "errors": errors,
    }


def _varying_axes(rows: list[dict[str, Any]]) -> list[str]:
    out = []
    mismatch = any(r.get("model_payload") != r.get("payload") for r in rows)
    for axis in AXIS_COLUMNS:
        if axis == "model_payload" and not mismatch:
            continue  # the model follows the payload: not an axis of its own
        vals = {_axis_value(r, axis) for r in rows}
        if len(vals) > 1:
            out.append(axis)
    return out


def _sorted_values(rows: list[dict[str, Any]], axis: str) -> list[Any]:
    vals = {_axis_value(r, axis) for r in rows}
    try:
        return sorted(vals)
    except TypeError:
        return sorted(vals, key=str)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isinf(v):
            return "unstable"
        if math.isnan(v):
            return "-"
        return f"{v:.3g}"
    return str(v)


def heatmaps(rows: list[dict[str, Any]], path: Path, *, metric: str, x_axis: str,
             y_axis: str) -> Path:
    """One robustness map per controller over ``x_axis`` x ``y_axis`` (PNG at ``path``).

    Each cell is the median of ``metric`` over the cell's runs (the seeds, and every value of
    the other axes); a cell with an unstable or failed run is hatched and marked with the
    number of such runs.  All panels share one colour scale (logarithmic when the values span
    more than a decade).
    """
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.figure import Figure

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    xs, ys = _sorted_values(rows, x_axis), _sorted_values(rows, y_axis)
    grids, marks = {}, {}
    for c in controllers:
        z = np.full((len(ys), len(xs)), np.nan)
        bad = np.zeros((len(ys), len(xs)), dtype=int)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                cell = [r for r in rows if r["controller"] == c and _axis_value(r, x_axis) == xv
                        and _axis_value(r, y_axis) == yv]
                if cell:
                    st = _stats(cell, metric)
                    z[i, j] = st["median"]
                    bad[i, j] = st["unstable"]
        grids[c], marks[c] = z, bad
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()] or [np.zeros(0)])
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 10:
        norm: Any = LogNorm(vmin=finite.min(), vmax=finite.max())
    elif finite.size and finite.max() > finite.min():
        norm = Normalize(vmin=finite.min(), vmax=finite.max())
    elif finite.size:  # one value: a band around it, so the colour bar reads that value
        v = float(finite.min())
        pad = 0.05 * abs(v) or 1.0
        norm = Normalize(vmin=v - pad, vmax=v + pad)
    else:
        norm = Normalize(0, 1)
    n = len(controllers)
    fig = Figure(figsize=(3.6 * n + 1.2, 3.4), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    image = None
    for ax, c in zip(axes, controllers):
        z, bad = grids[c], marks[c]
        image = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis", norm=norm)
        for i in range(len(ys)):
            for j in range(len(xs)):
                if bad[i, j]:
                    ax.add_patch(_hatch(j, i))
                    # on a white box: red text straight on the red hatching is unreadable
                    ax.text(j, i, f"{bad[i, j]} unst.", ha="center", va="center",
                            color="red", fontsize=7, fontweight="bold",
                            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "red",
                                  "lw": 0.6})
                elif np.isfinite(z[i, j]):
                    light = float(norm(z[i, j])) > 0.6  # viridis is light at the top
                    ax.text(j, i, f"{z[i, j]:.3g}", ha="center", va="center", fontsize=7,
                            color="black" if light else "white")
        ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=45, fontsize=7)
        ax.set_yticks(range(len(ys)), [_fmt(v) for v in ys], fontsize=7)
        ax.set_xlabel(AXIS_LABELS[x_axis])
        ax.set_title(c)
    axes[0].set_ylabel(AXIS_LABELS[y_axis])
    if image is not None:
        fig.colorbar(image, ax=list(axes), label=f"median {metric}")
    title = f"Robustness map: median over seeds of {metric} (hatched: unstable runs)"
    if n == 1:  # one panel: the title on two lines, or it is wider than the figure
        title = title.replace(" (", "\n(")
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=120)
    return path


def _hatch(j: int, i: int) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="xx", edgecolor="red", lw=0)


def boxplots(rows: list[dict[str, Any]], path: Path, *, metric: str, x_axis: str) -> Path:
    """Box plots of ``metric`` across seeds (and the other axes) per controller, one group of
    boxes per value of ``x_axis``."""
    from matplotlib.figure import Figure

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    xs = _sorted_values(rows, x_axis)
    fig = Figure(figsize=(max(6.0, 1.2 * len(xs) * len(controllers) / 2), 3.8),
                 layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(len(controllers), 1)
    for k, c in enumerate(controllers):
        data, pos = [], []
        for j, xv in enumerate(xs):
            vals = _finite(r.get(metric) for r in rows
                           if r["controller"] == c and _axis_value(r, x_axis) == xv
                           and r.get("stable"))
            if vals:
                data.append(vals)
                pos.append(j - 0.4 + width * (k + 0.5))
        if data:
            color = f"C{k}"
            ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True,
                       manage_ticks=False,
                       boxprops={"facecolor": color, "edgecolor": color, "alpha": 0.6},
                       medianprops={"color": color, "lw": 2},
                       whiskerprops={"color": color}, capprops={"color": color},
                       flierprops={"markeredgecolor": color, "marker": "."})
            ax.plot([], [], color=f"C{k}", lw=6, alpha=0.6, label=c)
    ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs])
    ax.set_xlabel(AXIS_LABELS[x_axis])
    ax.set_ylabel(metric)
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize="small")
    ax.set_title(f"{metric} across seeds (stable runs only)", fontsize=9)
    fig.savefig(path, dpi=120)
    return path


def ranking(rows: list[dict[str, Any]], metric: str) -> dict[str, Any]:
    """Median and worst of ``metric`` per controller, overall and per value of every axis
    that varies; controllers ranked by median (an unstable run makes the worst ``inf``)."""
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    overall = {c: _stats([r for r in rows if r["controller"] == c], metric) for c in controllers}
    per_axis: dict[str, list[dict[str, Any]]] = {}
    for axis in _varying_axes(rows):
        entries = []
        for v in _sorted_values(rows, axis):
            sel = [r for r in rows if _axis_value(r, axis) == v]
            stats = {c: _stats([r for r in sel if r["controller"] == c], metric)
                     for c in controllers}
            order = sorted(controllers, key=lambda c: (stats[c]["unstable"] > 0,
                                                        _nan_last(stats[c]["median"])))
            entries.append({"value": v, "stats": stats, "rank": order})
        per_axis[axis] = entries
    order = sorted(controllers, key=lambda c: (overall[c]["unstable"] > 0,
                                               _nan_last(overall[c]["median"])))
    return {"metric": metric, "overall": overall, "rank": order, "per_axis": per_axis}


def _nan_last(v: float) -> float:
    return float("inf") if math.isnan(v) else v


def write_summary(
    out_dir: str | os.PathLike[str],
    *,
    metric: str = DEFAULT_METRIC,
    x_axis: str | None = None,
    y_axis: str | None = None,
    stats: dict[str, Any] | None = None,
    grid: Any = None,
) -> dict[str, Any]:
    """Robustness maps, box plots, ranking table and ``summary.md`` of a sweep directory.

    Parameters
    ----------
    out_dir : path-like
        The sweep directory (``results.parquet``).
    metric : str
        Column of the maps, boxes and ranking (default :data:`DEFAULT_METRIC`).
    x_axis, y_axis : str, optional
        Axes of the maps (:data:`AXIS_COLUMNS` names); default the first two axes that vary
        (payload and noise when both do).
    stats : dict, optional
        The return value of :func:`run_sweep`, quoted in the summary.
    grid : Grid or sequence of SweepJob, optional
        Summarise only the rows of these jobs (their keys).  A directory resumed after a
        setting changed (a preset, a default, the package version) also holds rows under
        the old keys; without ``grid`` every stored row is summarised.

    Returns
    -------
    dict
        JSON-ready summary: ``metric``, ``rows``, ``errors``, ``unstable``, ``ranking`` (per
        controller: median, worst, unstable, errors), ``other_rows`` (stored rows left out:
        not jobs of ``grid``), ``figures`` and ``summary_md`` paths.

    Raises
    ------
    SettingError
        If ``metric`` is not a numeric column of the results or an axis is unknown.
    """
    out = Path(out_dir)
    rows = load_results(out).to_pylist()
    other = 0
    if grid is not None:
        from tlfm_rs.sweep.grid import Grid

        keys = {j.key for j in (grid.jobs() if isinstance(grid, Grid) else grid)}
        kept = [r for r in rows if r["key"] in keys]
        other, rows = len(rows) - len(kept), kept
    if not rows:
        raise SettingError(f"no results in {out}" + (" for this grid" if other else ""))
    numeric = {k for r in rows for k, v in r.items()
               if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if metric not in numeric:
        raise SettingError(f"metric {metric!r} is not a numeric result column "
                           f"(e.g. {', '.join(sorted(numeric)[:8])}, ...)")
    varying = [a for a in _varying_axes(rows) if a != "seeds"]
    for name, axis in (("x_axis", x_axis), ("y_axis", y_axis)):
        if axis is not None and axis not in AXIS_COLUMNS:
            raise SettingError(f"{name} must be one of {', '.join(AXIS_COLUMNS)}, got {axis!r}")
    preferred = [a for a in ("payload", "noise") if a in varying] + \
        [a for a in varying if a not in ("payload", "noise")]
    x_axis = x_axis or (preferred[0] if preferred else "payload")
    y_axis = y_axis or next((a for a in preferred if a != x_axis), "noise")
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    figures = {
        "map": str(heatmaps(rows, figdir / f"map_{x_axis}_{y_axis}.png", metric=metric,
                            x_axis=x_axis, y_axis=y_axis)),
        "boxes": str(boxplots(rows, figdir / f"boxes_{x_axis}.png", metric=metric,
                              x_axis=x_axis)),
    }
    rank = ranking(rows, metric)
    md = _summary_md(rows, rank, figures, out, metric, x_axis, y_axis, stats, other)
    (out / "summary.md").write_text(md, encoding="utf-8")
    return {
        "metric": metric,
        "rows": len(rows),
        "errors": sum(1 for r in rows if r.get("error")),
        "unstable": sum(1 for r in rows if not r.get("stable")),
        "other_rows": other,
        "axes": {"x": x_axis, "y": y_axis},
        "ranking": {c: {k: rank["overall"][c][k] for k in ("median", "worst", "unstable",
                                                            "errors", "n")}
                    for c in rank["rank"]},
        "figures": figures,
        "summary_md": str(out / "summary.md"),
    }


def _summary_md(rows: list[dict[str, Any]], rank: dict[str, Any], figures: dict[str, str],
                out: Path, metric: str, x_axis: str, y_axis: str,
                stats: dict[str, Any] | None, other: int = 0) -> str:
    controllers = rank["rank"]
    versions = sorted({str(r.get("version")) for r in rows})
    lines = [
        "# Robustness sweep", "",
        (f"{len(rows)} runs ({len(controllers)} controllers), tlfm-rs {', '.join(versions)}; "
        f"metric `{metric}`."),
    ]
    if stats:
        lines.append(f"This invocation ran {stats.get('ran', 0)} jobs and skipped "
                     f"{stats.get('skipped', 0)} already stored, on {stats.get('workers', 0)} "
                     f"workers in {stats.get('wall_s', 0.0):.1f} s.")
    if other:
        lines.append(f"{other} stored rows of other settings (other keys: an older preset, "
                     "default or package version) are not part of this grid and not shown.")
    errors = [r for r in rows if r.get("error")]
    if errors:
        lines.append(f"{len(errors)} runs raised (their rows hold the error), e.g. "
                     f"`{errors[0]['controller']}`: {errors[0]['error']}.")
    lines += ["", "## Overall", "",
              ("Median and worst over every run of the controller; *unstable* counts runs "
              "that diverged or raised (they make the worst value `unstable`)."), "",
              "| rank | controller | median | worst | unstable | runs |",
              "|---:|---|---:|---:|---:|---:|"]
    for i, c in enumerate(controllers, 1):
        st = rank["overall"][c]
        lines.append(f"| {i} | {c} | {_fmt(st['median'])} | {_fmt(st['worst'])} | "
                     f"{st['unstable']} | {st['n']} |")
    for axis, entries in rank["per_axis"].items():
        lines += ["", f"## By {AXIS_LABELS[axis]}", "",
                  ("Per value: median / worst per controller, and the ranking by median "
                  "(unstable controllers last)."), "",
                  "| " + AXIS_LABELS[axis] + " | " + " | ".join(controllers) + " | ranking |",
                  "|---" * (len(controllers) + 2) + "|"]
        for e in entries:
            cells = [f"{_fmt(e['stats'][c]['median'])} / {_fmt(e['stats'][c]['worst'])}"
                     for c in controllers]
            lines.append(f"| {_fmt(e['value'])} | " + " | ".join(cells) + " | "
                         + " > ".join(e["rank"]) + " |")
    lines += ["", "## Figures", ""]
    for label, path in figures.items():
        rel = Path(path).relative_to(out)
        lines.append(f"![{label}]({rel.as_posix()})")
    lines += ["", (f"Maps: median of `{metric}` over the seeds of each cell "
              f"({AXIS_LABELS[x_axis]} x {AXIS_LABELS[y_axis]}; the other axes pooled), "
              "hatched cells had unstable runs."), ""]
    return "\n".join(lines)
