"""One sweep job on a worker, and the sweep itself (:func:`run_sweep`)."""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tlfm_rs.engine import Task, TaskError, execute
from tlfm_rs.sweep.grid import Grid, SweepJob, sensors_of
from tlfm_rs.sweep.store import (
    _compact,
    _drop_keys,
    _present,
    _RowLog,
    load_results,
    require_pyarrow,
)

# --------------------------------------------------------------------------------------------
# One job (runs on a worker)
# --------------------------------------------------------------------------------------------


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}_{k}" if prefix else str(k), v, out)
    elif isinstance(value, (list, tuple)) and value and all(
        isinstance(v, (int, float, bool, np.number, np.bool_)) or v is None for v in value
    ):
        for i, v in enumerate(value):
            out[f"{prefix}_{i + 1}"] = _scalar(v)
    else:
        out[prefix] = _scalar(value)


def _scalar(v: Any) -> Any:
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, np.number):
        return v.item()
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def _spec_columns(job_key: str, spec: dict[str, Any]) -> dict[str, Any]:
    sw = spec["payload_switch"]
    return {
        "key": job_key,
        "controller": spec["controller"],
        "options": json.dumps(spec["options"], sort_keys=True),
        "payload": spec["payload"],
        "switch_time": float("nan") if sw is None else sw[0],
        "switch_kg": float("nan") if sw is None else sw[1],
        "model_payload": spec["model_payload"],
        "noise": spec["noise"],
        "sensors": spec["sensors"],
        "seed": spec["seed"],
        "target_1": spec["target"][0],
        "target_2": spec["target"][1],
        "td": spec["td"],
        "duration": spec["duration"],
        "dt": spec["dt"],
        "version": spec["version"],
    }


def run_job(spec: dict[str, Any], model: Any) -> dict[str, Any]:
    """Run one sweep job from its specification; returns its row (plain columns).

    The row holds every specification field, every metric of
    :meth:`tlfm_rs.scenario.ScenarioResult.metrics` (lists and dicts flattened to ``name_1``,
    ``name_2``, ``name_sub`` columns), ``stopped_at`` (s, NaN for a complete run), ``wall_s``
    (s, building the controller and the run), ``worker`` (host:pid) and ``error`` (None).
    """
    from tlfm_rs.controllers import make_controller
    from tlfm_rs.scenario import run_scenario

    start = time.perf_counter()
    # the preset of the job's key (not whatever presets file this worker has), then the options
    preset = spec.get("controller_defaults", {}).get("preset", {})
    options = {**{k: tuple(v) if isinstance(v, list) else v for k, v in preset.items()},
               **spec["options"]}
    ctrl = make_controller(spec["controller"], payload_hint=spec["model_payload"], model=model,
                           preset=False, **options)
    sw = spec["payload_switch"]
    result = run_scenario(ctrl, payload=spec["payload"], target=tuple(spec["target"]),
                          td=spec["td"], duration=spec["duration"],
                          payload_switch=None if sw is None else (sw[0], sw[1]),
                          sensors=sensors_of(spec), dt=spec["dt"])
    row: dict[str, Any] = {}
    _flatten("", result.metrics(), row)
    row["stopped_at"] = float("nan") if result.stopped_at is None else float(result.stopped_at)
    row["wall_s"] = time.perf_counter() - start
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["error"] = None
    return row


def metric_names() -> list[str]:
    """Numeric result columns of the metrics (what ``--metric`` may name), in row order."""
    from tlfm_rs.scenario import ScenarioResult

    n = 5
    t = np.arange(n) * 1e-3
    z = np.zeros((n, 2))
    res = ScenarioResult(t=t, tip_angle=z, reference=z + 1e-3, torque=z, tip_deflection=z,
                         step_time_ns=np.zeros(n, dtype=np.int64))
    row: dict[str, Any] = {}
    _flatten("", res.metrics(), row)
    return [k for k, v in row.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)]


# --------------------------------------------------------------------------------------------
# Sweep
# --------------------------------------------------------------------------------------------


def _error_row(err: TaskError) -> dict[str, Any]:
    return {"stable": False, "wall_s": err.wall_s, "worker": None, "error": err.error}


def run_sweep(
    grid: Grid | Sequence[SweepJob],
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    progress: bool = True,
    retry_errors: bool = False,
    max_jobs: int | None = None,
    batch: int | None = None,
) -> dict[str, Any]:
    """Run every job of ``grid`` not yet in ``out_dir`` and store one row per job.

    Parameters
    ----------
    grid : Grid or sequence of SweepJob
        The jobs.
    out_dir : path-like
        Sweep directory: ``results.parquet`` (every row), ``rows/`` (rows written since the
        last compaction), ``grid.json``.  Created if needed.
    workers, scheduler, client, progress
        Where and how to run, see :func:`tlfm_rs.engine.execute` (``workers=0``: in this
        process, without Dask).
    retry_errors : bool
        Also re-run jobs whose stored row is an error.
    max_jobs : int, optional
        Run at most this many of the missing jobs (the rest stay missing; a later call
        resumes).
    batch : int, optional
        Jobs per Dask task (default: :func:`tlfm_rs.engine.auto_batch`, at most 8 and at
        least 6 batches per worker thread; ``1``: one Dask task per job).  Rows are stored as
        their batch finishes.

    Returns
    -------
    dict
        ``jobs`` (in the grid), ``skipped`` (already stored), ``ran``, ``errors`` (rows with
        an error, all stored), ``unstable`` (stored rows with ``stable`` False), ``models``
        (identifications), ``workers``, ``batch`` (jobs per Dask task, 0 in this process),
        ``batches`` (Dask tasks that ran the jobs), ``wall_s``, ``out``.
    """
    require_pyarrow()  # before anything is written
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = list({j.key: j for j in (grid.jobs() if isinstance(grid, Grid) else grid)}.values())
    if isinstance(grid, Grid):
        (out / "grid.json").write_text(json.dumps(grid.to_json(), indent=2) + "\n")
    done_table = load_results(out)
    done: set[str] = set()
    if done_table.num_rows:
        keys = done_table.column("key").to_pylist()
        errs = (done_table.column("error").to_pylist() if "error" in done_table.column_names
                else [None] * len(keys))
        done = {k for k, e in zip(keys, errs) if not (retry_errors and e)}
    pending = [j for j in jobs if j.key not in done]
    if max_jobs is not None:
        pending = pending[: max(int(max_jobs), 0)]
    if retry_errors and pending:  # compact first, then drop the old error rows
        _compact(out, [j.key for j in jobs])
        _drop_keys(out, {j.key for j in pending})

    by_key = {j.key: j for j in pending}
    log = _RowLog(out)

    def on_result(task: Task, result: Any) -> None:
        job = by_key[task.key]
        row = _error_row(result) if isinstance(result, TaskError) else dict(result)
        log.write({**_spec_columns(job.key, job.spec), **row})

    tasks = [Task(key=j.key, fn=run_job, spec=j.spec, model_spec=j.model_spec)
             for j in pending]
    try:
        stats = execute(tasks, on_result, workers=workers, scheduler=scheduler, client=client,
                        progress=progress, desc="sweep", batch=batch)
    finally:
        log.close()
    table = _compact(out, [j.key for j in jobs])
    keys = {j.key for j in jobs}
    rows = [r for r in table.select(_present(table, ["key", "stable", "error"])).to_pylist()
            if r["key"] in keys]
    return {
        "jobs": len(jobs),
        "skipped": len(jobs) - len(pending),
        "ran": len(pending),
        "stored": len(rows),
        "errors": sum(1 for r in rows if r.get("error")),
        "unstable": sum(1 for r in rows if not r.get("stable")),
        "models": stats["models"],
        "workers": stats["workers"],
        "batch": stats["batch"],
        "batches": stats["batches"],
        "wall_s": stats["wall_s"],
        "out": str(out),
    }
