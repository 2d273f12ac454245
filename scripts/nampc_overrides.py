"""NAMPC's tuned preset with single settings overridden, on lines of the acceptance grid.

Runs the scenarios of the chosen lines of :mod:`tlfm_rs.report.checks` (noise at seed 0) for
NAMPC at its preset and at each variant (``--set``, JSON values), in this process, and prints
one row per scenario and variant: the stability verdict with its growth ratio, the link-2 max
and RMS error, the late link-2 deflection the payload lines judge with its ripple (frequency
of the largest spectral peak and the decay of the largest deflection from one second to the
next), and the RLS updates (all, and those after the move).

    PYTHONPATH=python python scripts/nampc_overrides.py --only "0.457 kg" \\
        --set horizon_start=1 --set "horizon_start=1;dead_zone=0"
"""

from __future__ import annotations

import argparse
import copy
import json
import os
from typing import Any

import numpy as np
from tlfm_rs.controllers import make_controller
from tlfm_rs.provider import identify
from tlfm_rs.report import Job
from tlfm_rs.report.checks import check_lines, check_scenarios, measure
from tlfm_rs.report.jobs import _model_spec
from tlfm_rs.scenario import ScenarioResult, run_scenario


def _override(text: str) -> dict[str, Any]:
    """``name=value[;name=value...]`` with JSON values -> options."""
    out: dict[str, Any] = {}
    for item in text.split(";"):
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise argparse.ArgumentTypeError(f"expected name=value, got {item!r}")
        out[name.strip()] = json.loads(value)
    return out


class _CountingUpdates:
    """The controller, with its RLS update count read when the move ends (tick ``k_end``)."""

    def __init__(self, controller: Any, k_end: int) -> None:
        self._inner = controller
        self._k_end = k_end
        self.updates_at_move_end = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if k == self._k_end:
            self.updates_at_move_end = self._inner.updates
        return self._inner.step(k, y, reference)


def _ripple(result: ScenarioResult, late_from: float) -> tuple[float, float]:
    """Late link-2 deflection: frequency of its largest spectral peak (Hz) and the ratio of
    its largest value over the last second to that over the second before."""
    t = np.asarray(result.t)
    d2 = np.asarray(result.tip_deflection, dtype=float)[:, 1]
    late = d2[t >= late_from - 1e-9]
    if late.size < 4 or not np.all(np.isfinite(late)):
        return float("nan"), float("nan")
    spectrum = np.abs(np.fft.rfft(late - late.mean()))
    freq = np.fft.rfftfreq(late.size, float(t[1] - t[0]))
    end = float(t[-1])
    last = np.abs(d2[t > end - 1.0]).max()
    before = np.abs(d2[(t > end - 2.0) & (t <= end - 1.0)]).max()
    return float(freq[1:][spectrum[1:].argmax()]), float(last / before) if before else float("nan")


def _number(value: Any) -> str:
    """A growth ratio for the table (``n/a`` where the run gave none, e.g. a diverged run)."""
    return "n/a" if value is None else f"{value:.3g}"


def main() -> None:
    """Run the variants and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="lines whose key contains this")
    parser.add_argument("--set", dest="variants", action="append", type=_override, default=[],
                        help="a variant: name=value[;name=value...] over the preset, JSON values "
                             "(repeat)")
    args = parser.parse_args()
    scenarios = check_scenarios((0,))
    keys = [key for line in check_lines((0,)) if args.only in line.key for key in line.scenarios]
    variants = [("preset", {}), *((json.dumps(v), v) for v in args.variants)]
    print("| scenario | variant | stable (growth) | link-2 max error (mm) "
          "| link-2 RMS error (mrad) | late link-2 deflection (mm) | late ripple (Hz) "
          "| decay per s | RLS updates (after the move) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key in keys:
        s = scenarios[key]
        job = Job(key, "nampc", dict(s.kwargs), model_payload=s.model_payload)
        spec = _model_spec(job)
        model = identify(**spec)
        td = float(s.kwargs.get("td", 4.0))
        for label, opts in variants:
            inner = make_controller("nampc", payload_hint=spec["payload_hint"],
                                    model=copy.deepcopy(model), **opts)
            ctrl = _CountingUpdates(inner, round(td / float(spec["dt"])))
            result = run_scenario(ctrl, **s.kwargs)
            m = measure(result)
            hz, decay = _ripple(result, m["late_from_s"])
            after = inner.updates - ctrl.updates_at_move_end
            updates = (f"{inner.updates} of {inner.updates + inner.skipped} ({after})"
                       if inner.rls_settings["adapt"] else "off")
            print(f"| {key} | {label} | {'yes' if m['stable'] else 'NO'} "
                  f"({_number(m['growth_ratio'])}) | {m['link2_max_mm']:.4g} "
                  f"| {m['link2_rms_mrad']:.3g} | {m['late_deflection_mm']:.3g} | {hz:.2g} "
                  f"| {decay:.2f} | {updates} |")
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\n{len(keys) * len(variants)} runs; load average at the end (1 / 5 / 15 min): {load}")


if __name__ == "__main__":
    main()
