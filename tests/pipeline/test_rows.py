"""The ablation rows as params.yaml and dvc.yaml declare them: every row names a training that
exists, with the same dataset version; the trainings and base models resolve into valid settings;
the DVC graph has one train/evaluate/decode stage per entry and the report after all of them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from sketch2minsurf.settings import overlay
from sketch2minsurf.training.data import Record, select_records
from sketch2minsurf.training.params import TrainParams
from tasks.pretrain import link_model, main as pretrain_main
from tasks.train import row_params

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def params() -> dict:
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def test_every_row_names_an_existing_training_of_its_version(params):
    trainings = params["train_rows"]
    for key, row in params["rows"].items():
        assert row["training"] in trainings, key
        assert trainings[row["training"]]["version"] == row["version"], key
        assert trainings[row["training"]]["base_model"] in params["base_models"], key


def test_the_paper_rows_are_there_in_order(params):
    names = [r["name"] for r in params["rows"].values() if "ablation" in r["tables"]]
    assert names == ["v1.0", "v1.1", "v1.2", "v2.0", "v2.1", "v2.2", "v3.0", "v3.1", "v3.2", "v4.0", "v4.1", "v4.2",
                     "v4.2 free"]  # the best model without constrained decoding, which the paper had not
    rows = params["rows"]
    assert (rows["v1_0"]["temperature"], rows["v1_0"]["top_p"]) == (0.1, 0.5)
    assert (rows["v1_1"]["temperature"], rows["v1_1"]["top_p"]) == (1.0, 0.95)
    assert rows["v1_0"]["training"] == rows["v1_1"]["training"]  # one training, sampled two ways


def test_every_training_resolves(params):
    for key, row in params["train_rows"].items():
        p = row_params(params["train"], params["train_rows"], key)
        # every row names its version, recipe and base model, and sets its stages' steps
        assert (p.version, p.recipe, p.base_model) == (row["version"], row["recipe"], row["base_model"]), key
        assert [(n, s.steps) for n, s in p.stages()] == [(n, row[n]["steps"]) for n, _ in p.stages()], key
        assert p.data_fraction == row.get("data_fraction", 1.0) and p.prompt == row.get("prompt"), key
    v22 = row_params(params["train"], params["train_rows"], "v2_2")
    assert v22.data_fraction == 0.5 and v22.recipe == "single"
    v42 = row_params(params["train"], params["train_rows"], "v4_2")
    assert (v42.stage1.beta, v42.stage2.beta) == (0.5, 1.6)
    # merged key by key: the row's stages leave the section's other settings alone
    assert v42.lora == row_params(params["train"], {}, None).lora == TrainParams.from_dict(params["train"]).lora


def test_gpu_profile_holds_the_paper_recipe(params):
    from flows.dag import merge_params

    gpu = merge_params(params, yaml.safe_load((ROOT / "params.gpu.yaml").read_text()))
    p = row_params(gpu["train"], gpu["train_rows"], "v4_2")
    assert (p.lora.rank, p.lora.alpha, p.learning_rate, p.batch_size, p.grad_accum, p.max_length) == (64, 128, 2e-5, 1, 8, 4096)
    assert p.stage1.steps + p.stage2.steps == 600
    assert row_params(gpu["train"], gpu["train_rows"], "v1_2").single.steps == 900
    assert gpu["evaluate"]["max_images"] is None


def test_the_architecture_profile_compares_at_the_default_budget(params):
    """params.arch.yaml: every other tiny architecture gets the default model's pretraining and
    the LoRA recipes of v3.2 and v4.2 (only the architecture differs), one claim per architecture;
    the default run's architecture table holds the default model's rows alone."""
    from dataclasses import asdict, replace

    from flows.dag import merge_params
    from sketch2minsurf.training.pretrain import BaseModelParams

    default_arch = params["base_model"]["model"]["arch"]
    assert {r["arch"] for r in params["rows"].values() if "architecture" in r["tables"]} == {default_arch}
    assert list(params["base_models"]) == ["tiny"]
    arch = merge_params(params, yaml.safe_load((ROOT / "params.arch.yaml").read_text()))
    resolved = {k: BaseModelParams.from_dict(overlay(arch["base_model"], v)) for k, v in arch["base_models"].items()}
    archs = {k: p.model.arch for k, p in resolved.items()}
    assert sorted(archs.values()) == sorted(["fast_vlm", "qwen2_vl", "qwen2_5_vl", "llava"])
    for key, p in resolved.items():
        assert p.pretrain == resolved["tiny"].pretrain, key
        assert p.model == replace(resolved["tiny"].model, arch=p.model.arch), key
    recipe = {"single": row_params(arch["train"], arch["train_rows"], "v3_2"),
              "two_stage": row_params(arch["train"], arch["train_rows"], "v4_2")}
    table = {k: r for k, r in arch["rows"].items() if "architecture" in r["tables"]}
    for key, row in table.items():
        p = row_params(arch["train"], arch["train_rows"], row["training"])
        assert archs[p.base_model] == row["arch"], key
        assert asdict(replace(p, base_model="tiny")) == asdict(recipe[p.recipe]), key
        assert arch["train_rows"][row["training"]].get("seeds") == arch["train_rows"]["v4_2"].get("seeds"), key
    pairs = {(c["a"], c["b"]) for c in arch["claims"].values() if c.get("table") == "architecture"}
    for a in sorted({r["arch"] for r in table.values()}):
        by_recipe = {arch["train_rows"][r["training"]]["recipe"]: k for k, r in table.items() if r["arch"] == a}
        assert (by_recipe["two_stage"], by_recipe["single"]) in pairs, a


def test_bad_training_settings_are_one_line_errors(params):
    with pytest.raises(ValueError, match="data_fraction"):
        TrainParams.from_dict({"data_fraction": 0})
    with pytest.raises(ValueError, match="unknown prompt"):
        TrainParams.from_dict({"prompt": "TextShouty"})
    with pytest.raises(ValueError, match="no train_rows.nope"):
        row_params(params["train"], params["train_rows"], "nope")


def _records(n):
    return [Record(str(i), "prompt", "target", (), None) for i in range(n)]


def test_select_records_is_a_seeded_share_in_file_order():
    half = select_records(_records(10), fraction=0.5, seed=3)
    assert len(half) == 5 and [r.id for r in half] == sorted((r.id for r in half), key=int)
    assert half == select_records(_records(10), fraction=0.5, seed=3)
    assert half != select_records(_records(10), fraction=0.5, seed=4)
    from sketch2minsurf.prompts import get_prompt

    swapped = select_records(_records(3), prompt="TextDetailed")
    assert {r.prompt for r in swapped} == {get_prompt("TextDetailed")} and [r.target for r in swapped] == ["target"] * 3


def test_overlay_merges_at_every_depth_and_is_the_profiles_rule():
    from flows.dag import merge_params

    base = {"single": {"beta": 0.0, "steps": 30}, "lr": 1, "lora": {"rank": 16}, "m": {"a": {"x": 1, "y": 2}}}
    over = {"single": {"steps": 12}, "lr": 2, "m": {"a": {"y": 3}}}
    want = {"single": {"beta": 0.0, "steps": 12}, "lr": 2, "lora": {"rank": 16}, "m": {"a": {"x": 1, "y": 3}}}
    assert overlay(base, over) == want
    assert merge_params(base, over) == want  # rows and profiles merge the same way
    assert base["single"]["steps"] == 30 and base["m"]["a"]["y"] == 2  # the inputs are left alone
    assert overlay({"a": {"b": 1}}, {"a": [1]}) == {"a": [1]} and overlay({"a": 1}, {"a": None}) == {"a": None}


@pytest.mark.slow
def test_a_base_model_path_is_linked_and_loads_from_there(tmp_path):
    vlm = tmp_path / "vlm"
    vlm.mkdir()
    (vlm / "config.json").write_text(json.dumps({"model_type": "qwen2_5_vl"}))
    info = link_model(vlm, tmp_path / "out")
    assert info == {"path": str(vlm.resolve()), "model_type": "qwen2_5_vl"}
    from sketch2minsurf.models.load import load_vlm

    # the link resolves: the error is now about the real folder's missing weights
    with pytest.raises(ValueError, match="no .safetensors"):
        load_vlm(tmp_path / "out")
    with pytest.raises(ValueError, match="no config.json"):
        link_model(tmp_path, tmp_path / "out2")


def test_pretrain_cli_unknown_model_key_exits_2(tmp_path, capsys):
    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump({"base_model": {}, "base_models": {"tiny": {}}}))
    rc = pretrain_main(["--params", str(p), "--datasets", "x", "--renders", "y", "--out", str(tmp_path / "m"), "--model", "big"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no base_models.big" in err[0]


def test_dvc_graph_has_a_stage_per_entry_and_the_report_last(params):
    from flows.dag import read_stages

    stages = {s.name: s for s in read_stages(ROOT)}
    for key in params["train_rows"]:
        assert f"train@{key}" in stages
    for key, row in params["rows"].items():
        assert f"train@{row['training']}" in stages[f"evaluate@{key}"].upstream
        assert f"evaluate@{key}" in stages[f"decode_predictions@{key}"].upstream
    for key in params["baselines"]:
        assert f"baseline@{key}" in stages
    report = stages["report"].upstream
    assert all(f"decode_predictions@{k}" in report for k in params["rows"])
    assert all(f"baseline@{k}" in report for k in params["baselines"])
    assert tuple(stages["decode_predictions@v4_2"].metrics) == ("data/metrics/v4_2.json",)
