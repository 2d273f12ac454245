"""The study's 1 ms NAMPC loop called from Python: tick statistics and tails (not a test).

The compiled ``NampcKernel`` with the study's models and NAMPC settings (fixture
``benches/study_models.json``, ``benches/make_fixture.py``) runs the study's 1 ms loop at the
model's decimation (10: one control tick, RLS + NAMPC solve, in ten; the others return the held
torque) in closed loop on :class:`tlfm_rs.FlexibleArm` tracking the paper's quintic reference,
in 8 s episodes (arm and controller reset between episodes, not timed).  Every ``tick`` call
is timed with ``time.perf_counter_ns``; the median, p99, p99.9 and max are reported for all
ticks, the control ticks and the hold ticks.  A case whose record comes from another loop
(``measured_in``, the 1 ms model at horizon 300) is replayed instead: every call solves, fed the
recorded 1 ms tip angles.  With ``--reference-ticks N`` the numpy twin
(:mod:`tlfm_rs.reference`) runs the first N ticks of the same closed loop for the speedup.

``--case product_np24_nc4`` (the fixture's ``product_cases``) runs the product's NAMPC instead:
the kernel with the product's settings (``product_controller``: the tuned preset, decimation 20)
on the product's model (20 ms period, averaged samples), fed as
:class:`tlfm_rs.controllers.nampc.NampcController` feeds it: on a model step the mean of the
last 20 measurements and the reference averaged over the same windows, on a hold tick the raw
measurement and the last model step's reference, with the RLS switched as the product's dead
zone switched it in the recorded loop (the same 8 s episode).  The controller's Python work
around the kernel (the mean, the noise estimate, the gate) is not timed.

Usage::

    python benches/python_loop.py [--case np30_nc3] [--ticks 100000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import fixture as fx
import numpy as np
from tlfm_rs import FlexibleArm, PlantParams, _core, reference
from tlfm_rs.scenario import paper_reference

TICK = 1e-3  # s, the loop and plant tick
EPISODE = 8.0  # s


def closed_loop(module: Any, fixture: dict, case: str, ticks: int) -> dict[str, Any]:
    """The 1 ms loop on the arm; per-tick times (ns), control-tick mask, final input."""
    c = fixture["cases"][case]
    model = fixture["models"][c["model"]]
    decimation = int(model["decimation"])
    horizon = int(c["horizon"])
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=model["payload"]))
    ctrl = fx.controller(module, fixture, case, decimation=decimation)
    per_episode = round(EPISODE / TICK)
    t_ref = np.arange(per_episode + (horizon + 1) * decimation + 1) * TICK
    ref = paper_reference(t_ref)
    times = np.empty(ticks, dtype=np.int64)
    solve = np.zeros(ticks, dtype=bool)
    clock = time.perf_counter_ns
    u = np.zeros(2)
    preview = ref[: horizon * decimation : decimation]
    for k in range(ticks):
        i = k % per_episode
        if i == 0:
            arm.reset()
            ctrl.reset(arm.tip_angles())
        y = arm.tip_angles()
        if i % decimation == 0:
            # r(t_i + (j + 1) * model period), j = 0 .. horizon - 1
            preview = np.ascontiguousarray(
                ref[i + decimation : i + (horizon + 1) * decimation : decimation]
            )
            solve[k] = True
        t0 = clock()
        u = ctrl.tick(y, preview)
        times[k] = clock() - t0
        arm.step(u, TICK)
    return {"times_ns": times, "solve": solve, "final_u": np.asarray(u)}


def product_loop(module: Any, fixture: dict, case: str, ticks: int) -> dict[str, Any]:
    """The product's 1 ms loop on the arm (see the module doc); as :func:`closed_loop`."""
    c = fixture["product_cases"][case]
    settings = fixture["product_controller"]
    model = fixture["models"][c["model"]]
    m, horizon = int(settings["decimation"]), int(settings["horizon"])
    assert m == int(model["decimation"]) and model["tick"] == TICK
    adapt = c["adapt"]
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=model["payload"]))
    ctrl = module.NampcKernel(
        fx.structures(module, model), [np.asarray(t, dtype=float) for t in model["thetas"]],
        **settings,
    )
    per_episode = round(EPISODE / TICK)
    assert per_episode // m <= len(adapt)
    ref = paper_reference(np.arange(per_episode + (horizon + 1) * m + 1) * TICK)
    times = np.empty(ticks, dtype=np.int64)
    solve = np.zeros(ticks, dtype=bool)
    clock = time.perf_counter_ns
    u = np.zeros(2)
    window = np.zeros((m, 2))
    r_model = np.zeros((horizon, 2))
    for k in range(ticks):
        i = k % per_episode
        if i == 0:
            arm.reset()
            y0 = arm.tip_angles()
            ctrl.reset(y0)
            window[:] = y0
        y = arm.tip_angles()
        window[i % m] = y
        sample = y
        if i % m == 0:
            sample = window.mean(axis=0)
            # r(t_{i + 1 + n}), n = 0 .. horizon * m - 1, averaged over each model period
            r_model = ref[i + 1 : i + 1 + horizon * m].reshape(horizon, m, 2).mean(axis=1)
            ctrl.adapt = adapt[i // m]  # the product's dead zone
            solve[k] = True
        t0 = clock()
        u = ctrl.tick(sample, r_model)
        times[k] = clock() - t0
        arm.step(u, TICK)
    return {"times_ns": times, "solve": solve, "final_u": np.asarray(u)}


def replayed(module: Any, fixture: dict, case: str, ticks: int) -> dict[str, Any]:
    """Every call solves, fed the case's recorded measurements (restart at the record's end)."""
    ys = np.asarray(fixture["cases"][case]["y"], dtype=float)
    refs = fx.previews(fixture, case)
    times = np.empty(ticks, dtype=np.int64)
    clock = time.perf_counter_ns
    ctrl = None
    u = np.zeros(2)
    for k in range(ticks):
        i = k % len(ys)
        if i == 0:
            ctrl = fx.controller(module, fixture, case)
        y, r = ys[i], refs[i]
        t0 = clock()
        u = ctrl.tick(y, r)
        times[k] = clock() - t0
    return {"times_ns": times, "solve": np.ones(ticks, dtype=bool), "final_u": np.asarray(u)}


def stats(times_ns: np.ndarray) -> dict[str, float] | None:
    if times_ns.size == 0:
        return None
    us = times_ns / 1000.0
    return {
        "median": float(np.median(us)),
        "p99": float(np.percentile(us, 99)),
        "p99.9": float(np.percentile(us, 99.9)),
        "max": float(np.max(us)),
        "mean": float(np.mean(us)),
        "n": int(us.size),
    }


def machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="np30_nc3",
                        help="fixture case or product case (default np30_nc3)")
    parser.add_argument("--ticks", type=int, default=100_000, help="1 ms ticks timed")
    parser.add_argument("--reference-ticks", type=int, default=0,
                        help="also run the numpy twin for this many ticks (speedup)")
    parser.add_argument("--json", type=Path, help="write the results to this JSON file")
    args = parser.parse_args(argv)
    fixture = fx.load()
    products = fixture.get("product_cases", {})
    if args.case in products:
        run = product_loop
    elif args.case in fixture["cases"]:
        run = replayed if "measured_in" in fixture["cases"][args.case] else closed_loop
    else:
        parser.error(f"--case must be one of {sorted(fixture['cases']) + sorted(products)}")
    runs = {"rust": run(_core, fixture, args.case, args.ticks)}
    if args.reference_ticks > 0:
        runs["reference"] = run(reference, fixture, args.case, args.reference_ticks)
        runs["rust_short"] = run(_core, fixture, args.case, args.reference_ticks)
    results: dict[str, Any] = {"case": args.case, "mode": run.__name__, "ticks": args.ticks}
    print(f"case {args.case} ({run.__name__.replace('_', ' ')}), python "
          f"{platform.python_version()}, {platform.machine()}")
    print(f"{'per tick (us)':<24}{'n':>8}{'median':>9}{'p99':>9}{'p99.9':>9}{'max':>10}")
    for name, r in runs.items():
        for label, mask in (("all", None), ("control", r["solve"]), ("hold", ~r["solve"])):
            s = stats(r["times_ns"] if mask is None else r["times_ns"][mask])
            results[f"{name}_{label}_us"] = s
            if s is not None:
                print(f"{name + ' ' + label:<24}{s['n']:>8}{s['median']:>9.2f}{s['p99']:>9.2f}"
                      f"{s['p99.9']:>9.2f}{s['max']:>10.1f}")
    if "reference" in runs:
        sp = results["reference_control_us"]["median"] / results["rust_short_control_us"]["median"]
        results["control_speedup"] = sp
        diff = float(np.max(np.abs(runs["reference"]["final_u"] - runs["rust_short"]["final_u"])))
        results["max_input_difference"] = diff
        print(f"control-tick speedup over the numpy twin: {sp:.1f}x "
              f"(final torque difference {diff:.1e} N m)")
    results["machine"] = machine()
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
