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
from tlfm_rs import Rls
rls = Rls(3, forgetting=1.0)
for k in range(50):
    phi = np.array([1.0, np.sin(k), np.cos(0.3 * k)])
    rls.update(phi, float(phi @ [0.5, -1.0, 2.0]))
assert np.allclose(rls.theta, [0.5, -1.0, 2.0], atol=1e-6), rls.theta
print("wheel ok:", tlfm_rs.__version__, tlfm_rs.__file__)
PY
