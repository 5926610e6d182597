#!/usr/bin/env bash
# LLaMA-Factory in its own environment, .lf-venv, beside the project's .venv: it pins
# transformers <= 5.6, the project runs a newer one. The new environment reads torch and the
# other heavy packages from .venv (a .pth line after its own site-packages, so its own pins win)
# and installs only what LLaMA-Factory needs for reading and converting data and loading
# models, at the versions its 0.9.5 release resolves to (no CUDA torch, no web UI).
# Then: .lf-venv/bin/python scripts/llamafactory_check.py data/datasets/v1 ... data/datasets/v4
set -euo pipefail
cd "$(dirname "$0")/.."
PY=".venv/bin/python"
[ -x "$PY" ] || { echo "llamafactory_env: no .venv; run scripts/setup.sh first" >&2; exit 1; }
SITE=$("$PY" -c 'import site; print(site.getsitepackages()[0])')
BASE=$("$PY" -c 'import sys; print(sys._base_executable)')
"$BASE" -m venv .lf-venv
LF_SITE=$(.lf-venv/bin/python -c 'import site; print(site.getsitepackages()[0])')
echo "$SITE" > "$LF_SITE/zz_s2ms_main.pth"
.lf-venv/bin/pip install --no-deps llamafactory==0.9.5 transformers==5.6.0 tokenizers==0.22.2 \
  "kernels>=0.12.0,<0.13" datasets==4.0.0 peft==0.18.1 trl==0.24.0 accelerate==1.11.0 \
  huggingface_hub==1.33.0 pandas==2.3.3 fsspec==2025.3.0 dill==0.3.8 multiprocess==0.70.16 \
  tyro==0.8.14 av==16.0.0 fire termcolor xxhash einops sentencepiece tiktoken shtab \
  docstring-parser typeguard
.lf-venv/bin/python -c 'import llamafactory, transformers; print("llamafactory", llamafactory.__version__, "transformers", transformers.__version__)'
