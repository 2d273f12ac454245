"""The Markdown report: metric tables beside the paper's values, the claim check, the deflection floor."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tlfm_rs.params import PlantParams
from tlfm_rs.plant import FlexibleArm
from tlfm_rs.report.checks import CheckReport, checks_markdown
from tlfm_rs.report.jobs import SEED_TAG, ExtraScenario, _variants
from tlfm_rs.report.paper import PAPER_RESULTS
from tlfm_rs.scenario import ScenarioResult, paper_reference
from tlfm_rs.sensors import Sensors

# --------------------------------------------------------------------------------------------
# Deflection floor
# --------------------------------------------------------------------------------------------


def deflection_floor(
    payload: float,
    *,
    target: Sequence[float] = (math.pi / 4, math.pi / 6),
    td: float = 4.0,
    duration: float = 8.0,
    grid_s: float = 5e-3,
) -> float:
    """Smallest link-2 peak tip deflection (mm) that following the reference forces.

    The plant's quasi-static estimate (:meth:`tlfm_rs.plant.FlexibleArm.deflection_floor`) along
    the eq. 62 reference on a ``grid_s`` time grid (the reference is smooth, so 5 ms is ample).
    Free vibration is excluded, so no controller that tracks the reference can bend link 2 less.

    Returns
    -------
    float
        The floor in mm.
    """
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=payload))
    tt = np.arange(round(duration / grid_s) + 1) * grid_s
    return float(arm.deflection_floor(tt, paper_reference(tt, target=target, td=td))) * 1e3


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def json_ready(obj: Any) -> Any:
    """Replace NaN/inf floats by None, recursively, so ``json.dumps(allow_nan=False)`` works."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def format_value(v: Any, digits: int = 3) -> str:
    """A metric as the report prints it: ``digits`` significant digits, ``yes``/``**no**``
    for flags, ``a / b`` for per-link pairs, ``–`` for None."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, (list, tuple)):
        return " / ".join(format_value(x, digits) for x in v)
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return f"{v:.{digits}g}"


def _paper_value(payload: float, name: str, key: str, source: str = "simulation") -> Any:
    return PAPER_RESULTS.get(source, {}).get(payload, {}).get(name, {}).get(key)


def _sort_error(m: dict[str, Any]) -> float:
    """Sort key: link-2 max tracking error, non-finite values last."""
    v = float(m["max_link2_error_mm"])
    return v if math.isfinite(v) else math.inf


def _claim(m: dict[str, dict[str, Any]], challenger: str) -> tuple[bool, bool, bool]:
    """(lower link-2 max error, lower RMS error on both links, no more peak torque) vs STC, NAC."""
    others = ("stc", "nac")
    c = m[challenger]
    err = all(c["max_link2_error_mm"] < m[o]["max_link2_error_mm"] for o in others)
    rms = all(a < b for o in others
              for a, b in zip(c["rms_tracking_error_mrad"], m[o]["rms_tracking_error_mrad"]))
    tq = all(max(c["max_torque_nm"]) <= max(m[o]["max_torque_nm"]) for o in others)
    return err, rms, tq


def _ranking_lines(
    metrics: dict[str, dict[str, Any]],
    *,
    challengers: Sequence[str] = (),
    display: dict[str, str] | None = None,
) -> list[str]:
    """Whether this run reproduces the paper's claim about NAMPC, stated plainly.

    Parameters
    ----------
    metrics : dict
        Row label -> :meth:`ScenarioResult.metrics`; needs ``nampc``, ``stc`` and ``nac``.
    challengers : sequence of str
        Further rows (e.g. NAMPC at another setting) ranked too and checked against STC and
        NAC the same way, each on its own line.
    display : dict, optional
        Row label -> display name (default: the upper-cased label).

    Returns
    -------
    list of str
        Markdown bullet lines (empty without all three paper controllers).
    """
    names = [n for n in ("nampc", "stc", "nac") if n in metrics]
    if len(names) < 3:
        return []
    m = metrics
    extra = [c for c in challengers if c in m and c not in names]

    def disp(n: str) -> str:
        text = (display or {}).get(n, n.upper())
        return text if m[n]["stable"] else f"{text} (unstable)"

    order = sorted(names + extra, key=lambda n: _sort_error(m[n]))
    yes_no = {True: "yes", False: "**no**"}
    err, rms, tq = _claim(m, "nampc")
    stable = bool(m["nampc"]["stable"])
    lines = [
        f"- Ranking by link-2 max tracking error: {' < '.join(disp(n) for n in order)}.",
        (f"- NAMPC lower link-2 max error than STC and NAC: {yes_no[err]}; lower RMS error on "
        f"both links: {yes_no[rms]}; no more peak torque (larger joint peak): {yes_no[tq]}"
        + ("." if stable else "; NAMPC run **unstable**.")),
        "- The paper's claim (all three) "
        + ("holds in this run." if err and rms and tq and stable
           else "does **not** fully hold in this run."),
    ]
    why = [f"{(display or {}).get(n, n.upper())}: {m[n]['unstable_because']}"
           for n in order if not m[n]["stable"] and m[n].get("unstable_because")]
    if why:
        # over several seeds, each unstable seed's words (aggregate_metrics)
        lines.append(f"- Why unstable: {'; '.join(why)}.")
    for c in extra:
        e2, r2, t2 = _claim(m, c)
        ok = e2 and r2 and t2 and bool(m[c]["stable"])
        lines.append(
            f"- {disp(c)} against STC and NAC: lower link-2 max error {yes_no[e2]}; lower RMS "
            f"error on both links {yes_no[r2]}; no more peak torque {yes_no[t2]} → the claim "
            + ("holds for it." if ok else "does **not** fully hold for it.")
        )
    return lines


def _heading(sc: dict[str, Any]) -> str:
    """Section heading of a scenario not described by an :class:`ExtraScenario`."""
    payload = float(sc.get("payload", 0.157))
    switch = sc.get("payload_switch")
    head = f"Payload {payload} kg" if switch is None else (
        f"Payload switch {payload} → {switch[1]} kg at {switch[0]} s (unannounced)")
    model_payload = sc.get("model_payload")
    if model_payload is not None and float(model_payload) != payload:
        head += f", model identified at {float(model_payload)} kg"
    meter = Sensors(**sc["sensors"]) if sc.get("sensors") else None
    if meter is not None and not meter.is_ideal:
        head += f", sensors: {meter.label()}"
    elif sc.get("noise"):
        head += f", measurement noise {float(sc['noise']) * 1e3:.3g} mrad"
    return head


def _is_paper_like(sc: dict[str, Any]) -> bool:
    """True when the paper publishes values for this scenario (no switch, noise or mismatch)."""
    model_payload = sc.get("model_payload")
    ideal = not sc.get("sensors") or Sensors(**sc["sensors"]).is_ideal
    return (sc.get("payload_switch") is None and not sc.get("noise") and ideal
            and (model_payload is None or float(model_payload) == float(sc.get("payload", 0.157))))


#: The claim check's metrics: key -> (label, value of a metrics dict).
CLAIM_METRICS: dict[str, tuple[str, Any]] = {
    "link2": ("link-2 arc error (max, mm)", lambda m: m["max_link2_error_mm"]),
    "cartesian": ("Cartesian error (RMS, mm)", lambda m: m["rms_cartesian_error_mm"]),
    "link1": ("link-1 error (max, mm)", lambda m: m["max_tracking_error_mm"][0]),
    "torque": ("peak torque (N m)", lambda m: max(m["max_torque_nm"])),
    "deflection": ("peak link-2 deflection (mm)", lambda m: m["max_tip_deflection_mm"]),
}

#: NAMPC ties another controller on a metric when their values are within this factor.
TIE_FACTOR = 1.1


def claim_verdict(nampc: float, other: float) -> str:
    """``"wins"``, ``"ties"`` or ``"loses"``: NAMPC's value against another's (lower is better).

    Ties are within a factor :data:`TIE_FACTOR` either way; a non-finite value loses.
    """
    a, b = float(nampc), float(other)
    if not math.isfinite(a):
        return "loses" if math.isfinite(b) else "ties"
    if not math.isfinite(b):
        return "wins"
    if a * TIE_FACTOR < b:
        return "wins"
    if b * TIE_FACTOR < a:
        return "loses"
    return "ties"


def claim_check_lines(
    all_metrics: dict[str, dict[str, dict[str, Any]]], *, titles: dict[str, str] | None = None,
) -> list[str]:
    """The paper's claim checked per metric and scenario: where NAMPC wins, ties and loses.

    For every scenario with an ``nampc`` row and every metric of :data:`CLAIM_METRICS`, NAMPC
    (the median row when the scenario ran several seeds) against each other controller's row
    (``@worst`` rows and NAMPC's own variants excluded): a win is a value lower by more than
    :data:`TIE_FACTOR`, a loss higher by more, a tie in between.  An unstable run of the
    opponent counts as a win, an unstable NAMPC as a loss.
    """
    lines = ["# Claim check: NAMPC against every other controller", "",
             ("The paper claims NAMPC tracks better than STC and NAC with less deflection and "
              "no more torque. Per scenario and metric, NAMPC against each other controller: "
              f"**win** = NAMPC lower by more than a factor {TIE_FACTOR}, **loss** = higher by "
              "more, tie in between (an unstable run loses). Noise scenarios compare the "
              "median over their seeds. Every controller runs at its tuned preset; no "
              "controller was tuned on any scenario of this report (docs/tuning.md)."), "",
             "| scenario | " + " | ".join(v[0] for v in CLAIM_METRICS.values()) + " |",
             "|---|" + "---|" * len(CLAIM_METRICS)]
    totals = {k: {"wins": 0, "ties": 0, "loses": 0} for k in CLAIM_METRICS}
    any_row = False
    for key, metrics in all_metrics.items():
        if "nampc" not in metrics:
            continue
        others = [n for n in metrics if n != "nampc" and not n.endswith("@worst")
                  and not n.startswith("nampc")]
        if not others:
            continue
        any_row = True
        me = metrics["nampc"]
        cells = []
        for mkey, (_, value) in CLAIM_METRICS.items():
            groups: dict[str, list[str]] = {"wins": [], "ties": [], "loses": []}
            for o in others:
                a = value(me) if me["stable"] else math.inf
                b = value(metrics[o]) if metrics[o]["stable"] else math.inf
                verdict = claim_verdict(a, b)
                groups[verdict].append(o.upper())
                totals[mkey][verdict] += 1
            cells.append("; ".join(f"{v} vs {', '.join(names)}" for v, names in groups.items()
                                   if names))
        lines.append(f"| {(titles or {}).get(key, key)} | " + " | ".join(cells) + " |")
    if not any_row:
        return []
    lines += ["", "Over all scenarios and opponents: " + "; ".join(
        f"{CLAIM_METRICS[k][0]}: {t['wins']} wins, {t['ties']} ties, {t['loses']} losses"
        for k, t in totals.items()) + ".", ""]
    return lines


def _titles(runs: dict[str, dict[str, ScenarioResult]],
            extras: dict[str, ExtraScenario]) -> dict[str, str]:
    out = {}
    for key, per in runs.items():
        spec = extras.get(key)
        out[key] = spec.short if spec is not None else _heading(next(iter(per.values())).scenario)
    return out


#: Row-label suffix of a run at one of several seeds: ``"<row>@seed<N>"``.


def aggregate_metrics(runs: Sequence[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Median and worst of each metric over several runs (e.g. seeds) of one controller.

    Parameters
    ----------
    runs : sequence of dict
        :meth:`ScenarioResult.metrics` of each run.

    Returns
    -------
    (median, worst) : (dict, dict)
        Same keys as the inputs.  Numbers and per-link lists: the median and the largest value
        (element-wise; NaN ignored unless every value is NaN); ``stable`` and ``settled``: the
        share of runs holding (median dict: True when every run holds; the worst dict as well);
        ``deflection_settling_s``: None in both when any run did not settle; text
        (``unstable_because``): the runs' non-empty texts, each once, joined by ``" | "``, in
        both.
    """
    if not runs:
        raise ValueError("aggregate_metrics needs at least one run")
    median: dict[str, Any] = {}
    worst: dict[str, Any] = {}
    for key, first in runs[0].items():
        vals = [r[key] for r in runs]
        if isinstance(first, bool):
            median[key] = worst[key] = all(bool(v) for v in vals)
        elif key == "deflection_settling_s":
            if any(v is None for v in vals):
                median[key] = worst[key] = None
            else:
                median[key] = float(np.median(vals))
                worst[key] = float(max(vals))
        elif isinstance(first, str):
            # ``unstable_because``: every run's words, each once, in run order
            median[key] = worst[key] = " | ".join(dict.fromkeys(str(v) for v in vals if v))
        elif isinstance(first, dict):
            med, wst = aggregate_metrics([dict(v) for v in vals])
            median[key], worst[key] = med, wst
        else:
            arr = np.asarray([np.nan if v is None else v for v in vals], dtype=float)
            with np.errstate(all="ignore"):
                if np.all(np.isnan(arr)):
                    med_v = wst_v = np.full(arr.shape[1:], np.nan)
                else:
                    import warnings

                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RuntimeWarning)
                        med_v = np.nanmedian(arr, axis=0)
                        wst_v = np.nanmax(arr, axis=0)
            if arr.ndim == 1:
                median[key], worst[key] = float(med_v), float(wst_v)
            else:
                median[key] = [float(v) for v in med_v]
                worst[key] = [float(v) for v in wst_v]
    return median, worst


def _seeded_metrics(
    per_ctrl: dict[str, ScenarioResult],
) -> tuple[dict[str, dict[str, Any]], dict[str, tuple[str, str]], list[int]]:
    """Metrics per row, with rows ``"<row>@seed<N>"`` folded into median and worst rows.

    Returns the metrics (``"<row>"`` holds the median, ``"<row>@worst"`` the worst), the display
    hints ``{label: (row, "median of N seeds" | "worst of N seeds")}`` and the seeds.
    """
    metrics: dict[str, dict[str, Any]] = {}
    groups: dict[str, list[dict[str, Any]]] = {}
    seeds: list[int] = []
    for name, res in per_ctrl.items():
        base, tag, seed = name.partition(SEED_TAG)
        if tag:
            groups.setdefault(base, []).append(res.metrics())
            if int(seed) not in seeds:
                seeds.append(int(seed))
        else:
            metrics[name] = res.metrics()
    display: dict[str, tuple[str, str]] = {}
    for base, runs in groups.items():
        med, wst = aggregate_metrics(runs)
        metrics[base] = med
        metrics[base + "@worst"] = wst
        display[base] = (base, f"median of {len(runs)} seeds")
        display[base + "@worst"] = (base, f"worst of {len(runs)} seeds")
    return metrics, display, sorted(seeds)


def write_report(
    out_dir: str | Path,
    runs: dict[str, dict[str, ScenarioResult]],
    *,
    figures: dict[str, dict[str, Path]] | None = None,
    elapsed_s: float | None = None,
    workers: int | None = None,
    extra_scenarios: dict[str, ExtraScenario] | None = None,
    checks: CheckReport | None = None,
) -> Path:
    """Write ``report.md`` (and ``results.json``) for a set of scenario runs.

    Parameters
    ----------
    out_dir : str or Path
        Output directory (created).
    runs : dict
        ``{scenario key: {row label: ScenarioResult}}``.
    figures : dict, optional
        ``{scenario key: {figure key: path}}`` from :func:`comparison_figures`.
    elapsed_s : float, optional
        Wall time of the whole study, s.
    workers : int, optional
        Number of worker processes used.
    extra_scenarios : dict, optional
        Scenario key -> :class:`ExtraScenario` for the keys of ``runs`` that go beyond the
        paper: they are written after the others under "Beyond the paper", with their title
        and description, without the paper's values, and with their variant rows named and
        checked against the paper's claim too.
    checks : CheckReport, optional
        The acceptance checks of NAMPC's default (:func:`tlfm_rs.report.checks.run_checks`):
        their section follows the claim check, and ``results.json`` gets them as
        ``"checks"``.

    Returns
    -------
    Path
        The report path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    extras = {k: v for k, v in (extra_scenarios or {}).items() if k in runs}
    lengths = sorted({float(next(iter(v.values())).scenario.get("duration", 8.0))
                      for v in runs.values() if v})
    run_length = (f"{lengths[0]:.3g} s runs" if len(lengths) == 1 else
                  f"runs of {lengths[0]:.3g}-{lengths[-1]:.3g} s" if lengths else "runs")
    lines = [
        "# tlfm-rs: the paper study",
        "",
        ("Reproduction of Pradhan & Subudhi (2014), simulation section: quintic reference "
        f"(eq. 62) to (π/4, π/6) rad in 4 s, {run_length}, 1 ms tick, on the assumed-modes plant "
        "with the Quanser 2DSFL parameters. Our values come first in each cell, the paper's "
        "published simulation value (`docs/model.md`, \"Published results\") second where it "
        "gives one. Tracking error is "
        "e = reference − tip angle; metric definitions are in `docs/study.md`."),
        "",
        ("Every controller runs at its tuned preset: the same tuning procedure and budget for "
         "each (Optuna TPE, 60 trials), on tuning scenarios disjoint from this report (0.25 kg, "
         "target (0.6, 0.3) rad in 3 s, with noise, with a mid-move switch to 0.35 kg; "
         "`docs/tuning.md`). No controller was tuned on a scenario it is evaluated on here."),
        "",
    ]
    if extras:
        lines += [("The paper's three scenarios come first; the scenarios under \"Beyond the "
                   "paper\" are our additions (the paper publishes no values for them)."), ""]
    if elapsed_s is not None:
        lines += [f"Whole study: {elapsed_s:.1f} s wall time"
                  + (f" with {workers} worker processes." if workers else "."), ""]
    all_metrics: dict[str, dict[str, dict[str, Any]]] = {}
    ordered = [k for k in runs if k not in extras] + [k for k in runs if k in extras]
    beyond_started = False
    for key in ordered:
        per_ctrl = runs[key]
        spec = extras.get(key)
        metrics, seed_display, seeds = _seeded_metrics(per_ctrl)
        all_metrics[key] = metrics
        first = next(iter(per_ctrl.values()))
        sc = first.scenario
        payload = float(sc.get("payload", 0.157))
        switch = sc.get("payload_switch")
        paper_payload = payload if spec is None and _is_paper_like(sc) else None
        display = {k: v[0] for k, v in _variants(spec).items() if k in metrics}
        base_names = dict(display)
        for k, (base, kind) in seed_display.items():
            display[k] = f"{base_names.get(base, base.upper())} ({kind})"
        if spec is not None and not beyond_started:
            beyond_started = True
            lines += ["# Beyond the paper", "",
                      ("Extra scenarios that make the adaptation work: the same table, ranking "
                       "and claim check as above, no published values to compare with."), ""]
        if spec is None:
            lines += [f"## {_heading(sc)}", ""]
        else:
            lines += [f"## {spec.title}", "", spec.description, ""]
            planned = spec.kwargs.get("payload_switch")
            if switch is not None and planned is not None and float(switch[0]) != planned[0]:
                lines += [(f"Shortened study: the switch happens at {float(switch[0]):.3g} s "
                           f"of {float(sc.get('duration', 0.0)):.3g} s."), ""]
        heavy = max(payload, switch[1]) if switch else payload
        floor = deflection_floor(heavy,
                                 target=sc.get("target", (math.pi / 4, math.pi / 6)),
                                 td=float(sc.get("td", 4.0)),
                                 duration=float(sc.get("duration", 8.0)))
        if floor is not None:
            lines += [(f"Deflection floor (quasi-static link-2 deflection needed to follow the "
                      f"reference{' with the heavier payload throughout' if switch else ''}): "
                      f"{floor:.3g} mm. Peak deflections below it are not reachable on this arm."),
                      ""]
        if seeds:
            lines += [(f"Seeds {', '.join(str(v) for v in seeds)}: each controller runs once "
                       "per seed (noise and identification record); the rows give the median "
                       "and the worst of each metric over the seeds (worst = largest error, "
                       "deflection, torque and settling time; stable and settled only if every "
                       "seed is)."), ""]
        lines += [
            ("| controller | stable | link-2 max error (mm) | Cartesian max / RMS (mm) | "
            "max error l1 / l2 (mm) | RMS error l1 / l2 (mrad) | final error l1 / l2 (mrad) "
            "| link-2 max deflection (mm) | peak torque j1 / j2 (N m) | deflection settling (s) "
            "| step median / p99 (µs) |"),
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, m in metrics.items():
            def ours_paper(metric: str, ours: Any, _name: str = name,
                           _payload: float | None = paper_payload) -> str:
                pv = None if _payload is None else _paper_value(_payload, _name, metric)
                return format_value(ours) if pv is None else f"{format_value(ours)} ({format_value(pv)})"

            step = m["controller_step_us"]
            settle = m["deflection_settling_s"]
            lines.append(
                f"| {display.get(name, name.upper())} | {format_value(m['stable'])} "
                f"| {ours_paper('max_link2_error_mm', m['max_link2_error_mm'])} "
                f"| {format_value(m['max_cartesian_error_mm'])} / {format_value(m['rms_cartesian_error_mm'])} "
                f"| {format_value(m['max_tracking_error_mm'])} | {format_value(m['rms_tracking_error_mrad'])} "
                f"| {format_value(m['final_tracking_error_mrad'])} "
                f"| {ours_paper('max_tip_deflection_mm', m['max_tip_deflection_mm'])} "
                f"| {ours_paper('max_torque_nm', m['max_torque_nm'])} "
                f"| {'not settled' if settle is None else format_value(settle)} "
                f"| {format_value(step['median'])} / {format_value(step['p99'])} |"
            )
        lines.append("")
        if paper_payload is not None:
            exp = PAPER_RESULTS["experiment"].get(paper_payload, {})
            if exp:
                lines += ["Paper's experiment at this payload (deflection / error, mm): "
                          + "; ".join(f"{n.upper()} {format_value(v['max_tip_deflection_mm'])} / "
                                      f"{format_value(v['max_link2_error_mm'])}"
                                      for n, v in exp.items()) + ".", ""]
        lines += _ranking_lines(metrics, display=display,
                                challengers=[k for k in display if not k.endswith("@worst")])
        lines.append("")
        for fkey, path in (figures or {}).get(key, {}).items():
            rel = os.path.relpath(path, out)
            lines.append(f"![{key} {fkey}]({rel})")
        lines.append("")
    lines += claim_check_lines(all_metrics, titles=_titles(runs, extras))
    if checks is not None:
        lines += checks_markdown(checks)
    lines += [
        "## Reading the numbers",
        "",
        ("- The paper's 0.01 mm deflection needs a stiffer arm than the Quanser set: compare "
        "controllers by ratios and rankings, and against the deflection floor "
        "(`docs/plant.md`, \"Deflection floor\")."),
        ("- Peak torques are after the runner's actuator clip; step times are wall-clock "
        "per-tick controller cost measured while worker processes share the machine."),
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    scenarios = {key: next(iter(runs[key].values())).scenario for key in ordered}
    (out / "results.json").write_text(
        json.dumps(json_ready({"scenarios": scenarios,
                               "results": {k: all_metrics[k] for k in ordered},
                               "extra_scenarios": list(extras),
                               **({"checks": checks.to_json()} if checks is not None else {})}),
                   indent=2, allow_nan=False),
        encoding="utf-8",
    )
    return path
