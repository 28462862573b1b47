#!/usr/bin/env bash
# Create .venv and install swarmplan with the pinned dependencies (torch 2.13.0 CPU).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip
python -m pip install -q -c constraints.txt -e ".[dev]"
# compile the model's and pomo's numba kernels once, into their on-disk cache, so that the
# first plan of the demo or the service does not spend ~15 s compiling
python -m api.cli plan --uavs 4 --json > /dev/null
