"""Control-tick cost of the Rust NAMPC kernel with the study's identified models (not a test).

`benches/python_loop.py` times the kernel on small 8-parameter models; the study's models
(`tlfm_rs.identification.identify_model`, order 8/6) have 28 parameters per output. This script
identifies them, runs `NampcController.tick` at decimation 1 (every call solves) in closed loop on
the plant, with the plant stepped 10 ms between calls, and prints the median / p99 per call from
Python for 3 and 5 moves. Run with ``python benches/study_tick.py [--calls 800]``.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from tlfm_rs import FlexibleArm, NampcController, NarmaxStructure, PlantParams, paper_reference
from tlfm_rs.identification import identify_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=800, help="control ticks per setting")
    args = parser.parse_args()
    model = identify_model(payload_hint=0.157)
    structures = [NarmaxStructure(t, output=i) for i, t in enumerate(model.structures)]
    print(f"python {platform.python_version()}, {platform.machine()}; "
          f"{structures[0].n_params} parameters per output, horizon 30")
    ref = paper_reference(np.arange(0.0, (args.calls + 40) * 1e-2, 1e-2))
    for moves in (3, 5):
        ctrl = NampcController(structures, model.thetas, horizon=30, moves=moves,
                               r_u=(1e-3, 1e-3), u_min=(-2.0, -2.0), u_max=(2.0, 2.0),
                               decimation=1)
        arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=0.157))
        ctrl.reset(arm.tip_angles())
        times = np.empty(args.calls)
        for k in range(args.calls):
            y, r = arm.tip_angles(), ref[k + 1 : k + 31]
            t0 = time.perf_counter_ns()
            tau = ctrl.tick(y, r)
            times[k] = (time.perf_counter_ns() - t0) * 1e-3
            for _ in range(10):  # the model period is 10 ms of the 1 ms plant
                arm.step(tau, 1e-3)
        print(f"moves {moves}: control tick from Python median {np.median(times):.1f} us, "
              f"p99 {np.percentile(times, 99):.1f} us")


if __name__ == "__main__":
    main()
