#!/usr/bin/env bash
# Build the release wheel with the README's command, check its tag and the shared libraries and
# symbol versions it needs (auditwheel), then install it into a fresh virtual environment whose
# PATH has no cargo or rustc and import it there: proof that the wheel is self-contained.
# Needs maturin, ziglang and auditwheel (.ci/run installs them).
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The README's wheel command, with the output directory in the scratch area.
maturin build --release --zig --compatibility manylinux2014 -o "$work/dist"
ls "$work/dist"
n=$(ls "$work/dist" | wc -l)
if [ "$n" -ne 1 ]; then
  echo "expected exactly one wheel, got $n" >&2
  exit 1
fi
wheel=$(ls "$work/dist"/*.whl)
case "$(basename "$wheel")" in
  tlfm_rs-*-cp39-abi3-*manylinux_2_17_x86_64*.whl) ;;
  *) echo "wheel is not tagged cp39-abi3 manylinux_2_17 (manylinux2014): $wheel" >&2; exit 1 ;;
esac

python -m auditwheel show "$wheel"
python -m auditwheel show --json "$wheel" > "$work/audit.json"
python - "$work/audit.json" "$wheel" <<'PY'
import json
import re
import sys
import zipfile

audit = json.load(open(sys.argv[1]))
problems = []
if audit["overall_tag"] != "manylinux_2_17_x86_64":
    problems.append(f"auditwheel tag is {audit['overall_tag']}, not manylinux_2_17_x86_64")
if audit["external_libs"]:
    problems.append(f"links libraries outside the manylinux policy: {audit['external_libs']}")
allowed = {"libc.so.6", "libm.so.6", "libpthread.so.0", "libdl.so.2", "librt.so.1",
           "libgcc_s.so.1", "ld-linux-x86-64.so.2"}
for lib, versions in audit["versioned_symbols"].items():
    if lib not in allowed:
        problems.append(f"unexpected system library {lib}")
    for v in versions:
        m = re.fullmatch(r"GLIBC_(\d+)\.(\d+)(?:\.\d+)?", v)
        if m and (int(m[1]), int(m[2])) > (2, 17):
            problems.append(f"{lib} symbol version {v} is newer than glibc 2.17")
names = zipfile.ZipFile(sys.argv[2]).namelist()
if not any(re.search(r"\.dist-info/(licenses/)?LICENSE$", n) for n in names):
    problems.append("LICENSE is not in the wheel's dist-info")
if problems:
    sys.exit("wheel check failed:\n  " + "\n  ".join(problems))
print("auditwheel ok:", audit["overall_tag"], sorted(audit["versioned_symbols"]))
PY

python -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$wheel"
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
