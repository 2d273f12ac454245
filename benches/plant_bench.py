"""Timing of the assumed-modes plant (not a test).

Measures one ``FlexibleArm.step`` at 1 ms (RK4, 4 dynamics evaluations) in wall time and in
CPU time of the thread (less sensitive to a shared machine), one evaluation, the plain
reference form of the same step (``FlexibleArm._rk4_reference``) in the same run, and an 8 s
run (8000 steps) of the paper's quintic reference under a simple joint PD, each as the median
of several repetitions, with the load average before and after.  Run with
``python benches/plant_bench.py [--repeat 11] [--modes 2]``.

Target: <= 20 us per step.  Measured with ``--repeat 11`` on the shared 2-core machine: at
load average 3.1, 21.7 us median CPU time per step, 24.2 us wall (min 21.5), the reference form
2.0x slower in the same run; at load 8.8-9.3, 22.6 us CPU (79 us wall).  So missed by about
8 %; not measured quiet.  Where the time goes (``perf record`` of 1e5 steps): 56-57 % Python
interpreter (about 60 float operations per evaluation and the lists they travel in), 16-17 %
numpy call and conversion overhead, 15 % OpenBLAS; each evaluation makes five small numpy /
LAPACK calls (docs/plant.md, "Speed").
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time
import timeit

import numpy as np
from tlfm_rs.params import PlantParams
from tlfm_rs.plant import FlexibleArm, quintic_reference

DT = 1e-3
DURATION = 8.0
#: simple decentralised joint PD (N m/rad, N m s/rad), joint 1 then joint 2
KP = (2.0, 0.6)
KD = (0.6, 0.12)


def pd_run(arm: FlexibleArm, ref: tuple[np.ndarray, np.ndarray], sub: int = 1) -> float:
    """Run the 8 s PD tracking loop from rest; returns the wall time (s)."""
    th_r, thd_r = ref
    arm.reset()
    kp1, kp2 = KP
    kd1, kd2 = KD
    n = arm.n_coords
    steps = th_r.shape[0] - 1
    t0 = time.perf_counter()
    x = arm.state
    for k in range(steps):
        r1, r2 = th_r[k]
        v1, v2 = thd_r[k]
        tau = np.array(
            [kp1 * (r1 - x[0]) + kd1 * (v1 - x[n]), kp2 * (r2 - x[1]) + kd2 * (v2 - x[n + 1])]
        )
        x = arm.step(tau, DT, sub)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=7, help="repetitions (median reported)")
    ap.add_argument("--modes", type=int, default=2, help="modes per link")
    ap.add_argument("--payload", type=float, default=0.157, help="payload (kg)")
    ap.add_argument("--substeps", type=int, default=0, help="RK4 sub-steps (0: automatic)")
    args = ap.parse_args()

    arm = FlexibleArm(PlantParams.quanser_2dsfl(args.payload), args.modes)
    sub = args.substeps or max(1, math.ceil(DT / (0.5 * arm.max_stable_step())))
    f_max = arm.natural_frequencies()[-1]
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print(
        f"modes per link {args.modes}, payload {args.payload} kg, dt {DT * 1e3:g} ms, "
        f"{sub} RK4 sub-step(s) (stiffest free mode {f_max:.0f} Hz)"
    )

    print("load average (1, 5, 15 min): {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))

    # one step (state kept small so the numbers do not drift)
    tau = np.array([0.01, 0.002])
    arm.reset()
    number = 2000
    per_step = [
        t / number * 1e6
        for t in timeit.repeat(lambda: arm.step(tau, DT, sub), number=number, repeat=args.repeat)
    ]
    # the same in CPU time of this thread: what the step costs when the machine is shared
    cpu_step = [
        t / number * 1e6
        for t in timeit.repeat(
            lambda: arm.step(tau, DT, sub), number=number, repeat=args.repeat,
            timer=time.thread_time,
        )
    ]
    x = arm.state
    out = np.empty_like(x)
    per_eval = [
        t / number * 1e6
        for t in timeit.repeat(
            lambda: arm._deriv_into(x, 0.01, 0.002, out), number=number, repeat=args.repeat
        )
    ]
    # the plain reference form of the same RK4 step, in the same run
    h = DT / sub
    per_ref = [
        t / number * 1e6
        for t in timeit.repeat(
            lambda: arm._rk4_reference(x, 0.01, 0.002, h, sub), number=number,
            repeat=args.repeat,
        )
    ]
    print(
        f"one step (RK4):        median {statistics.median(per_step):7.1f} us "
        f"(min {min(per_step):.1f}); thread CPU time median "
        f"{statistics.median(cpu_step):.1f} us (min {min(cpu_step):.1f})"
    )
    print(
        f"one dynamics eval (stage 1 form): median {statistics.median(per_eval):7.1f} us "
        f"(min {min(per_eval):.1f})"
    )
    print(
        f"reference RK4 step:    median {statistics.median(per_ref):7.1f} us "
        f"(min {min(per_ref):.1f}); step path "
        f"{statistics.median(per_ref) / statistics.median(per_step):.2f}x faster"
    )

    t = np.arange(round(DURATION / DT) + 1) * DT
    th_r, thd_r, _ = quintic_reference(t)
    runs = [pd_run(arm, (th_r, thd_r), sub) for _ in range(args.repeat)]
    med = statistics.median(runs)
    print(
        f"8 s PD run (8000 steps): median {med:.3f} s (min {min(runs):.3f}, "
        f"max {max(runs):.3f}) -> {med / 8000 * 1e6:.1f} us/step incl. controller"
    )
    print("load average (1, 5, 15 min): {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    err = np.degrees(np.abs(arm.joint_angles() - th_r[-1]))
    print(
        f"final joint error {err[0]:.3f} / {err[1]:.3f} deg, "
        f"link-2 tip deflection {arm.tip_deflections()[1] * 1e3:.4f} mm"
    )


if __name__ == "__main__":
    main()
