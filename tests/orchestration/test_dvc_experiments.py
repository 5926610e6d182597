"""A tiny sweep as DVC experiments, end to end: `dvc exp run -S`, `--queue` + `dvc queue start -j 1`,
`dvc exp show`, `dvc metrics show`, and the experiments' names on their MLflow runs."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest

from .conftest import TINY_PARAMS, base_env, run

DVC = [sys.executable, "-m", "dvc"]


def _git_repo(repo: Path, env: dict[str, str]) -> None:
    """DVC experiments are git commits: the copy becomes a repository of its own."""
    run(DVC + ["config", "--local", "core.no_scm", "false"], cwd=repo, env=env)
    run(["git", "init", "-q"], cwd=repo, env=env)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@example.org", "add", "-A"], cwd=repo, env=env)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm", "tiny"], cwd=repo, env=env)


@pytest.mark.slow
def test_a_tiny_sweep_runs_as_dvc_experiments(repo_copy: Path):
    from mlflow.tracking import MlflowClient

    from flows.dag import apply_params_overlay

    repo = repo_copy
    env = base_env(GIT_AUTHOR_NAME="t", GIT_AUTHOR_EMAIL="t@example.org", GIT_COMMITTER_NAME="t",
                   GIT_COMMITTER_EMAIL="t@example.org")
    apply_params_overlay(repo, TINY_PARAMS)
    _git_repo(repo, env)
    # One variant in the workspace, then a sweep of two through the queue, one worker.
    run(DVC + ["exp", "run", "-n", "beta12", "-S", "train_rows.v4_2.stage2.beta=1.2"], cwd=repo, env=env, timeout=2400)
    for name, t in (("t05", 0.5), ("t08", 0.8)):
        run(DVC + ["exp", "run", "--queue", "-n", name, "-S", f"rows.v4_2.temperature={t}"], cwd=repo, env=env)
    # `queue start` waits until its worker is up, which takes minutes on a busy machine.
    run(DVC + ["queue", "start", "-j", "1"], cwd=repo, env=env, timeout=900)
    deadline = time.monotonic() + 2400
    while time.monotonic() < deadline:
        status = run(DVC + ["queue", "status"], cwd=repo, env=env)
        if "Queued" not in status and "Running" not in status:
            break
        time.sleep(10)
    else:
        pytest.fail(f"the queue did not finish:\n{status}")
    assert "Failed" not in status, status
    import subprocess

    res = subprocess.run(DVC + ["exp", "show", "--json"], cwd=repo, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    shown = json.loads(res.stdout)
    names = {}
    for baseline in shown:
        for exp in baseline.get("experiments") or []:
            for r in exp.get("revs") or []:
                names[r.get("name")] = r
    assert {"beta12", "t05", "t08"} <= set(names), sorted(names)
    for name in ("beta12", "t05", "t08"):
        metrics = names[name]["data"]["metrics"]
        score = metrics["data/metrics/v4_2.json"]["data"]["score"]
        assert 0.0 <= score <= 1.0
        assert set(metrics["data/metrics/v4_2.json"]["data"]) == {"score", "parse_rate", "manifold_rate", "count_acc"}
    # The MLflow runs of each experiment carry its name (the store of the project's root).
    client = MlflowClient(f"sqlite:///{repo}/mlruns/mlflow.db")
    exp = client.get_experiment_by_name("s2ms-eval")
    tags = {r.data.tags.get("s2ms.dvc_exp") for r in client.search_runs([exp.experiment_id], run_view_type=3)}
    assert {"beta12", "t05", "t08"} <= tags, tags
