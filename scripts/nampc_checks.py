"""The acceptance checks of NAMPC's default (:mod:`tlfm_rs.report.checks`), run and tabulated.

Runs the grid once (NAMPC and every baseline at its tuned preset, every model identified through
the scenario's sensors) and prints the table of ``docs/nampc.md``: one row per line with its
verdict and numbers; ``--runs`` adds one row per (scenario, controller) with every number the
lines judge, ``--json FILE`` writes the verdicts and the measurements.  ``--model-set
CONTROLLER.KEY=VALUE`` (JSON value, repeatable) identifies a controller's model with a setting
of :func:`tlfm_rs.identification.identify_model` over its own, e.g. a longer record:

    PYTHONPATH=python python scripts/nampc_checks.py --seeds 0,1,2 --jobs 2
    PYTHONPATH=python python scripts/nampc_checks.py --model-set nampc.duration=80
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from tlfm_rs._cli_values import setting
from tlfm_rs.report import json_ready
from tlfm_rs.report.checks import BASELINES, CHALLENGER, check_lines, checks_markdown, run_checks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated noise seeds")
    parser.add_argument("--controllers", default=",".join((CHALLENGER, *BASELINES)),
                        help="NAMPC and the baselines it is held against")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    parser.add_argument("--only", default="", help="run only lines whose key contains this")
    parser.add_argument("--runs", action="store_true", help="also print one row per run")
    parser.add_argument("--json", type=Path, default=None, help="write verdicts and numbers")
    parser.add_argument("--presets", type=Path, default=None,
                        help="presets file (tlfm-rs tune --out) instead of the package's")
    parser.add_argument("--model-set", dest="model_settings", action="append",
                        type=setting, default=[],
                        help="CONTROLLER.KEY=VALUE: an identification setting of that "
                             "controller's model (JSON value; repeat)")
    args = parser.parse_args()
    model_options: dict[str, dict[str, Any]] = {}
    for name, key, value in args.model_settings:
        model_options.setdefault(name, {})[key] = value
    seeds = [int(s) for s in args.seeds.split(",")]
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    keys = [line.key for line in check_lines(seeds) if args.only in line.key]
    report = run_checks(seeds=seeds, controllers=names, lines=keys, workers=args.jobs,
                        progress=True, presets=args.presets,
                        model_options=model_options)
    print("\n".join(checks_markdown(report)))
    if args.runs:
        print("| scenario | controller | stable | link-2 max error (mm) | link-2 RMS error "
              "(mrad) | final error (mrad) | peak torque (N m) | late link-2 deflection (mm) |")
        print("|---|---|---|---|---|---|---|---|")
        for key, rows in report.measurements.items():
            for name, m in rows.items():
                print(f"| {key} | {name} | {'yes' if m['stable'] else 'NO'} "
                      f"| {m['link2_max_mm']:.3g} | {m['link2_rms_mrad']:.3g} "
                      f"| {m['final_error_mrad']:.2g} | {m['peak_torque_nm']:.3g} "
                      f"| {m['late_deflection_mm']:.3g} |")
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\n{sum(len(r) for r in report.measurements.values())} runs in "
          f"{report.elapsed_s:.0f} s wall time with {args.jobs} workers; load average at the "
          f"end (1 / 5 / 15 min): {load}")
    if args.json is not None:
        args.json.write_text(json.dumps(json_ready(report.to_json()), indent=2,
                                        allow_nan=False) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
