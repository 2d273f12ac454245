"""Property tests: every compiled kernel equals its numpy twin in :mod:`tlfm_rs.reference`.

Random structures (term kinds, lags 1-3, powers 1-2, both targets), histories, parameter vectors,
RLS sequences, NAMPC problems and controller tick sequences; agreement to ``rtol = 1e-9``.
A test is skipped only while the Rust class it needs is not built yet.

The NAMPC comparisons allow, on top of that, what the problem itself does not determine: random
problems include ill-conditioned ones (a cost flat in some direction, a Gauss-Newton iterate
that is not converged, costs of 1e80 from an unstable random model), whose solution, status and
iteration count move under a change of the data far below the two kernels' rounding
differences. The twin is solved again on its data scaled by ``1 +- PERTURBATION`` (the
reference and the parameters); each compared quantity may differ by as much as those solutions
differ from the twin's, and a status or iteration count may be any of theirs. A well-posed
problem moves by about ``PERTURBATION`` relative, far inside ``rtol``, so for it the test is as
strict as without the allowance.
"""

from __future__ import annotations

import contextlib
import importlib
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, currently_in_test_context, event, given, settings
from hypothesis import strategies as st
from hypothesis.errors import InvalidArgument
from tlfm_rs import reference as ref
from tlfm_rs.errors import NonFiniteError, SettingError, ShapeError, TlfmError

try:
    core = importlib.import_module("tlfm_rs._core")
except ImportError:  # pragma: no cover
    core = None

RTOL = 1e-9
PERTURBATION = 1e-12
PROPERTY = settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def note(message: str) -> None:
    """``hypothesis.event`` that also works in the plain (non-hypothesis) tests."""
    with contextlib.suppress(InvalidArgument):
        event(message)


def rust(name: str):
    """The compiled class ``name``; skip the test while it is missing."""
    value = getattr(core, name, None)
    if value is None:
        pytest.skip(f"tlfm_rs._core.{name} is not built yet")
    return value


def assert_close(
    actual, expected, what: str, rtol: float = RTOL, scale: float = 0.0, slack: float = 0.0
) -> None:
    """Agreement to ``rtol`` relative to the array's size: ``|a - b| <= rtol S + 1e-12 + slack``.

    ``S = max(max|b|, scale)``. Norm-wise rather than element-wise: a small component of a
    parameter vector or a covariance carries the rounding of the whole recursion, so its own
    relative error is not meaningful; ``scale`` names the size of the operands of a difference.
    ``slack`` is what the problem does not determine (see :func:`slack_of`).
    """
    expected = np.asarray(expected, dtype=float)
    actual = np.asarray(actual, dtype=float)
    assert actual.shape == expected.shape, (what, actual.shape, expected.shape)
    scale = max(np.max(np.abs(expected)) if expected.size else 0.0, scale)
    atol = rtol * scale + 1e-12 + slack
    np.testing.assert_allclose(actual, expected, rtol=0, atol=atol, err_msg=what)


#: A problem whose twin solution moves by more than this share of its size under the
#: ``PERTURBATION`` of the data determines nothing worth comparing: the example is discarded
#: (counted by Hypothesis, which fails the test if too many are) rather than passed with an
#: allowance as large as the solution.
SLACK_LIMIT = 1e-2


def slack_of(perturbed, value) -> float:
    """How far the twin's results on perturbed data are from its result (0 for none).

    Discards the example (``assume``) when that exceeds :data:`SLACK_LIMIT` of the result's
    size, and fails a plain test (no example to discard): the allowance never reaches the
    size of what is compared.
    """
    value = np.asarray(value, dtype=float)
    gaps = [np.max(np.abs(np.asarray(p, dtype=float) - value), initial=0.0) for p in perturbed]
    slack = float(max(gaps, default=0.0))
    size = max(np.max(np.abs(value), initial=0.0), 1.0)
    if slack > RTOL * size:
        note("ill-conditioned: the twin moves more than rtol under the perturbation")
    if slack > SLACK_LIMIT * size:
        note("discarded: the twin moves by more than SLACK_LIMIT under the perturbation")
        # a plain (non-Hypothesis) test has no example to discard: there it is a failure
        assert currently_in_test_context(), f"slack {slack:.3g} over {SLACK_LIMIT} of {size:.3g}"
        assume(False)
    return slack


def scaled(thetas, sign: int):
    """Parameter vectors scaled by ``1 + sign * PERTURBATION``."""
    return [np.asarray(t, dtype=float) * (1.0 + sign * PERTURBATION) for t in thetas]


# ------------------------------------------------------------------ strategies
N_OUT, N_IN = 2, 2


@st.composite
def factor_names(draw, n_outputs=N_OUT, n_inputs=N_IN):
    kind = draw(st.sampled_from(["y", "dy", "u", "e"]))
    channel = draw(st.integers(1, n_inputs if kind == "u" else n_outputs))
    lag = draw(st.integers(1, 3))
    power = draw(st.integers(1, 2))
    name = f"{kind}{channel}[k-{lag}]"
    return name if power == 1 else f"{name}^{power}"


@st.composite
def term_names(draw, n_outputs=N_OUT, n_inputs=N_IN):
    factors = draw(st.lists(factor_names(n_outputs, n_inputs), min_size=0, max_size=3))
    return "*".join(factors) if factors else "1"


def _canonical(name, n_outputs, n_inputs):
    """Equal products are one term (structures reject duplicates)."""
    from tlfm_rs.terms import canonical_term, parse_term, term_name

    return term_name(canonical_term(parse_term(name, n_outputs, n_inputs)))


@st.composite
def structure_specs(draw, output, n_outputs=N_OUT, n_inputs=N_IN, max_terms=7):
    terms = draw(st.lists(term_names(n_outputs, n_inputs), min_size=1, max_size=max_terms,
                          unique_by=lambda t: _canonical(t, n_outputs, n_inputs)))  # fmt: skip
    target = draw(st.sampled_from(["increment", "level"]))
    return {"terms": terms, "output": output, "n_outputs": n_outputs, "n_inputs": n_inputs,
            "target": target}  # fmt: skip


def build(module, spec):
    return module.NarmaxStructure(
        spec["terms"], output=spec["output"], n_outputs=spec["n_outputs"],
        n_inputs=spec["n_inputs"], target=spec["target"],
    )  # fmt: skip


system_specs = st.tuples(structure_specs(0), structure_specs(1))
seeds = st.integers(0, 2**32 - 1)


def small_thetas(rng, specs, scale=0.3):
    return [rng.uniform(-scale, scale, len(s["terms"])) / len(s["terms"]) for s in specs]


def histories(rng, rows, n_outputs=N_OUT, n_inputs=N_IN):
    return (
        rng.uniform(-1.0, 1.0, (rows, n_outputs)),
        rng.uniform(-1.0, 1.0, (rows, n_inputs)),
        rng.uniform(-0.2, 0.2, (rows, n_outputs)),
    )


# ------------------------------------------------------------------ NARMAX
@PROPERTY
@given(spec=structure_specs(0, n_outputs=3, n_inputs=2), seed=seeds, extra=st.integers(0, 3))
def test_structure_and_regressor_match(spec, seed, extra):
    rust("NarmaxStructure")
    rs = build(core, spec)
    py = build(ref, spec)
    assert rs.term_names == py.term_names
    assert (rs.n_params, rs.max_lag, rs.output, rs.target) == (
        py.n_params, py.max_lag, py.output, py.target,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    rows = max(py.max_lag, 1) + extra
    y, u, e = histories(rng, rows, 3, 2)
    assert_close(rs.regressor(y, u, e), py.regressor(y, u, e), "regressor")


@PROPERTY
@given(
    output=st.integers(0, 1),
    ny=st.integers(0, 3),
    nu=st.integers(1, 3),
    ne=st.integers(0, 2),
    nonlinear=st.booleans(),
    cross=st.booleans(),
)
def test_presets_match(output, ny, nu, ne, nonlinear, cross):
    rs_s, py_s = rust("NarmaxStructure"), ref.NarmaxStructure
    inc = {"ny": ny, "nu": nu, "ne": ne, "nonlinear": nonlinear, "cross": cross}
    assume(ny + nu > 0)
    assert rs_s.increment(output, **inc).term_names == py_s.increment(output, **inc).term_names
    paper = {"ny": max(ny, 1), "nu": nu, "ne": ne}
    assert rs_s.paper(output, **paper).term_names == py_s.paper(output, **paper).term_names


@PROPERTY
@given(specs=system_specs, seed=seeds, horizon=st.integers(1, 12), extra=st.integers(0, 2))
def test_predict_matches(specs, seed, horizon, extra):
    rs = rust("NarmaxSystem")([build(core, s) for s in specs])
    py = ref.NarmaxSystem([build(ref, s) for s in specs])
    assert rs.max_lag == py.max_lag
    rng = np.random.default_rng(seed)
    thetas = small_thetas(rng, specs)
    y, u, e = histories(rng, max(py.max_lag, 1) + extra)
    u_future = rng.uniform(-1.0, 1.0, (horizon, N_IN))
    assert_close(
        rs.predict(thetas, y, u, e, u_future), py.predict(thetas, y, u, e, u_future), "predict"
    )


@st.composite
def move_plans(draw):
    horizon = draw(st.integers(1, 12))
    moves = draw(st.integers(1, min(horizon, 4)))
    if draw(st.booleans()):
        return horizon, moves, None
    blocks = draw(st.lists(st.integers(1, 4), min_size=moves, max_size=moves))
    assume(sum(blocks) <= horizon)
    return horizon, moves, blocks


@PROPERTY
@given(specs=system_specs, seed=seeds, plan=move_plans())
def test_predict_moves_and_jacobian_match(specs, seed, plan):
    horizon, moves, blocks = plan
    rs = rust("NarmaxSystem")([build(core, s) for s in specs])
    py = ref.NarmaxSystem([build(ref, s) for s in specs])
    rng = np.random.default_rng(seed)
    thetas = small_thetas(rng, specs)
    y, u, e = histories(rng, max(py.max_lag, 1))
    du = rng.uniform(-0.5, 0.5, (N_IN, moves))
    y_rs, j_rs = rs.predict_moves(thetas, y, u, e, du, horizon=horizon, blocks=blocks)
    y_py, j_py = py.predict_moves(thetas, y, u, e, du, horizon=horizon, blocks=blocks)
    assert_close(y_rs, y_py, "yhat")
    assert_close(j_rs, j_py, "jacobian")


@PROPERTY
@given(spec=structure_specs(1), seed=seeds, n=st.integers(4, 20))
def test_regressor_matrix_matches(spec, seed, n):
    rust("NarmaxStructure")
    rs = build(core, spec)
    py = build(ref, spec)
    assume(n > py.max_lag)
    rng = np.random.default_rng(seed)
    y, u, e = histories(rng, n)
    phi_rs, t_rs = rs.regressor_matrix(y, u, e)
    phi_py, t_py = py.regressor_matrix(y, u, e)
    assert_close(phi_rs, phi_py, "phi")
    assert_close(t_rs, t_py, "target")


# ------------------------------------------------------------------ RLS
@PROPERTY
@given(
    n=st.integers(1, 12),
    forgetting=st.floats(0.95, 1.0),
    p0=st.floats(0.01, 1e3),
    trace_factor=st.sampled_from([None, 0.3, 1.0, 5.0]),
    steps=st.integers(1, 60),
    seed=seeds,
    bad_every=st.sampled_from([0, 7]),
)
def test_rls_sequences_match(n, forgetting, p0, trace_factor, steps, seed, bad_every):
    trace_max = None if trace_factor is None else trace_factor * n * p0
    rng = np.random.default_rng(seed)
    theta0 = rng.normal(size=n)
    rs = rust("Rls")(n, forgetting=forgetting, p0=p0, trace_max=trace_max, theta0=theta0)
    py = ref.Rls(n, forgetting=forgetting, p0=p0, trace_max=trace_max, theta0=theta0)
    assert rs.trace_max == pytest.approx(py.trace_max, rel=1e-15)
    for k in range(steps):
        # varied excitation; harsher mixes (1e-3 with 10, lam = 0.9) amplify rounding past 1e-9
        phi = rng.normal(size=n) * rng.choice([1.0, 0.1, 3.0])
        y = float(rng.normal())
        if bad_every and k % bad_every == bad_every - 1:
            phi[rng.integers(n)] = rng.choice([np.nan, np.inf])
            with pytest.raises(TlfmError) as err_py:
                py.update(phi, y)
            with pytest.raises(type(err_py.value)):
                rs.update(phi, y)
            continue
        # eps = y - phi^T theta: compare relative to its operands
        operands = abs(y) + abs(py.predict(phi))
        assert_close(rs.update(phi, y), py.update(phi, y), f"eps at step {k}", scale=operands)
    assert rs.n_updates == py.n_updates
    assert_close(rs.theta, py.theta, "theta")
    assert_close(rs.covariance, py.covariance, "P")


@PROPERTY
@given(
    rows=st.integers(1, 30),
    cols=st.integers(1, 8),
    ridge=st.sampled_from([0.0, 1e-6, 0.1, 10.0]),
    seed=seeds,
)
def test_batch_least_squares_matches(rows, cols, ridge, seed):
    rng = np.random.default_rng(seed)
    phi = rng.normal(size=(rows, cols))
    y = rng.normal(size=rows)
    got = rust("batch_least_squares")(phi, y, ridge=ridge)
    want = ref.batch_least_squares(phi, y, ridge=ridge)
    cond = np.linalg.cond(phi.T @ phi + ridge * np.eye(cols)) if rows >= cols or ridge else 1.0
    assume(cond < 1e5)
    assert_close(got, want, "theta")


# ------------------------------------------------------------------ NAMPC
@st.composite
def nampc_settings(draw, horizon, moves, blocks):
    q = draw(st.lists(st.floats(0.0, 5.0), min_size=2, max_size=2))
    r_u = draw(st.lists(st.floats(0.01, 1.0), min_size=2, max_size=2))
    r_du = draw(st.lists(st.sampled_from([0.0, 0.01, 0.5]), min_size=2, max_size=2))
    u_bound = draw(st.lists(st.sampled_from([np.inf, 0.3, 1.0, 2.0]), min_size=2, max_size=2))
    du_max = draw(st.lists(st.sampled_from([np.inf, 0.05, 0.2, 1.0]), min_size=2, max_size=2))
    return {
        "horizon": horizon, "moves": moves, "blocks": blocks, "q": q, "r_u": r_u, "r_du": r_du,
        "u_min": [-b for b in u_bound], "u_max": u_bound, "du_max": du_max,
        "gn_iterations": draw(st.integers(1, 3)),
        "horizon_start": draw(st.integers(1, horizon)),
    }  # fmt: skip


def _previous_input(rng, settings_):
    """u(k-1) inside the box; sometimes exactly on a finite bound."""
    u = rng.uniform(-1.0, 1.0, N_IN)
    u = np.clip(u, np.asarray(settings_["u_min"]), np.asarray(settings_["u_max"]))
    for j in range(N_IN):
        if np.isfinite(settings_["u_max"][j]) and rng.random() < 0.2:
            u[j] = settings_["u_max"][j]
    return u


def on_a_boundary(nampc, u_prev, du) -> bool:
    """True if some constraint of the step holds with equality (to rounding) at ``du``."""
    a, b = nampc.constraints(np.asarray(u_prev, dtype=float))
    slack = b - a @ np.asarray(du, dtype=float).ravel()
    return bool(np.any(np.abs(slack) <= 1e-9 * (1.0 + np.abs(b))))


def assert_same_solution(sol_rs, sol_py, nampc, u_prev, what="", perturbed=(), scale=0.0):
    """Rust's solution equals the twin's, up to what the twin's ``perturbed`` solutions (on
    data scaled by ``1 +- PERTURBATION``) show the problem does not determine. ``scale``: the
    size of the input levels the moves and inputs were computed from (see ``assert_close``)."""
    if sol_rs.status != sol_py.status and sol_rs.status not in {p.status for p in perturbed}:
        # A minimiser that lies exactly on a constraint (step ratio 1 up to rounding) may end
        # with the constraint in or out of the working set: the point is the same, the label
        # "optimal"/"constrained" flips with the last ulp. Anything else is a real difference.
        assert {sol_rs.status, sol_py.status} == {"optimal", "constrained"}, what
        assert on_a_boundary(nampc, u_prev, sol_py.du), what
        note("optimal/constrained tie on a boundary")
    assert sol_rs.iterations in {sol_py.iterations} | {p.iterations for p in perturbed}, what
    for name in ["du", "u", "predicted", "cost"]:
        want = getattr(sol_py, name)
        slack = slack_of([getattr(p, name) for p in perturbed], want)
        size = scale if name in ("du", "u") else 0.0
        assert_close(getattr(sol_rs, name), want, f"{name} {what}", scale=size, slack=slack)


@PROPERTY
@given(specs=system_specs, seed=seeds, plan=move_plans(), data=st.data())
def test_nampc_step_matches(specs, seed, plan, data):
    horizon, moves, blocks = plan
    kw = data.draw(nampc_settings(horizon, moves, blocks))
    rs_nampc = rust("Nampc")(rust("NarmaxSystem")([build(core, s) for s in specs]), **kw)
    py_system = ref.NarmaxSystem([build(ref, s) for s in specs])
    py_nampc = ref.Nampc(py_system, **kw)
    rng = np.random.default_rng(seed)
    thetas = small_thetas(rng, specs, scale=0.5)
    y, u, e = histories(rng, max(py_system.max_lag, 1))
    u[-1] = _previous_input(rng, kw)
    reference = rng.uniform(-1.0, 1.0, (horizon, N_OUT))
    sol_py = py_nampc.solve(thetas, y, u, e, reference)
    sol_rs = rs_nampc.solve(thetas, y, u, e, reference)
    perturbed = [
        py_nampc.solve(scaled(thetas, sign), y, u, e, reference * (1.0 + sign * PERTURBATION))
        for sign in (1, -1)
    ]
    note(f"status {sol_py.status}")
    assert_same_solution(sol_rs, sol_py, py_nampc, u[-1], perturbed=perturbed)


# ------------------------------------------------------------------ controller
@st.composite
def controller_cases(draw):
    specs = draw(system_specs)
    horizon = draw(st.integers(2, 10))
    moves = draw(st.integers(1, min(horizon, 3)))
    kw = draw(nampc_settings(horizon, moves, None))
    kw["decimation"] = draw(st.integers(1, 3))
    kw["forgetting"] = draw(st.floats(0.95, 1.0))
    kw["p0"] = draw(st.sampled_from([0.1, 1.0, 100.0]))
    kw["adapt"] = draw(st.booleans())
    ticks = draw(st.integers(1, 15))
    return specs, kw, ticks


# At tick 6 a move at du_max lands exactly on u_max, so the rows "dU <= du_max" and
# "u <= u_max" of move 0 (the same row e_0) are both active: docs/core-spec.md, "Dependent rows
# never block" (the dependent row must not stop the step; both kernels reach the KKT point).
DEGENERATE_RAMP = (
    (
        {"terms": ["u1[k-1]", "y1[k-1]^2", "y1[k-1]*y2[k-2]", "y2[k-2]", "1",
                   "y1[k-1]^2*y1[k-2]", "y1[k-2]"],
         "output": 0, "n_outputs": 2, "n_inputs": 2, "target": "increment"},
        {"terms": ["1"], "output": 1, "n_outputs": 2, "n_inputs": 2, "target": "level"},
    ),
    {"horizon": 7, "moves": 2, "blocks": None, "q": [1.5, 0.0], "r_u": [0.015625, 1.0],
     "r_du": [0.0, 0.0], "u_min": [-0.3, -np.inf], "u_max": [0.3, np.inf],
     "du_max": [0.05, 0.05], "gn_iterations": 1, "decimation": 1, "forgetting": 1.0,
     "p0": 0.1, "adapt": False},
    7,
)  # fmt: skip


@PROPERTY
@given(case=controller_cases(), seed=seeds)
def test_controller_ticks_match(case, seed):
    assume(not even_in_an_input(case[0]))
    check_controller(case, seed)


def test_controller_degenerate_ramp_matches():
    check_controller(DEGENERATE_RAMP, 289)


def even_in_an_input(specs) -> bool:
    """Whether some input appears in the terms, and only in even powers.

    The cost is then even in that input's level about 0: its minimisers come in mirror pairs and
    a zero input is a stationary point that the Gauss-Newton iterates keep exactly, while an
    input off zero by rounding moves away from it, step after step, towards one of the pair. A
    controller run from such a point follows whichever branch its rounding picks, so its inputs
    are not determined by the problem and the controller comparison does not draw it.
    """
    powers: dict[str, list[int]] = {}
    for spec in specs:
        for term in spec["terms"]:
            for ch, power in re.findall(r"u(\d+)\[k-\d+\](?:\^(\d+))?", term):
                powers.setdefault(ch, []).append(int(power or 1))
    return any(all(p % 2 == 0 for p in ps) for ps in powers.values())


#: Past this size an entry of the twin's error ring or its held input means the model's own
#: recursion has diverged (noise terms of high degree fed back on themselves grow doubly
#: exponentially): two correct kernels then disagree by amplified rounding, and one of them
#: reaches infinity first, so the comparison stops there.
DIVERGED = 1e6


def recursion_diverged(twin) -> bool:
    return not (np.max(np.abs(twin._e)) < DIVERGED and np.max(np.abs(twin._held)) < DIVERGED)


def check_controller(case, seed):
    specs, kw, ticks = case
    rng = np.random.default_rng(seed)
    thetas = small_thetas(rng, specs, scale=0.5)
    rs = rust("NampcKernel")([build(core, s) for s in specs], thetas, **kw)
    py = ref.NampcKernel([build(ref, s) for s in specs], thetas, **kw)
    # the twin on data scaled by 1 +- PERTURBATION (see the module docstring)
    signs = (1, -1)
    pert = [ref.NampcKernel([build(ref, s) for s in specs], scaled(thetas, g), **kw) for g in signs]
    y0 = rng.uniform(-0.5, 0.5, N_OUT)
    u0 = _previous_input(rng, kw)
    for k in [rs, py, *pert]:
        k.reset(y0, u0)
    y = y0.copy()
    u_prev = u0
    operands = float(np.max(np.abs(u0)))
    for k in range(ticks):
        if recursion_diverged(py):
            note(f"the model's recursion diverged before tick {k}")
            break
        y = y + rng.normal(scale=0.02, size=N_OUT)
        reference = np.tile(rng.uniform(-0.5, 0.5, N_OUT), (kw["horizon"], 1))
        if py.counter % py.decimation == 0:
            u_prev = py.held_input  # u(k-1) of the step this tick solves
        out_py = py.tick(y, reference)
        out_pert = [p.tick(y, reference * (1.0 + g * PERTURBATION)) for p, g in zip(pert, signs)]
        out_rs = rs.tick(y, reference)
        # an input is u0 plus every move so far: it carries their rounding, relative to the
        # largest input level on the way
        operands = max(operands, float(np.max(np.abs(out_py))))
        slack = slack_of(out_pert, out_py)
        assert_close(out_rs, out_py, f"input at tick {k}", scale=operands, slack=slack)
        assert rs.counter == py.counter == k + 1
    for i, (a, b) in enumerate(zip(rs.thetas, py.thetas)):
        assert_close(a, b, "theta", slack=slack_of([p.thetas[i] for p in pert], b))
    for i, (a, b) in enumerate(zip(rs.covariances, py.covariances)):
        assert_close(a, b, "P", slack=slack_of([p.covariances[i] for p in pert], b))
    if py.last_solution is not None:
        note(f"last status {py.last_solution.status}")
        assert_same_solution(
            rs.last_solution,
            py.last_solution,
            py.nampc,
            u_prev,
            "last",
            perturbed=[p.last_solution for p in pert],
            scale=operands,
        )


def _state(kernel):
    """Bit-exact snapshot of a controller's estimates, counter and held input."""
    return (
        [np.array(t, copy=True) for t in kernel.thetas],
        [np.array(p, copy=True) for p in kernel.covariances],
        kernel.counter,
        np.array(kernel.held_input, copy=True),
    )


def assert_same_state(a, b, what):
    for x, y in zip(a[0] + a[1], b[0] + b[1]):
        np.testing.assert_array_equal(x, y, err_msg=what)
    assert a[2] == b[2], what
    np.testing.assert_array_equal(a[3], b[3], err_msg=what)


@PROPERTY
@given(case=controller_cases(), seed=seeds)
def test_controller_prediction_errors_match(case, seed):
    """``prediction_errors(y)``: Rust == numpy twin on random controllers and histories, no
    state change in either, and in the twin exactly the errors its next model step records.

    The histories hold the kernels' own inputs, so an ill-conditioned solve carries its
    rounding into them: the errors agree up to what twins on data scaled by
    ``1 +- PERTURBATION`` show the problem does not determine (as in ``check_controller``)."""
    specs, kw, ticks = case
    rng = np.random.default_rng(seed)
    thetas = small_thetas(rng, specs, scale=0.5)
    rs = rust("NampcKernel")([build(core, s) for s in specs], thetas, **kw)
    py = ref.NampcKernel([build(ref, s) for s in specs], thetas, **kw)
    signs = (1, -1)
    pert = [ref.NampcKernel([build(ref, s) for s in specs], scaled(thetas, g), **kw) for g in signs]
    y0 = rng.uniform(-0.5, 0.5, N_OUT)
    u0 = _previous_input(rng, kw)
    for kernel in [rs, py, *pert]:
        kernel.reset(y0, u0)
    y = y0.copy()
    for k in range(ticks):
        if recursion_diverged(py):
            note(f"the model's recursion diverged before tick {k}")
            break
        y = y + rng.normal(scale=0.02, size=N_OUT)
        reference = np.tile(rng.uniform(-0.5, 0.5, N_OUT), (kw["horizon"], 1))
        before_rs, before_py = _state(rs), _state(py)
        e_rs = rs.prediction_errors(y)
        e_py = py.prediction_errors(y)
        assert e_rs.shape == e_py.shape == (N_OUT,)
        slack = slack_of([p.prediction_errors(y) for p in pert], e_py)
        assert_close(e_rs, e_py, f"prediction errors at tick {k}", scale=1.0 + np.max(np.abs(y)),
                     slack=slack)
        assert_same_state(_state(rs), before_rs, f"rust state at tick {k}")
        assert_same_state(_state(py), before_py, f"reference state at tick {k}")
        model_step = py.counter % py.decimation == 0
        py.tick(y, reference)
        for p, g in zip(pert, signs):
            p.tick(y, reference * (1.0 + g * PERTURBATION))
        rs.tick(y, reference)
        if model_step:
            np.testing.assert_array_equal(py._e[-1], e_py)


@pytest.mark.parametrize("lib", ["core", "reference"])
def test_controller_prediction_errors_validate_y(lib):
    module = ref if lib == "reference" else core
    if lib == "core":
        rust("NampcKernel")
    specs = (
        {"terms": ["y1[k-1]", "u1[k-1]"], "output": 0, "n_outputs": 2, "n_inputs": 2,
         "target": "increment"},
        {"terms": ["y2[k-1]", "u2[k-1]"], "output": 1, "n_outputs": 2, "n_inputs": 2,
         "target": "level"},
    )  # fmt: skip
    kernel = module.NampcKernel(
        [build(module, s) for s in specs], [np.array([0.5, 0.1]), np.array([0.4, 0.2])],
        horizon=3, moves=1, decimation=2,
    )  # fmt: skip
    kernel.reset([0.1, 0.2])
    before = _state(kernel)
    for bad in ([0.0], [[0.0, 0.0]], [0.0, 0.0, 0.0]):
        with pytest.raises(TlfmError):
            kernel.prediction_errors(bad)
    with pytest.raises(TlfmError):
        kernel.prediction_errors([np.nan, 0.0])
    assert_same_state(_state(kernel), before, "after rejected calls")
    # increment target y1 - y1(k-1) and level target y2, both against the history at reset
    e = kernel.prediction_errors([0.3, 0.5])
    np.testing.assert_allclose(e, [0.3 - 0.1 - 0.5 * 0.1, 0.5 - 0.4 * 0.2], rtol=0, atol=1e-15)


def test_controller_set_thetas_is_the_same_in_both_kernels():
    """``set_thetas`` of the compiled kernel and its twin: the same estimates and covariances
    after a valid call, the same kind of error and no change after a bad one; the next ticks
    agree."""
    rust("NampcKernel")
    specs = (
        {"terms": ["y1[k-1]", "u1[k-1]"], "output": 0, "n_outputs": 2, "n_inputs": 2,
         "target": "increment"},
        {"terms": ["y2[k-1]", "u2[k-1]", "u1[k-1]"], "output": 1, "n_outputs": 2,
         "n_inputs": 2, "target": "level"},
    )  # fmt: skip
    thetas = [np.array([0.5, 0.1]), np.array([0.4, 0.2, -0.1])]
    kernels = [module.NampcKernel([build(module, s) for s in specs], thetas, horizon=3, moves=1,
                                  decimation=2, p0=10.0)
               for module in (core, ref)]
    rng = np.random.default_rng(3)
    ys = np.cumsum(rng.normal(scale=0.02, size=(12, 2)), axis=0)
    reference = np.full((3, 2), 0.1)
    for kernel in kernels:
        kernel.reset([0.0, 0.0])
        for y in ys[:6]:
            kernel.tick(y, reference)
    new = [np.array([0.3, 0.05]), np.array([0.2, 0.1, 0.05])]
    bad_calls = [
        ({"thetas": new[:1]}, ShapeError),  # one vector for two models
        ({"thetas": [new[0], np.array([0.2, 0.1])]}, ShapeError),  # a short vector
        ({"thetas": [new[0], np.array([0.2, np.nan, 0.0])]}, NonFiniteError),
        ({"thetas": new, "p0": [1.0]}, ShapeError),  # one p0 for two models
        ({"thetas": new, "p0": -1.0}, SettingError),
        ({"thetas": new, "p0": [1.0, -np.eye(3)]}, SettingError),  # not positive definite
    ]
    for kernel in kernels:
        before = _state(kernel)
        for kw, error in bad_calls:
            with pytest.raises(error):
                kernel.set_thetas(kw["thetas"], **({"p0": kw["p0"]} if "p0" in kw else {}))
            assert_same_state(_state(kernel), before, f"after a rejected set_thetas({kw})")
    for kernel in kernels:
        kernel.set_thetas(new, p0=[2.0, 3.0 * np.eye(3)])
    for kernel in kernels:
        for got, want in zip(kernel.thetas, new):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(kernel.covariances[0], 2.0 * np.eye(2))
        np.testing.assert_array_equal(kernel.covariances[1], 3.0 * np.eye(3))
    for y in ys[6:]:
        out = [np.asarray(kernel.tick(y, reference)) for kernel in kernels]
        np.testing.assert_allclose(out[0], out[1], rtol=1e-12, atol=1e-15)
    for a, b in zip(*(kernel.thetas for kernel in kernels)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    # the RLS went on from the estimates set
    assert not np.array_equal(kernels[0].thetas[0], new[0])


def _old_loop_errors(loop, y_hist, u_hist, e_hist, sample):
    """``NampcController._errors`` as it was before the loop asked its kernel: the loop's own copies
    of the histories, the kernel's current thetas."""
    errors = np.zeros(2)
    for i, (s, theta) in enumerate(zip(loop._structures, loop.kernel.thetas)):
        phi = np.asarray(s.regressor(y_hist, u_hist, e_hist))
        target = sample[i] - y_hist[-1, i] if s.target == "increment" else sample[i]
        errors[i] = target - float(phi @ np.asarray(theta, dtype=float))
    return errors


class _GateSpy:
    """Wraps a NampcController in the runner: at every model tick, the kernel's prediction errors
    against the loop-side computation (from histories kept here, as the loop used to)."""

    def __init__(self, loop):
        self.loop, self.name, self.preview = loop, loop.name, loop.preview
        self.rows = max(int(s.max_lag) for s in loop._structures)
        self.steps, self.worst = 0, 0.0

    def reset(self, y0, *, dt):
        self.loop.reset(y0, dt=dt)
        y0 = np.asarray(y0, dtype=float)
        self.y_hist = np.tile(y0, (self.rows, 1))
        self.u_hist = np.zeros((self.rows, 2))
        self.e_hist = np.zeros((self.rows, 2))

    def step(self, k, y, reference):
        model_step = k % self.loop.decimation == 0
        if model_step:
            sample = np.asarray(y, dtype=float)
            old = _old_loop_errors(self.loop, self.y_hist, self.u_hist, self.e_hist, sample)
            new = np.asarray(self.loop.kernel.prediction_errors(sample))
            # atol: a few ulp of the ~1e-4 rad terms the 28-term error is a sum of
            np.testing.assert_allclose(new, old, rtol=1e-12, atol=1e-17, err_msg=f"tick {k}")
            self.worst = max(self.worst, float(np.max(np.abs(new - old))))
        u = self.loop.step(k, y, reference)
        if model_step:
            self.y_hist = np.vstack([self.y_hist[1:], sample])
            self.u_hist = np.vstack([self.u_hist[1:], u])
            self.e_hist = np.vstack([self.e_hist[1:], old])
            self.steps += 1
        return u


@pytest.mark.parametrize("backend", ["core", "reference"])
def test_nampc_controller_gates_on_the_kernels_prediction_errors(backend):
    """The loop's dead-zone errors (the kernel's ``prediction_errors``) equal the loop-side
    computation they replaced, over a closed-loop run with noise (dead zone active)."""
    from tlfm_rs import run_scenario
    from tlfm_rs.controllers.nampc import NampcController
    from tlfm_rs.identification import identify_model

    if backend == "core":
        rust("NampcKernel")
    model = identify_model(payload_hint=0.157)
    loop = NampcController(model, horizon=10, backend=backend, dead_zone=3.0)
    spy = _GateSpy(loop)
    result = run_scenario(spy, duration=1.0, noise=1e-5, seed=4)
    assert result.stopped_at is None
    assert spy.steps == loop.updates + loop.skipped >= 1000 // loop.decimation
    assert loop.updates > 0 and loop.skipped > 0
    note(f"worst |new - old| {spy.worst:.3g}")
