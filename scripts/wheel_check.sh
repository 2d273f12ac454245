#!/usr/bin/env bash
# Build the abi3 wheel, install it into a fresh virtual environment whose PATH has no cargo or
# rustc, and import it there: proof that the wheel is self-contained.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python -m pip wheel . --no-deps -w "$work/dist"
ls "$work/dist"
case "$(ls "$work/dist")" in
  *abi3*) ;;
  *) echo "wheel is not abi3" >&2; exit 1 ;;
esac
python -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$work/dist"/*.whl
# A PATH with only the venv and the system directories: no Rust toolchain.
env -i HOME="$work" PATH="$work/venv/bin:/usr/bin:/bin" "$work/venv/bin/python" - <<'PY'
import shutil
assert shutil.which("cargo") is None and shutil.which("rustc") is None, "Rust toolchain visible"
import numpy as np
import tlfm_rs
from tlfm_rs import Rls, batch_least_squares
# RLS with forgetting 1 from P0 = p0 I and theta0 = 0 is ridge regression with ridge 1/p0.
rls = Rls(3, forgetting=1.0, p0=100.0)
phis = np.array([[1.0, np.sin(k), np.cos(0.3 * k)] for k in range(50)])
ys = phis @ [0.5, -1.0, 2.0]
for phi, y in zip(phis, ys):
    rls.update(phi, float(y))
ridge = batch_least_squares(phis, ys, ridge=1.0 / 100.0)
assert np.allclose(rls.theta, ridge, rtol=1e-9, atol=1e-12), (rls.theta, ridge)
print("wheel ok:", tlfm_rs.__version__, tlfm_rs.__file__)
PY
