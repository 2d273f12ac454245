"""Time the NAMPC controller tick called from Python: compiled core against the numpy reference.

Both controllers get the default two-joint setup (increment structures with cross terms,
decimation 10, Np = 30, Nc = 3, Q = 1, R_u = 0.3, torque limits +-1 N m), initial parameters from
a short least-squares identification on a simulated linear 2x2 plant, and run the same closed
loop on that plant tracking the paper's quintic reference.  Every ``tick`` call is timed with
``time.perf_counter_ns``.  Nine of ten ticks only return the held torque, so the statistics of
the ticks that update the models and solve the NAMPC step are reported separately.

Usage::

    python benches/python_loop.py --json out/python_loop.json --ticks 3000
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
from tlfm_rs import reference

try:
    from tlfm_rs import _core
except ImportError:  # pragma: no cover
    _core = None

DECIMATION = 10
MODEL_PERIOD = 0.001 * DECIMATION  # s
HORIZON = 30
MOVES = 3
SETTINGS: dict[str, Any] = {
    "horizon": HORIZON,
    "moves": MOVES,
    "q": (1.0, 1.0),
    "r_u": (0.3, 0.3),
    "r_du": (0.0, 0.0),
    "u_min": (-1.0, -1.0),
    "u_max": (1.0, 1.0),
    "decimation": DECIMATION,
    "forgetting": 0.998,
    "p0": 1.0,
}


class LinearPlant:
    """Coupled 2x2 plant at the model period: ``v(t) = A v(t-1) + B u(t-1)``, ``y(t) = y(t-1) + v(t)``."""

    A = np.array([[0.85, 0.05], [0.08, 0.80]])
    B = np.array([[0.020, -0.004], [0.006, 0.050]])  # rad per (N m) per sample

    def __init__(self) -> None:
        self.y = np.zeros(2)
        self.v = np.zeros(2)

    def step(self, u: np.ndarray) -> np.ndarray:
        self.v = self.A @ self.v + self.B @ u
        self.y = self.y + self.v
        return self.y.copy()


def identify(n_samples: int = 400, seed: int = 0) -> tuple[list[Any], list[np.ndarray]]:
    """Fit the increment structures by batch least squares on bang-bang data with a PD centring loop."""
    structures = [reference.NarmaxStructure.increment(i) for i in range(2)]
    system = reference.NarmaxSystem(structures)
    rng = np.random.default_rng(seed)
    plant = LinearPlant()
    y = np.zeros((n_samples, 2))
    u = np.zeros((n_samples, 2))
    for t in range(1, n_samples):
        bang = np.where(rng.random(2) < 0.5, -0.5, 0.5)
        u[t - 1] = np.clip(bang - 2.0 * plant.y - 5.0 * plant.v, -1.0, 1.0)
        y[t] = plant.step(u[t - 1]) + rng.normal(scale=1e-5, size=2)
    thetas = [
        reference.batch_least_squares(phi, target, ridge=1e-9)
        for phi, target in system.regressor_matrix(y, u)
    ]
    return structures, thetas


def quintic_reference(t: float) -> np.ndarray:
    """The paper's reference (eq. 62): theta_f = (pi/4, pi/6) reached at td = 4 s."""
    s = min(max(t / 4.0, 0.0), 1.0)
    return (6 * s**5 - 15 * s**4 + 10 * s**3) * np.array([np.pi / 4, np.pi / 6])


def run(module: Any, structures_names: list[dict], thetas: list[np.ndarray], ticks: int) -> dict:
    """Closed loop with ``module.NampcController``; returns per-tick times (ns) and the outputs."""
    structures = [
        module.NarmaxStructure(
            s["terms"], output=s["output"], n_outputs=2, n_inputs=2, target="increment"
        )
        for s in structures_names
    ]
    controller = module.NampcController(structures, thetas, **SETTINGS)
    plant = LinearPlant()
    y = plant.y.copy()
    u = np.zeros(2)
    times = np.empty(ticks, dtype=np.int64)
    solve = np.zeros(ticks, dtype=bool)
    preview = np.empty((HORIZON, 2))
    clock = time.perf_counter_ns
    for k in range(ticks):
        if k % DECIMATION == 0:
            if k > 0:
                y = plant.step(u)
            t_model = k * 0.001
            for j in range(HORIZON):
                preview[j] = quintic_reference(t_model + (j + 1) * MODEL_PERIOD)
            solve[k] = True
        start = clock()
        u = controller.tick(y, preview)
        times[k] = clock() - start
    return {"times_ns": times, "solve": solve, "final_y": y, "final_u": u}


def stats(times_ns: np.ndarray) -> dict[str, float]:
    us = times_ns / 1000.0
    return {
        "median": float(np.median(us)),
        "p99": float(np.percentile(us, 99)),
        "mean": float(np.mean(us)),
        "min": float(np.min(us)),
        "n": int(us.size),
    }


def machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or "unknown",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the results to this JSON file")
    parser.add_argument("--ticks", type=int, default=3000, help="1 ms ticks per controller")
    args = parser.parse_args(argv)
    if args.ticks < DECIMATION:
        parser.error(f"--ticks must be >= {DECIMATION}")

    structures, thetas = identify()
    names = [{"terms": s.term_names, "output": s.output} for s in structures]
    results: dict[str, Any] = {}
    runs = {}
    runs["reference"] = run(reference, names, thetas, args.ticks)
    if _core is not None and hasattr(_core, "NampcController"):
        runs["rust"] = run(_core, names, thetas, args.ticks)

    control: dict[str, Any] = {}
    hold: dict[str, Any] = {}
    for name, r in runs.items():
        results[f"{name}_tick_us"] = stats(r["times_ns"])
        control[name] = stats(r["times_ns"][r["solve"]])
        hold[name] = stats(r["times_ns"][~r["solve"]])
    if "rust" in runs:
        results["speedup"] = results["reference_tick_us"]["median"] / results["rust_tick_us"]["median"]
        control["speedup"] = control["reference"]["median"] / control["rust"]["median"]
        # the median tick is a hold tick; the mean is what a 1 ms loop really pays per tick
        results["speedup_mean"] = results["reference_tick_us"]["mean"] / results["rust_tick_us"]["mean"]
        # same loop, same plant: the two controllers should have driven it alike
        results["max_input_difference"] = float(
            np.max(np.abs(runs["rust"]["final_u"] - runs["reference"]["final_u"]))
        )
    else:
        results["rust_tick_us"] = None
        results["speedup"] = None
        results["speedup_mean"] = None
    results["control_tick_us"] = control
    results["hold_tick_us"] = hold
    results["settings"] = {
        "ticks": args.ticks,
        "decimation": DECIMATION,
        "horizon": HORIZON,
        "moves": MOVES,
        "n_params": [len(t) for t in thetas],
    }
    results["machine"] = machine()

    print(f"{'per tick (us)':<26}{'median':>10}{'p99':>10}{'mean':>10}")
    for name in runs:
        for label, table in (("all", results[f"{name}_tick_us"]), ("solve", control[name]),
                             ("hold", hold[name])):  # fmt: skip
            print(f"{name + ' ' + label:<26}{table['median']:>10.2f}{table['p99']:>10.2f}"
                  f"{table['mean']:>10.2f}")  # fmt: skip
    if results["speedup"] is not None:
        print(f"speedup: median tick {results['speedup']:.1f}x, mean tick "
              f"{results['speedup_mean']:.1f}x, solve ticks {control['speedup']:.1f}x")  # fmt: skip
    else:
        print("tlfm_rs._core.NampcController is not built yet: reference only")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
