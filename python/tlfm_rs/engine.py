"""Job execution on Dask distributed, shared by ``tlfm-rs sweep`` and ``tlfm-rs paper``.

A *task* is a key, a top-level function, a plain-data specification and an optional
*model specification*.  Workers build everything from the specifications (no live controller
or plant object is shipped): ``fn(spec, model)`` where ``model`` is the identified model built
from the model specification by :func:`tlfm_rs.provider.identify`.  Each distinct model
specification is identified once per execution, as a Dask task of its own whose result the job
tasks take as an argument: Dask keeps it in worker memory under its key and moves it to the
workers that need it (nothing is identified twice).

By default a :class:`distributed.LocalCluster` with one single-threaded worker process per core
runs the tasks; ``scheduler="tcp://host:port"`` uses an existing cluster instead (its workers
must be able to import ``tlfm_rs``).  ``workers=0`` runs everything in this process, in order,
without Dask (the reference the tests compare the cluster against).

A task whose function raises does not stop the execution: the error is handed to the callback
instead of a result.  A task on a worker that dies is re-run elsewhere by the scheduler (up to
``distributed.scheduler.allowed-failures`` times, 3 by default, then reported as an error);
results are delivered to the callback exactly once per key.

On a cluster, tasks that share their function and model specification are sent to the workers
in *batches*: one Dask task runs several of them in turn and returns their results together
(:data:`MAX_BATCH` at most, and at least :data:`BATCHES_PER_THREAD` batches per worker thread,
so that the workers stay balanced).  A Dask task costs several milliseconds of scheduler,
client and worker CPU; a batch pays it once.  Results arrive when their batch finishes: a
worker that dies loses (and the scheduler re-runs) its whole batch, and an execution that is
itself killed loses the results of the batches in flight, at most one per worker thread.
By default (``batch=1``, what ``tlfm-rs paper`` and ``compare`` use: their runs take seconds
each) every task is a Dask task of its own; sweeps batch automatically (``batch=None``).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Callable

__all__ = [
    "BATCHES_PER_THREAD",
    "MAX_BATCH",
    "QUIET_CLUSTER",
    "Task",
    "TaskError",
    "auto_batch",
    "execute",
    "local_cluster",
    "model_key",
    "stable_hash",
    "work_cpu_seconds",
]


def stable_hash(obj: Any, length: int = 16) -> str:
    """Hex digest of ``obj``'s canonical JSON (sorted keys, ``repr`` of floats).

    Stable across processes, machines and Python versions for plain data (dict, list, tuple,
    str, int, float, bool, None, numpy scalars and arrays, and objects with a ``to_dict()``
    such as :class:`tlfm_rs.Sensors`).
    """
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:length]


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    to_dict = getattr(obj, "to_dict", None)  # e.g. tlfm_rs.Sensors
    if callable(to_dict):
        return {"__type__": type(obj).__name__, **to_dict()}
    raise TypeError(f"not plain data: {type(obj).__name__}")


def model_key(model_spec: dict[str, Any]) -> str:
    """Dask key of the identification task of ``model_spec``."""
    return "model-" + stable_hash(model_spec)


@dataclass(frozen=True)
class Task:
    """One unit of work.

    Attributes
    ----------
    key : str
        Unique key (the Dask key of the task).
    fn : callable
        Top-level function ``fn(spec, model) -> result`` (importable on the workers).
    spec : dict
        Plain data the function builds its run from.
    model_spec : dict or None
        Keywords of :func:`tlfm_rs.provider.identify` (``payload_hint``, ``seed``, ``dt``,
        ``sensors`` and the controller's identification settings), or None for a task that
        needs no model.
    """

    key: str
    fn: Callable[[dict[str, Any], Any], Any]
    spec: dict[str, Any]
    model_spec: dict[str, Any] | None = None


@dataclass
class TaskError:
    """What the callback receives for a task that raised (or whose worker kept dying)."""

    key: str
    error: str
    traceback: str = ""
    wall_s: float = 0.0
    exception: BaseException | None = None


_WORK_CPU = [0.0]


def work_cpu_seconds() -> float:
    """CPU seconds this process has spent inside task functions and identifications (the
    work itself, measured per thread), so that a benchmark can tell the engine's own cost
    from the work's: everything else the processes of an execution spend is the engine's."""
    return _WORK_CPU[0]


def _identify(model_spec: Any) -> Any:
    """Identification task: the shared model of ``model_spec`` (None if no provider)."""
    from tlfm_rs.provider import identify

    if isinstance(model_spec, _Leaf):
        model_spec = model_spec.value
    cpu = time.thread_time()
    try:
        return identify(**model_spec)
    finally:
        _WORK_CPU[0] += time.thread_time() - cpu


class _Leaf:
    """A task argument Dask passes as is: it does not walk into it looking for keys and
    futures (it does so through every nested dict and list, about 1 ms per job spec)."""

    __slots__ = ("value",)

    def __init__(self, value: Any) -> None:
        self.value = value

    def __reduce__(self) -> tuple[Any, tuple[Any]]:
        return (_Leaf, (self.value,))


def _call(fn: Callable[..., Any], spec: Any, model: Any, key: str) -> Any:
    """Run one task on a worker; exceptions become a :class:`TaskError`."""
    start = time.perf_counter()
    try:
        # the model is shared by every task of this worker: each run adapts its own copy
        own = None if model is None else copy.deepcopy(model)
        cpu = time.thread_time()
        try:
            return fn(spec, own)
        finally:
            _WORK_CPU[0] += time.thread_time() - cpu
    except Exception as exc:  # noqa: BLE001 - recorded, the execution goes on
        return TaskError(key=key, error=f"{type(exc).__name__}: {exc}",
                         traceback=traceback.format_exc(limit=8),
                         wall_s=time.perf_counter() - start, exception=_portable(exc))


def _call_batch(fn: Callable[..., Any], items: Any, model: Any) -> list[Any]:
    """Run a batch of tasks on a worker, in turn: ``items`` is a :class:`_Leaf` of
    ``[(key, spec), ...]``; returns their results (or :class:`TaskError`) in that order."""
    if isinstance(items, _Leaf):
        items = items.value
    return [_call(fn, spec, model, key) for key, spec in items]


#: Most tasks one Dask task runs (see :func:`auto_batch`).
MAX_BATCH = 8
#: Fewest batches per worker thread the automatic batch size leaves (see :func:`auto_batch`).
BATCHES_PER_THREAD = 6


def auto_batch(n_tasks: int, threads: int) -> int:
    """The batch size :func:`execute` uses on a cluster by default.

    The largest size up to :data:`MAX_BATCH` that still leaves at least
    :data:`BATCHES_PER_THREAD` batches per worker thread (at least 1): 40 tasks on 2 threads
    run in batches of 3, on 1 thread in batches of 6; 8 tasks on 2 threads one by one.

    Parameters
    ----------
    n_tasks : int
        Tasks to run.
    threads : int
        Worker threads of the cluster.
    """
    return max(1, min(MAX_BATCH, int(n_tasks) // (BATCHES_PER_THREAD * max(int(threads), 1))))


def _batches(tasks: Sequence[Task], task_models: Sequence[str | None],
             size: int) -> list[list[int]]:
    """Indices of ``tasks`` in batches of at most ``size``: tasks that share their function
    and model key together, each such group cut into as few batches of near-equal length as
    ``size`` allows; batches in the order of their first task."""
    groups: dict[tuple[int, str | None], list[int]] = {}
    for i, (task, mk) in enumerate(zip(tasks, task_models)):
        groups.setdefault((id(task.fn), mk), []).append(i)
    out: list[list[int]] = []
    for idx in groups.values():
        n = -(-len(idx) // max(size, 1))
        q, r = divmod(len(idx), n)
        start = 0
        for j in range(n):
            stop = start + q + (j < r)
            out.append(idx[start:stop])
            start = stop
    out.sort(key=lambda b: b[0])
    return out


def _portable(exc: BaseException) -> BaseException | None:
    """``exc`` if it survives pickling (to travel back from a worker), else None."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - any failure: keep only the message
        return None
    exc.__traceback__ = None
    return exc


def _progress_bar(total: int, enabled: bool, desc: str) -> Any:
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is part of the sweep extra
        return None
    return tqdm(total=total, desc=desc, unit="run", file=sys.stderr, dynamic_ncols=True,
                smoothing=0.1)


def _worker_env() -> dict[str, str]:
    """One BLAS thread per worker process (the processes already use every core)."""
    env = {}
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[name] = os.environ.get(name, "1")
    return env


#: Dask settings of the engine's own LocalCluster.  The defaults sample every worker's stack
#: every 10 ms (statistical profiler), check each event loop every 20 ms, the memory every
#: 100 ms and the system every 500 ms (with GIL polling): 3.5-4.3 % of a core per idle
#: 1-worker cluster on the 2-core machine of docs/sweep.md, 0.7-1.0 % with these settings, and the
#: profiler's sampling takes the GIL from the running job.  Nothing here changes what a job
#: computes; a cluster given by address or client keeps its own settings.
QUIET_CLUSTER = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.system-monitor.gil.enabled": False,
}


def local_cluster(workers: int | None = None) -> Any:
    """The engine's default cluster: a :class:`distributed.LocalCluster` of ``workers``
    single-threaded worker processes (default: the cores) on 127.0.0.1, one BLAS thread each,
    with the quieter monitoring of :data:`QUIET_CLUSTER`."""
    import dask
    from distributed import LocalCluster

    n = (os.cpu_count() or 1) if workers is None else int(workers)
    with dask.config.set(QUIET_CLUSTER):  # the nannies hand this config to their workers
        return LocalCluster(n_workers=max(n, 1), threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=":0", env=_worker_env())


def has_dask() -> bool:
    """Whether Dask distributed (the ``sweep`` extra) is installed: without it, jobs run in
    this process only."""
    import importlib.util

    return importlib.util.find_spec("distributed") is not None


def _make_client(workers: int | None, scheduler: str | None) -> tuple[Any, Any]:
    """(client, cluster-or-None) for an address or a new LocalCluster."""
    if not has_dask():
        from tlfm_rs.errors import OptionalDependencyError

        raise OptionalDependencyError(
            "running jobs on worker processes needs Dask distributed: pip install "
            "'tlfm-rs[sweep]' (or run them in this process: --jobs 1, workers=0)")
    from distributed import Client

    if scheduler:
        return Client(scheduler), None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def execute(
    tasks: Sequence[Task],
    on_result: Callable[[Task, Any], None],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    progress: bool = True,
    desc: str = "runs",
    retries: int = 2,
    batch: int | None = 1,
) -> dict[str, Any]:
    """Run ``tasks`` and call ``on_result(task, result)`` once per task as each finishes.

    Parameters
    ----------
    tasks : sequence of Task
        Keys must be unique.
    on_result : callable
        Called in this process, in completion order, with the task's return value or a
        :class:`TaskError`.
    workers : int, optional
        Worker processes of the LocalCluster (default: the number of cores); ``0`` runs the
        tasks in this process, in order, without Dask.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); ``workers`` is then
        ignored.
    client : distributed.Client, optional
        An existing client (takes precedence over ``scheduler`` and ``workers``).
    progress : bool
        Show a progress bar (jobs done, rate and ETA) on stderr.
    desc : str
        Label of the progress bar.
    retries : int
        Dask retries of a task that fails outside the job function (the job function's own
        exceptions are recorded, not retried).
    batch : int or None
        Tasks per Dask task on a cluster (default 1: one Dask task per task; None:
        :func:`auto_batch` of the number of tasks and the cluster's worker threads, what
        :func:`tlfm_rs.sweep.run_sweep` uses).  Ignored in this process.

    Returns
    -------
    dict
        ``{"tasks": n, "models": distinct model specifications, "errors": n,
        "wall_s": s, "workers": n, "batch": tasks per Dask task (0 in this process),
        "batches": Dask tasks that ran the tasks}``.
    """
    from tlfm_rs._validate import integer
    from tlfm_rs.errors import SettingError

    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise SettingError("task keys must be unique")
    if batch is not None:
        batch = integer(batch, "batch", 1)
    start = time.perf_counter()
    bar = _progress_bar(len(tasks), progress and len(tasks) > 0, desc)
    errors = 0
    size, n_batches = 0, 0
    # one hash per task: the model key of each task, and the distinct model specifications
    task_models = [model_key(t.model_spec) if t.model_spec else None for t in tasks]
    model_specs = {mk: t.model_spec for mk, t in zip(task_models, tasks)
                   if mk is not None and t.model_spec is not None}

    def deliver(task: Task, result: Any) -> None:
        nonlocal errors
        errors += isinstance(result, TaskError)
        on_result(task, result)
        if bar is not None:
            bar.update(1)

    try:
        if not tasks:
            n_workers = 0
        elif client is None and scheduler is None and workers == 0:
            n_workers = 0
            cache: dict[str, Any] = {}
            for task, mk in zip(tasks, task_models):
                model = None
                if mk is not None:
                    if mk not in cache:
                        cache[mk] = _identify(task.model_spec)
                    model = cache[mk]
                deliver(task, _call(task.fn, task.spec, model, task.key))
        else:
            own = client is None
            cluster = None
            if own:
                client, cluster = _make_client(workers, scheduler)
            try:
                info = client.scheduler_info().get("workers", {})
                threads = sum(int(w.get("nthreads", 1)) for w in info.values()) or 1
                size = auto_batch(len(tasks), threads) if batch is None else batch
                n_workers, n_batches = _run_on(client, tasks, task_models, model_specs,
                                               deliver, retries, size)
            finally:
                if own:
                    client.close()
                    if cluster is not None:
                        cluster.close()
    finally:
        if bar is not None:
            bar.close()
    return {"tasks": len(tasks), "models": len(model_specs), "errors": errors,
            "wall_s": time.perf_counter() - start, "workers": n_workers, "batch": size,
            "batches": n_batches}


def _run_on(client: Any, tasks: Sequence[Task], task_models: Sequence[str | None],
            model_specs: dict[str, dict[str, Any]], deliver: Callable[[Task, Any], None],
            retries: int, size: int) -> tuple[int, int]:
    """Run ``tasks`` on ``client``'s cluster in batches of ``size``; (workers, batches)."""
    from distributed import as_completed

    models = {mk: client.submit(_identify, _Leaf(spec), key=mk, pure=False, retries=retries)
              for mk, spec in model_specs.items()}
    futures = {}
    batches = _batches(tasks, task_models, size)
    for idx in batches:
        first = tasks[idx[0]]
        mk = task_models[idx[0]]
        model = None if mk is None else models[mk]
        # a lone task keeps its own key; a batch is keyed by its tasks' keys
        key = first.key if len(idx) == 1 else "batch-" + stable_hash([tasks[i].key for i in idx])
        fut = client.submit(_call_batch, first.fn,
                            _Leaf([(tasks[i].key, tasks[i].spec) for i in idx]), model,
                            key=key, pure=False, retries=retries)
        futures[fut.key] = (fut, [tasks[i] for i in idx])
    # results are gathered in the background as the batches finish (no round trip per batch)
    for fut, result in as_completed([f for f, _ in futures.values()], with_results=True,
                                    raise_errors=False):
        _, members = futures[fut.key]
        if fut.status != "finished":  # e.g. KilledWorker, a model that raised
            # an error comes as (type, exception, traceback), a cancellation as the exception
            exc = result[1] if fut.status == "error" else result
            results = [TaskError(key=t.key, error=f"{type(exc).__name__}: {exc}")
                       for t in members]
        else:
            results = result
        for task, res in zip(members, results):  # as_completed yields each future once
            deliver(task, res)
        fut.release()
    return len(client.scheduler_info().get("workers", {})), len(batches)
