"""Load the study-model fixture ``benches/study_models.json`` for the Python benchmarks.

The fixture (written by ``benches/make_fixture.py``) holds the study's identified models, its
NAMPC kernel settings and, per benchmark case, the tip angles measured in closed loop.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from tlfm_rs.scenario import paper_reference

PATH = Path(__file__).resolve().parent / "study_models.json"


def load() -> dict[str, Any]:
    """The fixture as a dict."""
    return json.loads(PATH.read_text())


def structures(module: Any, model: dict[str, Any]) -> list[Any]:
    """``module.NarmaxStructure`` objects of a fixture model."""
    return [
        module.NarmaxStructure(names, output=i, n_outputs=2, n_inputs=2, target=target)
        for i, (names, target) in enumerate(zip(model["structures"], model["targets"]))
    ]


def controller(
    module: Any, fixture: dict[str, Any], case: str, decimation: int = 1
) -> Any:
    """``module.NampcKernel`` of a case: its model, horizon and blocks, the study's settings."""
    c = fixture["cases"][case]
    model = fixture["models"][c["model"]]
    return module.NampcKernel(
        structures(module, model),
        [np.asarray(t, dtype=float) for t in model["thetas"]],
        horizon=c["horizon"],
        moves=len(c["blocks"]),
        blocks=c["blocks"],
        decimation=decimation,
        **fixture["controller"],
    )


def previews(fixture: dict[str, Any], case: str) -> np.ndarray:
    """Reference previews ``(ticks, horizon, 2)`` of a case's recorded control ticks (rad)."""
    c = fixture["cases"][case]
    dt = fixture["models"][c["model"]]["dt"]
    n, h = len(c["y"]), c["horizon"]
    ref = paper_reference(np.arange(n + h + 1) * dt)
    return np.stack([ref[k + 1 : k + 1 + h] for k in range(n)])
