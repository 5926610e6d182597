"""The GPU path on the tiny model: bf16, gradient checkpointing, a CUDA-placed VLM. Skipped without a GPU."""

from __future__ import annotations

import pytest
import torch

from sketch2minsurf.training.data import load_ground_truth, load_records
from sketch2minsurf.training.params import StageParams, TrainParams
from sketch2minsurf.training.run import run_stage


@pytest.mark.gpu
def test_bf16_checkpointed_stage_on_cuda(tiny_model_dir, tiny_data, tracking, tmp_path):
    import mlflow

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    p = TrainParams.from_dict({"recipe": "single", "single": {"beta": 1.6, "steps": 2}, "batch_size": 2, "grad_accum": 2,
                               "dtype": "bfloat16", "gradient_checkpointing": True, "save_steps": 2, "logging_steps": 1,
                               "tracking": tracking.__dict__, "lora": {"rank": 4, "alpha": 8}})
    info = run_stage("single", p.single, p, base_model=tiny_model_dir, records=recs, out_dir=tmp_path / "gpu")
    assert info["global_step"] == 2 and torch.isfinite(torch.tensor(info["train_loss"]))
    mlflow.set_tracking_uri(tracking.uri)
    assert mlflow.get_run(info["run_id"]).info.status == "FINISHED"


@pytest.mark.gpu
def test_load_vlm_places_model_on_cuda(tiny_model_dir):
    from sketch2minsurf.models.load import load_vlm

    model, _ = load_vlm(tiny_model_dir, dtype="bfloat16", device="cuda")
    assert next(model.parameters()).device.type == "cuda" and next(model.parameters()).dtype == torch.bfloat16
