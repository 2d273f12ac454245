"""Compiled objects shared between threads, and the GIL released during long calls."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from small_kernel import TH, S, controller, structures
from tlfm_rs import _core
from typing_extensions import Self


def run_threads(fns):
    """Run each callable in its own thread (all started together); re-raise the first error."""
    errors: list[BaseException] = []
    barrier = threading.Barrier(len(fns))

    def wrap(fn):
        def target():
            try:
                barrier.wait()
                fn()
            except BaseException as exc:  # noqa: BLE001 (reported to the test below)
                errors.append(exc)

        return target

    threads = [threading.Thread(target=wrap(fn)) for fn in fns]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]


def closed_loop(ctrl, n_ticks, horizon):
    """A deterministic closed loop on a toy plant; returns every applied input (bytes)."""
    y = np.zeros(2)
    ref = np.empty((horizon, 2))
    out = []
    for k in range(n_ticks):
        ref[:, 0] = 0.2 * np.sin(1e-3 * (k + 1 + np.arange(horizon)))
        ref[:, 1] = 0.1
        u = ctrl.tick(y, ref)
        y = 0.95 * y + 0.05 * u + 1e-3 * np.array([np.sin(k), np.cos(k)])
        out.append(u.tobytes())
    return out


# ---------------------------------------------------------------- sharing


def test_reading_nampc_settings_while_another_thread_solves():
    # used to raise "RuntimeError: Already mutably borrowed"
    horizon = 1500
    nampc = _core.Nampc(_core.NarmaxSystem(structures()), horizon=horizon, gn_iterations=3)
    h = np.zeros((3, 2))
    ref = np.full((horizon, 2), 0.1)
    done = threading.Event()
    reads = []

    def solver():
        try:
            for _ in range(5):
                nampc.solve(TH, h, h, h, ref)
        finally:
            done.set()

    def reader():
        while not done.is_set():
            reads.append((nampc.horizon, nampc.moves, nampc.q, nampc.gn_iterations))

    run_threads([solver, reader])
    assert reads and all(r == (horizon, 3, [1.0, 1.0], 3) for r in reads)


def test_reading_a_controller_while_another_thread_ticks():
    ctrl = controller(horizon=400, decimation=1)
    done = threading.Event()
    seen = []

    def ticker():
        try:
            closed_loop(ctrl, 60, 400)
        finally:
            done.set()

    def reader():
        while not done.is_set():
            seen.append((ctrl.counter, ctrl.horizon, len(ctrl.thetas), ctrl.held_input.shape))

    run_threads([ticker, reader])
    assert seen and ctrl.counter == 60
    counters = [s[0] for s in seen]
    assert counters == sorted(counters)  # each read sees a whole tick, never a partial one


@pytest.mark.parametrize("horizon", [30, 400])  # 400: control steps run without the GIL
def test_threads_with_their_own_controllers_match_serial_runs(horizon):
    n_ticks = 120
    serial = closed_loop(controller(horizon=horizon), n_ticks, horizon)
    results = {}

    def job(i):
        def fn():
            results[i] = closed_loop(controller(horizon=horizon), n_ticks, horizon)

        return fn

    run_threads([job(i) for i in range(4)])
    for i in range(4):
        assert results[i] == serial


def test_a_shared_controller_serialises_ticks():
    # every tick gets the same input, so any interleaving equals 2n serial ticks
    horizon, n = 200, 50
    ref = np.full((horizon, 2), 0.1)
    y = np.array([0.01, -0.02])

    def run(ctrl, count):
        for _ in range(count):
            ctrl.tick(y, ref)

    shared = controller(horizon=horizon, decimation=1)
    run_threads([lambda: run(shared, n), lambda: run(shared, n)])
    alone = controller(horizon=horizon, decimation=1)
    run(alone, 2 * n)
    assert shared.counter == alone.counter == 2 * n
    assert shared.held_input.tobytes() == alone.held_input.tobytes()
    for a, b in zip(shared.thetas, alone.thetas):
        assert a.tobytes() == b.tobytes()


def test_a_shared_nampc_gives_serial_results():
    horizon = 300
    nampc = _core.Nampc(_core.NarmaxSystem(structures()), horizon=horizon, u_max=1.0, u_min=-1.0)
    rng = np.random.default_rng(1)
    cases = [
        (rng.normal(size=(3, 2)) * 0.1, np.zeros((3, 2)), rng.normal(size=(horizon, 2)))
        for _ in range(6)
    ]
    want = [nampc.solve(TH, y, u, np.zeros((3, 2)), r).du.tobytes() for y, u, r in cases]
    got: dict[int, list[bytes]] = {}

    def job(i):
        def fn():
            got[i] = [nampc.solve(TH, y, u, np.zeros((3, 2)), r).du.tobytes() for y, u, r in cases]

        return fn

    run_threads([job(i) for i in range(3)])
    assert all(got[i] == want for i in range(3))


def test_a_shared_rls_counts_every_update():
    r = _core.Rls(200, forgetting=1.0)  # n^2 = 40000: updates run without the GIL
    phi = np.linspace(-1.0, 1.0, 200)

    def run():
        for _ in range(40):
            r.update(phi, 0.5)

    run_threads([run, run, run])
    alone = _core.Rls(200, forgetting=1.0)
    for _ in range(120):
        alone.update(phi, 0.5)
    assert r.n_updates == 120
    assert r.theta.tobytes() == alone.theta.tobytes()


# ---------------------------------------------------------------- the GIL


class Counter:
    """A Python thread that counts and time-stamps its progress."""

    def __init__(self) -> None:
        self.stamps: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        clock, stamps, stop = time.perf_counter, self.stamps, self._stop
        while not stop.is_set():
            for _ in range(200):
                pass
            stamps.append(clock())

    def __enter__(self) -> Self:
        self._thread.start()
        time.sleep(0.05)  # let it start
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def between(self, t0: float, t1: float) -> int:
        return sum(t0 < s < t1 for s in list(self.stamps))


def progress_during(call) -> tuple[int, float]:
    """Progress stamps of a counting thread strictly inside one call (20 ms margins), and the
    call's duration. While a call holds the GIL, the other thread cannot run any Python code,
    so it leaves no stamp there; margins skip a switch interval (5 ms) at either end."""
    with Counter() as counter:
        t0 = time.perf_counter()
        call()
        t1 = time.perf_counter()
        time.sleep(0.01)
    return counter.between(t0 + 0.02, t1 - 0.02), t1 - t0


def long_calls(scale: int = 1):
    """The long calls, each about 0.15 s here at ``scale`` 1 (``scale`` multiplies the work)."""
    rng = np.random.default_rng(0)
    n = 60_000 * scale
    y, u = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    paper = S.paper(0, ny=3, nu=3)
    system = _core.NarmaxSystem([S.paper(0, ny=3, nu=3), S.paper(1, ny=3, nu=3)])
    phi, target = paper.regressor_matrix(y, u)
    horizon, gn = 5000, 150 * scale
    nampc = _core.Nampc(_core.NarmaxSystem(structures()), horizon=horizon, gn_iterations=gn)
    h = np.zeros((3, 2))
    ref = np.full((horizon, 2), 0.1)
    ctrl = controller(horizon=horizon, gn_iterations=gn, decimation=1)
    return {
        "NarmaxStructure.regressor_matrix": lambda: paper.regressor_matrix(y, u),
        "NarmaxSystem.regressor_matrix": lambda: system.regressor_matrix(y, u),
        "batch_least_squares": lambda: _core.batch_least_squares(phi, target, ridge=1e-6),
        "Nampc.solve": lambda: nampc.solve(TH, h, h, h, ref),
        "NampcKernel.tick": lambda: ctrl.tick(np.zeros(2), ref),
    }


@pytest.fixture(scope="module")
def calls():
    return long_calls()


@pytest.mark.parametrize(
    "name",
    [
        "NarmaxStructure.regressor_matrix",
        "NarmaxSystem.regressor_matrix",
        "batch_least_squares",
        "Nampc.solve",
        "NampcKernel.tick",
    ],
)
def test_long_calls_let_other_threads_run(calls, name):
    stamps, duration = progress_during(calls[name])
    # on a fast machine, a larger case: the call must outlast the two 20 ms margins
    scale = 1
    while duration <= 0.06 and scale < 16:
        scale *= 2
        stamps, duration = progress_during(long_calls(scale)[name])
    assert duration > 0.06, f"{name} took only {duration * 1e3:.0f} ms: make the test case larger"
    assert stamps > 0, f"another Python thread made no progress during {name} ({duration:.2f} s)"
