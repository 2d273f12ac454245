"""Identification: fit the increment-form NARMAX models from a measured record, then validate
them by free-run prediction on a second record they never saw.

``identify_model`` runs the excitation experiment (bang-bang, then random binary torques under a
weak centring loop) through the given sensors, fits each output's model by least squares on the
first 75 % of the record and reports held-out errors in ``model.diagnostics``.  This example
then measures a *fresh* record with another excitation seed (``run_experiment``) and predicts
it in free run from every start: the model gets the measured history up to the start and the
applied torques, never the measured outputs after it.  The free-run errors and one predicted
window are plotted to a PNG (no display needed).

Run::

    PYTHONPATH=$PWD/python python examples/identification.py --out out/identification
    PYTHONPATH=$PWD/python python examples/identification.py --sensors realistic
    PYTHONPATH=$PWD/python python examples/identification.py --short
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tlfm_rs import Sensors
from tlfm_rs.identification import identify_model, run_experiment


def free_run_errors(model, y: np.ndarray, u: np.ndarray, horizon: int) -> np.ndarray:
    """Free-run prediction errors of ``model`` on a measured record.

    Parameters
    ----------
    model : IdentifiedModel
        The identified models.
    y : numpy.ndarray, shape (N, 2)
        Measured tip angles at the model period, rad.
    u : numpy.ndarray, shape (N, 2)
        Applied torques at the model period, N m.
    horizon : int
        Prediction length, model periods.

    Returns
    -------
    numpy.ndarray, shape (S, horizon, 2)
        ``y - yhat`` (rad) for every start ``k`` with a full history and a full window.
    """
    lag = model.max_lag
    errors = []
    for k in range(lag, len(y) - horizon + 1):
        yhat = model.free_run(y[k - lag : k], u[k - lag : k], u[k : k + horizon])
        errors.append(y[k : k + horizon] - yhat)
    return np.asarray(errors)


def main(argv: list[str] | None = None) -> dict:
    """Run the example; returns the free-run validation figures (mrad).

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--payload", type=float, default=0.157, help="payload, kg")
    parser.add_argument("--sensors", choices=("ideal", "realistic"), default="ideal")
    parser.add_argument("--record", type=float, default=20.0, help="identification record, s")
    parser.add_argument("--validation", type=float, default=10.0, help="fresh record, s")
    parser.add_argument("--horizon", type=int, default=30, help="free-run length, model periods")
    parser.add_argument("--short", action="store_true",
                        help="a 10 s record and a 3 s fresh record (replaces --record and "
                        "--validation): a check, not a result")
    parser.add_argument("--out", type=Path, default=Path("out/identification"))
    args = parser.parse_args(argv)
    if args.short:
        args.record, args.validation = 10.0, 3.0
    sensors = Sensors.realistic() if args.sensors == "realistic" else Sensors.ideal()

    start = time.perf_counter()
    model = identify_model(payload_hint=args.payload, sensors=sensors, duration=args.record)
    # A second experiment: another excitation seed, measured through the same sensors.
    y, u = run_experiment(payload=args.payload, duration=args.validation, seed=1,
                          decimation=model.decimation, sensors=sensors)
    errors = free_run_errors(model, y, u, args.horizon)
    rms = 1e3 * np.sqrt(np.mean(errors**2, axis=(0, 1)))
    worst = 1e3 * np.max(np.abs(errors), axis=(0, 1))

    from matplotlib.figure import Figure

    args.out.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(8, 6), constrained_layout=True)
    top, bottom = fig.subplots(2, 1)
    k0 = len(y) // 2  # a window from the middle of the fresh record
    t = np.arange(args.horizon) * model.model_period
    lag = model.max_lag
    yhat = model.free_run(y[k0 - lag : k0], u[k0 - lag : k0], u[k0 : k0 + args.horizon])
    for i, color in enumerate(("C0", "C1")):
        top.plot(t, 1e3 * y[k0 : k0 + args.horizon, i], color=color, label=f"measured {i + 1}")
        top.plot(t, 1e3 * yhat[:, i], color=color, ls="--", label=f"free run {i + 1}")
        bottom.plot(t, 1e3 * np.sqrt(np.mean(errors[:, :, i] ** 2, axis=0)), color=color,
                    label=f"link {i + 1}")
    top.set_ylabel("tip angle (mrad)")
    top.set_title(f"free run from t = {k0 * model.model_period:.2f} s of the fresh record")
    top.legend(fontsize="small")
    bottom.set_xlabel("prediction time (s)")
    bottom.set_ylabel("RMS error (mrad)")
    bottom.set_title(f"free-run error over {len(errors)} starts")
    bottom.legend(fontsize="small")
    figure = args.out / "free_run.png"
    fig.savefig(figure)

    summary = {
        "terms_per_output": [len(s) for s in model.structures],
        "model_period_s": model.model_period,
        "held_out_diagnostics": {k: v for k, v in model.diagnostics.items()
                                 if k.endswith("_mrad")},
        "fresh_record_free_run_rms_mrad": rms.tolist(),
        "fresh_record_free_run_max_mrad": worst.tolist(),
        "starts": len(errors),
        "figure": str(figure),
        "wall_s": round(time.perf_counter() - start, 2),
    }
    print(json.dumps(summary, indent=2, default=str))
    return summary


if __name__ == "__main__":
    main()
