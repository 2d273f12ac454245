"""The compiled NAMPC kernel inside your own 1 ms loop: numpy in, numpy out.

A rig's real-time loop owns the clock, the sensors and the actuators; it needs only a call that
takes the measured tip angles and the reference preview and returns the torques.  Here the
loop is a plain ``for`` over the simulated arm (``FlexibleArm.step``), and the call is the
compiled kernel (``tlfm_rs._core``) of the registry's NAMPC at its tuned preset, built by
``make_controller`` on a model identified through the loop's sensors.  The kernel runs RLS and
the constrained Gauss-Newton step every ``decimation`` ticks and returns the held torque in
between.  The reference it gets is the quintic at the model steps ahead:
``r(k + m), r(k + 2m), ..., r(k + Np·m)`` with ``m`` the decimation.

Every ``tick`` call is timed with ``time.perf_counter_ns`` (median and p99 per control tick and
per hold tick); the tracking error and the torques are plotted to a PNG (no display needed).

Run::

    PYTHONPATH=$PWD/python python examples/own_loop.py --out out/own_loop
    PYTHONPATH=$PWD/python python examples/own_loop.py --short
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from tlfm_rs import FlexibleArm, PlantParams, paper_reference
from tlfm_rs.controllers import make_controller
from tlfm_rs.identification import identify_model

DT = 1e-3  # loop tick, s
TORQUE_LIMIT = 2.0  # N m, what the amplifier would clip to


def main(argv: list[str] | None = None) -> dict:
    """Run the example; returns the loop's figures.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--payload", type=float, default=0.157, help="payload, kg")
    parser.add_argument("--duration", type=float, default=8.0, help="loop length, s")
    parser.add_argument("--record", type=float, default=80.0,
                        help="identification record, s (the comparisons' length)")
    parser.add_argument("--short", action="store_true",
                        help="a 1 s loop on a 10 s record (replaces --duration and --record): "
                        "a check, not a result")
    parser.add_argument("--out", type=Path, default=Path("out/own_loop"))
    args = parser.parse_args(argv)
    if args.short:
        args.duration, args.record = 1.0, 10.0
    if not args.duration > 0 or not args.record > 0:
        parser.error(f"--duration and --record must be > 0 s, got {args.duration} and "
                     f"{args.record}")

    # A 20 ms model sampled at the model steps, which is what the kernel is fed below.
    model = identify_model(payload_hint=args.payload, decimation=20, duration=args.record)
    nampc = make_controller("nampc", payload_hint=args.payload, model=model)
    kernel = nampc.kernel  # the compiled kernel with the preset's settings
    m, horizon = model.decimation, nampc.settings["horizon"]

    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=args.payload))
    ticks = round(args.duration / DT)
    ref = paper_reference(np.arange(ticks + horizon * m + 1) * DT)  # (N, 2), rad
    y_log = np.empty((ticks, 2))
    tau_log = np.empty((ticks, 2))
    cost_ns = np.empty(ticks, dtype=np.int64)

    kernel.reset(arm.tip_angles())
    for k in range(ticks):
        y = arm.tip_angles()  # your sensors here
        preview = ref[k + m : k + (horizon + 1) * m : m]  # r(k+m) .. r(k+Np·m)
        t0 = time.perf_counter_ns()
        tau = np.asarray(kernel.tick(y, preview))
        cost_ns[k] = time.perf_counter_ns() - t0
        tau = np.clip(tau, -TORQUE_LIMIT, TORQUE_LIMIT)
        arm.step(tau, DT)  # your actuators here
        y_log[k], tau_log[k] = y, tau

    control = np.arange(ticks) % m == 0
    error_mrad = 1e3 * (ref[:ticks] - y_log)
    summary = {
        "kernel": f"{type(kernel).__module__}.{type(kernel).__name__}",
        "decimation": m,
        "horizon": horizon,
        "final_error_mrad": error_mrad[-1].tolist(),
        "max_error_mrad": np.max(np.abs(error_mrad), axis=0).tolist(),
        "peak_torque_nm": np.max(np.abs(tau_log), axis=0).tolist(),
        "finite": bool(np.all(np.isfinite(y_log)) and np.all(np.isfinite(tau_log))),
        "control_tick_us": {"median": float(np.median(cost_ns[control]) / 1e3),
                            "p99": float(np.percentile(cost_ns[control], 99) / 1e3)},
        "hold_tick_us": {"median": float(np.median(cost_ns[~control]) / 1e3),
                         "p99": float(np.percentile(cost_ns[~control], 99) / 1e3)},
        "last_status": kernel.last_solution.status,
    }

    from matplotlib.figure import Figure

    args.out.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(8, 6), constrained_layout=True)
    top, bottom = fig.subplots(2, 1, sharex=True)
    t = np.arange(ticks) * DT
    for i, color in enumerate(("C0", "C1")):
        top.plot(t, error_mrad[:, i], color=color, label=f"link {i + 1}")
        bottom.plot(t, tau_log[:, i], color=color, label=f"joint {i + 1}")
    top.set_ylabel("r - y (mrad)")
    top.set_title(f"NAMPC kernel in a plain 1 ms loop, payload {args.payload} kg")
    top.legend(fontsize="small")
    bottom.set_ylabel("torque (N m)")
    bottom.set_xlabel("time (s)")
    bottom.legend(fontsize="small")
    figure = args.out / "own_loop.png"
    fig.savefig(figure)
    summary["figure"] = str(figure)
    print(json.dumps(summary, indent=2))
    if not summary["finite"] or not math.isfinite(summary["max_error_mrad"][1]):
        raise SystemExit("the loop produced non-finite values")
    return summary


if __name__ == "__main__":
    main()
