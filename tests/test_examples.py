"""Every script in ``examples/`` runs with its ``--short`` option, as a user would start it.

Each example runs in a fresh interpreter with a non-interactive matplotlib backend and writes
into a temporary directory; the JSON it prints is checked for what the example promises.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: A few seconds each: outside the quick suite (``-m "not slow"``), inside the full one.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(script: str, out: Path, *args: str) -> dict:
    env = dict(os.environ, MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    python_dir = str(ROOT / "python")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (python_dir, env.get("PYTHONPATH")) if p)
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / script), "--short", "--out", str(out), *args],
        check=False, capture_output=True, text=True, env=env, timeout=600, cwd=out.parent,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def test_every_example_is_tested() -> None:
    tested = {"closed_loop.py", "identification.py", "own_loop.py", "robustness_map.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_closed_loop_example(tmp_path: Path) -> None:
    out = _run("closed_loop.py", tmp_path / "closed", "--controller", "nampc")
    assert out["controller"] == "nampc"
    assert out["stable"] is True
    assert out["metrics"]["max_tracking_error_mm"][1] < 5.0
    assert Path(out["figure"]).stat().st_size > 10_000


def test_identification_example(tmp_path: Path) -> None:
    out = _run("identification.py", tmp_path / "ident")
    assert out["terms_per_output"] == [28, 28]
    assert out["starts"] > 100
    for rms, worst in zip(out["fresh_record_free_run_rms_mrad"],
                          out["fresh_record_free_run_max_mrad"]):
        # a useful model: 0.3 s free-run errors of a few mrad on a record it never saw,
        # while the arm moves by tens of mrad
        assert 0.0 < rms <= worst < 20.0
    assert Path(out["figure"]).stat().st_size > 10_000


def test_own_loop_example(tmp_path: Path) -> None:
    out = _run("own_loop.py", tmp_path / "own")
    assert out["kernel"].startswith("tlfm_rs._core.")
    assert out["finite"] is True
    assert out["decimation"] == 20
    # the first second of the move, tracked to a fraction of a mrad with a modest torque
    assert max(out["max_error_mrad"]) < 2.0
    assert max(out["peak_torque_nm"]) < 0.5
    assert all(math.isfinite(v) for v in out["control_tick_us"].values())
    assert Path(out["figure"]).stat().st_size > 10_000


def test_robustness_map_example(tmp_path: Path) -> None:
    out = _run("robustness_map.py", tmp_path / "map")
    sweep = out["sweep"]
    assert sweep["jobs"] == sweep["ran"] == sweep["stored"] == 4
    assert sweep["errors"] == 0 and sweep["models"] == 2
    assert set(out["ranking"]) == {"pd", "nac"}
    assert (tmp_path / "map" / "summary.md").is_file()
    assert (tmp_path / "map" / "results.parquet").is_file()
