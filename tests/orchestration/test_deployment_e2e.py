"""End to end with real parts: Prefect server, work pool, deployment from prefect.yaml, worker,
and the real DVC stages, on tiny parameters in a temporary copy of the repository.

The run goes the way a user drives it: ``prefect work-pool create``, ``prefect deploy``,
``prefect deployment run train-eval/default``, ``prefect worker start --run-once``. The test then
reads the flow run's state and artifacts from the server's REST API and checks that every stage
of ``dvc.yaml`` wrote its outputs. Every process it starts is stopped by its process group.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from flows.dag import REPORT_STAGES, in_role, read_stages

from .conftest import BIN, TINY_PARAMS, api, run, stop


def _deployment(repo: Path, name: str) -> dict:
    spec = yaml.safe_load((repo / "prefect.yaml").read_text())
    return next(d for d in spec["deployments"] if d["name"] == name)


@pytest.mark.slow
def test_train_eval_deployment_runs_the_pipeline(repo_copy: Path, tmp_path: Path, prefect_env: dict[str, str]):
    """`prefect deployment run train-eval/default` with a worker runs every DVC stage."""
    repo = repo_copy
    pool = _deployment(repo, "default")["work_pool"]["name"]
    prefect = str(BIN / "prefect")
    t0 = time.monotonic()
    env = prefect_env
    url = env["PREFECT_API_URL"]
    # 1. Pool and deployment, from the copy's own prefect.yaml.
    run([prefect, "work-pool", "create", pool, "--type", "process"], cwd=repo, env=env)
    run([prefect, "--no-prompt", "deploy", "--name", "default"], cwd=repo, env=env)
    (dep,) = api(url, "/deployments/filter", {"deployments": {"name": {"any_": ["default"]}}})
    assert f"prefect worker start --pool {pool}" in dep["description"]  # why it is Not Ready, and the fix
    # 2. A flow run with the tiny params, picked up by a worker that exits when it is done.
    out = run([prefect, "deployment", "run", "train-eval/default", "--param", f"params_overlay={TINY_PARAMS}"],
              cwd=repo, env=env)
    print(f"pool, deployment and flow run after {time.monotonic() - t0:.1f} s")
    run_id = re.search(r"UUID: ([0-9a-f-]{36})", out).group(1)
    log = tmp_path / "worker.log"
    with open(log, "w") as f:
        worker = subprocess.Popen([prefect, "worker", "start", "--pool", pool, "--run-once"],
                                  cwd=repo, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        worker.wait(timeout=1200)
    except subprocess.TimeoutExpired:
        pytest.fail(f"worker still running after 1200 s:\n{log.read_text()[-4000:]}")
    finally:
        stop(worker)
    print(f"worker done after {time.monotonic() - t0:.1f} s")
    # 3. The flow run completed, and published its summary.
    fr = api(url, f"/flow_runs/{run_id}")
    assert fr["state_type"] == "COMPLETED", log.read_text()[-4000:]
    arts = api(url, "/artifacts/filter", {"artifacts": {"flow_run_id": {"any_": [run_id]}}})
    by_key = {a["key"]: a for a in arts}
    assert "pipeline-summary" in by_key
    summary = by_key["pipeline-summary"]["data"]
    assert "| subjects | ran |" in summary and "n_train: 4" in summary
    # 4. Every stage of dvc.yaml ran and wrote its outputs, on the tiny params.
    stages = read_stages(repo)
    # The run's graph is DVC's: each stage's task waited on the tasks of its own upstream stages.
    tasks = {t["name"]: t for t in api(url, "/task_runs/filter", {"flow_runs": {"id": {"any_": [run_id]}}, "limit": 200})}
    for s in stages:
        waited = {i["id"] for i in tasks[f"dvc repro {s.name}"]["task_inputs"].get("wait_for", [])}
        assert waited == {tasks[f"dvc repro {u}"]["id"] for u in s.upstream}, s.name
    # A stage's log ends with its own lines, not DVC's lock-file and git hints.
    logs = [x["message"] for x in api(url, "/logs/filter", {"logs": {"flow_run_id": {"any_": [run_id]}}, "limit": 200})]
    tails = [m for m in logs if m.startswith("last lines of ")]
    assert tails and not any("git add dvc.lock" in m or "Updating lock file" in m for m in tails), tails[:3]
    for s in stages:
        assert f"| {s.name} | ran |" in summary
        for o in s.outs:
            assert (repo / o).exists(), f"{s.name}: output {o} missing"
    assert yaml.safe_load((repo / "params.yaml").read_text())["subjects"]["n_train"] == 4
    assert in_role(stages, REPORT_STAGES) and "ablation-table" in by_key
    assert "| v4.2" in by_key["ablation-table"]["data"] or "(v4.2)" in by_key["ablation-table"]["data"]
    assert (repo / "reports" / "ablation.md").is_file() and (repo / "reports" / "ablation.png").is_file()
    # The tiny profile's one claim, measured on its own two rows and published beside the tables.
    assert "claims-table" in by_key and "| v4.2 | v3.2 |" in by_key["claims-table"]["data"]
    # Training and evaluation log to the MLflow store named in params (relative to the repository root).
    params = yaml.safe_load((repo / "params.yaml").read_text())
    import mlflow

    def client_for(uri: str):
        store = uri.replace("sqlite:///", f"sqlite:///{repo}/", 1) if not uri.startswith("sqlite:////") else uri
        return mlflow.MlflowClient(tracking_uri=store)

    client = client_for(params["train"]["tracking"]["uri"])
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert runs and all(r.info.status == "FINISHED" for r in runs), [r.info for r in runs]
    # Classic ML experiments (the UI opens them on the runs table); runs named by row and stage,
    # the two-stage training's stages under its training run.
    assert all(e.tags.get("mlflow.experimentKind") == "custom_model_development" for e in client.search_experiments()
               if e.name != "Default")
    by_name = {r.info.run_name: r for r in runs}
    assert {"v4.2 / train", "v4.2 / stage1", "v4.2 / stage2", "v3.2 / single", "v4.2 / evaluate", "prior / baseline"} <= set(by_name)
    parent = by_name["v4.2 / train"].info.run_id
    assert all(by_name[f"v4.2 / {n}"].data.tags["mlflow.parentRunId"] == parent for n in ("stage1", "stage2"))

    def eval_rows() -> list[str]:
        c = client_for(params["evaluate"]["tracking"]["uri"])
        exp = c.get_experiment_by_name(params["evaluate"]["tracking"]["experiment"])
        return sorted(r.data.tags["s2ms.row"] for r in c.search_runs([exp.experiment_id]))

    rows = sorted([*params["rows"], *params["baselines"]])
    assert eval_rows() == rows  # one evaluation run per row and baseline
    # 5. Re-evaluation of a row by its table name: its evaluation runs again and replaces its run.
    res = subprocess.run([sys.executable, "-m", "flows.reevaluate", "v4.2"], cwd=repo, env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]
    assert eval_rows() == rows
    # 6. DVC knows what the report reads: up to date after the re-evaluation, stale as soon as a
    # row's metrics file changes (the report's deps are every row's metrics files).
    dvc = [sys.executable, "-m", "dvc", "status", "report"]
    assert "up to date" in run(dvc, cwd=repo, env=env)
    metrics = repo / "data" / "eval" / "v4_2" / "metrics.json"
    metrics.write_text(metrics.read_text().replace("{", '{"edited": 1, ', 1))
    status = run(dvc, cwd=repo, env=env)
    assert "changed deps" in status and "data/eval/v4_2/metrics.json" in status, status
