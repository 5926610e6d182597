"""The evaluate stage end to end on the tiny model: files of the contract, one MLflow run per row."""

from __future__ import annotations

import json

import pytest

from sketch2minsurf.metrics import METRIC_KEYS
from tasks import evaluate as stage

from .conftest import TEST_SETS, write_params


def _run(params, row, train_dir, eval_data, out):
    ds, renders = eval_data
    return stage.main(["--params", str(params), "--row", row, "--train", str(train_dir), "--dataset", str(ds),
                       "--renders", str(renders), "--out", str(out)])


def _client(store):
    from mlflow.tracking import MlflowClient

    return MlflowClient(f"sqlite:///{store}/mlflow.db")


def _active(store, row, experiment="eval-contract"):
    from mlflow.entities import ViewType

    c = _client(store)
    exp = c.get_experiment_by_name(experiment)
    return c.search_runs([exp.experiment_id], f"tags.`s2ms.row` = '{row}'", run_view_type=ViewType.ACTIVE_ONLY)


@pytest.mark.slow
def test_evaluate_writes_the_contract_files_and_one_run_per_row(train_dir, eval_data, store, tmp_path):
    out = tmp_path / "eval" / "r1"
    params = write_params(tmp_path / "params.yaml", store, "eval-contract", samples=2)
    assert _run(params, "r1", train_dir, eval_data, out) == 0

    # predictions.jsonl: test-set order, then file order, then sample
    lines = [json.loads(s) for s in (out / "predictions.jsonl").read_text().splitlines()]
    assert len(lines) == len(TEST_SETS) * 2 * 2
    assert [(d["test_set"], d["sample"]) for d in lines[:4]] == [("line", 0), ("line", 1), ("line", 0), ("line", 1)]
    assert [d["test_set"] for d in lines[::4]] == list(TEST_SETS)
    for d in lines:
        assert set(d) == {"row", "test_set", "id", "sample", "text", "status", "reason", "frame", "skeleton", "metrics"}
        assert d["row"] == "r1" and isinstance(d["text"], str) and d["frame"] == "camera"
        assert d["status"] in ("ok", "parse_failed", "invalid") and (d["skeleton"] is None) == (d["status"] != "ok")
        assert set(d["metrics"]) == set(METRIC_KEYS)

    # metrics.json: overall = mean of the set means; the spreads
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["test_sets"]) == set(TEST_SETS)
    for name, entry in m["test_sets"].items():
        assert set(entry) == {*METRIC_KEYS, "parse_failure_rate", "count"} and entry["count"] == 2
        mine = [d for d in lines if d["test_set"] == name]
        assert entry["parse_failure_rate"] == pytest.approx(sum(d["status"] != "ok" for d in mine) / len(mine))
    assert set(m["overall"]) == {*METRIC_KEYS, "parse_failure_rate", "score_std", "score_sample_std", "score_ci_low",
                                 "score_ci_high", "seeds"}
    assert m["overall"]["seeds"] == 1 and "seeds" not in m  # one training seed: no per-seed numbers
    assert m["overall"]["score_ci_low"] <= m["overall"]["score"] <= m["overall"]["score_ci_high"]
    assert m["overall"]["score"] == pytest.approx(sum(e["score"] for e in m["test_sets"].values()) / len(TEST_SETS))

    # run.json and the MLflow run
    run = json.loads((out / "run.json").read_text())
    assert {k: run[k] for k in ("row", "name", "experiment", "images_per_set", "samples")} == \
        {"row": "r1", "name": "v0.1", "experiment": "eval-contract", "images_per_set": 2, "samples": 2}
    (active,) = _active(store, "r1")
    assert active.info.run_id == run["mlflow_run_id"] and active.info.run_name == "v0.1 / evaluate"
    assert active.info.status == "FINISHED"
    # The run spans the stage's work (it is logged once the work is done), not the logging alone.
    took = (active.info.end_time - active.info.start_time) / 1000
    assert run["seconds"] - 1.0 <= took <= run["seconds"] + 0.01, (took, run["seconds"])
    # A classic ML experiment, so that the MLflow UI opens it on the runs table.
    assert _client(store).get_experiment_by_name("eval-contract").tags["mlflow.experimentKind"] == "custom_model_development"
    tags, p, mm = active.data.tags, active.data.params, active.data.metrics
    assert {k: tags[k] for k in ("s2ms.kind", "s2ms.row", "s2ms.name", "s2ms.label", "s2ms.method", "s2ms.tables",
                                 "s2ms.order", "s2ms.arch", "s2ms.recipe", "s2ms.training_runs")} == {
        "s2ms.kind": "evaluation", "s2ms.row": "r1", "s2ms.name": "v0.1", "s2ms.label": "sampled", "s2ms.method": "model",
        "s2ms.tables": "ablation,architecture", "s2ms.order": "001", "s2ms.arch": "qwen2_vl", "s2ms.recipe": "two_stage",
        "s2ms.training_runs": "run-one,run-two"}
    assert {k: p[k] for k in ("version", "training", "recipe", "steps", "beta_stage1", "beta_stage2", "temperature", "top_p",
                              "samples", "images_per_set", "data_fraction", "base_model")} == {
        "version": "v4", "training": "t", "recipe": "two_stage", "steps": "7", "beta_stage1": "0.5", "beta_stage2": "1.6",
        "temperature": "1.0", "top_p": "0.95", "samples": "2", "images_per_set": "2", "data_fraction": "0.5", "base_model": "tiny"}
    assert "prompt" in p
    assert mm["score"] == pytest.approx(m["overall"]["score"]) and "score_sample_std" in mm
    assert mm["score.line"] == pytest.approx(m["test_sets"]["line"]["score"]) and "parse_failure_rate.scan" in mm
    arts = {a.path for a in _client(store).list_artifacts(run["mlflow_run_id"])}
    assert arts == {"predictions.jsonl", "metrics.json", "image_scores.json", "seed_predictions.jsonl"}
    assert (out / "seed_predictions.jsonl").read_text() == ""

    # A rerun replaces the row's run (and, seeded, repeats its sampled texts); another row keeps its own.
    first = (out / "predictions.jsonl").read_text()
    assert _run(params, "r0", train_dir, eval_data, tmp_path / "eval" / "r0") == 0
    assert _run(params, "r1", train_dir, eval_data, out) == 0
    assert (out / "predictions.jsonl").read_text() == first
    (again,) = _active(store, "r1")
    assert again.info.run_id != run["mlflow_run_id"] == _client(store).get_run(run["mlflow_run_id"]).info.run_id
    assert _client(store).get_run(run["mlflow_run_id"]).info.lifecycle_stage == "deleted"
    assert json.loads((out / "run.json").read_text())["mlflow_run_id"] == again.info.run_id
    (r0,) = _active(store, "r0")
    assert r0.data.tags["s2ms.order"] == "000" and r0.data.tags["s2ms.arch"] == "qwen2_vl"  # from the base model


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_bad_rows_and_params_exit_2_with_one_line(train_dir, eval_data, store, tmp_path, capsys):
    import yaml

    params = write_params(tmp_path / "params.yaml", store)
    assert _run(params, "nope", train_dir, eval_data, tmp_path / "o") == 2
    assert "no rows.nope" in _one_line_error(capsys)

    data = yaml.safe_load(params.read_text())
    data["rows"]["r0"]["version"] = "v2"
    params.write_text(yaml.safe_dump(data))
    assert _run(params, "r0", train_dir, eval_data, tmp_path / "o") == 2
    assert "trained on v4" in _one_line_error(capsys)

    for bad, says in (({"samples": 0}, "evaluate.samples"), ({"test_sets": ["line", "drawn"]}, "test_drawn.jsonl"),
                      ({"topk": 3}, "unknown key")):
        write_params(params, store, **bad)
        assert _run(params, "r0", train_dir, eval_data, tmp_path / "o") == 2
        assert says in _one_line_error(capsys)
    data = yaml.safe_load(params.read_text())
    data["rows"]["r0"]["top_p"] = 1.5
    params.write_text(yaml.safe_dump(data))
    assert _run(params, "r0", train_dir, eval_data, tmp_path / "o") == 2
    assert "rows.r0.top_p" in _one_line_error(capsys)
    assert not (tmp_path / "o").exists()
    assert stage.main(["--params", str(tmp_path / "missing.yaml"), "--row", "r0", "--train", "t", "--dataset", "d",
                       "--renders", "r", "--out", "o"]) == 2
    assert "no such params file" in _one_line_error(capsys)
