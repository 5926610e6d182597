# Sourced by the project's scripts: no telemetry from any tool, one BLAS thread per process
# unless the caller says otherwise (the machine has two cores and the stages run in parallel).
export MLFLOW_DISABLE_TELEMETRY=true
export DO_NOT_TRACK=1
export PREFECT_SERVER_ANALYTICS_ENABLED=false
export HF_HUB_OFFLINE=1
export TRANSFORMERS_OFFLINE=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
export PATH="$PWD/.venv/bin:$PATH"
