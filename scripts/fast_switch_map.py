"""Faster moves with a payload switch half-way through: NAMPC's preset and class defaults
against NAC and PD+FF (docs/nampc.md, "Known limits").

By default the paper's move (to (π/4, π/6) rad) in ``td`` s at 0.157 kg, the payload switched
to 0.457 or 1.0 kg at ``td / 2`` (unannounced), ``td + 4`` s runs, noise-free; every model
identified at the starting payload with its controller's identification settings
(``tlfm_rs.controllers.MODEL_OPTIONS``).  Prints the link-2 max error (mm) per controller and
cell, marked when the run is not stable.

    PYTHONPATH=python python scripts/fast_switch_map.py --td 1.0 1.5 2.0 3.0
    PYTHONPATH=python python scripts/fast_switch_map.py --payload 0.25 --target 0.6 0.3 \
        --td 1.5 2.0 --to 0.6 0.8
"""

from __future__ import annotations

import argparse
import os
from typing import Any

from tlfm_rs.controllers import make_controller, model_options
from tlfm_rs.identification import identify_model
from tlfm_rs.scenario import run_scenario

#: (column label, registry name, make_controller keywords)
CONTROLLERS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("NAMPC (preset)", "nampc", {}),
    ("NAMPC (class defaults)", "nampc", {"preset": False}),
    ("NAC", "nac", {}),
    ("PD+FF", "pdff", {}),
)


def main() -> None:
    """Run the map and print it as a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--td", type=float, nargs="+", default=[1.0, 1.5, 2.0, 3.0],
                        help="move times, s")
    parser.add_argument("--to", type=float, nargs="+", default=[0.457, 1.0],
                        help="payloads after the switch, kg")
    parser.add_argument("--payload", type=float, default=0.157, help="starting payload, kg")
    parser.add_argument("--target", type=float, nargs=2, default=None, metavar=("Q1", "Q2"),
                        help="target tip angles, rad (default: the paper's)")
    args = parser.parse_args()
    move: dict[str, Any] = {} if args.target is None else {"target": tuple(args.target)}
    models = {name: identify_model(payload_hint=args.payload, **model_options(name))
              for name in {name for _, name, _ in CONTROLLERS}}
    print("| move time (s) | switch | " + " | ".join(c[0] for c in CONTROLLERS) + " |")
    print("|---|---|" + "---|" * len(CONTROLLERS))
    for td in args.td:
        for to in args.to:
            cells = []
            for _, name, kw in CONTROLLERS:
                ctrl = make_controller(name, model=models[name], payload_hint=args.payload, **kw)
                m = run_scenario(ctrl, payload=args.payload, td=td, duration=td + 4.0,
                                 payload_switch=(td / 2.0, to), **move).metrics()
                cells.append(f"{m['max_link2_error_mm']:.3g}"
                             + ("" if m["stable"] else " **unstable**"))
            print(f"| {td:g} | to {to:g} kg at {td / 2.0:g} s | " + " | ".join(cells) + " |",
                  flush=True)
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\nload average at the end (1 / 5 / 15 min): {load}")


if __name__ == "__main__":
    main()
