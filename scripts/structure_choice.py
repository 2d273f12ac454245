"""Which model structure NAMPC gets: held-out free-run validation and closed loop per method.

For each identification method (linear increment model by LS, the same with ELS noise terms,
FROLS-selected NARMAX with and without noise terms) at NAMPC's model period and sampling
(`tlfm_rs.controllers.nampc.MODEL_OPTIONS`), under ideal and realistic sensors at 0.157 kg:
the held-out 0.6 s free-run RMS error of each output and the closed-loop link-2 max error and
peak torque of the registry's NAMPC (its tuned preset) on that model, in 8 s runs of the paper's
move.

    PYTHONPATH=python python scripts/structure_choice.py
"""

from __future__ import annotations

import time

from tlfm_rs import Sensors, run_scenario
from tlfm_rs.controllers import make_controller
from tlfm_rs.controllers.nampc import MODEL_OPTIONS
from tlfm_rs.identification import identify_model

METHODS = {
    "increment, LS": {},
    "increment + e lags 1-2, ELS": {"method": "els", "ne": 2},
    "FROLS (BIC), no noise terms": {"method": "frols", "ne": 0},
    "FROLS (BIC) + noise terms, ELS": {"method": "frols", "ne": 2},
}


def main() -> None:
    print("| method | sensors | terms (out 1 / 2) | free-run RMS l1 / l2 (mrad) "
          "| closed loop: link-2 max error (mm) | peak torque (N m) | stable |")
    print("|---|---|---|---|---|---|---|")
    start = time.perf_counter()
    for label, opts in METHODS.items():
        for sname, sensors in (("ideal", None), ("realistic", Sensors.realistic(seed=0))):
            model = identify_model(payload_hint=0.157, sensors=sensors, **MODEL_OPTIONS, **opts)
            d = model.diagnostics
            ctrl = make_controller("nampc", model=model)
            m = run_scenario(ctrl, payload=0.157, sensors=sensors).metrics()
            free = " / ".join(f"{v:.3g}" for v in d["free_run_rms_mrad"])
            sizes = " / ".join(str(len(s)) for s in model.structures)
            print(f"| {label} | {sname} | {sizes} | {free} | {m['max_link2_error_mm']:.3g} "
                  f"| {max(m['max_torque_nm']):.3g} | {'yes' if m['stable'] else 'NO'} |",
                  flush=True)
    print(f"\n{time.perf_counter() - start:.0f} s wall time")


if __name__ == "__main__":
    main()
