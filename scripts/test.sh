#!/usr/bin/env bash
# The test command (what CI runs): lint, then the whole suite on two workers (pytest-xdist;
# the tests that fly live processes and links share one worker, see tests/conftest.py).
# TEST_WORKERS=0 runs it in one process.
set -euo pipefail
cd "$(dirname "$0")/.."
ruff check .
python -m pytest -q -n "${TEST_WORKERS:-2}" --dist loadgroup --durations=30 "$@"
