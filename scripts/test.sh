#!/usr/bin/env bash
# Install tlfm-rs with its test extras, then run every Python and Rust test.
# pytest's exit code 5 ("no tests collected") is a failure here, not a pass.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -e ".[test]"
python -m pytest -q
cargo test --release
