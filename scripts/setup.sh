#!/usr/bin/env bash
# Create .venv and install guide into it. torch==2.13.0 goes first: it is the CPU wheel that
# lies on this kind of machine; a bare `torch` requirement would fetch a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install -q "torch==${GUIDE_TORCH_VERSION:-2.13.0}"
.venv/bin/python -m pip install -q -e ".[dev]"
echo "guide installed in $(pwd)/.venv"
