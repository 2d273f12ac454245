"""Throughput of the sweep engine: a 40-job sweep on 1 and 2 Dask workers vs a plain loop.

The 40 jobs are 2 s runs: 4 controllers (pd, nampc, stc, nac) x 2 payloads (0.157, 0.457 kg)
x 5 move times (1.0-2.0 s), noise-free, seed 0, so they share 4 identified models (the
default model and NAMPC's own 20 ms model, per payload).  Three ways to run them, each timed
from the job list to the last row:

* ``loop``: the plain in-process loop a user would write (identify each model once, then
  build the controller, run the scenario and take the metrics, job after job; no storage).
  The identification cache of :func:`tlfm_rs.identification.identify_model` is cleared
  before every repeat, so every repeat identifies its models, as every fresh cluster does;
* ``1 worker`` / ``2 workers``: :func:`tlfm_rs.sweep.run_sweep` on an already started
  :func:`tlfm_rs.engine.local_cluster` of that many single-threaded worker processes
  (identification tasks, batched job tasks, stored rows, compaction; ``--batch`` sets the
  jobs per Dask task, default the engine's automatic size: 6 on 1 worker, 3 on 2).  The
  cluster's start-up is timed separately, and so is the workers' first import of the sweep
  and the controller modules (the bench's own process has imported them before its loop:
  expanding the grid resolves every controller's factory), so that both sides start alike.

Run it with one BLAS thread (``OMP_NUM_THREADS=1``, as the engine's workers have) so that the
loop and the workers do the same work.

How the engine's overhead is measured.  The figure the target is about is the engine's *own
CPU per job*: all CPU seconds the sweep's processes spend from the job list to the last
stored row (this process, which holds the scheduler, the client and the row log, plus every
worker and nanny process, from ``psutil``), minus the CPU seconds the workers spent inside
the job functions and identifications (each measured with ``time.thread_time`` around the
call on the worker, :func:`tlfm_rs.engine.work_cpu_seconds`), divided by the 40 jobs.  What
is left is Dask's scheduling, serialisation and transfers, its periodic work (heartbeats,
monitors) during the sweep, the row log and the compaction into ``results.parquet``.  It is
compared with the loop's CPU per job (its whole CPU time / 40, identifications included: the
same work, done once).  Because it is a difference of CPU times of the same sweep, other
processes on the machine change it only through the sweep's wall time (the periodic work
grows with it), not through the work's own noise; the load average is printed with it.

Also reported, medians of ``--repeats`` repetitions: runs per second of each, the 2-worker /
1-worker throughput ratio, and the wall and CPU forms ``(T_1worker - T_loop) / 40`` as a
fraction of the loop's mean job time.  Those compare two runs at different moments, so on a
shared machine they carry the load's noise (often more than the overhead itself).  With more
runnable processes than cores, two workers do not get two cores, and the wall-time ratio
measures the machine's load more than the engine.  Printed beside it, labelled as a model:
the ratio of the busiest worker process's CPU seconds (1 worker / 2 workers), which is what
the wall-time ratio would be if each worker had a core to itself (it leaves out waits, e.g.
for a model the other worker identifies, and the client process's CPU, a few % of the work).

Run::

    OMP_NUM_THREADS=1 PYTHONPATH=$PWD/python nice python benches/sweep_bench.py --repeats 3

``--marginal`` instead measures the engine's own CPU per job at the margin (sweeps of 20 and
80 short jobs on one warm cluster), without the per-sweep costs.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

CONTROLLERS = ("pd", "nampc", "stc", "nac")


def _jobs():
    from tlfm_rs.sweep import Grid

    grid = Grid.from_axes(controllers=",".join(CONTROLLERS), payload="0.157,0.457",
                          td="1.0:2.0:5", duration="2")
    return grid.jobs()


def run_loop(jobs) -> tuple[float, float]:
    """The plain loop: one identification per model spec, then every job in turn.

    Returns (wall s, CPU s of this process)."""
    from tlfm_rs.engine import model_key
    from tlfm_rs.identification.fit import _identify_cached
    from tlfm_rs.provider import identify
    from tlfm_rs.sweep import run_job

    _identify_cached.cache_clear()  # like a fresh worker: identify every model again
    start, cpu = time.perf_counter(), time.process_time()
    models = {}
    rows = []
    for job in jobs:
        mk = model_key(job.model_spec)
        if mk not in models:
            models[mk] = identify(**job.model_spec)
        rows.append(run_job(job.spec, copy.deepcopy(models[mk])))
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    assert len(rows) == len(jobs)
    return elapsed, cpu


def _cpu_of_children() -> dict[int, float]:
    import psutil  # a dependency of distributed

    out = {}
    for p in psutil.Process().children(recursive=True):
        try:
            t = p.cpu_times()
        except psutil.Error:  # pragma: no cover - a process that just ended
            continue
        out[p.pid] = t.user + t.system
    return out


def _warm_worker() -> float:
    """What the bench's own process did before its loop: import the sweep and resolve every
    controller's factory (imports its module).  Returns the CPU seconds it took."""
    start = time.process_time()
    from tlfm_rs.sweep import controller_defaults

    for name in CONTROLLERS:
        controller_defaults(name)
    return time.process_time() - start


def _work_cpu(client) -> float:
    from tlfm_rs.engine import work_cpu_seconds

    return sum(client.run(work_cpu_seconds).values())


def run_engine(jobs, client, batch=None) -> dict:
    """One sweep on ``client``'s cluster.

    Returns ``wall`` (s), ``cpu`` (CPU s of this process and its children), ``work`` (CPU s
    the workers spent inside the jobs and identifications), ``client_cpu`` (CPU s of this
    process: scheduler, client, nannies, row log), ``worker_cpu`` (CPU s of each worker
    process) and ``batches`` (Dask tasks of the jobs)."""
    from tlfm_rs.sweep import run_sweep

    out = Path(tempfile.mkdtemp(prefix="sweep-bench-"))
    workers = set(client.run(os.getpid).values())
    try:
        work = _work_cpu(client)
        before, cpu = _cpu_of_children(), time.process_time()
        start = time.perf_counter()
        stats = run_sweep(jobs, out, client=client, progress=False, batch=batch)
        elapsed = time.perf_counter() - start
        own = time.process_time() - cpu
        after = _cpu_of_children()
        delta = {pid: after[pid] - before.get(pid, 0.0) for pid in after}
        work = _work_cpu(client) - work
        assert stats["ran"] == len(jobs) and stats["errors"] == 0, stats
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return {"wall": elapsed, "cpu": own + sum(delta.values()), "work": work,
            "client_cpu": own, "worker_cpu": [v for k, v in delta.items() if k in workers],
            "batches": stats["batches"]}


def marginal(repeats: int, batch=None) -> None:
    """The engine's own CPU per job at the margin, apart from per-sweep costs: sweeps of 20
    and of 80 short jobs (0.2 s PD runs, one shared model, already identified) on one warm
    1-worker cluster, alternately; (min own CPU of 80 - min of 20) / 60 jobs.  Both sweeps
    run in batches of the same size (``batch``, default the engine's largest, ``MAX_BATCH``):
    the automatic size grows with the sweep, and the difference would mix two sizes."""
    from distributed import Client
    from tlfm_rs.engine import MAX_BATCH, local_cluster
    from tlfm_rs.sweep import Grid, run_sweep

    batch = MAX_BATCH if batch is None else batch
    cluster = local_cluster(1)
    client = Client(cluster)
    client.wait_for_workers(1)
    try:
        client.run(_warm_worker)
        warm = Path(tempfile.mkdtemp(prefix="sweep-bench-"))
        run_sweep(Grid.from_axes(controllers="pd", duration="0.2", td="0.5"), warm,
                  client=client, progress=False, batch=batch)  # identifies the shared model
        shutil.rmtree(warm, ignore_errors=True)
        own: dict[int, list[float]] = {20: [], 80: []}
        for _ in range(repeats):
            for n, values in own.items():
                jobs = Grid.from_axes(controllers="pd", duration="0.2",
                                      td=f"0.5:1.5:{n}").jobs()
                r = run_engine(jobs, client, batch)
                values.append(r["cpu"] - r["work"])
        per_job = (min(own[80]) - min(own[20])) / 60
        print(f"engine's own CPU at the margin: {per_job * 1e3:.1f} ms per job "
              f"(sweeps of 20 and 80 short jobs, {repeats} repeats, min of each; own CPU "
              f"20 jobs {min(own[20]):.2f} s, 80 jobs {min(own[80]):.2f} s; load average "
              f"{os.getloadavg()[0]:.1f}; batches of {batch})")
    finally:
        client.close()
        cluster.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    parser.add_argument("--marginal", action="store_true",
                        help="only the engine's own CPU per job at the margin (see marginal())")
    parser.add_argument("--batch", type=int, default=None,
                        help="jobs per Dask task (default: the engine's automatic size)")
    args = parser.parse_args()
    if args.marginal:
        marginal(args.repeats, args.batch)
        return

    from distributed import Client
    from tlfm_rs.engine import local_cluster

    jobs = _jobs()
    n = len(jobs)
    labels = ("loop", "1 worker", "2 workers")
    times: dict[str, list[float]] = {k: [] for k in labels}
    cpus: dict[str, list[float]] = {k: [] for k in labels}
    own: dict[str, list[float]] = {"1 worker": [], "2 workers": []}
    startup: dict[str, list[float]] = {"1 worker": [], "2 workers": []}
    warmup: dict[str, list[float]] = {"1 worker": [], "2 workers": []}
    batches: dict[str, int] = {}
    client_cpu: dict[str, list[float]] = {"1 worker": [], "2 workers": []}
    worker_cpu: dict[str, list[list[float]]] = {"1 worker": [], "2 workers": []}
    loads: list[float] = []
    load_before = os.getloadavg()
    for rep in range(args.repeats):
        wall, cpu = run_loop(jobs)
        times["loop"].append(wall)
        cpus["loop"].append(cpu)
        for label, workers in (("1 worker", 1), ("2 workers", 2)):
            t0 = time.perf_counter()
            cluster = local_cluster(workers)
            client = Client(cluster)
            client.wait_for_workers(workers)
            startup[label].append(time.perf_counter() - t0)
            # like the loop's process: the sweep imported, every controller module loaded
            warmup[label].append(sum(client.run(_warm_worker).values()))
            try:
                r = run_engine(jobs, client, args.batch)
            finally:
                client.close()
                cluster.close()
            batches[label] = r["batches"]
            times[label].append(r["wall"])
            cpus[label].append(r["cpu"])
            own[label].append(r["cpu"] - r["work"])
            client_cpu[label].append(r["client_cpu"])
            worker_cpu[label].append(r["worker_cpu"])
        print(f"repeat {rep + 1}: "
              + ", ".join(f"{k} {times[k][-1]:.1f} s ({cpus[k][-1]:.1f} s CPU)" for k in labels)
              + f"; load {os.getloadavg()[0]:.1f}", flush=True)
        loads.append(os.getloadavg()[0])
    load_after = os.getloadavg()

    med = {k: statistics.median(v) for k, v in times.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpus.items()}
    rate = {k: n / v for k, v in med.items()}
    per_job = med["loop"] / n
    per_job_cpu = med_cpu["loop"] / n
    overhead = (med["1 worker"] - med["loop"]) / n
    overhead_cpu = (med_cpu["1 worker"] - med_cpu["loop"]) / n
    own_cpu = {k: statistics.median(v) / n for k, v in own.items()}
    # a model, not a measurement: the wall time each sweep would take if its processes had the
    # cores to themselves, the CPU time of its busiest worker process (the client process's
    # CPU, the scheduler's, is small and runs beside it); the median of the repeats' ratios
    cpu_bound = statistics.median(max(w1) / max(w2) for w1, w2 in
                                  zip(worker_cpu["1 worker"], worker_cpu["2 workers"]))
    result = {
        "machine": f"{platform.machine()} {platform.system()}, {os.cpu_count()} cores, shared",
        "load_average_before": load_before,
        "load_average_after": load_after,
        "load_average_1min_after_each_repeat": loads,
        "batch": args.batch,
        "dask_tasks_of_the_jobs": batches,
        "jobs": n,
        "repeats": args.repeats,
        "median_s": med,
        "all_s": times,
        "median_cpu_s": med_cpu,
        "all_cpu_s": cpus,
        "runs_per_s": rate,
        "speedup_2_vs_1_workers": rate["2 workers"] / rate["1 worker"],
        "speedup_2_workers_vs_loop": rate["2 workers"] / rate["loop"],
        "loop_job_s": per_job,
        "engine_overhead_per_job_s": overhead,
        "engine_overhead_fraction": overhead / per_job,
        "loop_job_cpu_s": per_job_cpu,
        "engine_overhead_per_job_cpu_s": overhead_cpu,
        "engine_overhead_cpu_fraction": overhead_cpu / per_job_cpu,
        "engine_own_cpu_per_job_s": own_cpu,
        "engine_own_cpu_fraction": {k: v / per_job_cpu for k, v in own_cpu.items()},
        "all_engine_own_cpu_s": own,
        "all_client_process_cpu_s": client_cpu,
        "all_worker_process_cpu_s": worker_cpu,
        "cpu_bound_speedup_2_vs_1_workers": cpu_bound,
        "cluster_startup_s": {k: statistics.median(v) for k, v in startup.items()},
        "worker_warmup_cpu_s": {k: statistics.median(v) for k, v in warmup.items()},
    }
    print(f"{n} jobs of 2 s runs, medians of {args.repeats} repeats "
          f"(load average {load_before[0]:.1f} before, {load_after[0]:.1f} after; "
          f"Dask tasks of the jobs: "
          + ", ".join(f"{k} {v}" for k, v in batches.items()) + ")")
    for k in labels:
        print(f"  {k:<10} {med[k]:7.1f} s  {rate[k]:.3f} runs/s  {med_cpu[k]:7.1f} s CPU")
    print(f"  2 workers / 1 worker throughput: {result['speedup_2_vs_1_workers']:.2f}x")
    print(f"  2 workers / 1 worker from CPU times (the busiest worker process's CPU; what the "
          f"ratio would be with a core per worker): {cpu_bound:.2f}x; worker processes' CPU "
          + "; ".join(f"{k} " + " / ".join(f"{c:.1f}" for c in worker_cpu[k][-1]) + " s"
                      for k in worker_cpu) + " (last repeat)")
    print(f"  engine overhead per job, wall: {overhead * 1e3:.0f} ms = "
          f"{100 * result['engine_overhead_fraction']:.1f} % of the loop's "
          f"{per_job:.3f} s per job")
    print(f"  engine overhead per job, CPU:  {overhead_cpu * 1e3:.0f} ms = "
          f"{100 * result['engine_overhead_cpu_fraction']:.1f} % of the loop's "
          f"{per_job_cpu:.3f} s CPU per job")
    for k, v in own_cpu.items():
        print(f"  engine's own CPU per job, {k}: {v * 1e3:.1f} ms = "
              f"{100 * v / per_job_cpu:.1f} % of the loop's CPU per job "
              "(all CPU of the sweep minus the workers' CPU inside jobs and identifications; "
              f"of it the client process {statistics.median(client_cpu[k]) / n * 1e3:.1f} ms)")
    print("  cluster start-up: " + ", ".join(f"{k} {v:.1f} s"
                                             for k, v in result["cluster_startup_s"].items())
          + "; then importing the sweep and the controller modules on the workers (not timed "
          "above; the loop's process had done it before its loop): "
          + ", ".join(f"{k} {v:.2f} s CPU" for k, v in result["worker_warmup_cpu_s"].items()))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
