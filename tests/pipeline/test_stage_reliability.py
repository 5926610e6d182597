"""Stages that rerun cleanly: the renders index is the same bytes on a rerun, a killed run leaves
no half index, and the output folder's lock refuses a live earlier run and cleans up a dead one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tasks._cli import lock_path, run_stage
from tasks.subjects import SubjectsParams, make_subjects

ROOT = Path(__file__).resolve().parents[2]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _setup(tmp_path: Path, n_train: int = 1) -> tuple[Path, Path]:
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["subjects"].update(n_train=n_train, n_val=1, n_test=1)
    p["renders"].update(workers=1, modes={"train": ["line"], "val": ["line"], "test": ["line"]})
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p, sort_keys=False))
    make_subjects(SubjectsParams.from_dict(p["subjects"]), tmp_path / "subjects", progress=False)
    return params, tmp_path / "subjects"


def _renders(params: Path, subjects: Path, out: Path, **kw) -> subprocess.Popen | subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "tasks.renders", "--params", str(params), "--subjects", str(subjects),
           "--out", str(out), "--no-progress"]
    if kw.get("background"):
        return subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)


def _index_is_whole(out: Path) -> None:
    lines = [json.loads(x) for x in (out / "index.jsonl").read_text().splitlines() if x.strip()]
    assert lines
    for e in lines:
        for rel in e["images"].values():
            assert (out / rel).is_file(), rel
    listed = {rel for e in lines for rel in e["images"].values()}
    assert {p.relative_to(out).as_posix() for p in (out / "images").rglob("*.png")} == listed


def test_rerun_gives_the_same_index_bytes_and_keeps_timings_apart(tmp_path):
    params, subjects = _setup(tmp_path)
    out = tmp_path / "renders"
    r = _renders(params, subjects, out)
    assert r.returncode == 0, r.stderr
    first = (out / "index.jsonl").read_bytes()
    fails = (out / "failures.jsonl").read_bytes()
    timings = (out / "timings.jsonl").read_text()
    r = _renders(params, subjects, out)
    assert r.returncode == 0, r.stderr
    assert (out / "index.jsonl").read_bytes() == first  # the stages below stay up to date
    assert (out / "failures.jsonl").read_bytes() == fails
    assert not any(k in json.loads(line) for line in first.decode().splitlines() for k in ("seconds", "cpu_seconds"))
    rows = [json.loads(x) for x in timings.splitlines()]
    assert [r["id"] for r in rows] == ["train-00000", "val-00000", "test-00000"] and all(r["seconds"] > 0 for r in rows)
    # Only the index is a dependency of the stages that read images.
    dvc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    deps = {d for st in dvc["stages"].values() for d in (st.get("do", st).get("deps") or []) if isinstance(d, str)}
    assert not {d for d in deps if d.startswith("data/renders/") and d != "data/renders/index.jsonl"}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no lock, no temporaries


def test_subject_id_that_leaves_the_folder_is_refused(tmp_path):
    params, subjects = _setup(tmp_path)
    lines = (subjects / "test.jsonl").read_text().splitlines()
    bad = json.loads(lines[0])
    bad["id"] = "../../escaped"
    (subjects / "test.jsonl").write_text("\n".join([json.dumps(bad)] + lines[1:]) + "\n")
    r = _renders(params, subjects, tmp_path / "renders")
    assert r.returncode == 2
    err = r.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err and "'../../escaped'" in err and "test.jsonl:1" in err
    assert not (tmp_path / "renders").exists() and not list(tmp_path.rglob("escaped*"))


@pytest.mark.slow
def test_live_run_is_refused_and_a_killed_one_leaves_no_half_index(tmp_path):
    params, subjects = _setup(tmp_path, n_train=8)
    out = tmp_path / "renders"
    r = _renders(params, subjects, out)  # a complete earlier result
    assert r.returncode == 0, r.stderr
    before = (out / "index.jsonl").read_bytes()

    first = _renders(params, subjects, out, background=True)
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob(".renders.*.tmp/images/*/*.png")):  # the first run is writing
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.02)
        second = _renders(params, subjects, out)
        assert second.returncode == 2
        err = second.stderr.strip()
        assert err.startswith("error: ") and "\n" not in err and f"pid {first.pid}" in err, err
        first.send_signal(signal.SIGKILL)
        first.wait(30)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    # Killed mid-run: the previous result is whole, the lock and a temporary folder are left.
    assert (out / "index.jsonl").read_bytes() == before
    _index_is_whole(out)
    assert lock_path(out).exists()
    r = _renders(params, subjects, out)
    assert r.returncode == 0, r.stderr
    assert f"pid {first.pid}" in r.stderr and "did not finish" in r.stderr
    assert (out / "index.jsonl").read_bytes() == before
    _index_is_whole(out)
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def _hold_lock(out: Path) -> subprocess.Popen:
    code = ("import sys, time; from tasks._cli import stage_lock\n"
            "with stage_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(600)\n")
    child = subprocess.Popen([sys.executable, "-c", code, str(out)], cwd=ROOT, env=_env(), stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "held"
    return child


def test_lock_of_a_live_run_refuses_and_of_a_dead_one_starts_clean(tmp_path, capsys):
    out = tmp_path / "data" / "datasets" / "v1"
    out.mkdir(parents=True)
    (out / "train.jsonl").write_text("partial")
    ran = []
    child = _hold_lock(out)
    try:
        assert run_stage(lambda: ran.append(1), out=out, clean_stale=True) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err and f"pid {child.pid}" in err and f"kill {child.pid}" in err
        assert not ran and (out / "train.jsonl").exists()
    finally:
        child.kill()
        child.wait()
    assert lock_path(out).read_text().split() == [str(child.pid)]  # died holding it

    def body() -> None:
        assert not out.exists()  # the partial output of the dead run is gone
        out.mkdir()
        (out / "train.jsonl").write_text("whole")
        ran.append(1)

    assert run_stage(body, out=out, clean_stale=True) == 0
    assert ran == [1] and "did not finish" in capsys.readouterr().err
    assert not lock_path(out).exists()
    # A stage that resumes (training from its checkpoints) keeps what the dead run left.
    child = _hold_lock(out)
    child.kill()
    child.wait()
    assert run_stage(lambda: None, out=out) == 0 and (out / "train.jsonl").read_text() == "whole"
