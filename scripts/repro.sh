#!/usr/bin/env bash
# The main job of the README: set up .venv if needed, then run the whole DVC pipeline
# (dvc.yaml) on the parameters in params.yaml. Extra arguments go to `dvc repro`
# (for example a stage name: `bash scripts/repro.sh renders`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
dvc config core.analytics false
start=$(date +%s)
dvc repro "$@"
echo "dvc repro finished in $(( $(date +%s) - start )) s; outputs are under data/ (dvc dag shows the stages)"
