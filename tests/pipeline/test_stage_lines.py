"""A stage's log as a person reads it in a file: its first line says what it will do, its last
what it made; progress comes as plain lines, never a ``\\r`` bar; bad input stays one line."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]


def test_a_stage_run_into_a_file_says_what_it_does_and_what_it_made(tmp_path):
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["subjects"].update(n_train=12, n_val=2, n_test=3)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"subjects": p["subjects"]}))
    log = tmp_path / "log"
    env = {"PATH": str(Path(sys.executable).parent), "PYTHONPATH": str(ROOT), "HOME": str(tmp_path)}
    with open(log, "w") as f:  # one file for both streams, as `dvc repro > log 2>&1` gives
        rc = subprocess.call([sys.executable, "-m", "tasks.subjects", "--params", str(params), "--out", str(tmp_path / "s")],
                             cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT, timeout=120)
    text = log.read_text()
    assert rc == 0, text
    assert "\r" not in text
    lines = text.splitlines()
    assert lines[0] == f"subjects: generating the train, val and test subjects of {params} into {tmp_path / 's'}"
    assert re.fullmatch(rf"subjects: made {re.escape(str(tmp_path / 's'))}: 12 train, 2 val, 3 test subjects \([\d.]+ s\)",
                        lines[-1]), lines[-1]
    train = [s for s in lines if s.startswith("subjects train: ")]
    # start, every ceil(12 / 10) = 2 subjects (2, 4, ..., 10), done
    assert train[0] == "subjects train: start, 12 subjects" and train[-1].startswith("subjects train: done, 12/12 subjects in ")
    assert [int(re.match(r"subjects train: (\d+)/12", s).group(1)) for s in train[1:-1]] == [2, 4, 6, 8, 10]
    assert all(" left" in s and "subjects/s" in s for s in train[1:-1])


def test_bad_input_is_still_one_line_on_stderr(tmp_path):
    r = subprocess.run([sys.executable, "-m", "tasks.subjects", "--params", str(tmp_path / "none.yaml"),
                        "--out", str(tmp_path / "s")], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env={"PATH": str(Path(sys.executable).parent), "PYTHONPATH": str(ROOT), "HOME": str(tmp_path)})
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("error: ")
    assert r.stdout.startswith("subjects: generating")  # what it set out to do, then no "made" line
    assert "made" not in r.stdout
