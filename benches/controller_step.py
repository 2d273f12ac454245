"""Per-tick cost of each controller at its tuned preset, as a 1 ms loop calls it (not a test).

Each registered controller is built the way the study builds it: its own identified model
(``tlfm_rs.controllers.model_options``, identified under the scenario's sensors) and its tuned
preset.  It then runs the paper's 8 s scenario at 0.157 kg on the simulated arm, with ideal
sensors and with the realistic preset.  The runner times every ``controller.step`` call
(``time.perf_counter_ns``; ``ScenarioResult.step_time_ns``).  For a controller that works
once every ``decimation`` ticks (NAMPC, STC and NAC, at their model periods), the control
ticks (``k % decimation == 0``: RLS update, design or solve) are reported apart from the hold
ticks.  The numbers are the whole Python ``step`` (argument checks, the Python-side logic,
the compiled kernel), which is what a user's loop pays, so they are a budget check against
the 1 ms tick, not a kernel benchmark (``cargo bench``; ``benches/study_tick.py``).

    python benches/controller_step.py [--controllers nampc,stc,nac,pd,pdff] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
from tlfm_rs import Sensors, run_scenario
from tlfm_rs.controllers import make_controller, model_options
from tlfm_rs.identification import identify_model

PAYLOAD = 0.157  # kg
TICK_US = 1000.0  # the loop's budget per tick, µs


def _stats(ns: np.ndarray) -> str:
    us = ns / 1e3
    med, p99, p999 = np.percentile(us, [50, 99, 99.9])
    return (f"{med:.1f} / {p99:.1f} / {p999:.1f} / {us.max():.0f} µs "
            f"({100 * med / TICK_US:.2g} % of the tick at the median)")


def main() -> None:
    """Run every controller and print the per-tick times."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controllers", default="nampc,stc,nac,pd,pdff",
                        help="comma-separated controller names")
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs per controller and sensor model; the ticks of all are pooled")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f"--repeat must be >= 1, got {args.repeat}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print("per-tick time of controller.step: median / p99 / p99.9 / max")
    for sensors in (Sensors.ideal(), Sensors.realistic(seed=0)):
        label = "ideal sensors" if sensors.is_ideal else "realistic sensors"
        for name in args.controllers.split(","):
            model = identify_model(payload_hint=PAYLOAD,
                                   sensors=None if sensors.is_ideal else sensors,
                                   seed=sensors.seed, **model_options(name))
            ticks, control = [], []
            for _ in range(args.repeat):
                ctrl = make_controller(name, model=model, payload_hint=PAYLOAD)
                res = run_scenario(ctrl, payload=PAYLOAD, sensors=sensors)
                ns = np.asarray(res.step_time_ns, dtype=float)
                ticks.append(ns)
                # the model-rate controllers solve when k % decimation == 0 (NAMPC: its own
                # counter since the reset, which is k here; STC, NAC: their model view's)
                view = getattr(ctrl, "view", None)
                m = int(getattr(ctrl, "decimation", getattr(view, "decimation", 1)))
                control.append(np.arange(ns.size) % m == 0)
            ns, is_control = np.concatenate(ticks), np.concatenate(control)
            print(f"{label}, {name}: every tick {_stats(ns)}")
            if not np.all(is_control):
                print(f"{label}, {name}: control ticks (1 in {m}) {_stats(ns[is_control])}; "
                      f"hold ticks {_stats(ns[~is_control])}")
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"load average at the end (1 / 5 / 15 min): {load}")


if __name__ == "__main__":
    main()
