"""benchmarks/repro_times.py reads the parts' times out of a `dvc repro` log."""

from __future__ import annotations

import json

from benchmarks.repro_times import main, parts, read_log

LOG = """\
Running stage 'renders':
> python -m tasks.renders --params params.yaml --out data/renders
renders: made data/renders: 3249 of 3250 subjects rendered, 1 failed, on 2 worker(s) (300.5 s)
Updating lock file 'dvc.lock'
Running stage 'train@v4_2':
train v4_2: made data/train/v4_2: the two_stage adapter stage2/adapter (stage1 3 steps), train.json (20.0 s)
Running stage 'train@v3_2':
train v3_2: made data/train/v3_2: the single adapter single/adapter (single 6 steps), train.json (10.0 s)
Running stage 'decode_predictions@v4_2':
decode v4_2: done, 40/40 skeletons in 02:20 (3.5 s/skeleton)
decode_predictions v4_2: made data/surfaces/v4_2: 120 of 120 predictions parsed (144.8 s)
dvc repro finished in 500 s; outputs are under data/ (dvc dag shows the stages)
"""


def test_the_parts_add_up_the_stages_own_seconds(tmp_path, capsys):
    log = tmp_path / "repro.log"
    log.write_text(LOG)
    got = read_log(log)
    assert got["ran"] == ["renders", "train@v4_2", "train@v3_2", "decode_predictions@v4_2"]
    assert got["stages"] == {"renders": 300.5, "train@v4_2": 20.0, "train@v3_2": 10.0, "decode_predictions@v4_2": 144.8}
    assert got["total"] == 500.0
    assert parts(got["stages"]) == {"renders": (1, 300.5), "train": (2, 30.0), "decode_predictions": (1, 144.8)}
    assert main([str(log), "--json", str(tmp_path / "t.json")]) == 0
    out = capsys.readouterr().out
    assert "outside the stages' own lines (DVC, process starts): 25 s" in out
    assert json.loads((tmp_path / "t.json").read_text())["parts"]["train"] == {"stages": 2, "seconds": 30.0}


def test_a_log_without_stages_is_a_one_line_error(tmp_path, capsys):
    log = tmp_path / "other.log"
    log.write_text("hello\n")
    assert main([str(log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no stage's 'made ... (N s)' line" in err[0]
    assert main([str(tmp_path / "missing.log")]) == 2
