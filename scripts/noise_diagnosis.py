"""Where NAMPC's white-noise error comes from: the model identified through noisy sensors, or
the noise in the loop.

For the white-noise lines of the acceptance grid where NAMPC is closest to PD+FF, runs NAMPC
(tuned preset) on its model identified through the scenario's sensors and on one identified
through ideal sensors (same experiment seed), each in the noisy scenario and noise-free, and
prints the link-2 max error (mm) of the four; ``--duration`` sets the identification record
(s; NAMPC's own is :data:`tlfm_rs.controllers.nampc.MODEL_OPTIONS`).

    PYTHONPATH=python python scripts/noise_diagnosis.py
    PYTHONPATH=python python scripts/noise_diagnosis.py --duration 80
"""

from __future__ import annotations

import argparse
import copy
import os

from tlfm_rs import Sensors
from tlfm_rs.controllers import make_controller, model_options
from tlfm_rs.provider import identify
from tlfm_rs.report.checks import measure
from tlfm_rs.scenario import run_scenario

#: (payload kg, white-noise std rad) of the lines examined.
LINES = ((0.157, 2e-4), (0.457, 3e-4))


def main() -> None:
    """Run the four variants per line and seed and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated noise seeds")
    parser.add_argument("--duration", type=float, default=None,
                        help="identification record, s (default NAMPC's own)")
    args = parser.parse_args()
    opts = model_options("nampc")
    if args.duration is not None:
        opts["duration"] = args.duration
    print(f"NAMPC's model: {opts}")
    print("| payload (kg) | noise (rad) | seed | model through the sensors, noisy run "
          "| same model, noise-free run | model through ideal sensors, noisy run "
          "| same model, noise-free run |")
    print("|---|---|---|---|---|---|---|")
    for payload, level in LINES:
        for seed in (int(s) for s in args.seeds.split(",")):
            sensors = Sensors(noise=(level, level), seed=seed)
            cells = []
            for meter in (sensors, None):
                model = identify(payload_hint=payload, seed=seed, dt=1e-3, sensors=meter, **opts)
                for run_sensors in (sensors, Sensors.ideal()):
                    ctrl = make_controller("nampc", payload_hint=payload,
                                           model=copy.deepcopy(model))
                    m = measure(run_scenario(ctrl, payload=payload, sensors=run_sensors))
                    cells.append(f"{m['link2_max_mm']:.4g}{'' if m['stable'] else ' (unstable)'}")
            print(f"| {payload} | {level:g} | {seed} | " + " | ".join(cells) + " |", flush=True)
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\nload average at the end (1 / 5 / 15 min): {load}")


if __name__ == "__main__":
    main()
