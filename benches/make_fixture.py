"""Regenerate ``benches/study_models.json``, the benchmark fixture of the study's models.

The fixture holds what the benchmarks need to run the controller tick on the models the study
really uses, without identifying them again:

- ``models``: the identified MISO NARMAX models (term names, targets, parameters) from
  :func:`tlfm_rs.identification.identify_model` at the study's default payload and seed:
  ``"study"`` (increment form, orders 8/6, 28 parameters per output, 10 ms model period: the
  model of the study's NAMPC), ``"study-nonlinear"`` (the same with the input-nonlinear terms,
  32 parameters) and ``"study-1ms"`` (the increment form identified at the 1 ms tick, for the
  1 ms-rate NAMPC with a 300-step horizon);
- ``controller``: the kernel settings of the study's NAMPC (the defaults of
  :class:`tlfm_rs.controllers.nampc.NampcController`), on which the benchmark cases are built;
- ``cases``: per case, the tip angles measured in a closed loop of the compiled kernel (one
  solve per call) on :class:`tlfm_rs.FlexibleArm` tracking the paper's quintic reference, one
  row per control tick (rad, rounded to 1e-10 rad), so a benchmark can replay the study's
  measurements.  The 1 ms case (``measured_in``) replays the 1 ms tip angles of the 10 ms
  loop of the case it names (a 1 ms loop with the 1 ms model and these weights is not
  tuned, and its own closed loop drifts away).  The
  reference preview of control tick ``k`` is the quintic at ``(k + 1 + i) * dt``,
  ``i = 0 .. horizon - 1`` (``dt`` = model period), recomputed by the benches.

Run from the repository root with the compiled core built::

    PYTHONPATH=$PWD/python python benches/make_fixture.py

It takes 4-6 s on the shared 2-core machine (docs/benchmarks-core.md) and overwrites ``benches/study_models.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
from pathlib import Path
from typing import Any

import numpy as np
from tlfm_rs import FlexibleArm, NarmaxStructure, PlantParams, _core
from tlfm_rs.controllers.nampc import DEFAULT_SETTINGS
from tlfm_rs.identification import DEFAULT_PAYLOAD, identify_model
from tlfm_rs.scenario import paper_reference

HERE = Path(__file__).resolve().parent
OUT = HERE / "study_models.json"

#: the kernel settings of the study's NAMPC (the loop defaults) stored in the fixture
KERNEL_KEYS = ("q", "r_u", "r_du", "u_min", "u_max", "gn_iterations", "forgetting", "p0")

#: the benchmark cases: model, horizon, moves / blocks, recorded control ticks
CASES: dict[str, dict[str, Any]] = {
    "np30_nc3": {"model": "study", "horizon": 30, "blocks": [1, 1, 1], "ticks": 400},
    "np30_nc5": {"model": "study", "horizon": 30, "blocks": [1, 1, 1, 1, 1], "ticks": 400},
    "nonlinear_np30_nc3": {
        "model": "study-nonlinear", "horizon": 30, "blocks": [1, 1, 1], "ticks": 400,
    },
    "dec1_np300_nc3_blocked": {
        "model": "study-1ms", "horizon": 300, "blocks": [10, 40, 100], "ticks": 1000,
        "measured_in": "np30_nc3",
    },
}


def model_entry(model: Any) -> dict[str, Any]:
    """The JSON form of an :class:`~tlfm_rs.identification.IdentifiedModel`."""
    return {
        "structures": [list(s) for s in model.structures],
        "targets": list(model.targets),
        "thetas": [[float(v) for v in t] for t in model.thetas],
        "dt": float(model.model_period),
        "decimation": int(model.decimation),
        "family": str(model.family),
        "payload": float(model.payload),
        "seed": int(model.seed),
    }


def record(
    model: dict[str, Any], settings: dict[str, Any], case: dict[str, Any]
) -> tuple[list, list]:
    """Closed loop of the compiled kernel (one solve per call) on the arm.

    Returns the tip angles at the control ticks and at every plant step (rad).
    """
    structures = [
        NarmaxStructure(names, output=i, target=target)
        for i, (names, target) in enumerate(zip(model["structures"], model["targets"]))
    ]
    ctrl = _core.NampcKernel(
        structures, [np.asarray(t) for t in model["thetas"]], horizon=case["horizon"],
        blocks=case["blocks"], moves=len(case["blocks"]), decimation=1, **settings,
    )
    arm = FlexibleArm(PlantParams.quanser_2dsfl(payload=model["payload"]))
    ctrl.reset(arm.tip_angles())
    dt, sub = model["dt"], model["decimation"]
    n, h = case["ticks"], case["horizon"]
    ref = paper_reference(np.arange(n + h + 1) * dt)
    ys, fine = [], []
    for k in range(n):
        y = arm.tip_angles()
        ys.append(rounded(y))
        tau = ctrl.tick(y, ref[k + 1 : k + 1 + h])
        for _ in range(sub):
            arm.step(tau, dt / sub)
            fine.append(rounded(arm.tip_angles()))
    return ys, fine


def rounded(y: np.ndarray) -> list[float]:
    return [round(float(v), 10) for v in y]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help="fixture file to write")
    args = parser.parse_args()
    settings = {k: DEFAULT_SETTINGS[k] for k in KERNEL_KEYS}
    settings = {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}
    models = {
        "study": identify_model(payload_hint=DEFAULT_PAYLOAD),
        "study-nonlinear": identify_model(
            payload_hint=DEFAULT_PAYLOAD, structure="increment-nonlinear"
        ),
        "study-1ms": identify_model(payload_hint=DEFAULT_PAYLOAD, decimation=1),
    }
    entries = {name: model_entry(m) for name, m in models.items()}
    cases: dict[str, dict[str, Any]] = {}
    fine: dict[str, list] = {}
    for name, case in CASES.items():
        if "measured_in" in case:
            # replayed measurements from a stable loop: the 1 ms tip angles of that case
            y = fine[case["measured_in"]][: case["ticks"]]
        else:
            y, fine[name] = record(entries[case["model"]], settings, case)
        cases[name] = {**case, "y": y}
    fixture = {
        "about": (
            "Benchmark fixture: the study's identified NARMAX models and its NAMPC settings, "
            "with tip angles measured in closed loop for replay. Regenerate with "
            "'PYTHONPATH=$PWD/python python benches/make_fixture.py' (see that script)."
        ),
        "generated_with": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "study_model": "identify_model(payload_hint=DEFAULT_PAYLOAD), other arguments default",
            "reference": "paper quintic, target (pi/4, pi/6), td = 4 s",
        },
        "controller": settings,
        "models": entries,
        "cases": cases,
    }
    text = json.dumps(fixture, indent=1)
    # one line per innermost list
    text = re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text)
    args.out.write_text(text + "\n")
    print(f"wrote {args.out} ({len(text) / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
