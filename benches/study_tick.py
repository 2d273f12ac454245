"""Control-tick cost of the NAMPC kernel on the study's models, called from Python (not a test).

Every benchmark case of the fixture ``benches/study_models.json`` (the study's identified
models and NAMPC settings, ``benches/make_fixture.py``) is replayed: the compiled
``NampcKernel`` at decimation 1 (every call solves) is fed the case's recorded tip angles
and reference previews, and each ``tick`` call is timed with ``time.perf_counter_ns``.  The
record restarts from a fresh controller at its end (not timed).  Prints median, p99 and p99.9
per call; with ``--floor`` it first runs the plain-Rust floor (``cargo bench --bench floor``)
and prints its median and each median's ratio to it.

Usage::

    python benches/study_tick.py [--calls 20000] [--floor]
"""

from __future__ import annotations

import argparse
import platform
import re
import subprocess
import time
from pathlib import Path

import fixture as fx
import numpy as np
from tlfm_rs import _core

ROOT = Path(__file__).resolve().parent.parent


def floor_median() -> float:
    """Median floor tick (us) from ``cargo bench --bench floor`` (a short run)."""
    out = subprocess.run(
        ["cargo", "bench", "--bench", "floor", "--", "--rounds", "60"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout
    match = re.search(r"^floor \(plain Rust[^)]*\)\s+([\d.]+)", out, re.MULTILINE)
    if match is None:
        raise RuntimeError(f"no floor line in:\n{out}")
    return float(match.group(1))


def replay(fixture: dict, case: str, calls: int) -> np.ndarray:
    """Per-call times (us) of ``calls`` control ticks replaying the case's record."""
    ys = np.asarray(fixture["cases"][case]["y"], dtype=float)
    refs = fx.previews(fixture, case)
    times = np.empty(calls)
    clock = time.perf_counter_ns
    ctrl = None
    for k in range(calls):
        i = k % len(ys)
        if i == 0:
            ctrl = fx.controller(_core, fixture, case)
        y, r = ys[i], refs[i]
        t0 = clock()
        ctrl.tick(y, r)
        times[k] = (clock() - t0) * 1e-3
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="control ticks per case")
    parser.add_argument("--floor", action="store_true", help="also run the Rust floor")
    args = parser.parse_args()
    fixture = fx.load()
    floor = floor_median() if args.floor else None
    print(f"python {platform.python_version()}, {platform.machine()}; control tick from Python, "
          f"{args.calls} calls per case (us)")
    print(f"{'case':<26}{'params':>8}{'median':>9}{'p99':>9}{'p99.9':>9}"
          + (f"{'/floor':>9}" if floor else ""))
    if floor:
        print(f"{'floor (plain Rust)':<26}{28:>8}{floor:>9.2f}")
    for case, c in fixture["cases"].items():
        calls = args.calls if c["horizon"] <= 100 else max(args.calls // 10, 1000)
        t = replay(fixture, case, calls)
        n = len(fixture["models"][c["model"]]["thetas"][0])
        med, p99, p999 = np.median(t), np.percentile(t, 99), np.percentile(t, 99.9)
        line = f"{case:<26}{n:>8}{med:>9.2f}{p99:>9.2f}{p999:>9.2f}"
        if floor:
            line += f"{med / floor:>9.2f}"
        print(line)


if __name__ == "__main__":
    main()
