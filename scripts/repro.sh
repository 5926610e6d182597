#!/usr/bin/env bash
# The main job of the README: set up .venv if needed, then run the pipeline on the default,
# CPU-sized parameters (dvc repro), and score the decoded example end to end.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
mkdir -p out
s2ms describe examples/ring.json --version v4 -o out/ring.v4.txt
s2ms parse out/ring.v4.txt --version v4 -o out/ring.parsed.json
s2ms score out/ring.parsed.json examples/ring.json --indent 2 > out/ring.score.json
echo "wrote out/ring.v4.txt, out/ring.parsed.json and out/ring.score.json (score $(python -c 'import json; print(json.load(open("out/ring.score.json"))["mean"]["score"])'))"
