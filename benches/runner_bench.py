"""Timing of the scenario runner's own work per tick, apart from the plant and the controller
(not a test).

``run_scenario`` drives a stand-in plant whose methods return stored arrays and a controller
that returns zeros, so what is timed is the runner: reading the plant's outputs, the
measurement, the divergence checks, recording, the clip and the call overheads.  Also times
one ``Sensors.measure`` (ideal and the realistic preset).  Medians of ``--repeat`` runs of
``--duration`` s (1 ms tick), CPU time.

    python benches/runner_bench.py [--repeat 7] [--duration 8]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
import timeit

import numpy as np
from tlfm_rs import Sensors, run_scenario


class StoredPlant:
    """A plant that does nothing: its outputs are stored arrays (the runner's cost only)."""

    params = None

    def __init__(self) -> None:
        self.y = np.zeros(2)
        self.d = np.zeros(2)

    def reset(self) -> None:
        pass

    def set_payload(self, kg: float) -> None:
        pass

    def step(self, tau: np.ndarray, dt: float, substeps: int = 1) -> None:
        pass

    def tip_angles(self) -> np.ndarray:
        return self.y

    def tip_deflections(self) -> np.ndarray:
        return self.d


class ZeroController:
    """Zero torque, one tick of reference preview."""

    name = "zero"
    preview = 1

    def reset(self, y0: np.ndarray, dt: float = 1e-3) -> None:
        pass

    def step(self, k: int, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        return np.zeros(2)


def runner_us_per_tick(sensors: Sensors, duration: float, repeat: int) -> float:
    """Median CPU time of the runner per tick, µs."""
    ticks = round(duration / 1e-3) + 1
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        run_scenario(ZeroController(), plant=StoredPlant(), duration=duration, sensors=sensors)
        times.append(time.process_time() - t0)
    return statistics.median(times) / ticks * 1e6


def measure_us(sensors: Sensors, repeat: int) -> float:
    """Best of ``repeat`` timings of one ``Sensors.measure``, µs."""
    rng = sensors.generator("run")
    y = np.array([0.3, -0.2])
    number = 20000
    return min(timeit.repeat(lambda: sensors.measure(y, rng), number=number,
                             repeat=repeat)) / number * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--duration", type=float, default=8.0)
    args = parser.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''}, "
          f"Python {platform.python_version()}")
    for label, sensors in (("ideal", Sensors()), ("realistic", Sensors.realistic(seed=0))):
        print(f"{label:>9} sensors: runner {runner_us_per_tick(sensors, args.duration, args.repeat):.2f}"
              f" µs/tick (median of {args.repeat}), Sensors.measure "
              f"{measure_us(sensors, args.repeat):.2f} µs (best of {args.repeat})")


if __name__ == "__main__":
    main()
