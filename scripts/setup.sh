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
    log=.venv/install.log
    echo "setting up .venv (torch 2.13.0 CPU wheel, then the project and its extras; log: $log)" >&2
    if ! { .venv/bin/python -m pip install "torch==2.13.0" \
           && .venv/bin/python -m pip install -e ".[geometry,ml,dev,data,pipeline,studio]"; } >"$log" 2>&1; then
        tail -n 25 "$log" >&2
        echo "error: installing the project failed; the full log is in $log" >&2
        exit 1
    fi
    touch "$stamp"
fi
# Off-screen rendering: the vtk wheel draws through the system's EGL, and Mesa's software
# rasteriser needs neither a GPU nor a display. Install it when it is missing and we may.
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; then
    egl_pkgs="libegl1 libegl-mesa0 libgl1-mesa-dri"
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "installing the EGL/Mesa libraries off-screen rendering needs ($egl_pkgs)" >&2
        { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $egl_pkgs; } \
            >.venv/apt.log 2>&1 || echo "warning: apt-get could not install $egl_pkgs (see .venv/apt.log); rendering will fail" >&2
    else
        echo "warning: libEGL not found; rendering needs it: apt-get install -y $egl_pkgs" >&2
    fi
fi
# The studio's page: three.js from the npm registry, pinned by package-lock.json (npm ci
# installs exactly the locked versions); the studio serves it itself, so no CDN is needed.
web=sketch2minsurf/studio/web
if [ ! -d "$web/node_modules/three" ]; then
    if command -v npm >/dev/null 2>&1; then
        echo "installing three.js for the studio's page (npm ci in $web)" >&2
        (cd "$web" && npm ci --no-audit --no-fund >../../../.venv/npm.log 2>&1) \
            || echo "warning: npm ci failed (see .venv/npm.log); the studio's 3-D view will not load" >&2
    else
        echo "warning: npm not found; the studio's 3-D view needs it: apt-get install -y npm, then rerun" >&2
    fi
fi
# The studio's browser test drives Debian's chromium through Playwright (no downloaded browser).
if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "installing chromium for the studio's browser test" >&2
        { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; } \
            >>.venv/apt.log 2>&1 || echo "warning: apt-get could not install chromium (see .venv/apt.log); the browser test will be skipped" >&2
    else
        echo "warning: chromium not found; the studio's browser test is skipped without it: apt-get install -y chromium" >&2
    fi
fi
