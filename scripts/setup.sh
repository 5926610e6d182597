#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment in .venv with everything the pipeline
# and the tests need. Idempotent: a second run only checks what is installed.
# Torch is installed first and pinned to the CPU wheel (torch==2.13.0): any looser requirement
# would make pip pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
export PIP_DISABLE_PIP_VERSION_CHECK=1
stamp=.venv/.s2ms-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q "torch==2.13.0"
    .venv/bin/python -m pip install -q -e ".[geometry,ml,dev,data]"
    touch "$stamp"
fi
