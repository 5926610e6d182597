"""An evaluation split over worker processes: the setting, the pool's order and its failures.

The stage's files with one process and with two are compared in test_seeds.py (a row of two
training seeds) and here for the classical baseline.
"""

from __future__ import annotations

import json
import os

import pytest

from sketch2minsurf.workers import run_in_workers
from sketch2minsurf.evaluation.params import EvaluateParams


# Jobs of the pool: module-level functions, so that a spawned worker can import them.
def _job(i: int) -> tuple[int, int]:
    if i == 3:
        raise ValueError(f"job {i} refused")
    return i, os.getpid()


def _die(i: int) -> int:
    if i == 1:
        os._exit(3)  # a worker killed mid-job (out of memory, a signal)
    return i


def test_workers_setting_defaults_to_two_and_is_checked():
    assert EvaluateParams().workers == 2 and EvaluateParams.from_dict({"workers": 1}).workers == 1
    for bad in (0, -1, 1.5, "2", True, None):
        with pytest.raises(ValueError, match=r"^params evaluate\.workers: .* must be an integer >= 1$"):
            EvaluateParams.from_dict({"workers": bad})


def test_jobs_come_back_in_order_from_two_processes(capsys):
    done = []
    out = run_in_workers(_job, [(i,) for i in (0, 1, 2, 4, 5, 6)], 2, None, names=list("abcdef"), stage="t",
                         finished=done.append)
    assert [i for i, _ in out] == [0, 1, 2, 4, 5, 6] and sorted(done) == list(range(6))
    assert os.getpid() not in {pid for _, pid in out}
    assert "t: 6 parts on 2 worker processes" in capsys.readouterr().err


def test_a_failing_job_raises_its_error_here_and_names_the_part(capsys):
    with pytest.raises(ValueError, match="job 3 refused") as e:
        run_in_workers(_job, [(i,) for i in range(6)], 2, None, names=[f"part {i}" for i in range(6)], stage="t")
    assert "_job" in str(e.value.__cause__)  # the worker's traceback
    assert "t: part 3 failed in its worker process; stopping the others" in capsys.readouterr().err


def test_a_worker_that_dies_is_one_error_naming_the_unfinished_parts():
    with pytest.raises(RuntimeError, match=r"t: a worker process died \(.*\) with (part \d, )*part 1(, part \d)* unfinished; .*evaluate\.workers: 1"):
        run_in_workers(_die, [(i,) for i in range(4)], 2, None, names=[f"part {i}" for i in range(4)], stage="t",
                       setting="evaluate.workers")


@pytest.mark.slow
def test_the_classical_baseline_writes_the_same_files_on_two_workers(tmp_path, store, monkeypatch):
    from sketch2minsurf.evaluation import evaluate as ev
    from sketch2minsurf.evaluation.params import load_baseline

    from sketch2minsurf.settings import read_params

    from .conftest import bar_skeleton, drawn_dataset, ring_skeleton, write_params

    ds, renders = drawn_dataset(tmp_path / "drawn", [ring_skeleton(), bar_skeleton(), ring_skeleton(0.4)],
                                [ring_skeleton(0.5), bar_skeleton()])
    monkeypatch.setattr(ev, "BASELINE_CHUNK", 1)  # a set (of max_images 2) in two jobs: its lines are put back in order
    outs = {}
    for workers in (1, 2):
        data = read_params(write_params(tmp_path / f"p{workers}.yaml", store, "eval-workers", workers=workers))
        params = EvaluateParams.from_dict(data["evaluate"])
        outs[workers] = tmp_path / f"w{workers}"
        ev.evaluate_baseline("classical", load_baseline(data["baselines"], "classical"), params, ds, renders, outs[workers],
                             progress=False)
    for name in ("predictions.jsonl", "metrics.json", "image_scores.json"):
        assert (outs[1] / name).read_bytes() == (outs[2] / name).read_bytes(), name
    assert [json.loads((outs[w] / "run.json").read_text())["workers"] for w in (1, 2)] == [1, 2]
    assert len((outs[2] / "predictions.jsonl").read_text().splitlines()) == 2 * 5
