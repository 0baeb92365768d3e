#!/usr/bin/env bash
# Creates the Python environment of the client test: yt, swiftsimio, pynbody, h5py at the
# versions in requirements.txt (numpy < 2.4: yt 4.4 reads SWIFT's one-element header
# arrays only with older numpy). Wheels only, so nothing is compiled. Usage: setup_venv.sh DIR
set -euo pipefail
venv=${1:?usage: setup_venv.sh DIR}
here=$(cd "$(dirname "$0")" && pwd)
if ! python3 -m venv --help >/dev/null 2>&1 || ! python3 -c 'import ensurepip' 2>/dev/null; then
    # Debian's python3 ships venv/ensurepip separately.
    apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
fi
python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check --only-binary=:all: \
    -r "$here/requirements.txt"
"$venv/bin/python" -c 'import yt, swiftsimio, pynbody, h5py, numpy; print("client venv:", "yt", yt.__version__, "swiftsimio", swiftsimio.__version__, "pynbody", pynbody.__version__, "h5py", h5py.__version__, "numpy", numpy.__version__)'
