#!/usr/bin/env bash
# A local Prefect server for the pipeline's deployments, on 127.0.0.1 only.
#
#   scripts/prefect_local.sh up [--gpu-nightly]
#                                       start the server, create the work pool, deploy train-eval/default;
#                                       --gpu-nightly also deploys reevaluate/gpu-nightly and its nightly
#                                       schedule on pool s2ms-gpu (for a server whose GPU node runs a worker)
#   scripts/prefect_local.sh run [ARGS] run train-eval/default now and a worker until it is done
#                                       (ARGS go to `prefect deployment run`, e.g.
#                                        --param params_overlay=tests/orchestration/params.tiny.yaml)
#   scripts/prefect_local.sh worker    start a long-running worker on the process pool
#   scripts/prefect_local.sh env       print the exports that point prefect at this server
#   scripts/prefect_local.sh down      stop the server and worker that `up`/`worker` started
#
# State (database, logs, PID files) lives in PREFECT_HOME, by default a folder per checkout under
# the temp dir, so nothing of it lands in the repository. S2MS_PREFECT_PORT picks the port (4200).
# Processes are started in their own session and stopped by that process group, never by name.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
root=$(pwd -P)
tag=$(printf '%s' "$root" | sha1sum | cut -c1-8)
export PREFECT_HOME=${PREFECT_HOME:-${TMPDIR:-/tmp}/s2ms-prefect-$tag}
port=${S2MS_PREFECT_PORT:-4200}
export PREFECT_API_URL="http://127.0.0.1:$port/api"
export PREFECT_SERVER_API_HOST=127.0.0.1
export PREFECT_SERVER_ANALYTICS_ENABLED=false
# The UI without upgrade prompts, sign-up modals and marketing banners (a setting of the server).
export PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT=false
PROCESS_POOL=s2ms-process
GPU_POOL=s2ms-gpu
mkdir -p "$PREFECT_HOME"

die() { echo "error: $*" >&2; exit 1; }
command -v prefect >/dev/null || die "prefect not found in .venv; run scripts/setup.sh (extra 'pipeline')"

# A PID file names a live process of ours only if that process is still a prefect command: a PID
# reused by the system for something else is never signalled.
running() { [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null && tr '\0' ' ' <"/proc/$(cat "$1")/cmdline" 2>/dev/null | grep -q prefect; }

healthy() { python -c "import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=2)" "$PREFECT_API_URL/health" 2>/dev/null; }

stop_pidfile() {  # stop the process group recorded in a PID file, then forget it
    local f=$1 pid
    [ -f "$f" ] || return 0
    pid=$(cat "$f")
    if running "$f"; then
        kill -TERM -- "-$pid" 2>/dev/null || true
        for _ in $(seq 1 30); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
        kill -0 "$pid" 2>/dev/null && kill -KILL -- "-$pid" 2>/dev/null || true
        echo "stopped $(basename "$f" .pid) (pid $pid)"
    fi
    rm -f "$f"
}

# A deployment is "Not Ready" in the UI until a worker polls its pool: the pool says so, and what to run.
describe_pool() {
    python - "$PREFECT_API_URL" "$1" "$2" <<'PY'
import json, sys, urllib.request
url, pool, how = sys.argv[1:]
body = json.dumps({"description": f"Its deployments are Not Ready until a worker polls this pool: {how}"}).encode()
req = urllib.request.Request(f"{url}/work_pools/{pool}", data=body, method="PATCH", headers={"Content-Type": "application/json"})
urllib.request.urlopen(req, timeout=30)
PY
}

up() {
    local gpu=false
    case "${1:-}" in
        "") ;;
        --gpu-nightly) gpu=true ;;
        *) die "up: unknown option $1 (the only one is --gpu-nightly)" ;;
    esac
    if running "$PREFECT_HOME/server.pid"; then
        echo "server already running at $PREFECT_API_URL (pid $(cat "$PREFECT_HOME/server.pid"))"
    else
        setsid prefect server start --host 127.0.0.1 --port "$port" >"$PREFECT_HOME/server.log" 2>&1 &
        echo $! >"$PREFECT_HOME/server.pid"
        echo "starting the Prefect server at $PREFECT_API_URL (log: $PREFECT_HOME/server.log)"
        for _ in $(seq 1 300); do
            healthy && break
            running "$PREFECT_HOME/server.pid" || die "the server exited; see $PREFECT_HOME/server.log (port $port in use? set S2MS_PREFECT_PORT)"
            sleep 0.5
        done
        healthy || die "the server did not answer within 150 s; see $PREFECT_HOME/server.log"
    fi
    local pools=("$PROCESS_POOL") which=(--name default)
    $gpu && pools+=("$GPU_POOL") && which=(--all)
    for pool in "${pools[@]}"; do
        prefect work-pool inspect "$pool" >/dev/null 2>&1 || prefect work-pool create "$pool" --type process >/dev/null
    done
    describe_pool "$PROCESS_POOL" "scripts/prefect_local.sh worker (or: prefect worker start --pool $PROCESS_POOL)"
    $gpu && describe_pool "$GPU_POOL" "on the GPU node, prefect worker start --pool $GPU_POOL"
    prefect --no-prompt deploy "${which[@]}" >"$PREFECT_HOME/deploy.log" 2>&1 || { tail -20 "$PREFECT_HOME/deploy.log" >&2; die "prefect deploy failed; full log in $PREFECT_HOME/deploy.log"; }
    echo "deployed train-eval/default (pool $PROCESS_POOL)"
    if $gpu; then
        echo "deployed reevaluate/gpu-nightly (pool $GPU_POOL, nightly at 02:30 UTC): its runs wait until a worker on the GPU node runs: prefect worker start --pool $GPU_POOL"
    else
        echo "not deployed: reevaluate/gpu-nightly (a GPU schedule; on a server with a GPU worker: scripts/prefect_local.sh up --gpu-nightly)"
    fi
    echo "UI and API: ${PREFECT_API_URL%/api}"
    echo "the deployment shows Not Ready until a worker polls $PROCESS_POOL: scripts/prefect_local.sh run starts one for a single run, scripts/prefect_local.sh worker keeps one running"
    echo "stop: scripts/prefect_local.sh down"
}

case "${1:-}" in
    up) shift; up "$@" ;;
    run)
        shift
        running "$PREFECT_HOME/server.pid" || up
        out=$(prefect deployment run train-eval/default "$@") || die "prefect deployment run failed: $out"
        echo "$out"
        id=$(printf '%s\n' "$out" | sed -n 's/.*UUID: \([0-9a-f-]\{36\}\).*/\1/p' | head -1)
        # One poll, then the worker waits for the run it picked up and exits.
        prefect worker start --pool "$PROCESS_POOL" --run-once
        # The worker exits 0 whatever the run did: the run's own state is the answer.
        state=$(python -c "import json, sys, urllib.request; print(json.load(urllib.request.urlopen(sys.argv[1]))['state_type'])" \
            "$PREFECT_API_URL/flow_runs/$id")
        echo "flow run $id: $state"
        [ "$state" = COMPLETED ] || die "the flow run ended $state; its log is in the worker output above and in the UI"
        ;;
    worker)
        running "$PREFECT_HOME/server.pid" || die "no server; run scripts/prefect_local.sh up first"
        running "$PREFECT_HOME/worker.pid" && { echo "worker already running (pid $(cat "$PREFECT_HOME/worker.pid"))"; exit 0; }
        setsid prefect worker start --pool "$PROCESS_POOL" >"$PREFECT_HOME/worker.log" 2>&1 &
        echo $! >"$PREFECT_HOME/worker.pid"
        echo "worker on $PROCESS_POOL started (pid $!, log: $PREFECT_HOME/worker.log)"
        ;;
    env)
        echo "export PREFECT_HOME='$PREFECT_HOME' PREFECT_API_URL='$PREFECT_API_URL' PREFECT_SERVER_ANALYTICS_ENABLED=false PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT=false"
        ;;
    down)
        stop_pidfile "$PREFECT_HOME/worker.pid"
        stop_pidfile "$PREFECT_HOME/server.pid"
        ;;
    *) die "usage: scripts/prefect_local.sh up [--gpu-nightly] | run [prefect deployment run args] | worker | env | down" ;;
esac
