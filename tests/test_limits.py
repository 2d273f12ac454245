"""Size limits of the compiled core: absurd sizes are a SettingError naming the limit.

Each case runs in its own interpreter: before the limits existed, several of them aborted the
process (a failed allocation) or raised a ``PanicException``; a subprocess keeps such a failure
from taking the test run down with it.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from tlfm_rs import _core

PYTHON_DIR = Path(__file__).resolve().parents[1] / "python"

SETUP = """
import numpy as np
from tlfm_rs import _core
from tlfm_rs.errors import SettingError
S = _core.NarmaxStructure
structs = [S.increment(0), S.increment(1)]
TH = [np.zeros(8), np.zeros(8)]
sys2 = _core.NarmaxSystem(structs)
"""

# (python expression that must raise SettingError, limit name the message must contain)
CASES = [
    ("_core.Rls(100000)", "MAX_PARAMS"),
    ("_core.Rls(2**31)", "MAX_PARAMS"),
    ("_core.Rls(2**32)", "MAX_PARAMS"),
    ("_core.NampcKernel(structs, TH, horizon=10**12)", "MAX_HORIZON"),
    ("_core.NampcKernel(structs, TH, horizon=2**62)", "MAX_HORIZON"),
    ("_core.Nampc(sys2, horizon=10**5, moves=10**5)", "MAX_MOVES"),
    ("_core.Nampc(sys2, horizon=10**4, moves=10**12)", "MAX_MOVES"),
    ("_core.Nampc(sys2, horizon=300, moves=200)", "MAX_DECISIONS"),
    ("_core.Nampc(sys2, horizon=30, gn_iterations=10**9)", "MAX_GN_ITERATIONS"),
    ("_core.Nampc(sys2, horizon=10, moves=2, blocks=[2**63 - 1, 2**63 - 1])", "horizon"),
    ("S.paper(0, ny=10**9)", "MAX_LAG"),
    ("S.paper(0, ny=60, nu=60)", "MAX_PARAMS"),
    ("S.increment(0, nu=10**9)", "MAX_LAG"),
    ("S.paper(0, n_inputs=10**6)", "MAX_CHANNELS"),
    ("S(['y1[k-4294967295]'], output=0)", "MAX_LAG"),
    ("S(['dy1[k-18446744073709551615]'], output=0)", "MAX_LAG"),
    ("S(['dy1[k-99999999999999999999999999999999999999999999]'], output=0)", "MAX_LAG"),
    ("S(['y1[k-1]^2147483648'], output=0, n_outputs=1, n_inputs=1)", "MAX_POWER"),
    ("S(['y1[k-1]^4294967295'], output=0, n_outputs=1, n_inputs=1)", "MAX_POWER"),
    ("S(['y99[k-1]'], output=0, n_outputs=99)", "MAX_CHANNELS"),
    ("S(['y1[k-%d]' % k for k in range(1, 1100)], output=0)", "MAX_PARAMS"),
    ("S(['*'.join(['y1[k-1]'] * 40)], output=0)", "MAX_FACTORS"),
]


def run_case(expr: str) -> subprocess.CompletedProcess:
    code = SETUP + textwrap.dedent(
        f"""
        try:
            {expr}
        except SettingError as exc:
            print("SettingError:", exc)
        else:
            print("no error")
        """
    )
    env = dict(os.environ, PYTHONPATH=str(PYTHON_DIR))
    return subprocess.run(
        [sys.executable, "-c", code],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )


@pytest.mark.parametrize(("expr", "limit"), CASES, ids=[c[0][:48] for c in CASES])
def test_absurd_sizes_are_setting_errors(expr, limit):
    proc = run_case(expr)
    assert proc.returncode == 0, f"interpreter died ({proc.returncode}): {proc.stderr[-800:]}"
    out = proc.stdout.strip()
    assert out.startswith("SettingError:"), out + proc.stderr[-800:]
    assert limit in out, out


def test_limits_are_exported_and_documented():
    limits = _core.LIMITS
    assert limits["MAX_PARAMS"] == 1024
    assert limits["MAX_HORIZON"] == 10_000
    assert limits["MAX_LAG"] == 10_000
    assert limits["MAX_POWER"] == 64
    doc = (Path(__file__).resolve().parents[1] / "docs" / "core-spec.md").read_text()
    for name, value in limits.items():
        assert f"| `{name}` | {value} |" in doc, name


def test_values_at_the_limits_still_work():
    S = _core.NarmaxStructure
    s = S(["y1[k-10000]", "y1[k-1]^64"], output=0, n_outputs=1, n_inputs=1, target="level")
    assert s.max_lag == 10_000
    assert _core.Rls(1024).n_params == 1024
    # a power of 64 is evaluated exactly, not wrapped
    s = S(["y1[k-1]^64"], output=0, n_outputs=1, n_inputs=1, target="level")
    import numpy as np

    phi = s.regressor(np.array([[1.0078125]]), np.zeros((1, 1)), np.zeros((1, 1)))
    assert phi[0] == pytest.approx(1.0078125**64, rel=1e-14)
