"""False-alarm and detection rates of the growth test of the ``stable`` verdict.

False alarms: stationary narrow-band noise, the response of a lightly damped second-order
filter (natural frequency ``f``, damping ratio ``ζ``) to white noise, started in its stationary
state, judged as a run of ``T`` s whose move ends at ``td``.  Detection: a sinusoid at 9.6 Hz
of amplitude 1e-9 growing exponentially by a factor ``G`` over the judged span, with white noise
of a given share of that amplitude added.  Seeds 0..n-1 (fixed), one signal per run.

Usage: ``python scripts/growth_test_rates.py [--seeds N]``; prints a Markdown table.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from scipy import signal
from tlfm_rs.scenario import growth_test

DT = 1e-3


def narrow_band(seed: int, f_hz: float, zeta: float, duration: float) -> np.ndarray:
    """Stationary response of ``ω²/(s² + 2ζωs + ω²)`` to unit white noise (after a warm-up)."""
    w = 2 * np.pi * f_hz
    b, a, _ = signal.cont2discrete(([w * w], [1.0, 2 * zeta * w, w * w]), DT, method="bilinear")
    warm = round(max(20.0, 10.0 / (zeta * w)) / DT)
    n = round(duration / DT) + 1
    u = np.random.default_rng(seed).standard_normal(warm + n)
    return signal.lfilter(np.ravel(b), a, u)[-n:]


def growing(seed: int, growth: float, noise: float, duration: float, td: float) -> np.ndarray:
    t = np.arange(round(duration / DT) + 1) * DT
    start = max(duration / 2, td)
    rate = math.log(growth) / (duration - start)
    rng = np.random.default_rng(seed)
    x = 1e-9 * np.exp(rate * (t - start)) * np.sin(2 * np.pi * 9.6 * t + rng.uniform(0, 2 * np.pi))
    return x + noise * 1e-9 * rng.standard_normal(t.size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200)
    args = ap.parse_args()
    runs = [(8.0, 4.0), (6.0, 3.0), (30.0, 4.0)]
    print("| signal | 8 s run (td 4 s) | 6 s run (td 3 s) | 30 s run (td 4 s) |")
    print("|---|---|---|---|")
    for f_hz, zeta in [(9.6, 0.005), (9.6, 0.01), (9.6, 0.03), (9.6, 0.3), (5.0, 0.01),
                       (2.0, 0.02), (1.0, 0.05), (0.5, 0.2)]:
        cells = []
        for duration, td in runs:
            t = np.arange(round(duration / DT) + 1) * DT
            flagged = sum(growth_test(t, narrow_band(s, f_hz, zeta, duration)[:, None],
                                      move_end=td).growing for s in range(args.seeds))
            cells.append(f"{flagged}/{args.seeds} flagged")
        tau = 1.0 / (zeta * 2 * np.pi * f_hz)
        print(f"| stationary, {f_hz:g} Hz, ζ = {zeta:g} (envelope time constant {tau:.2g} s) | "
              + " | ".join(cells) + " |")
    n_g = max(1, args.seeds // 4)
    for growth in (1.3, 1.5, 2.0):
        for noise in (0.0, 0.3, 1.0):
            cells = []
            for duration, td in runs:
                t = np.arange(round(duration / DT) + 1) * DT
                hit = sum(growth_test(t, growing(s, growth, noise, duration, td)[:, None],
                                      move_end=td).growing for s in range(n_g))
                cells.append(f"{hit}/{n_g} flagged")
            print(f"| growing ×{growth:g} over the span, noise {noise:g} × amplitude | "
                  + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
