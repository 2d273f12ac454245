"""Faster moves with a payload switch half-way through: NAMPC's preset and class defaults
against NAC and PD+FF (docs/nampc.md, "Known limits").

The paper's move (to (π/4, π/6) rad) in ``td`` s at 0.157 kg, the payload switched to 0.457 or
1.0 kg at ``td / 2`` (unannounced), ``td + 4`` s runs, noise-free; every model identified at
0.157 kg with its controller's identification settings (``tlfm_rs.controllers.MODEL_OPTIONS``).
Prints the link-2 max error (mm) per controller and cell, marked when the run is not stable.

    PYTHONPATH=python python scripts/fast_switch_map.py --td 1.0 1.5 2.0 3.0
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
    args = parser.parse_args()
    models = {name: identify_model(payload_hint=0.157, **model_options(name))
              for name in {name for _, name, _ in CONTROLLERS}}
    print("| move time (s) | switch | " + " | ".join(c[0] for c in CONTROLLERS) + " |")
    print("|---|---|" + "---|" * len(CONTROLLERS))
    for td in args.td:
        for to in args.to:
            cells = []
            for _, name, kw in CONTROLLERS:
                ctrl = make_controller(name, model=models[name], payload_hint=0.157, **kw)
                m = run_scenario(ctrl, payload=0.157, td=td, duration=td + 4.0,
                                 payload_switch=(td / 2.0, to)).metrics()
                cells.append(f"{m['max_link2_error_mm']:.3g}"
                             + ("" if m["stable"] else " **unstable**"))
            print(f"| {td:g} | to {to:g} kg at {td / 2.0:g} s | " + " | ".join(cells) + " |",
                  flush=True)
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\nload average at the end (1 / 5 / 15 min): {load}")


if __name__ == "__main__":
    main()
