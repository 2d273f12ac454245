"""NAMPC's tuned preset with single settings overridden, on lines of the acceptance grid.

Runs the scenarios of the chosen lines of :mod:`tlfm_rs.report.checks` (noise at seed 0) for
NAMPC at its preset and at each variant (``--set`` overrides, JSON values), and prints one row per scenario and variant: the stability verdict with its growth
ratio, the link-2 max and RMS error and the late link-2 deflection the payload lines judge.

    PYTHONPATH=python python scripts/nampc_overrides.py --only "0.457 kg" \\
        --set horizon_start=1 --set horizon_start=4 --set "horizon_start=1;r_du=[0.01,0.1]"
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from tlfm_rs.report import Job, run_jobs
from tlfm_rs.report.checks import check_lines, check_scenarios, measure


def _override(text: str) -> dict[str, Any]:
    """``name=value[;name=value...]`` with JSON values -> options."""
    out: dict[str, Any] = {}
    for item in text.split(";"):
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise argparse.ArgumentTypeError(f"expected name=value, got {item!r}")
        out[name.strip()] = json.loads(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="lines whose key contains this")
    parser.add_argument("--set", dest="variants", action="append", type=_override, default=[],
                        help="a variant: name=value[;name=value...] over the preset, JSON values "
                             "(repeat)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    args = parser.parse_args()
    keys = [key for line in check_lines((0,)) if args.only in line.key
            for key in line.scenarios]
    scenarios = check_scenarios((0,))
    variants = [("preset", {}), *((json.dumps(v), v) for v in args.variants)]
    jobs = [Job(key, "nampc", dict(scenarios[key].kwargs), options=opts,
                model_payload=scenarios[key].model_payload, label=label)
            for label, opts in variants for key in keys]
    runs = run_jobs(jobs, workers=args.jobs)
    print("| scenario | variant | stable (growth) | link-2 max error (mm) "
          "| link-2 RMS error (mrad) | late link-2 deflection (mm) |")
    print("|---|---|---|---|---|---|")
    for key in keys:
        for label, _ in variants:
            m = measure(runs[key][label])
            print(f"| {key} | {label} | {'yes' if m['stable'] else 'NO'} "
                  f"({m['growth_ratio']:.3g}) | {m['link2_max_mm']:.4g} "
                  f"| {m['link2_rms_mrad']:.3g} | {m['late_deflection_mm']:.3g} |")
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\n{len(jobs)} runs; load average at the end (1 / 5 / 15 min): {load}")


if __name__ == "__main__":
    main()
