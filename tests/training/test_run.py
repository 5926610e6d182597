"""Stages end to end on the tiny model: LoRA, MLflow, two-stage hand-over, checkpoints and resume."""

from __future__ import annotations

import json

import pytest
import torch
from transformers import TrainerCallback

from sketch2minsurf.training.data import load_ground_truth, load_records
from sketch2minsurf.training.params import StageParams, TrainParams
from sketch2minsurf.training.run import run_stage, run_training


def _params(tracking, **kw):
    base = dict(recipe="two_stage", stage1=StageParams(0.5, 2), stage2=StageParams(1.6, 2), batch_size=2, grad_accum=2,
                learning_rate=5e-3, save_steps=2, logging_steps=1, tracking=tracking, lora=dict(rank=4, alpha=8))
    base.update(kw)
    return TrainParams.from_dict({k: (v.__dict__ if hasattr(v, "__dataclass_fields__") else v) for k, v in base.items()})


def _mlflow(tracking):
    import mlflow

    mlflow.set_tracking_uri(tracking.uri)
    return mlflow


@pytest.mark.slow
def test_two_stage_lora_changes_adapter_only_and_tracks(tiny_model_dir, tiny_data, tracking, tmp_path):
    from safetensors.torch import load_file

    ds, renders = tiny_data
    p = _params(tracking)
    out = tmp_path / "train"
    summary = run_training(p, base_model=tiny_model_dir, dataset_dir=ds, renders_dir=renders, out_dir=out, lock_path=None,
                           row="v4_2", title="v4.2")
    assert set(summary["runs"]) == {"stage1", "stage2"} and summary["adapter"] == "stage2/adapter"
    assert json.loads((out / "train.json").read_text())["runs"] == summary["runs"]

    # LoRA weights moved from their init (B starts at zero), base weights are untouched.
    a1 = load_file(out / "stage1" / "adapter" / "adapter_model.safetensors")
    a2 = load_file(out / "stage2" / "adapter" / "adapter_model.safetensors")
    lora_b = [k for k in a1 if "lora_B" in k]
    assert lora_b and any(a1[k].abs().max() > 0 for k in lora_b)
    assert any(not torch.equal(a1[k], a2[k]) for k in a1)  # stage two trained on from stage one
    assert not any("base_layer" in k for k in a1)
    base = load_file(next(tiny_model_dir.glob("*.safetensors")))
    from sketch2minsurf.models.load import load_vlm
    from peft import PeftModel

    fresh = {k: v.clone() for k, v in load_vlm(tiny_model_dir, dtype="float32")[0].state_dict().items()}
    model, _ = load_vlm(tiny_model_dir, dtype="float32")
    peft_model = PeftModel.from_pretrained(model, str(out / "stage2" / "adapter"))
    frozen = {k.replace("base_model.model.", "").replace(".base_layer", ""): v for k, v in peft_model.state_dict().items()
              if "lora_" not in k}
    assert frozen.keys() == fresh.keys() and all(torch.equal(frozen[k], fresh[k]) for k in fresh)
    merged = peft_model.merge_and_unload().state_dict()  # merging folds the adapter in ...
    assert any(not torch.equal(merged[k], fresh[k]) for k in fresh)
    again = load_file(next(tiny_model_dir.glob("*.safetensors")))
    assert all(torch.equal(base[k], again[k]) for k in base)  # ... but the base folder never changes

    # MLflow: one finished run per stage holding the parameters and curves.
    mlflow = _mlflow(tracking)
    for name, beta in (("stage1", 0.5), ("stage2", 1.6)):
        run = mlflow.get_run(summary["runs"][name])
        assert run.info.status == "FINISHED"
        prm = run.data.params
        assert prm["beta"] == str(beta) and prm["steps"] == "2" and prm["stage"] == name
        assert prm["dataset_version"] == "v4" and prm["dataset_dvc_md5"] == "untracked"
        assert prm["train.lora.rank"] == "4" and prm["train.learning_rate"] == "0.005"
        assert {"loss", "accuracy", "s2ms_factor", "ce"} <= set(run.data.metrics)
        arts = {a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id)}
        assert {"adapter", "resolved_config.json", "curves.csv"} <= arts
    assert mlflow.get_run(summary["runs"]["stage2"]).data.params["init_adapter"].endswith("stage1/adapter")

    # One training run, named by the row, holds the two stage runs as children and spans them.
    parent = mlflow.get_run(summary["training_run"])
    kids = [mlflow.get_run(summary["runs"][n]) for n in ("stage1", "stage2")]
    assert parent.info.run_name == "v4.2 / train" and parent.info.status == "FINISHED"
    assert [k.info.run_name for k in kids] == ["v4.2 / stage1", "v4.2 / stage2"]
    assert all(k.data.tags["mlflow.parentRunId"] == parent.info.run_id for k in kids)
    assert parent.info.start_time <= kids[0].info.start_time and kids[1].info.end_time <= parent.info.end_time
    assert parent.data.params["stage2.beta"] == "1.6" and parent.data.params["recipe"] == "two_stage"
    assert "train.json" in {a.path for a in mlflow.MlflowClient().list_artifacts(parent.info.run_id)}
    exp = mlflow.get_experiment(parent.info.experiment_id)
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"


class _Crash(TrainerCallback):
    def on_step_end(self, args, state, control, **kw):
        if state.global_step == 3:
            raise RuntimeError("simulated crash")


@pytest.mark.slow
def test_crash_marks_failed_and_rerun_resumes(tiny_model_dir, tiny_data, tracking, tmp_path):
    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    p = _params(tracking, recipe="single", single=StageParams(0.0, 4))
    out = tmp_path / "single"
    with pytest.raises(RuntimeError, match="simulated"):
        run_stage("single", p.single, p, base_model=tiny_model_dir, records=recs, out_dir=out, callbacks=[_Crash()])
    run_id = (out / "mlflow_run_id").read_text().strip()
    mlflow = _mlflow(tracking)
    assert mlflow.get_run(run_id).info.status == "FAILED"
    assert (out / "checkpoints" / "checkpoint-2").is_dir() and not (out / "run.json").exists()

    info = run_stage("single", p.single, p, base_model=tiny_model_dir, records=recs, out_dir=out)
    assert info["run_id"] == run_id and info["resumed_from"].endswith("checkpoint-2") and info["global_step"] == 4
    run = mlflow.get_run(run_id)
    assert run.info.status == "FINISHED"
    steps = [m.step for m in mlflow.MlflowClient().get_metric_history(run_id, "loss")]
    assert max(steps) == 4 and 3 in steps  # curves go on from the checkpoint
    # A finished stage is not trained again.
    assert run_stage("single", p.single, p, base_model=tiny_model_dir, records=recs, out_dir=out) == info


def test_bad_train_params_name_the_fix():
    with pytest.raises(ValueError, match="allowed: single, two_stage"):
        TrainParams.from_dict({"recipe": "three_stage"})
    with pytest.raises(ValueError, match="unknown key"):
        TrainParams.from_dict({"lora": {"rnak": 4}})
    with pytest.raises(ValueError, match="allowed: v1, v2, v3, v4"):
        TrainParams.from_dict({"version": "v9"})


def test_dataset_hash_from_dvc_lock(tmp_path):
    from sketch2minsurf.training.tracking import dataset_hash

    lock = tmp_path / "dvc.lock"
    lock.write_text("schema: '2.0'\nstages:\n  dataset@v4:\n    cmd: x\n    outs:\n    - path: data/datasets/v4\n"
                    "      hash: md5\n      md5: abc123.dir\n")
    assert dataset_hash("data/datasets/v4", lock) == "abc123.dir"
    assert dataset_hash("data/datasets/v1", lock) == "untracked"
    assert dataset_hash("data/datasets/v4", tmp_path / "missing.lock") == "untracked"


@pytest.mark.slow
def test_the_same_seed_trains_the_same_adapter(tiny_model_dir, tiny_data, tracking, tmp_path):
    """Two runs of a stage with the same seed write byte-identical adapters (the LoRA matrices
    are drawn before the Trainer seeds torch), and another seed writes another adapter."""
    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))[:4]
    torch.manual_seed(12345)  # whatever state the generator was left in must not matter
    weights = []
    for k, seed in enumerate((0, 0, 1)):
        p = _params(tracking, recipe="single", single=StageParams(0.0, 1), seed=seed, save_steps=10)
        run_stage("single", p.single, p, base_model=tiny_model_dir, records=recs, out_dir=tmp_path / f"r{k}")
        weights.append((tmp_path / f"r{k}" / "adapter" / "adapter_model.safetensors").read_bytes())
        torch.rand(7)  # move the global generator on between the runs
    assert weights[0] == weights[1]
    assert weights[0] != weights[2]


def test_experiments_are_classic_ml_experiments(tracking):
    """New experiments, and those of a store made without the tag, get MLflow's "Machine
    learning" type, so that the UI opens them on the runs table; a type chosen by hand stays."""
    from sketch2minsurf.training.tracking import CLASSIC_KIND, EXPERIMENT_KIND_TAG, ensure_experiment

    mlflow = _mlflow(tracking)
    ensure_experiment(tracking.uri, tracking.experiment, tracking.artifacts)
    client = mlflow.MlflowClient(tracking.uri)
    assert client.get_experiment_by_name(tracking.experiment).tags[EXPERIMENT_KIND_TAG] == CLASSIC_KIND
    old = client.create_experiment("old")
    chosen = client.create_experiment("chosen", tags={EXPERIMENT_KIND_TAG: "genai_development"})
    for name in ("old", "chosen"):
        ensure_experiment(tracking.uri, name, tracking.artifacts)
    assert client.get_experiment(old).tags[EXPERIMENT_KIND_TAG] == CLASSIC_KIND
    assert client.get_experiment(chosen).tags[EXPERIMENT_KIND_TAG] == "genai_development"
