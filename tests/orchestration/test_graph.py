"""The flows run DVC's graph: each stage's task waits on its own upstream stages only, the
server records those edges (what the UI's run graph draws), and with ``parallel`` above 1
independent stages run at the same time. A real Prefect server and a real DVC pipeline of three
stages (a and b independent, c reads both) in a temporary folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .conftest import ROOT, api, run

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

# Each of a and b writes when it started and when it ended, a second apart.
_TIMED = "python -c \"import time, sys; t = time.time(); time.sleep(1.5); open(sys.argv[1], 'w').write(f'{t} {time.time()}')\""


def _stages(**extra: dict) -> dict:
    return {"stages": {
        "a": {"cmd": f"{_TIMED} a.txt", "outs": ["a.txt"]},
        "b": {"cmd": f"{_TIMED} b.txt", "outs": ["b.txt"]},
        "c": {"cmd": "cat a.txt b.txt > c.txt && echo made c.txt", "deps": ["a.txt", "b.txt"], "outs": ["c.txt"]},
        **extra,
    }}


def _pipeline(root: Path) -> Path:
    root.mkdir()
    run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=root)
    (root / "dvc.yaml").write_text(yaml.safe_dump(_stages()))
    return root


def _flow(root: Path, env: dict[str, str], parallel: int) -> dict[str, str]:
    code = ("import json, sys; from flows.train_eval import train_eval; "
            "print('RESULT', json.dumps(train_eval(repo=sys.argv[1], parallel=int(sys.argv[2]))))")
    res = subprocess.run([sys.executable, "-c", code, str(root), str(parallel)], cwd=ROOT, env={**env, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


def _task_runs(url: str, prefix: str) -> dict[str, dict]:
    runs = api(url, "/task_runs/filter", {"sort": "EXPECTED_START_TIME_DESC", "limit": 200})
    named: dict[str, dict] = {}
    for r in runs:  # newest first: keep each stage's latest task run
        if r["name"].startswith(prefix):
            named.setdefault(r["name"][len(prefix):], r)
    return named


def _parents(task_run: dict) -> set[str]:
    return {i["id"] for i in task_run["task_inputs"].get("wait_for", [])}


@pytest.mark.slow
def test_stages_wait_on_their_dvc_deps_and_run_side_by_side(tmp_path: Path, prefect_env: dict[str, str]):
    root = _pipeline(tmp_path / "pipe")
    url = prefect_env["PREFECT_API_URL"]
    # 1. parallel=2: a and b at the same time, c after both; dvc.lock records all three.
    assert _flow(root, prefect_env, 2) == {"a": "ran", "b": "ran", "c": "ran"}
    (a0, a1), (b0, b1) = (map(float, (root / f).read_text().split()) for f in ("a.txt", "b.txt"))
    assert a0 < b1 and b0 < a1, "a and b did not overlap"
    status = run([sys.executable, "-m", "dvc", "status"], cwd=root)
    assert "up to date" in status, status
    tasks = _task_runs(url, "run ")
    assert _parents(tasks["c"]) == {tasks["a"]["id"], tasks["b"]["id"]} and not _parents(tasks["a"]) | _parents(tasks["b"])
    # 2. parallel=1 (dvc repro, one at a time): the same edges; nothing to do but c, whose output went.
    (root / "c.txt").unlink()
    assert _flow(root, prefect_env, 1) == {"a": "unchanged", "b": "unchanged", "c": "restored"}
    tasks = _task_runs(url, "dvc repro ")
    assert _parents(tasks["c"]) == {tasks["a"]["id"], tasks["b"]["id"]} and not _parents(tasks["a"]) | _parents(tasks["b"])
    # 3. A failing stage: what depends on it is skipped, the flow fails naming it.
    spec = _stages(d={"cmd": "cp c.txt d.txt", "deps": ["c.txt"], "outs": ["d.txt"]})
    spec["stages"]["c"]["cmd"] = "exit 3"
    (root / "dvc.yaml").write_text(yaml.safe_dump(spec))
    code = "import sys; from flows.train_eval import train_eval; train_eval(repo=sys.argv[1], parallel=2)"
    res = subprocess.run([sys.executable, "-c", code, str(root)], cwd=ROOT, env={**prefect_env, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=600)
    assert res.returncode != 0 and "stage 'c' failed; not run: d" in res.stdout + res.stderr, res.stderr[-3000:]
