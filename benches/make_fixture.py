"""Regenerate ``benches/study_models.json``, the benchmark fixture of the study's models.

The fixture holds what the benchmarks need to run the controller tick on the models the study
really uses, without identifying them again:

- ``models``: the identified MISO NARMAX models (term names, targets, parameters, model period
  ``dt``, decimation, loop ``tick``, sampling) from
  :func:`tlfm_rs.identification.identify_model` at the study's default payload and seed:
  ``"study"`` (increment form, orders 8/6, 28 parameters per output, 10 ms model period: the
  model of the study's NAMPC), ``"study-nonlinear"`` (the same with the input-nonlinear terms,
  32 parameters), ``"study-1ms"`` (the increment form identified at the 1 ms tick, for the
  1 ms-rate NAMPC with a 300-step horizon) and ``"product"`` (the model the product's NAMPC
  runs on: ``identify_model(payload_hint=DEFAULT_PAYLOAD,
  **tlfm_rs.controllers.model_options("nampc"))``, a 20 ms model period fed 20-tick averages,
  from an 80 s experiment; the same structure, 28 parameters);
- ``controller``: the kernel settings of the study's NAMPC (the defaults of
  :class:`tlfm_rs.controllers.nampc.NampcController`), on which the study cases are built;
- ``cases``: per case, the tip angles measured in a closed loop of the compiled kernel (one
  solve per call) on :class:`tlfm_rs.FlexibleArm` tracking the paper's quintic reference, one
  row per control tick (rad, rounded to 1e-10 rad), so a benchmark can replay the study's
  measurements.  The 1 ms case (``measured_in``) replays the 1 ms tip angles of the 10 ms
  loop of the case it names (a 1 ms loop with the 1 ms model and these weights is not
  tuned, and its own closed loop drifts away).  The
  reference preview of control tick ``k`` is the quintic at ``(k + 1 + i) * dt``,
  ``i = 0 .. horizon - 1`` (``dt`` = model period), recomputed by the benches;
- ``product_controller``: the ``_core.NampcKernel`` keyword arguments the product's NAMPC
  (``make_controller("nampc", model=...)``, the tuned preset
  :func:`tlfm_rs.tuning.tuned_options`) builds its kernel with; its other kernel settings are
  the kernel's defaults (checked here).  The preset's ``dead_zone`` is not a kernel setting:
  it is the Python-side gate that switches the kernel's RLS on or off at each model step;
- ``product_cases``: ``"product_np24_nc4"``, what that kernel receives at its model steps
  (kernel counter % decimation == 0) in the product's own closed loop,
  ``run_scenario(make_controller("nampc", model=product), payload=DEFAULT_PAYLOAD,
  duration=8.0)``: ``y`` the averaged measurements passed to ``tick`` (rad, rounded to 1e-10),
  ``adapt`` the gate's RLS switch at that step and ``u`` the torques the kernel returned
  (N m, rounded to 1e-10), one row per model step.  The reference the kernel got is not stored:
  at model step ``s`` (1 ms tick ``k = s * m``, ``m`` = decimation, ``tick`` = model period /
  ``m``) its row ``j`` is the mean of the quintic at ``(k + 1 + j * m + i) * tick``,
  ``i = 0 .. m - 1`` (the product averages the reference over the windows it averages the
  measurements over), which the benches recompute; this script checks the formula against the
  recorded reference and that a replay of the record at decimation 1 returns the recorded
  torques.  They are kept apart from ``cases`` because the study's tools build every case of
  ``cases`` with the study's ``controller`` settings.

Run from the repository root with the compiled core built::

    PYTHONPATH=$PWD/python python benches/make_fixture.py

It takes about 3 s on the shared 2-core machine (docs/benchmarks-core.md) and overwrites ``benches/study_models.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import re
from pathlib import Path
from typing import Any

import numpy as np
from tlfm_rs import FlexibleArm, NarmaxStructure, PlantParams, _core, run_scenario
from tlfm_rs.controllers import make_controller, model_options
from tlfm_rs.controllers.nampc import DEFAULT_SETTINGS
from tlfm_rs.identification import DEFAULT_PAYLOAD, identify_model
from tlfm_rs.scenario import paper_reference
from tlfm_rs.tuning import tuned_options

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

#: the product's NAMPC kernel settings stored in the fixture (``_core.NampcKernel`` keyword
#: arguments; ``decimation`` is added, the model's)
PRODUCT_KERNEL_KEYS = (
    "horizon", "horizon_start", "moves", "q", "r_u", "r_du", "u_min", "u_max", "gn_iterations",
    "forgetting", "p0",
)

#: the product's closed loop recorded for the product case (the runner's defaults otherwise)
PRODUCT_CASE = "product_np24_nc4"
PRODUCT_DURATION = 8.0  # s


def model_entry(model: Any) -> dict[str, Any]:
    """The JSON form of an :class:`~tlfm_rs.identification.IdentifiedModel`."""
    return {
        "structures": [list(s) for s in model.structures],
        "targets": list(model.targets),
        "thetas": [[float(v) for v in t] for t in model.thetas],
        "dt": float(model.model_period),
        "decimation": int(model.decimation),
        "tick": float(model.tick),
        "sampling": str(model.sampling),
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


def product_settings(ctrl: Any) -> dict[str, Any]:
    """The ``_core.NampcKernel`` keyword arguments of a :class:`NampcController` (per-joint
    pairs as lists), with its decimation; the settings left out must be the kernel's
    defaults, which the benches assume."""
    kwargs = {**ctrl.settings, **ctrl.rls_settings}
    left_at_default = {
        "blocks": None, "du_max": (math.inf, math.inf), "trace_max": None, "adapt": True,
    }
    for key, value in left_at_default.items():
        assert kwargs[key] == value, f"the product's {key} is {kwargs[key]!r}, not {value!r}"
    assert set(kwargs) == set(PRODUCT_KERNEL_KEYS) | set(left_at_default), sorted(kwargs)
    out = {k: list(kwargs[k]) if isinstance(kwargs[k], tuple) else kwargs[k]
           for k in PRODUCT_KERNEL_KEYS}
    out["decimation"] = int(ctrl.decimation)
    return out


class _Recording:
    """A ``NampcKernel`` stand-in recording what the controller passes on its model steps."""

    def __init__(self, kernel: Any, rows: list) -> None:
        object.__setattr__(self, "_kernel", kernel)
        object.__setattr__(self, "_rows", rows)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._kernel, name)

    def __setattr__(self, name: str, value: Any) -> None:
        # what the controller sets (adapt, update_weights) goes to the kernel
        setattr(self._kernel, name, value)

    def tick(self, y: np.ndarray, reference: np.ndarray) -> Any:
        k = self._kernel
        row = None
        if k.counter % k.decimation == 0:
            weights = tuple(float(w) for w in k.update_weights)
            row = (np.array(y, dtype=float), np.array(reference, dtype=float), bool(k.adapt),
                   weights)
        u = k.tick(y, reference)
        if row is not None:
            self._rows.append((*row, np.array(u, dtype=float)))
        return u


def product_previews(steps: int, horizon: int, decimation: int, tick: float) -> np.ndarray:
    """The reference rows the product's kernel gets at model steps ``0 .. steps - 1``: row
    ``j`` of step ``s`` the mean of the quintic at ``(s * m + 1 + j * m + i) * tick``,
    ``i < m``; shape ``(steps, horizon, 2)``."""
    m = decimation
    ref = paper_reference(np.arange((steps + horizon) * m + 1) * tick)
    return np.stack([
        ref[s * m + 1 : s * m + 1 + horizon * m].reshape(horizon, m, 2).mean(axis=1)
        for s in range(steps)
    ])


def record_product(model: Any, settings: dict[str, Any]) -> dict[str, Any]:
    """The product's closed loop: what its kernel got and returned on every model step."""
    ctrl = make_controller("nampc", model=model)
    assert product_settings(ctrl) == settings
    rows: list = []
    build = ctrl._build
    ctrl._build = lambda: _Recording(build(), rows)  # reset() rebuilds the kernel
    result = run_scenario(ctrl, payload=DEFAULT_PAYLOAD, duration=PRODUCT_DURATION)
    assert result.stopped_at is None, "the product's loop went unstable"
    ys = np.array([r[0] for r in rows])
    refs = np.array([r[1] for r in rows])
    adapt = [r[2] for r in rows]
    us = np.array([r[4] for r in rows])
    # huber = inf in the preset: the gate never weights an update
    assert all(r[3] == (1.0, 1.0) for r in rows), "the product weighted its RLS updates"
    # the reference the benches recompute is the one the kernel got
    m, h = settings["decimation"], settings["horizon"]
    recomputed = product_previews(len(rows), h, m, float(model.tick))
    assert refs.shape == recomputed.shape, (refs.shape, recomputed.shape)
    ref_error = float(np.max(np.abs(refs - recomputed)))
    assert ref_error <= 1e-12, ref_error
    y = [rounded(v) for v in ys]
    # the benches' replay (decimation 1, the rounded record, the gate's switches) gives the
    # product's torques
    kernel = _core.NampcKernel(
        model._structures(_core), [np.asarray(t, dtype=float) for t in model.thetas],
        **{**settings, "decimation": 1},
    )
    replay = []
    for yk, rk, on in zip(y, recomputed, adapt):
        kernel.adapt = on
        replay.append(np.array(kernel.tick(np.asarray(yk), rk)))
    u_error = float(np.max(np.abs(np.array(replay) - us)))
    assert u_error <= 1e-6, f"the replay's torques are {u_error:.1e} N m off the product's"
    print(f"product case: {len(rows)} model steps, {sum(adapt)} with an RLS update; replay "
          f"torque error {u_error:.1e} N m, reference formula error {ref_error:.1e} rad")
    return {
        "model": "product",
        "controller": "product_controller",
        "horizon": h,
        "blocks": [1] * settings["moves"],
        "ticks": len(rows),
        "duration": PRODUCT_DURATION,
        "reference": (
            "not stored: row j of model step s is the mean of the quintic at "
            "(s*m + 1 + j*m + i) * tick, i = 0 .. m-1 (m = decimation, tick = dt / m)"
        ),
        "y": y,
        "adapt": adapt,
        "u": [rounded(v) for v in us],
    }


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
        "product": identify_model(payload_hint=DEFAULT_PAYLOAD, **model_options("nampc")),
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
    product_controller = product_settings(make_controller("nampc", model=models["product"]))
    product_cases = {PRODUCT_CASE: record_product(models["product"], product_controller)}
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
            "product_model": (
                "identify_model(payload_hint=DEFAULT_PAYLOAD, **model_options('nampc')) = "
                + ", ".join(f"{k}={v!r}" for k, v in model_options("nampc").items())
            ),
            "product_controller": (
                "the NampcKernel keyword arguments of make_controller('nampc', model=product), "
                "the tuned preset tuned_options('nampc') below"
            ),
            "product_preset": {
                k: list(v) if isinstance(v, tuple) else v
                for k, v in tuned_options("nampc").items()
            },
            "product_record": (
                "run_scenario(make_controller('nampc', model=product), "
                f"payload=DEFAULT_PAYLOAD, duration={PRODUCT_DURATION})"
            ),
        },
        "controller": settings,
        "product_controller": product_controller,
        "models": entries,
        "cases": cases,
        "product_cases": product_cases,
    }
    text = json.dumps(fixture, indent=1)
    # one line per innermost list
    text = re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text)
    args.out.write_text(text + "\n")
    print(f"wrote {args.out} ({len(text) / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
