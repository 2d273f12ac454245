"""Known limits of NAMPC's default beyond the acceptance grid (docs/nampc.md, "Known limits").

Each is a strict expected failure of what a user would want, with the measured shortfall as its
reason (``scripts/fast_switch_map.py``): a method that comes to hold it turns the test into a
failure until the limit is taken out of the docs and the README.
"""

from __future__ import annotations

import pytest
from tlfm_rs.controllers import make_controller, model_options
from tlfm_rs.identification import identify_model
from tlfm_rs.scenario import run_scenario

#: (move time s, switch time s, payload after it kg) -> the preset's measured shortfall there
FAST_SWITCHES = {
    (1.5, 0.75, 1.0): "unstable, link-2 max error 60 mm (NAC unstable too)",
    (2.0, 1.0, 1.0): "unstable, link-2 max error 55.3 mm (NAC unstable too)",
}


@pytest.fixture(scope="module")
def model():
    return identify_model(payload_hint=0.157, **model_options("nampc"))


@pytest.mark.slow
@pytest.mark.parametrize("td, at, to", [
    pytest.param(*key, marks=pytest.mark.xfail(strict=True, reason=reason),
                 id=f"td {key[0]} s, to {key[2]} kg at {key[1]} s")
    for key, reason in FAST_SWITCHES.items()])
def test_the_preset_holds_a_fast_move_with_a_heavy_switch_half_way(model, td, at, to):
    ctrl = make_controller("nampc", model=model, payload_hint=0.157)
    metrics = run_scenario(ctrl, payload=0.157, td=td, duration=td + 4.0,
                           payload_switch=(at, to)).metrics()
    assert metrics["stable"], metrics["unstable_because"]


@pytest.mark.slow
def test_the_class_defaults_hold_the_same_moves(model):
    # the docs' contrast: the class defaults are stable on these moves (not on every one)
    for td, at, to in FAST_SWITCHES:
        ctrl = make_controller("nampc", model=model, payload_hint=0.157, preset=False)
        metrics = run_scenario(ctrl, payload=0.157, td=td, duration=td + 4.0,
                               payload_switch=(at, to)).metrics()
        assert metrics["stable"], (td, at, to, metrics["unstable_because"])
