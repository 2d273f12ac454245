"""pickle, copy.copy and copy.deepcopy of the compiled classes (and their numpy twins): exact
state, a bit-identical next update / solve / tick, independent copies, validated restores."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from small_kernel import TH, S
from tlfm_rs import _core, reference
from tlfm_rs.errors import TlfmError


def pickled(obj):
    return pickle.loads(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def pickled_v2(obj):
    return pickle.loads(pickle.dumps(obj, protocol=2))


COPIES = {
    "pickle": pickled,
    "pickle protocol 2": pickled_v2,
    "copy": copy.copy,
    "deepcopy": copy.deepcopy,
}


def bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def loop(ctrl, ticks, start=0, spike_at=None):
    """A deterministic closed loop on a toy plant; returns every applied input's bits."""
    horizon = ctrl.horizon
    y = np.array([0.003 * start, -0.001 * start])
    out = []
    for k in range(start, start + ticks):
        ref = np.empty((horizon, 2))
        ref[:, 0] = 0.3 * np.sin(2e-3 * (k + 1 + np.arange(horizon)))
        ref[:, 1] = 0.1 * np.cos(1e-3 * (k + 1 + np.arange(horizon)))
        meas = y + 1e-4 * np.array([np.sin(7.0 * k), np.cos(5.0 * k)])
        if k == spike_at:
            meas = meas + np.array([0.5, -0.5])
        u = ctrl.tick(meas, ref)
        y = 0.97 * y + 0.02 * u
        out.append(bits(u))
    return out


def controller_state(c):
    return (
        c.counter,
        c.adapt,
        bits(c.held_input),
        [bits(t) for t in c.thetas],
        [bits(p) for p in c.covariances],
        None
        if c.last_solution is None
        else (
            bits(c.last_solution.du),
            bits(c.last_solution.u),
            bits(c.last_solution.predicted),
            c.last_solution.cost,
            c.last_solution.status,
            c.last_solution.iterations,
        ),
    )


CONTROLLERS = {
    "defaults": {"u_min": (-1.0, -1.0), "u_max": (1.0, 1.0)},
    "limits, p0 matrices, blocks": {
        "u_min": (-0.5, -0.4),
        "u_max": (0.5, 0.6),
        "du_max": (0.05, 0.04),
        "blocks": [1, 2, 3],
        "horizon": 12,
        "horizon_start": 4,
        "decimation": 3,
        "forgetting": 0.99,
        "p0": [np.eye(8) * 2.0, 5.0],
        "trace_max": [None, 100.0],
        "gn_iterations": 2,
        "q": (2.0, 1.0),
        "r_du": (0.1, 0.0),
    },
    "frozen models": {"adapt": False, "decimation": 1, "horizon": 8},
}


@pytest.mark.parametrize("how", sorted(COPIES))
@pytest.mark.parametrize("setup", sorted(CONTROLLERS))
def test_controller_copies_continue_bit_identically(how, setup):
    kw = CONTROLLERS[setup]
    c = _core.NampcKernel([S.increment(0), S.increment(1)], TH, **kw)
    loop(c, 47, spike_at=20)  # mid-way between model steps, after an outlier
    d = COPIES[how](c)
    assert type(d) is _core.NampcKernel and d is not c
    assert controller_state(d) == controller_state(c)
    assert (d.horizon, d.horizon_start, d.moves, d.decimation) == (
        c.horizon, c.horizon_start, c.moves, c.decimation)
    assert loop(d, 60, start=47) == loop(c, 60, start=47)
    assert controller_state(d) == controller_state(c)


@pytest.mark.parametrize("how", sorted(COPIES))
def test_controller_copies_keep_the_update_weights(how):
    c = _core.NampcKernel([S.increment(0), S.increment(1)], TH, u_min=-1.0, u_max=1.0,
                          decimation=1)  # fmt: skip
    loop(c, 10)
    c.update_weights = [0.125, 0.5]
    d = COPIES[how](c)
    np.testing.assert_array_equal(d.update_weights, [0.125, 0.5])
    assert loop(d, 20, start=10) == loop(c, 20, start=10)
    assert controller_state(d) == controller_state(c)


def test_controller_copy_is_independent_and_fresh_state_copies():
    c = _core.NampcKernel([S.increment(0), S.increment(1)], TH, u_min=-1.0, u_max=1.0)
    fresh = pickled(c)  # no solution yet
    assert fresh.last_solution is None and fresh.counter == 0
    d = copy.copy(c)
    loop(d, 30)
    assert c.counter == 0 and d.counter == 30
    assert [bits(t) for t in c.thetas] == [bits(t) for t in TH]
    d.reset(np.zeros(2))
    e = pickled(d)
    assert e.last_solution is None and e.counter == 0
    assert loop(e, 15) == loop(d, 15)


@pytest.mark.parametrize("how", sorted(COPIES))
def test_rls_copies_continue_bit_identically(how):
    rng = np.random.default_rng(3)
    r = _core.Rls(5, forgetting=0.97, p0=10.0, trace_max=40.0)
    for _ in range(30):
        r.update(rng.normal(size=5), rng.normal())
    d = COPIES[how](r)
    assert (d.n_params, d.forgetting, d.trace_max, d.n_updates) == (5, 0.97, 40.0, 30)
    assert bits(d.theta) == bits(r.theta) and bits(d.covariance) == bits(r.covariance)
    for _ in range(20):
        phi, y = rng.normal(size=5), rng.normal()
        assert d.update(phi, y) == r.update(phi, y)
    assert bits(d.theta) == bits(r.theta) and bits(d.covariance) == bits(r.covariance)
    assert d.n_updates == r.n_updates == 50
    d.update(np.ones(5), 1.0)
    assert r.n_updates == 50  # independent


@pytest.mark.parametrize("how", sorted(COPIES))
def test_nampc_copies_solve_bit_identically(how):
    system = _core.NarmaxSystem([S.increment(0), S.increment(1)])
    n = _core.Nampc(
        system, horizon=15, horizon_start=3, moves=2, blocks=[2, 3], q=(1.0, 2.0), r_u=0.1,
        r_du=(0.2, 0.3),
        u_min=-1.0, u_max=(1.0, 2.0), du_max=0.3, gn_iterations=3,
    )
    rng = np.random.default_rng(4)
    y, u, e = rng.normal(size=(3, 2)) * 0.1, np.zeros((3, 2)), np.zeros((3, 2))
    ref = rng.normal(size=(15, 2))
    n.solve(TH, y, u, e, ref)
    d = COPIES[how](n)
    for name in ["horizon", "horizon_start", "moves", "blocks", "q", "r_u", "r_du", "u_min",
                 "u_max", "du_max"]:
        assert getattr(d, name) == getattr(n, name), name
    a, b = n.solve(TH, y, u, e, ref), d.solve(TH, y, u, e, ref)
    assert (bits(a.du), bits(a.predicted), a.cost, a.status) == (
        bits(b.du), bits(b.predicted), b.cost, b.status,
    )


@pytest.mark.parametrize("how", sorted(COPIES))
def test_structures_and_systems_copy(how):
    s = S(["y1[k-1]*u2[k-2]^2", "dy2[k-1]", "1"], output=0, target="level")
    t = COPIES[how](s)
    assert t == s and hash(t) == hash(s) and t.term_names == s.term_names
    system = _core.NarmaxSystem([S.paper(0), S.paper(1)])
    other = COPIES[how](system)
    assert other.structures == system.structures
    rng = np.random.default_rng(5)
    y, u = rng.normal(size=(40, 2)), rng.normal(size=(40, 2))
    for (p1, t1), (p2, t2) in zip(system.regressor_matrix(y, u), other.regressor_matrix(y, u)):
        assert bits(p1) == bits(p2) and bits(t1) == bits(t2)


def test_structures_are_hashable_consistently_with_equality():
    a, b = S.increment(0), S.increment(0)
    assert a == b and hash(a) == hash(b)
    assert len({a, b, S.increment(1), S.paper(0)}) == 3
    table = {S.paper(1): "paper 1"}
    assert table[S.paper(1)] == "paper 1"
    assert S.increment(0, ny=3) != a


# ---------------------------------------------------------------- corrupted state


def _state(obj):
    fn, (state,) = obj.__reduce__()
    return fn, state


def _corrupt_cases():
    c = _core.NampcKernel([S.increment(0), S.increment(1)], TH, u_min=-1.0, u_max=1.0)
    loop(c, 12)
    fn, base = _state(c)

    def edit(f):
        state = copy.deepcopy(base)
        f(state)
        return state

    def put(path, value):
        def f(state):
            target = state
            for key in path[:-1]:
                target = target[key]
            target[path[-1]] = value

        return f

    def drop(key):
        return lambda state: state.pop(key)

    cases = {
        "not a dict": [1, 2, 3],
        "wrong version": edit(put(["version"], 99)),
        "missing counter": edit(drop("counter")),
        "negative counter": edit(put(["counter"], -1)),
        "counter a float": edit(put(["counter"], 3.5)),
        "held too short": edit(put(["held"], [0.0])),
        "held outside u_max": edit(put(["held"], [5.0, 0.0])),
        "held NaN": edit(put(["held"], [float("nan"), 0.0])),
        "ring head out of range": edit(put(["y_ring", "head"], 99)),
        "ring data too short": edit(put(["u_ring", "data"], [0.0])),
        "ring data inf": edit(lambda s: s["e_ring"]["data"].__setitem__(0, float("inf"))),
        "ring data strings": edit(put(["y_ring", "data"], ["a"] * 6)),
        "bad status": edit(put(["solution", "status"], "great")),
        "solution du too long": edit(lambda s: s["solution"]["du"].append(1.0)),
        "rls missing": edit(put(["rls"], [])),
        "rls D not positive": edit(lambda s: s["rls"][0]["d"].__setitem__(2, -1.0)),
        "rls U too short": edit(lambda s: s["rls"][0].__setitem__("u", [0.0] * 7)),
        "rls theta NaN": edit(lambda s: s["rls"][1]["theta"].__setitem__(0, float("nan"))),
        "rls wrong n_params": edit(lambda s: s["rls"][0].__setitem__("n_params", 3)),
        "bad term": edit(lambda s: s["structures"][0].__setitem__("terms", ["q9[k-1]"])),
        "horizon too large": edit(put(["settings", "horizon"], 10**9)),
        "horizon_start beyond the horizon": edit(put(["settings", "horizon_start"], 31)),
        "horizon_start zero": edit(put(["settings", "horizon_start"], 0)),
        "decimation zero": edit(put(["decimation"], 0)),
        "adapt an int": edit(put(["adapt"], 1)),
    }
    return fn, cases


FN, CORRUPT = _corrupt_cases()


def test_a_version_1_state_loads_with_every_step_costed():
    """States written before ``horizon_start`` (version 1, no key) still load, with N1 = 1;
    the key of a version-2 state is kept."""
    c = _core.NampcKernel([S.increment(0), S.increment(1)], TH, horizon=12, horizon_start=5)
    loop(c, 12)
    fn, state = _state(c)
    assert state["version"] == 2 and state["settings"]["horizon_start"] == 5
    old = copy.deepcopy(state)
    old["version"] = 1
    del old["settings"]["horizon_start"]
    restored = fn(old)
    default = _core.NampcKernel([S.increment(0), S.increment(1)], TH, horizon=12)
    assert _state(restored)[1]["settings"] == _state(default)[1]["settings"]
    assert _state(fn(state))[1]["settings"]["horizon_start"] == 5
    n = _core.Nampc(_core.NarmaxSystem([S.increment(0), S.increment(1)]), horizon=12,
                    horizon_start=5)
    fn_n, state_n = _state(n)
    del state_n["settings"]["horizon_start"]
    state_n["version"] = 1
    assert fn_n(state_n).horizon_start == 1


@pytest.mark.parametrize("label", sorted(CORRUPT))
def test_a_corrupted_controller_state_is_a_clear_error(label):
    with pytest.raises(TlfmError):
        FN(CORRUPT[label])


def test_corrupted_rls_and_nampc_states_are_clear_errors():
    r = _core.Rls(2)
    fn, state = _state(r)
    for key, value in [
        ("forgetting", 1.5),
        ("theta", [1.0]),
        ("d", [1.0, -1.0]),
        ("d", [1.0, float("inf")]),
        ("u", [1.0]),
        ("n_updates", -3),
        ("trace_max", "big"),
    ]:
        bad = dict(state, **{key: value})
        with pytest.raises(TlfmError):
            fn(bad)
    n = _core.Nampc(_core.NarmaxSystem([S.increment(0), S.increment(1)]))
    fn, state = _state(n)
    bad = copy.deepcopy(state)
    bad["settings"]["blocks"] = [0, 1, 1]
    with pytest.raises(TlfmError):
        fn(bad)
    bad = copy.deepcopy(state)
    bad["structures"] = "x"
    with pytest.raises(TlfmError):
        fn(bad)


# ---------------------------------------------------------------- numpy twins


def test_reference_twins_pickle_with_exact_state():
    rng = np.random.default_rng(6)
    r = reference.Rls(4, forgetting=0.98)
    for _ in range(10):
        r.update(rng.normal(size=4), rng.normal())
    for how in COPIES.values():
        d = how(r)
        phi, y = rng.normal(size=4), rng.normal()
        assert d.update(phi, y) == copy.deepcopy(r).update(phi, y)
    structures = [reference.NarmaxStructure.increment(0), reference.NarmaxStructure.increment(1)]
    c = reference.NampcKernel(structures, TH, horizon=10, u_min=-1.0, u_max=1.0)
    loop(c, 23)
    for how in COPIES.values():
        d = how(copy.deepcopy(c))
        assert loop(d, 21, start=23) == loop(copy.deepcopy(c), 21, start=23)
    system = reference.NarmaxSystem(structures)
    assert pickled(system).n_params == system.n_params
    n = reference.Nampc(system, horizon=10)
    h = np.zeros((3, 2))
    a = pickled(n).solve(TH, h, h, h, np.ones((10, 2)))
    b = n.solve(TH, h, h, h, np.ones((10, 2)))
    assert bits(a.du) == bits(b.du)
