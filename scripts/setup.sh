#!/usr/bin/env bash
# Create .venv and install uav-companion with its dependencies (idempotent).
# torch is pinned to the CPU build that pip finds on this machine (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
python -m pip install --quiet "torch==2.13.0"
python -m pip install --quiet -e '.[dev]'
# compile the numba kernels once into their on-disk cache (minutes on a fresh clone,
# seconds afterwards), so neither the first flight nor the test suite waits for the JIT
python -m app.warmup
