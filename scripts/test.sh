#!/usr/bin/env bash
# The test command of the README: set up .venv if needed, then run the whole suite.
# Extra arguments go to pytest. pytest's exit code 5 (no tests collected) counts as failure.
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh || { echo "error: set-up failed" >&2; exit 1; }
source scripts/env.sh
.venv/bin/python -m pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
    echo "error: pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
