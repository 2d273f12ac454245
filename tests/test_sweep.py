"""Robustness sweeps: axes, job keys, Dask execution, worker loss, resume, figures, CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

import tlfm_rs
from tlfm_rs import controllers
from tlfm_rs.cli import main
from tlfm_rs.errors import SettingError
from tlfm_rs.sweep import (
    TIMING_COLUMNS,
    Grid,
    job_spec,
    load_results,
    parse_axis,
    run_sweep,
    stored_keys,
    write_summary,
)

# the small grid of the cluster tests: 2 controllers x 2 payloads x 2 noise levels, 2 s runs
AXES = {"controllers": "pd,stc", "payload": "0.157,0.457", "noise": "0,1e-4",
        "duration": "2", "td": "1.5"}


def _rows(out: Path) -> dict[str, dict]:
    """Rows by key, without the wall-clock columns."""
    rows = {}
    for r in load_results(out).to_pylist():
        rows[r["key"]] = {k: v for k, v in r.items() if k not in TIMING_COLUMNS}
    return rows


def _same(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for k, x in a.items():
        y = b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def _assert_same_dataset(a: dict[str, dict], b: dict[str, dict]) -> None:
    assert a.keys() == b.keys()
    diff = [k for k in a if not _same(a[k], b[k])]
    assert not diff, f"rows differ, e.g. {a[diff[0]]} vs {b[diff[0]]}"


# ---- axes and keys -------------------------------------------------------------------------


def test_parse_axis_lists_and_ranges():
    assert parse_axis("payload", "0:1:3") == [0.0, 0.5, 1.0]
    assert parse_axis("payload", [0.1, 0.2, 0.1]) == [0.1, 0.2]
    assert parse_axis("noise", "0,1e-4,0:3e-4:4") == pytest.approx([0.0, 1e-4, 2e-4, 3e-4])
    assert parse_axis("seeds", "0:4:5") == [0, 1, 2, 3, 4]
    assert parse_axis("payload_switch", "none,2:0.457") == [None, (2.0, 0.457)]
    assert parse_axis("target", "0.5:0.25") == [(0.5, 0.25)]
    assert parse_axis("model_payload", "same,0.157") == [None, 0.157]
    assert parse_axis("controllers", "NAMPC, stc") == ["nampc", "stc"]
    assert parse_axis("sensors", "white,Quantized") == ["white", "quantized"]


def test_sensor_models_of_a_job():
    from tlfm_rs.sensors import Sensors
    from tlfm_rs.sweep import sensors_of

    white = job_spec("pd", noise=1e-4, seed=3)
    quant = job_spec("pd", noise=5e-5, seed=3, sensors="quantized")
    assert sensors_of(white.spec) == Sensors(noise=1e-4, seed=3)
    assert sensors_of(quant.spec) == Sensors.realistic(seed=3)
    assert white.model_spec["sensors"] == Sensors(noise=1e-4, seed=3)
    assert job_spec("pd").model_spec["sensors"] is None  # ideal: the default experiment
    with pytest.raises(SettingError, match="sensors"):
        parse_axis("sensors", "perfect")


@pytest.mark.parametrize("axis,value,match", [
    ("payload", "", "payload"),
    ("payload", [], "no values"),
    ("payload", "nan", "finite"),
    ("noise", "-1e-4", ">= 0"),
    ("td", "0", "> 0"),
    ("duration", "1:2:0", "num >= 1"),
    ("seeds", "0.5", "integers"),
    ("payload", "20", "outside"),
    ("payload_switch", "2", "T:KG"),
    ("payload_switch", "-1:0.2", ">= 0"),
    ("target", "none", "RAD:RAD"),
    ("payload", "0:1", "start:stop:num"),
    ("bogus", "1", "unknown axis"),
])
def test_parse_axis_rejects(axis, value, match):
    with pytest.raises(SettingError, match=match):
        parse_axis(axis, value)


def test_grid_checks_combinations():
    with pytest.raises(SettingError, match="after the end"):
        Grid.from_axes(payload_switch="3:0.4", duration="2")
    with pytest.raises(SettingError, match="unknown controller"):
        Grid.from_axes(controllers="nope")


def test_job_keys_are_stable_and_cover_the_whole_spec(monkeypatch):
    a = job_spec("stc", payload=0.157, noise=1e-4, seed=2)
    assert a.key == job_spec("stc", payload=0.157, noise=1e-4, seed=2).key
    assert a.key.startswith("job-") and len(a.key) == 20
    others = [
        job_spec("nac", payload=0.157, noise=1e-4, seed=2),
        job_spec("stc", payload=0.157, noise=1e-4, seed=3),
        job_spec("stc", payload=0.157, noise=1e-4, seed=2, options={"forgetting": 0.99}),
        job_spec("stc", payload=0.157, noise=1e-4, seed=2, model_payload=0.457),
        job_spec("stc", payload=0.157, noise=1e-4, seed=2, payload_switch=(1.0, 0.457)),
    ]
    assert len({a.key, *(o.key for o in others)}) == 6
    # model_payload None means the payload: same job, same key
    assert job_spec("stc", payload=0.2).key == job_spec("stc", payload=0.2, model_payload=0.2).key
    monkeypatch.setattr(tlfm_rs, "__version__", "99.0.0")
    assert job_spec("stc", payload=0.157, noise=1e-4, seed=2).key != a.key
    grid = Grid.from_axes(**AXES)
    jobs = grid.jobs()
    assert len(jobs) == 8 and len({j.key for j in jobs}) == 8


def test_job_keys_cover_presets_factory_defaults_and_identification_defaults(monkeypatch):
    from tlfm_rs import identification, tuning
    from tlfm_rs.controllers import nac, nampc

    def key(name: str) -> str:
        return job_spec(name, payload=0.157).key

    base = {c: key(c) for c in ("nampc", "nac", "stc", "pd")}
    with monkeypatch.context() as m:  # a module constant the class reads in its body
        m.setattr(nampc, "HORIZON_S", 0.31)
        assert key("nampc") != base["nampc"] and key("nac") == base["nac"]
    with monkeypatch.context() as m:  # a constructor default
        m.setitem(nac.NacController.__init__.__kwdefaults__, "rho", 2e-3)
        assert key("nac") != base["nac"] and key("stc") == base["stc"]
    with monkeypatch.context() as m:  # a keyword default of the registered identification
        m.setitem(identification.identify_model.__kwdefaults__, "ny", 9)
        assert all(key(c) != k for c, k in base.items())
    real = tuning.tuned_options
    with monkeypatch.context() as m:  # another tuned preset
        m.setattr(tuning, "tuned_options",
                  lambda n: {**real(n), "forgetting": 0.99} if n == "stc" else real(n))
        assert key("stc") != base["stc"] and key("pd") == base["pd"]
    assert {c: key(c) for c in base} == base


def test_a_worker_runs_the_preset_of_the_key(monkeypatch):
    from tlfm_rs.sweep import run_job

    seen: list[dict] = []

    def spy(**kwargs):
        seen.append(kwargs)
        raise RuntimeError("stop here")

    job = job_spec("stc", payload=0.157, options={"damping": 0.9})
    preset = job.spec["controller_defaults"]["preset"]
    assert preset  # stc has a tuned preset
    monkeypatch.setitem(controllers.CONTROLLERS, "stc", spy)
    with pytest.raises(RuntimeError, match="stop here"):
        run_job(job.spec, model=None)
    want = {k: tuple(v) if isinstance(v, list) else v for k, v in preset.items()}
    want["damping"] = 0.9  # the job's options override the preset
    assert {k: seen[0][k] for k in want} == want


# ---- in-process reference and errors -------------------------------------------------------


@pytest.fixture(scope="module")
def reference_dir(tmp_path_factory) -> Path:
    """The small grid run in this process, without Dask (the reference of the cluster tests)."""
    out = tmp_path_factory.mktemp("sweep-ref")
    stats = run_sweep(Grid.from_axes(**AXES), out, workers=0, progress=False)
    # one identification per payload x sensor model (the experiment measures through them)
    assert stats["ran"] == 8 and stats["errors"] == 0 and stats["models"] == 4
    return out


@pytest.mark.slow
def test_in_process_rows_hold_spec_metrics_and_provenance(reference_dir):
    rows = load_results(reference_dir).to_pylist()
    assert len(rows) == 8
    r = rows[0]
    for col in ("key", "controller", "payload", "noise", "seed", "model_payload", "target_1",
                "td", "duration", "version", "wall_s", "stable", "max_link2_error_mm",
                "max_tracking_error_mrad_1", "max_tracking_error_mrad_2", "error"):
        assert col in r
    assert r["version"] == tlfm_rs.__version__ and r["wall_s"] > 0 and r["error"] is None
    assert {x["controller"] for x in rows} == {"pd", "stc"}
    # the verdict is recorded per row (the STC's tuned preset grows an oscillation at 0.157 kg
    # after the move, docs/tuning.md, so not every row is stable)
    assert all(isinstance(x["stable"], bool) for x in rows)
    # the noise axis changed what the controllers saw
    by = {(x["controller"], x["payload"], x["noise"]): x["max_link2_error_mm"] for x in rows}
    assert by[("stc", 0.157, 0.0)] != by[("stc", 0.157, 1e-4)]
    assert (reference_dir / "results.parquet").exists()
    assert not list((reference_dir / "rows").glob("*"))  # compacted


def test_a_job_that_raises_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    def boom(**kwargs):
        raise RuntimeError("factory exploded")

    monkeypatch.setitem(controllers.CONTROLLERS, "boom", boom)
    grid = Grid.from_axes(controllers="boom,pd", payload="0.157", duration="0.2")
    stats = run_sweep(grid, tmp_path, workers=0, progress=False)
    assert stats["ran"] == 2 and stats["errors"] == 1
    rows = {r["controller"]: r for r in load_results(tmp_path).to_pylist()}
    assert rows["boom"]["error"] == "RuntimeError: factory exploded"
    assert rows["boom"]["stable"] is False
    assert rows["pd"]["error"] is None and rows["pd"]["stable"]
    # errors count as done; --retry-errors runs them again
    assert run_sweep(grid, tmp_path, workers=0, progress=False)["ran"] == 0
    again = run_sweep(grid, tmp_path, workers=0, progress=False, retry_errors=True)
    assert again["ran"] == 1 and again["errors"] == 1 and again["stored"] == 2


# ---- Dask ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=":0")
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.mark.slow
def test_two_worker_cluster_equals_in_process(client, reference_dir, tmp_path):
    stats = run_sweep(Grid.from_axes(**AXES), tmp_path, client=client, progress=False)
    assert stats["ran"] == 8 and stats["workers"] == 2 and stats["models"] == 4
    assert stats["batch"] == 1 and stats["batches"] == 8  # 8 jobs, 2 threads: one by one
    _assert_same_dataset(_rows(tmp_path), _rows(reference_dir))
    workers = {r["worker"] for r in load_results(tmp_path).to_pylist()}
    assert len(workers) == 2  # both processes ran jobs


@pytest.mark.slow
def test_batched_cluster_sweep_equals_in_process(client, reference_dir, tmp_path):
    # pd and stc share each (payload, noise) model: 4 batches of 2 jobs
    stats = run_sweep(Grid.from_axes(**AXES), tmp_path, client=client, progress=False,
                      batch=2)
    assert stats["ran"] == 8 and stats["batch"] == 2 and stats["batches"] == 4
    _assert_same_dataset(_rows(tmp_path), _rows(reference_dir))


@pytest.mark.slow
@pytest.mark.parametrize("batch", [None, 2])
def test_killed_worker_jobs_are_retried_every_row_once(client, tmp_path, batch):
    # new keys, new models: nothing cached from other tests
    axes = {**AXES, "seeds": "1" if batch is None else "2"}
    out = tmp_path / "killed"
    pids_before = set(client.run(os.getpid).values())
    killed: list[int] = []

    def killer():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            done = len(stored_keys(out)) if out.exists() else 0
            if done >= 1:
                pid = min(pids_before)
                os.kill(pid, signal.SIGKILL)
                killed.append(done)
                return
            time.sleep(0.05)

    thread = threading.Thread(target=killer)
    thread.start()
    stats = run_sweep(Grid.from_axes(**axes), out, client=client, progress=False,
                      batch=batch)
    thread.join()
    assert killed and killed[0] < 8, "the worker was not killed mid-sweep"
    assert stats["ran"] == 8 and stats["errors"] == 0
    keys = load_results(out).column("key").to_pylist()
    assert len(keys) == 8 and set(keys) == {j.key for j in Grid.from_axes(**axes).jobs()}
    # the nanny replaced the killed process
    assert set(client.run(os.getpid).values()) != pids_before


def test_a_model_that_raises_on_a_worker_makes_error_rows(client, tmp_path, monkeypatch):
    from tlfm_rs.engine import Task, TaskError, execute

    got: dict[str, object] = {}
    tasks = [Task(key=f"t{i}", fn=_echo, spec={"i": i}, model_spec={"payload_hint": -1.0})
             for i in range(2)] + [Task(key="free", fn=_echo, spec={"i": 9})]
    stats = execute(tasks, lambda t, r: got.__setitem__(t.key, r), client=client,
                    progress=False, retries=0)
    assert stats["errors"] == 2 and got["free"] == 9
    for k in ("t0", "t1"):  # the identification raised: its jobs are errors naming it
        assert isinstance(got[k], TaskError) and got[k].error.startswith("SettingError")


def _echo(spec: dict, model: object) -> object:
    return spec["i"]


def _echo_or_raise(spec: dict, model: object) -> object:
    if spec["raise"]:
        raise RuntimeError(f"task {spec['i']} raised")
    return spec["i"]


def test_batches_deliver_every_task_once_with_its_own_result(client):
    from tlfm_rs.engine import Task, TaskError, execute

    calls: list[str] = []
    got: dict[str, object] = {}

    def on_result(task, result):
        calls.append(task.key)
        got[task.key] = result

    tasks = [Task(key=f"b{i}", fn=_echo_or_raise, spec={"i": i, "raise": i == 4})
             for i in range(7)] + [Task(key="other", fn=_echo, spec={"i": 70})]
    stats = execute(tasks, on_result, client=client, progress=False, batch=3)
    # 7 tasks of one function in batches of 3, 2, 2; the other function's task alone
    assert stats["batch"] == 3 and stats["batches"] == 4 and stats["errors"] == 1
    assert sorted(calls) == sorted(t.key for t in tasks)  # every task once
    assert isinstance(got["b4"], TaskError) and got["b4"].error == "RuntimeError: task 4 raised"
    assert {k: v for k, v in got.items() if k != "b4"} == {
        **{f"b{i}": i for i in range(7) if i != 4}, "other": 70}


def test_automatic_batches_keep_every_worker_busy():
    from tlfm_rs.engine import BATCHES_PER_THREAD, MAX_BATCH, Task, _batches, auto_batch

    assert auto_batch(40, 2) == 3 and auto_batch(40, 1) == 6 and MAX_BATCH == 8
    assert auto_batch(8, 2) == 1 and auto_batch(0, 2) == 1 and auto_batch(10_000, 4) == 8
    for n, threads in ((40, 2), (41, 2), (9, 1), (300, 2)):
        assert n // auto_batch(n, threads) >= min(n, BATCHES_PER_THREAD * threads)
    tasks = [Task(key=f"t{i}", fn=_echo, spec={"i": i}) for i in range(7)]
    models = ["m1", "m2", "m1", "m1", None, "m1", "m2"]
    # grouped by model (m1: 0 2 3 5, m2: 1 6, none: 4), near-equal lengths, first-task order
    assert _batches(tasks, models, 3) == [[0, 2], [1, 6], [3, 5], [4]]
    assert _batches(tasks, models, 1) == [[i] for i in range(7)]
    assert sorted(i for b in _batches(tasks, models, 8) for i in b) == list(range(7))


def test_a_batch_size_below_one_is_refused_before_anything_runs():
    from tlfm_rs.engine import Task, execute

    ran: list[str] = []
    for bad in (0, -1, 1.5, True):
        with pytest.raises(SettingError, match="batch"):
            execute([Task(key="t", fn=_echo, spec={"i": 1})], lambda t, r: ran.append(t.key),
                    workers=0, batch=bad)
    assert not ran


# ---- storage -------------------------------------------------------------------------------


def test_row_log_keeps_finished_rows_and_skips_a_cut_line(reference_dir, tmp_path):
    from tlfm_rs.sweep.store import _RowLog

    ref = load_results(reference_dir).to_pylist()
    out = tmp_path / "cut"
    log = _RowLog(out)
    error_row = {"key": "job-x", "controller": "pd", "stable": False, "error": "E: boom",
                 "wall_s": float("nan"), "worker": None}
    for row in (error_row, ref[0], ref[1]):  # an error row first: its columns are fewer
        log.write(row)
    log.close()
    with open(log.path, "a", encoding="utf-8") as fh:  # a kill during the next write
        fh.write(json.dumps(ref[2])[:50])
    rows = {r["key"]: r for r in load_results(out).to_pylist()}
    assert set(rows) == {"job-x", ref[0]["key"], ref[1]["key"]}
    assert math.isnan(rows["job-x"]["wall_s"]) and rows["job-x"]["max_link2_error_mm"] is None
    assert _same(rows[ref[0]["key"]], ref[0])  # every value round-trips exactly
    # resuming runs every job but the two stored ones, and the dataset equals the reference
    (log.path).write_text("\n".join(
        [json.dumps(r) for r in ref[:2]] + [json.dumps(ref[2])[:50]]), encoding="utf-8")
    stats = run_sweep(Grid.from_axes(**AXES), out, workers=0, progress=False)
    assert stats["skipped"] == 2 and stats["ran"] == 6
    _assert_same_dataset(_rows(out), _rows(reference_dir))
    assert not list((out / "rows").glob("*"))


def _cli_args(out: Path, workers: str) -> list[str]:
    args = ["sweep", "--out", str(out), "--workers", workers, "--no-progress"]
    for axis, value in AXES.items():
        args += [f"--{axis.replace('_', '-')}", value]
    return args


@pytest.mark.slow
def test_interrupted_sweep_resumes_with_only_the_missing_jobs(reference_dir, tmp_path):
    out = tmp_path / "interrupted"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(tlfm_rs.__file__).parents[1]), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "tlfm_rs.cli", *_cli_args(out, "0")],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if out.exists() and len(stored_keys(out)) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep finished before it could be interrupted"
        proc.kill()
    finally:
        proc.wait()
    stored = len(load_results(out).to_pylist())
    assert 2 <= stored < 8  # the finished rows survived the kill
    stats = run_sweep(Grid.from_axes(**AXES), out, workers=0, progress=False)
    assert stats["skipped"] == stored and stats["ran"] == 8 - stored
    _assert_same_dataset(_rows(out), _rows(reference_dir))
    assert run_sweep(Grid.from_axes(**AXES), out, workers=0, progress=False)["ran"] == 0


# ---- summary and CLI -----------------------------------------------------------------------


@pytest.mark.slow
def test_summary_figures_and_ranking(reference_dir):
    summary = write_summary(reference_dir)
    assert summary["axes"] == {"x": "payload", "y": "noise"}
    rows = load_results(reference_dir).to_pylist()
    key = {c: (any(not x["stable"] for x in rows if x["controller"] == c),
               statistics.median([x["max_link2_error_mm"] for x in rows if x["controller"] == c]))
           for c in ("stc", "pd")}
    expected = sorted(key, key=key.get)
    assert list(summary["ranking"]) == expected  # stable first, then the better median
    for path in summary["figures"].values():
        assert Path(path).stat().st_size > 10_000
    md = (reference_dir / "summary.md").read_text()
    assert f"| 1 | {expected[0]} |" in md and "## By payload (kg)" in md and "## By noise" in md
    with pytest.raises(SettingError, match="metric"):
        write_summary(reference_dir, metric="nope")


@pytest.mark.slow
def test_summary_of_a_grid_leaves_out_rows_of_other_settings(reference_dir, tmp_path):
    import shutil

    from tlfm_rs.sweep.store import _RowLog

    out = tmp_path / "resumed"
    shutil.copytree(reference_dir, out)
    ref = load_results(reference_dir).to_pylist()
    pd_row = next(r for r in ref if r["controller"] == "pd")
    log = _RowLog(out)  # a row stored under an older preset: another key, another result
    log.write({**pd_row, "key": "job-0123456789abcdef", "max_link2_error_mm": 1e6})
    log.close()
    grid = Grid.from_axes(**AXES)
    summary = write_summary(out, grid=grid)
    assert summary["rows"] == 8 and summary["other_rows"] == 1
    assert summary["ranking"]["pd"]["worst"] < 1e6
    assert summary["ranking"] == write_summary(reference_dir, grid=grid)["ranking"]
    assert "1 stored rows of other settings" in (out / "summary.md").read_text()
    pooled = write_summary(out)  # without the grid: every stored row
    assert pooled["rows"] == 9 and pooled["ranking"]["pd"]["worst"] == 1e6


@pytest.mark.slow
def test_cli_sweep_json_resumes_from_stored_rows(reference_dir, capsys):
    assert main(_cli_args(reference_dir, "0") + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sweep"]["ran"] == 0 and out["sweep"]["skipped"] == 8
    assert out["summary"]["rows"] == 8 and set(out["summary"]["ranking"]) == {"pd", "stc"}


@pytest.mark.parametrize("bad", [
    ["--payload", ""], ["--payload", "nan"], ["--noise", "-1"], ["--td", "0:1:0"],
    ["--seeds", "a"], ["--controllers", "nope"], ["--metric", "nope"],
    ["--payload-switch", "9:0.4"],
])
def test_cli_sweep_bad_axes_exit_2_before_running(bad, tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["sweep", "--out", str(out), *bad]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tlfm-rs: error:") and "\n" not in err
    assert not out.exists()


def test_cli_sweep_batch_below_one_exits_2_before_running(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["sweep", "--out", str(out), "--batch", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "argument --batch: must be >= 1" in err and "\n" not in err
    assert not out.exists()


def test_cli_sweep_help_comes_from_the_registry(capsys, monkeypatch):
    from tlfm_rs.sweep import DEFAULT_METRIC

    monkeypatch.setitem(controllers.CONTROLLERS, "dummy_preset", controllers.make_pd)
    assert main(["sweep", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in controllers.available():
        assert name in text
    assert f"(default: {','.join(Grid().controllers)})" in text
    assert f"(default {DEFAULT_METRIC})" in text


# ---- tlfm-rs paper on the same engine ------------------------------------------------------


def test_paper_runs_its_jobs_through_the_engine(monkeypatch):
    from tlfm_rs import engine
    from tlfm_rs import provider as provider_module
    from tlfm_rs.report import Job, run_jobs

    class _Model:
        def __init__(self, payload: float) -> None:
            self.payload = payload

    def provider(*, payload_hint, seed, dt, **model_options):
        return _Model(payload_hint)

    monkeypatch.setattr(provider_module, "_model_provider", [provider])
    real, calls = engine.execute, []

    def spy(tasks, on_result, **kwargs):
        calls.append(([t.key for t in tasks], kwargs["workers"], kwargs["scheduler"]))
        return real(tasks, on_result, **{**kwargs, "workers": 0})  # here, not on a cluster

    monkeypatch.setattr(engine, "execute", spy)
    short = {"payload": 0.157, "duration": 0.1, "td": 0.05, "target": (0.2, 0.3)}
    res = run_jobs([Job("a", "pd", short), Job("b", "pd", {**short, "payload": 0.457})],
                   workers=2)
    # one engine call with every job and the worker count; the results come back from it
    assert len(calls) == 1 and len(calls[0][0]) == 2 and calls[0][1:] == (2, None)
    assert res["a"]["pd"].scenario["payload"] == 0.157
    assert res["b"]["pd"].scenario["payload"] == 0.457


def test_without_the_sweep_extra_jobs_run_here_or_fail_naming_the_extra(tmp_path, monkeypatch):
    """Without Dask, compare and paper default to this process; asking for worker processes,
    or a sweep without pyarrow, is an OptionalDependencyError naming the extra, raised before
    anything is written."""
    import importlib.util

    from tlfm_rs import cli, engine
    from tlfm_rs.engine import Task, execute
    from tlfm_rs.errors import OptionalDependencyError

    real_find = importlib.util.find_spec
    missing = {"distributed", "pyarrow"}
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a, **k: None if name in missing else real_find(name, *a, **k))
    assert not engine.has_dask()
    assert cli._jobs(None) == 1 and cli._jobs(3) == 3
    got: dict = {}
    task = Task(key="t", fn=_echo, spec={"i": 1})
    execute([task], lambda t, r: got.__setitem__(t.key, r), workers=0, progress=False)
    assert got == {"t": _echo({"i": 1}, None)}
    with pytest.raises(OptionalDependencyError, match=r"tlfm-rs\[sweep\]"):
        execute([task], lambda t, r: None, workers=2, progress=False)
    out = tmp_path / "sweep"
    with pytest.raises(OptionalDependencyError, match=r"pyarrow.*tlfm-rs\[sweep\]"):
        run_sweep(Grid(controllers=["pd"], payload=[0.157]), out, workers=0, progress=False)
    assert not out.exists()


def test_a_grid_above_max_jobs_is_refused_before_anything_runs(tmp_path):
    from tlfm_rs.sweep.grid import MAX_JOBS

    with pytest.raises(SettingError, match=r"range '0:1:1000000' has 1000000 values"):
        Grid.from_axes(payload="0:1:1000000")
    with pytest.raises(SettingError, match=rf"the grid has 600000 jobs .*above MAX_JOBS = {MAX_JOBS}"):
        Grid.from_axes(controllers="pd,nac,stc", payload="0:1:1000", noise="0:1e-4:200")
    # the bound itself is allowed: 1000 x 100 x 1 jobs
    Grid.from_axes(controllers="pd", payload="0:1:1000", noise="0:1e-4:100")
    assert MAX_JOBS == 100_000
    out = tmp_path / "s"
    assert main(["sweep", "--payload", "0:1:1000", "--noise", "0:1e-4:200", "--out",
                 str(out)]) == 2
    assert not out.exists()
