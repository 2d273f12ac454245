"""Known limits of NAMPC's default beyond the acceptance grid (docs/nampc.md, "Known limits").

Each is a strict expected failure of what a user would want, with the measured shortfall as its
reason (``scripts/fast_switch_map.py``, ``scripts/adaptation_variants.py --survey``): a method
that comes to hold it turns the test into a failure until the limit is taken out of the docs
and the README.
"""

from __future__ import annotations

import pytest
from repo_scripts import load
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


#: Payload changes of ``adaptation_variants.SURVEY`` (beyond the grid) where the preset goes
#: unstable -> its measured shortfall.
SURVEY_SHORTFALLS = {
    "0.157 -> 1.0 kg at 3.5 s": "unstable (growth 6.53); NAC, PD+FF stable",
    "0.457 -> 0.05 kg at 1 s": "diverges (link-2 max error 33 mm); NAC too, PD+FF and STC stable",
    "0.25 -> 0.9 kg at 2.2 s, tuning move": "unstable (growth 4.45); NAC, PD+FF stable",
    "model 1.0 kg, arm 0.157 kg": "diverges at the torque limit; NAC too, PD+FF and STC stable",
}


def _survey():
    return load("scripts/adaptation_variants.py")


@pytest.mark.slow
@pytest.mark.parametrize("key", [
    pytest.param(key, marks=pytest.mark.xfail(strict=True, reason=reason), id=key)
    for key, reason in SURVEY_SHORTFALLS.items()])
def test_the_preset_holds_a_payload_change_beyond_the_grid(key):
    model, kw, hint = _survey().survey_run(key, "nampc")
    ctrl = make_controller("nampc", model=model, payload_hint=hint)
    metrics = run_scenario(ctrl, **kw).metrics()
    assert metrics["stable"], metrics["unstable_because"]
