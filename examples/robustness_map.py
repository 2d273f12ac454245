"""Robustness map of every controller: payload 0-1 kg x measurement noise 0-3e-4 rad x 3 seeds.

Each cell of the map is the median over 3 seeds of the link-2 tip tracking error of 8 s runs of
the paper's move (eq. 62 reference, td = 4 s); hatched cells had an unstable run.  The models are
identified at each cell's payload through the cell's sensors (white noise of the cell's std).

Run (results, figures and ``summary.md`` land in ``out/robustness_map``; re-running resumes)::

    PYTHONPATH=$PWD/python nice python examples/robustness_map.py
    PYTHONPATH=$PWD/python nice python examples/robustness_map.py --payload 0:1:3 --noise 0:3e-4:3
    PYTHONPATH=$PWD/python python examples/robustness_map.py --short --out out/robustness_short

``--short`` is a check of the machinery, not a result: payloads 0.157 and 0.457 kg, no noise,
one seed, PD and NAC (one shared model per payload), 1 s runs, in this process (no Dask workers).

The same sweep from the command line::

    tlfm-rs sweep --controllers nac,nampc,pd,pdff,stc --payload 0:1:5 --noise 0:3e-4:4 \\
        --seeds 0,1,2 --out out/robustness_map
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tlfm_rs.controllers import available
from tlfm_rs.sweep import Grid, run_sweep, write_summary


def main(argv: list[str] | None = None) -> dict:
    """Run the sweep and write its summary; returns the sweep's statistics.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--payload", default="0:1:5", help="payload axis, kg (default 0:1:5)")
    parser.add_argument("--noise", default="0:3e-4:4", help="noise axis, rad (default 0:3e-4:4)")
    parser.add_argument("--seeds", default="0,1,2", help="seeds (default 0,1,2)")
    parser.add_argument("--duration", default="8", help="run length, s (default 8)")
    parser.add_argument("--controllers", default=",".join(available()),
                        help="controllers (default: every registered one)")
    parser.add_argument("--workers", type=int, default=None,
                        help="workers (default: cores; 0: in this process)")
    parser.add_argument("--out", type=Path, default=Path("out/robustness_map"))
    parser.add_argument("--short", action="store_true",
                        help="2 payloads, no noise, 1 seed, pd and nac, 1 s runs, in-process "
                        "(replaces the grid options)")
    args = parser.parse_args(argv)
    if args.short:
        args.payload, args.noise, args.seeds, args.duration = "0.157,0.457", "0", "0", "1"
        args.controllers, args.workers = "pd,nac", 0

    grid = Grid.from_axes(controllers=args.controllers, payload=args.payload, noise=args.noise,
                          seeds=args.seeds, duration=args.duration)
    start = time.perf_counter()
    stats = run_sweep(grid, args.out, workers=args.workers, progress=not args.short)
    summary = write_summary(args.out, stats=stats, grid=grid)
    wall = time.perf_counter() - start
    print(json.dumps({"sweep": stats, "wall_s": wall, "ranking": summary["ranking"],
                      "figures": summary["figures"]}, indent=2, default=str))
    return stats


if __name__ == "__main__":
    main()
