#!/usr/bin/env bash
# Builds the Python package in a fresh venv and runs its tests: the one set-up line of the
# README (`pip install ./crates/jeans-py`, maturin as the build backend) then pytest.
# Usage: crates/jeans-py/run_tests.sh VENV_DIR. The build uses CARGO_TARGET_DIR (default:
# the workspace's target/), so after `cargo test --release` the jeans library is reused.
set -euo pipefail
venv=${1:?usage: run_tests.sh VENV_DIR}
# Absolute: the build backend runs from the package's folder and finds maturin on PATH.
venv=$(python3 -c 'import os, sys; print(os.path.abspath(sys.argv[1]))' "$venv")
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
# The `jeans` binary of this build, for the tests that compare with the program: a run
# from Python with `jeans run` (tests/test_simulation.py), jeans.render with `jeans render`
# (tests/test_render.py).
export JEANS_BIN=${JEANS_BIN:-$CARGO_TARGET_DIR/release/jeans}
if [ ! -x "$JEANS_BIN" ]; then
    (cd "$root" && cargo build --release -p jeans-cli)
fi
if ! python3 -m venv --help >/dev/null 2>&1 || ! python3 -c 'import ensurepip' 2>/dev/null; then
    apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
fi
rm -rf "$venv"
python3 -m venv "$venv"
pip=("$venv/bin/pip" --quiet --disable-pip-version-check)
"${pip[@]}" install 'maturin>=1.7,<2' numpy pytest
# maturin from the venv (no build isolation: nothing else to download).
PATH="$venv/bin:$PATH" "${pip[@]}" install --no-build-isolation "$here"
cd "$here"
"$venv/bin/python" -c 'import jeans, numpy; print("jeans", jeans.__version__, "numpy", numpy.__version__)'
"$venv/bin/python" -m pytest -q tests
