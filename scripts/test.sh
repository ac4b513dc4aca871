#!/usr/bin/env bash
# The test suite on CPU (the README's test command calls this after setup).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
.venv/bin/python -m pytest "$@"
