"""Throughput of the sweep engine: a 40-job sweep on 1 and 2 Dask workers vs a plain loop.

The 40 jobs are 2 s runs: 4 controllers (pd, nampc, stc, nac) x 2 payloads (0.157, 0.457 kg)
x 5 move times (1.0-2.0 s), noise-free, seed 0, so they share 2 identified models (one per
payload).  Three ways to run them, each timed from the job list to the last row:

* ``loop``: the plain in-process loop a user would write (identify each model once, then
  build the controller, run the scenario and take the metrics, job after job; no storage);
* ``1 worker`` / ``2 workers``: :func:`tlfm_rs.sweep.run_sweep` on an already started
  :func:`tlfm_rs.engine.local_cluster` of that many single-threaded worker processes
  (identification tasks, job tasks, one Parquet row per job, compaction).  The cluster's
  start-up is timed separately.

Run it with one BLAS thread (``OMP_NUM_THREADS=1``, as the engine's workers have) so that the
loop and the workers do the same work.

Reported: runs per second of each (median of ``--repeats`` repetitions), the 2-worker /
1-worker throughput ratio, and the engine's per-job overhead ``(T_1worker - T_loop) / 40`` as a
fraction of the loop's mean job time.  Timings are noisy on a shared machine: quote medians.

Run::

    OMP_NUM_THREADS=1 PYTHONPATH=$PWD/python nice python benches/sweep_bench.py --repeats 3
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def _jobs():
    from tlfm_rs.sweep import Grid

    grid = Grid.from_axes(controllers="pd,nampc,stc,nac", payload="0.157,0.457",
                          td="1.0:2.0:5", duration="2")
    return grid.jobs()


def run_loop(jobs) -> float:
    """The plain loop: one identification per model spec, then every job in turn."""
    from tlfm_rs.controllers import identify
    from tlfm_rs.engine import model_key
    from tlfm_rs.sweep import run_job

    start = time.perf_counter()
    models = {}
    rows = []
    for job in jobs:
        mk = model_key(job.model_spec)
        if mk not in models:
            models[mk] = identify(**job.model_spec)
        rows.append(run_job(job.spec, copy.deepcopy(models[mk])))
    elapsed = time.perf_counter() - start
    assert len(rows) == len(jobs)
    return elapsed


def run_engine(jobs, client) -> float:
    from tlfm_rs.sweep import run_sweep

    out = Path(tempfile.mkdtemp(prefix="sweep-bench-"))
    try:
        start = time.perf_counter()
        stats = run_sweep(jobs, out, client=client, progress=False)
        elapsed = time.perf_counter() - start
        assert stats["ran"] == len(jobs) and stats["errors"] == 0, stats
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    args = parser.parse_args()

    from distributed import Client
    from tlfm_rs.engine import local_cluster

    jobs = _jobs()
    n = len(jobs)
    times: dict[str, list[float]] = {"loop": [], "1 worker": [], "2 workers": []}
    startup: dict[str, list[float]] = {"1 worker": [], "2 workers": []}
    for rep in range(args.repeats):
        times["loop"].append(run_loop(jobs))
        for label, workers in (("1 worker", 1), ("2 workers", 2)):
            t0 = time.perf_counter()
            cluster = local_cluster(workers)
            client = Client(cluster)
            client.wait_for_workers(workers)
            startup[label].append(time.perf_counter() - t0)
            try:
                times[label].append(run_engine(jobs, client))
            finally:
                client.close()
                cluster.close()
        print(f"repeat {rep + 1}: " + ", ".join(f"{k} {v[-1]:.1f} s" for k, v in times.items()),
              flush=True)

    med = {k: statistics.median(v) for k, v in times.items()}
    rate = {k: n / v for k, v in med.items()}
    per_job = med["loop"] / n
    overhead = (med["1 worker"] - med["loop"]) / n
    result = {
        "machine": f"{platform.machine()} {platform.system()}, shared 2-core container",
        "jobs": n,
        "repeats": args.repeats,
        "median_s": med,
        "all_s": times,
        "runs_per_s": rate,
        "speedup_2_vs_1_workers": rate["2 workers"] / rate["1 worker"],
        "speedup_2_workers_vs_loop": rate["2 workers"] / rate["loop"],
        "loop_job_s": per_job,
        "engine_overhead_per_job_s": overhead,
        "engine_overhead_fraction": overhead / per_job,
        "cluster_startup_s": {k: statistics.median(v) for k, v in startup.items()},
    }
    print(f"{n} jobs of 2 s runs, medians of {args.repeats} repeats")
    for k in times:
        print(f"  {k:<10} {med[k]:7.1f} s  {rate[k]:.3f} runs/s")
    print(f"  2 workers / 1 worker throughput: {result['speedup_2_vs_1_workers']:.2f}x")
    print(f"  engine overhead per job: {overhead * 1e3:.0f} ms = "
          f"{100 * result['engine_overhead_fraction']:.1f} % of the loop's "
          f"{per_job:.2f} s per job")
    print("  cluster start-up: " + ", ".join(f"{k} {v:.1f} s"
                                             for k, v in result["cluster_startup_s"].items()))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
