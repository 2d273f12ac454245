"""The NAMPC acceptance grid: every registered controller at its defaults on the checks of the
sensing issue (noise-free paper scenarios, white noise and quantisation, payload changes,
harder moves), identified through each scenario's sensors as `tlfm-rs compare` does.

Prints one Markdown table row per (scenario, controller): link-2 max and RMS error, final error,
peak torque, late link-2 deflection (max |d2| from 2 s after the move ends) and stability.

    PYTHONPATH=python python scripts/nampc_checks.py --seeds 0,1,2 --jobs 2
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from tlfm_rs.controllers import available
from tlfm_rs.report import Job, run_jobs
from tlfm_rs.sensors import Sensors


def scenarios(seeds: list[int]) -> dict[str, tuple[dict, float | None]]:
    """Scenario label -> (run_scenario keywords, model payload or None)."""
    out: dict[str, tuple[dict, float | None]] = {
        "0.157 kg": ({"payload": 0.157}, None),
        "0.457 kg": ({"payload": 0.457}, None),
        "switch 0.157->0.457 kg at 4 s": ({"payload": 0.157, "payload_switch": (4.0, 0.457)},
                                          None),
    }
    for payload in (0.157, 0.457):
        for level in (5e-5, 1e-4, 2e-4, 3e-4):
            for seed in seeds:
                out[f"noise {level:g}, {payload} kg, seed {seed}"] = (
                    {"payload": payload, "sensors": Sensors(noise=level, seed=seed)}, None)
        for step in (1e-4, 4e-4):
            for seed in seeds:
                out[f"quantisation {step:g}, {payload} kg, seed {seed}"] = (
                    {"payload": payload, "sensors": Sensors(quantization=step, seed=seed)}, None)
    for ts in (1.0, 2.0, 2.5):
        for kg in (0.457, 1.0):
            out[f"switch 0.157->{kg} kg at {ts} s"] = (
                {"payload": 0.157, "payload_switch": (ts, kg)}, None)
    for kg in (0.457, 1.0):
        out[f"model 0.157 kg, arm {kg} kg"] = ({"payload": kg}, 0.157)
    out["td 1 s"] = ({"payload": 0.157, "td": 1.0}, None)
    out["target (1.0, -0.5)"] = ({"payload": 0.157, "target": (1.0, -0.5)}, None)
    out["target (-pi/3, pi/2)"] = ({"payload": 0.157, "target": (-math.pi / 3, math.pi / 2)},
                                   None)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0", help="comma-separated noise seeds")
    parser.add_argument("--controllers", default=",".join(n for n in available() if n != "pd"))
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--only", default="", help="run only scenarios whose label has this")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    specs = {k: v for k, v in scenarios(seeds).items() if args.only in k}
    jobs = [Job(label, name, kwargs, model_payload=mp) for label, (kwargs, mp) in specs.items()
            for name in names]
    start = time.perf_counter()
    runs = run_jobs(jobs, workers=args.jobs)
    print("| scenario | controller | stable | link-2 max error (mm) | RMS error l1 / l2 (mrad) "
          "| final error l1 / l2 (mrad) | peak torque (N m) | late link-2 deflection (mm) |")
    print("|---|---|---|---|---|---|---|---|")
    for label, rows in runs.items():
        kwargs = specs[label][0]
        late_from = float(kwargs.get("td", 4.0)) + 2.0
        for name, res in rows.items():
            m = res.metrics()
            d2 = np.abs(res.tip_deflection[res.t >= late_from, 1])
            late = float(np.nanmax(d2)) * 1e3 if d2.size and np.any(np.isfinite(d2)) else math.nan
            rms = " / ".join(f"{v:.3g}" for v in m["rms_tracking_error_mrad"])
            fin = " / ".join(f"{v:.2g}" for v in m["final_tracking_error_mrad"])
            print(f"| {label} | {name} | {'yes' if m['stable'] else 'NO'} "
                  f"| {m['max_link2_error_mm']:.3g} | {rms} | {fin} "
                  f"| {max(m['max_torque_nm']):.3g} | {late:.3g} |", flush=True)
    print(f"\n{len(jobs)} runs in {time.perf_counter() - start:.0f} s wall time")


if __name__ == "__main__":
    main()
