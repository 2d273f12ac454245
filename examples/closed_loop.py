"""Closed loop: a registered controller on the simulated arm, from identification to a plot.

The model is identified through the scenario's sensors with the controller's own
identification settings (``tlfm_rs.controllers.model_options``), the controller is built by
name at its tuned preset (``make_controller``), and ``run_scenario`` runs the paper's move
(quintic to (pi/4, pi/6) rad in 4 s) with an unannounced payload switch.  The metrics are
printed as JSON and the run is plotted to a PNG (no display needed).

Run::

    PYTHONPATH=$PWD/python python examples/closed_loop.py --controller nampc --out out/closed_loop
    PYTHONPATH=$PWD/python python examples/closed_loop.py --short
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tlfm_rs import Sensors, run_scenario
from tlfm_rs.controllers import available, make_controller, model_options
from tlfm_rs.identification import identify_model


def main(argv: list[str] | None = None) -> dict:
    """Run the example; returns the run's metrics.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="nampc", choices=available())
    parser.add_argument("--payload", type=float, default=0.157, help="starting payload, kg")
    parser.add_argument("--switch", type=float, nargs=2, default=(2.0, 0.457),
                        metavar=("T", "KG"), help="payload switch at T s to KG kg")
    parser.add_argument("--sensors", choices=("ideal", "realistic"), default="ideal")
    parser.add_argument("--duration", type=float, default=8.0, help="run length, s")
    parser.add_argument("--record", type=float, default=None,
                        help="identification record, s (default: the controller's setting)")
    parser.add_argument("--short", action="store_true",
                        help="a 1 s run (switch at 0.5 s) on a 10 s record (replaces "
                        "--duration, --record and the switch time): a check, not a result")
    parser.add_argument("--out", type=Path, default=Path("out/closed_loop"))
    args = parser.parse_args(argv)
    if args.short:
        args.duration, args.record, args.switch = 1.0, 10.0, (0.5, args.switch[1])
    sensors = Sensors.realistic() if args.sensors == "realistic" else Sensors.ideal()

    start = time.perf_counter()
    options = model_options(args.controller)  # e.g. NAMPC: 20 ms period, averaged samples
    if args.record is not None:
        options["duration"] = args.record
    model = identify_model(payload_hint=args.payload, sensors=sensors, **options)
    controller = make_controller(args.controller, payload_hint=args.payload, model=model)
    result = run_scenario(controller, payload=args.payload, duration=args.duration,
                          payload_switch=tuple(args.switch), sensors=sensors)
    metrics = result.metrics()

    args.out.mkdir(parents=True, exist_ok=True)
    figure = args.out / f"{args.controller}.png"
    result.plot(path=figure)
    print(json.dumps({
        "controller": args.controller,
        "model_validation": model.diagnostics.get("free_run_rms_mrad"),
        "stable": metrics["stable"],
        "metrics": metrics,
        "figure": str(figure),
        "wall_s": round(time.perf_counter() - start, 2),
    }, indent=2, default=str))
    return metrics


if __name__ == "__main__":
    main()
