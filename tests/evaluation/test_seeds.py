"""A row trained with several seeds: one process trains every seed's folder, one evaluation
scores every seed's adapter on the same images (tiny model, shrunk sizes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sketch2minsurf.training.params import TrainParams

from .conftest import TEST_SETS, write_params


def _train_params(tracking, seeds):
    return TrainParams.from_dict({
        "version": "v4", "recipe": "single", "single": {"beta": 0.0, "steps": 1}, "batch_size": 2, "grad_accum": 1,
        "learning_rate": 5e-3, "save_steps": 10, "logging_steps": 1, "lora": {"rank": 4, "alpha": 8},
        "seeds": seeds, "tracking": tracking.__dict__})


@pytest.fixture(scope="module")
def seeded(tiny_model_dir, tiny_data, tmp_path_factory):
    """A row's training with seeds [3, 5], as ``train@<key>`` writes it."""
    from sketch2minsurf.training.params import TrackingParams
    from sketch2minsurf.training.run import run_seeds

    root = tmp_path_factory.mktemp("seeded")
    tracking = TrackingParams(uri=f"sqlite:///{root}/mlruns/mlflow.db", artifacts=str(root / "mlruns" / "artifacts"),
                              experiment="train-seeds")
    ds, renders = tiny_data
    out = root / "train" / "t"
    summary = run_seeds(_train_params(tracking, [3, 5]), base_model=tiny_model_dir, dataset_dir=ds, renders_dir=renders,
                        out_dir=out, lock_path=None, row="t", title="v0.1")
    return out, summary, tracking


@pytest.mark.slow
def test_every_seed_trains_into_its_folder_in_one_call(seeded):
    from safetensors.torch import load_file

    out, summary, tracking = seeded
    assert summary["seeds"] == [3, 5] and summary["seed_trainings"] == {"5": "seeds/5"}
    on_disk = json.loads((out / "train.json").read_text())
    assert on_disk["seeds"] == [3, 5] and on_disk["params"]["seed"] == 3 and on_disk["adapter"] == "single/adapter"
    other = json.loads((out / "seeds" / "5" / "train.json").read_text())
    assert other["params"]["seed"] == 5 and "seeds" not in other  # a seed's folder is a plain training folder
    a = load_file(out / "single" / "adapter" / "adapter_model.safetensors")
    b = load_file(out / "seeds" / "5" / "single" / "adapter" / "adapter_model.safetensors")
    assert a.keys() == b.keys() and any(not np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)  # other seed, other adapter

    import mlflow

    mlflow.set_tracking_uri(tracking.uri)
    runs = {on_disk["runs"]["single"]: "3", other["runs"]["single"]: "5"}
    for rid, seed in runs.items():
        run = mlflow.get_run(rid)
        assert run.data.tags["seed"] == seed and run.data.params["train.seed"] == seed
    assert mlflow.get_run(other["runs"]["single"]).info.run_name.startswith("v0.1 seed 5")


def test_bad_seeds_are_one_line():
    for bad in ([], [0, 0], [-1], "0,1", [0.5], [True]):
        with pytest.raises(ValueError, match="train.seeds"):
            TrainParams.from_dict({"seeds": bad})
    assert TrainParams.from_dict({"seeds": [2, 0]}).seed_list() == (2, 0)
    assert TrainParams.from_dict({"seed": 4}).seed_list() == (4,)


@pytest.mark.slow
def test_evaluation_scores_every_seed_on_the_same_images(seeded, eval_data, store, tmp_path):
    from tasks import evaluate as stage

    train_dir, _, _ = seeded
    params = write_params(tmp_path / "params.yaml", store, "eval-seeds")
    ds, renders = eval_data
    out = tmp_path / "eval" / "r1"
    assert stage.main(["--params", str(params), "--row", "r1", "--train", str(train_dir), "--dataset", str(ds),
                       "--renders", str(renders), "--out", str(out)]) == 0

    first = [json.loads(s) for s in (out / "predictions.jsonl").read_text().splitlines()]
    extra = [json.loads(s) for s in (out / "seed_predictions.jsonl").read_text().splitlines()]
    assert "seed" not in first[0] and {d["seed"] for d in extra} == {5}
    assert [(d["test_set"], d["id"]) for d in extra] == [(d["test_set"], d["id"]) for d in first]  # the same images

    m = json.loads((out / "metrics.json").read_text())
    o = m["overall"]
    assert set(m["seeds"]) == {"3", "5"} and o["seeds"] == 2
    assert m["seeds"]["3"]["score"] == pytest.approx(o["score"])  # the row's numbers are its first seed's
    scores = [m["seeds"][s]["score"] for s in ("3", "5")]
    assert o["score_seed_mean"] == pytest.approx(np.mean(scores))
    assert (o["score_seed_min"], o["score_seed_max"]) == (pytest.approx(min(scores)), pytest.approx(max(scores)))
    assert o["score_ci_low"] <= o["score"] <= o["score_ci_high"]
    assert o["score_seed_ci_low"] <= o["score_seed_mean"] <= o["score_seed_ci_high"]

    img = json.loads((out / "image_scores.json").read_text())
    assert [r["seed"] for r in img["runs"]] == [3, 5] and img["test_sets"] == list(TEST_SETS)
    for run, lines in zip(img["runs"], (first, extra)):
        for s in TEST_SETS:
            mine = [d for d in lines if d["test_set"] == s]
            assert run["test_sets"][s]["ids"] == [d["id"] for d in mine]
            assert run["test_sets"][s]["score"] == pytest.approx([d["metrics"]["score"] for d in mine], abs=1e-6)
    run = json.loads((out / "run.json").read_text())
    assert run["seeds"] == [3, 5] and set(run["seconds_per_seed"]) == {"3", "5"}

    from mlflow.tracking import MlflowClient

    c = MlflowClient(f"sqlite:///{store}/mlflow.db")
    logged = c.get_run(run["mlflow_run_id"])
    assert logged.data.metrics["seed5.score"] == pytest.approx(m["seeds"]["5"]["score"])
    assert logged.data.params["training_seeds"] == "3,5"
    assert {"image_scores.json", "seed_predictions.jsonl"} <= {a.path for a in c.list_artifacts(run["mlflow_run_id"])}


@pytest.mark.slow
def test_two_worker_processes_write_the_same_files_as_one(seeded, eval_data, store, tmp_path):
    from tasks import evaluate as stage

    train_dir, _, _ = seeded
    ds, renders = eval_data
    outs = {}
    for workers in (1, 2):
        params = write_params(tmp_path / f"params{workers}.yaml", store, "eval-workers", workers=workers, samples=2,
                              max_new_tokens=12)
        outs[workers] = tmp_path / f"w{workers}"
        assert stage.main(["--params", str(params), "--row", "r1", "--train", str(train_dir), "--dataset", str(ds),
                           "--renders", str(renders), "--out", str(outs[workers])]) == 0
    for name in ("predictions.jsonl", "seed_predictions.jsonl", "metrics.json", "image_scores.json"):
        assert (outs[1] / name).read_bytes() == (outs[2] / name).read_bytes(), name
    texts = {json.loads(s)["text"] for s in (outs[2] / "seed_predictions.jsonl").read_text().splitlines()}
    assert len(texts) > 1  # sampled texts: the comparison is of something
    runs = [json.loads((outs[w] / "run.json").read_text()) for w in (1, 2)]
    assert [r["workers"] for r in runs] == [1, 2] and set(runs[1]["seconds_per_seed"]) == {"3", "5"}


@pytest.mark.slow
def test_a_worker_s_error_fails_the_stage_with_that_error(seeded, eval_data, store, tmp_path, capsys):
    import re
    import shutil

    from tasks import evaluate as stage

    train_dir, _, _ = seeded
    broken = tmp_path / "train"
    shutil.copytree(train_dir, broken)
    (broken / "seeds" / "5" / "single" / "adapter" / "adapter_model.safetensors").write_bytes(b"not weights")
    ds, renders = eval_data
    params = write_params(tmp_path / "params.yaml", store, "eval-workers-broken", workers=2)
    with pytest.raises(Exception, match="(?i)header") as e:
        stage.main(["--params", str(params), "--row", "r1", "--train", str(broken), "--dataset", str(ds),
                    "--renders", str(renders), "--out", str(tmp_path / "out")])
    assert "load_model" in str(e.value.__cause__)  # the worker's traceback comes with it
    err = capsys.readouterr().err
    assert re.search(r"r1 seed 5 \w+ failed in its worker process; stopping the others", err)
    assert not (tmp_path / "out" / "metrics.json").exists()
