"""Pretraining the tiny model (a few steps), its safety cap, and the learning check on it, end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sketch2minsurf.training.pretrain import COUNT_CLASSES, DENSE_CHANNELS, BaseModelParams, dense_targets
from sketch2minsurf.skeleton import Skeleton
from sketch2minsurf.training.data import load_ground_truth, load_records

from tiny_fixtures import TINY_CONV, TINY_MODEL, tiny_model

#: Joint training from the first step, every weight trained, so that a test of a few steps needs no
#: vision phase.
JOINT = {"vision_steps": 0, "vision_lr_scale": 1.0, "count_weight": 1.0, "count_class_weight": 0.0}


def test_dense_targets_mark_nodes_and_edges():
    sk = Skeleton.from_dict({"nodes": [{"x": -0.9, "y": 0.9, "z": 0.3, "size": 0.1}, {"x": 0.9, "y": 0.9, "z": 0.0, "size": 0.2}],
                             "edges": [{"source": 0, "target": 1, "type": "virtual"}]})
    t = dense_targets(sk, 4).reshape(4, 4, DENSE_CHANNELS)
    assert t[0, 0, 0] == 1 and t[0, 3, 0] == 1 and t[..., 0].sum() == 2  # top-left and top-right cells
    assert t[0, :, 2].all() and not t[1:, :, 2].any() and not t[..., 1].any()  # a virtual edge along the top row
    assert t[0, 0, 3:7] == pytest.approx([-0.9, 0.9, 1.0, 0.3]) and t[0, 3, 5] == pytest.approx(2.0)  # x, y, size x10, z
    assert not t[1:, :, 3:7].any()  # per-node values only where a node is
    assert t[2, 1, 7:9] == pytest.approx([-0.25, -0.25]) and (t[..., 9] == 0.2).all()  # cell centre; node count / 10
    assert (t[..., 12] == 1).all() and t[..., 10:10 + COUNT_CLASSES].sum() == 16  # the count class (2 nodes), one-hot in every cell
    # Where inside its cell each node lies, in cell widths from the centre (x right, y down).
    assert t[0, 0, -2:] == pytest.approx([-0.3, -0.3]) and t[0, 3, -2:] == pytest.approx([0.3, -0.3])
    assert not t[1:, :, -2:].any()


def test_dense_loss_trains_the_count_class_and_dense_counts_reads_it():
    from sketch2minsurf.training.pretrain import COUNT_CLASSES, dense_counts, dense_loss

    sk = Skeleton.from_dict({"nodes": [{"x": 0.1 * i, "y": 0.0, "z": 0.0, "size": 0.1} for i in range(3)], "edges": []})
    target = torch.from_numpy(dense_targets(sk, 2))  # 4 cells, 3 nodes
    pred = target.clone()
    pred[:, 10:] = -5.0
    pred[:, 10 + 3] = 5.0  # confident and right
    right = dense_loss(pred, target)[1]["count_class"]
    pred[:, 10 + 3], pred[:, 10 + 5] = -5.0, 5.0  # confident and wrong
    wrong = dense_loss(pred, target)[1]["count_class"]
    assert right < 0.01 < 5.0 < wrong
    assert dense_loss(pred, target, class_weight=0.0)[0] < dense_loss(pred, target)[0]
    classes, channel = dense_counts(torch.cat([pred, target]), 4)  # two images of 4 cells
    assert classes.tolist() == [5, 3] and channel.tolist() == pytest.approx([3.0, 3.0])
    many = Skeleton.from_dict({"nodes": [{"x": -0.9 + 0.09 * i, "y": 0.0, "z": 0.0, "size": 0.1} for i in range(20)], "edges": []})
    assert dense_targets(many, 2)[:, 10 + COUNT_CLASSES - 1].all()  # more nodes than classes: the last class


def test_number_loss_knows_how_near_a_number_was():
    from sketch2minsurf.training.pretrain import _lm_loss

    # Vocabulary: 0 "a" (not a number), then the numbers -0.5, 0.0, 0.45, 0.5, 0.9.
    numbers = torch.tensor([float("nan"), -0.5, 0.0, 0.45, 0.5, 0.9])
    labels = torch.tensor([[-100, 0, 4]])  # after the prompt: "a", then the number 0.5

    def logits_for(guess: int) -> torch.Tensor:
        x = torch.zeros(1, 3, 6)
        x[0, 0, 0] = x[0, 1, guess] = 8.0  # predicts "a", then the number `guess`
        return x

    near, far = logits_for(3), logits_for(5)  # 0.45 or 0.9 for 0.5
    # One-hot: a near miss costs what a far one does.
    assert _lm_loss(near, labels) == pytest.approx(float(_lm_loss(far, labels)))
    # Soft targets: the near miss costs less; a tiny width is the one-hot loss again.
    assert _lm_loss(near, labels, numbers=numbers, sigma=0.1) < _lm_loss(far, labels, numbers=numbers, sigma=0.1) - 1.0
    torch.testing.assert_close(_lm_loss(far, labels, numbers=numbers, sigma=1e-3), _lm_loss(far, labels))
    # Non-number targets keep their one-hot loss.
    only_a = torch.tensor([[-100, 0, -100]])
    torch.testing.assert_close(_lm_loss(near, only_a, numbers=numbers, sigma=0.1), _lm_loss(near, only_a))


def test_number_values_reads_the_decimal_tokens(tiny_model_dir):
    from transformers import AutoTokenizer

    from sketch2minsurf.models.tokenizer import number_values

    tok = AutoTokenizer.from_pretrained(tiny_model_dir)
    vals = number_values(tok)
    ids = tok("0.47", add_special_tokens=False)["input_ids"]
    if len(ids) == 1:  # a single token in this vocabulary
        assert float(vals[ids[0]]) == pytest.approx(0.47)
    assert torch.isnan(vals[tok.convert_tokens_to_ids("<|im_end|>")])
    assert (~torch.isnan(vals)).sum() > 10


@pytest.mark.slow
def test_pretrain_saves_a_loadable_model_and_diagnose_reports(tiny_data, tmp_path):
    from sketch2minsurf.models.load import load_vlm
    from sketch2minsurf.training.pretrain import pretrain_tiny
    from sketch2minsurf.evaluation.learning_check import learning_check

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    params = BaseModelParams.from_dict({"model": dict(TINY_MODEL), "pretrain": {**JOINT, "steps": 3, "batch_size": 2, "log_every": 1}})
    summary = pretrain_tiny(params, recs, tmp_path / "tiny", progress=False)
    assert summary["steps_done"] == 3 and all(np.isfinite(x["dense_loss"]) and x["dense_loss"] > 0 for x in summary["log"])
    model, proc = load_vlm(tmp_path / "tiny", dtype="float32")
    assert model.config.text_config.vocab_size == len(proc.tokenizer)

    # The diagnostic on the training file itself (the tiny dataset has no test split).
    (ds / "test_line.jsonl").write_text((ds / "train.jsonl").read_text())
    rep = learning_check(tmp_path / "tiny", ds, renders, test_files="test_line.jsonl", limit=3, max_new_tokens=8, progress=False,
                         predictions=tmp_path / "preds.jsonl")
    assert len((tmp_path / "preds.jsonl").read_text().splitlines()) == 3 and set(rep["test_sets"]) == {"test_line.jsonl"}
    assert set(rep["position_error_median"]) == {"x", "y"}
    assert rep["n_test"] == 3 and 0.0 <= rep["parse_rate"] <= 1.0
    assert rep["loss_true_images"] > 0 and rep["loss_shuffled_images"] > 0
    assert 0.0 <= rep["node_num_acc"] <= rep["parse_rate"] and rep["blind_node_num_acc"] * 3 == pytest.approx(round(rep["blind_node_num_acc"] * 3))
    assert 0.0 <= rep["blind_score_test"] <= 1.0 and set(rep["passed"]) == {"parse_rate>=0.9", "beats_blind", "true_below_shuffled"}


def test_lm_loss_is_the_models_loss_and_weights_the_first_answer_token(tiny_model_dir, tiny_data):
    from sketch2minsurf.models.load import load_vlm
    from sketch2minsurf.training.pretrain import _lm_loss
    from sketch2minsurf.training.data import S2MSCollator

    model, proc = load_vlm(tiny_model_dir, dtype="float32")
    batch = S2MSCollator(proc, 512)(load_records(tiny_data[0] / "train.jsonl")[:2])
    labels = batch.pop("labels")
    batch.pop("s2ms_gt")
    with torch.no_grad():
        out = model(**batch, labels=labels)
    torch.testing.assert_close(_lm_loss(out.logits, labels), out.loss)
    # The first answer token of each row, alone: weight 3 adds 2 x its cross-entropy.
    lab1 = labels.clone()
    first = (lab1 != -100).int().argmax(1)
    ce_first = torch.nn.functional.cross_entropy(out.logits[torch.arange(2), first - 1], labels[torch.arange(2), first], reduction="sum")
    n = int((labels[:, 1:] != -100).sum())
    torch.testing.assert_close(_lm_loss(out.logits, labels, 3.0), out.loss + 2 * ce_first / n)


@pytest.mark.slow
def test_vision_phase_trains_the_dense_head_first(tiny_data, tmp_path):
    from sketch2minsurf.training.pretrain import dense_head_of, pretrain_tiny

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    params = BaseModelParams.from_dict({"model": dict(TINY_MODEL), "pretrain": {
        "steps": 1, "vision_steps": 6, "vision_batch_size": 4, "batch_size": 2, "log_every": 1, "learning_rate": 5e-3,
        "warmup_steps": 1, "count_weight": 4.0, "vision_lr_scale": 0.5, "count_class_weight": 1.0}})
    summary = pretrain_tiny(params, recs, tmp_path / "tiny", progress=False)
    vision = [x for x in summary["log"] if x["phase"] == "vision"]
    assert summary["vision_steps_done"] == 6 and len(vision) == 6 and summary["steps_done"] == 1
    assert vision[-1]["dense_loss"] < vision[0]["dense_loss"]  # the dense task is learnable
    assert all(x["count_class"] > 0 for x in vision)  # the node-count class is part of the dense loss
    assert dense_head_of(tmp_path / "tiny").weight.shape == (DENSE_CHANNELS, TINY_MODEL["hidden_size"])


@pytest.mark.slow
def test_the_heatmap_trains_the_tower_beside_the_dense_loss_and_stays_out_of_the_model(tiny_data, tmp_path):
    from safetensors.torch import load_file

    from sketch2minsurf.training.pretrain import HEAT_HEAD, pretrain_tiny

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    model = tiny_model("fast_vlm")
    pre = {"steps": 1, "vision_steps": 4, "vision_batch_size": 4, "batch_size": 2, "log_every": 1, "warmup_steps": 1}
    with_heat = pretrain_tiny(BaseModelParams.from_dict({"model": model, "pretrain": {**pre, "heatmap_weight": 1.0}}),
                              recs, tmp_path / "heat", progress=False)
    without = pretrain_tiny(BaseModelParams.from_dict({"model": model, "pretrain": {**pre, "heatmap_weight": 0.0}}), recs,
                            tmp_path / "plain", progress=False)
    vision = [x for x in with_heat["log"] if x["phase"] == "vision"]
    assert all(x["heatmap"] > 0 for x in vision) and not any("heatmap" in x for x in without["log"])
    assert load_file(str(tmp_path / "heat" / HEAT_HEAD))["2.weight"].shape[0] == 1
    assert not (tmp_path / "plain" / HEAT_HEAD).exists()
    # The saved model is the plain architecture either way: the same tensors, other values.
    a, b = (load_file(str(tmp_path / d / "model.safetensors")) for d in ("heat", "plain"))
    assert a.keys() == b.keys() and any(not torch.equal(a[k], b[k]) for k in a if "vision_tower" in k)
    # The other towers have no stride-8 stage: they skip the heatmap.
    llava = pretrain_tiny(BaseModelParams.from_dict({"model": {**TINY_MODEL, "arch": "llava"}, "pretrain": {**pre, "heatmap_weight": 1.0}}),
                          recs, tmp_path / "llava", progress=False)
    assert not any("heatmap" in x for x in llava["log"]) and not (tmp_path / "llava" / HEAT_HEAD).exists()


@pytest.mark.slow
def test_pretraining_gives_the_same_model_with_a_cpu_hog_beside_it(tiny_data, tmp_path):
    """Both phases of the default recipe, with the augmentation, the number loss, the heatmap and
    the node tokens on: the saved weights are the same bytes when other work competes for the cores."""
    import subprocess
    import sys

    from sketch2minsurf.training.pretrain import pretrain_tiny

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    params = BaseModelParams.from_dict({"model": {**TINY_MODEL, **TINY_CONV, "arch": "fast_vlm", "node_tokens": 16},
                                        "pretrain": {"steps": 3, "vision_steps": 3, "vision_batch_size": 4, "batch_size": 2, "heatmap_weight": 1.0,
                                                     "augment": 1.0, "number_sigma": 0.05, "num_threads": 2, "log_every": 1}})
    pretrain_tiny(params, recs, tmp_path / "quiet", progress=False)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        pretrain_tiny(params, recs, tmp_path / "busy", progress=False)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    for name in ("model.safetensors", "dense_head.safetensors"):
        assert (tmp_path / "quiet" / name).read_bytes() == (tmp_path / "busy" / name).read_bytes(), name


@pytest.mark.parametrize("arch", ["qwen2_vl", "fast_vlm"])
def test_frozen_vision_tower_keeps_its_weights_in_the_joint_phase(arch, tiny_data, tmp_path):
    """Weights and, for fast_vlm's ResNet, the batch-norm running statistics too."""
    from sketch2minsurf.models.load import load_vlm
    from sketch2minsurf.training.pretrain import _texts, pretrain_tiny
    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny, vision_modules
    from sketch2minsurf.models.tokenizer import train_tokenizer

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    params = BaseModelParams.from_dict({"model": tiny_model(arch), "pretrain": {**JOINT, "steps": 2, "batch_size": 2, "vision_lr_scale": 0.0}})
    pretrain_tiny(params, recs, tmp_path / "tiny", progress=False)
    trained, _ = load_vlm(tmp_path / "tiny", dtype="float32")
    fresh = build_tiny(TinyModelConfig(**tiny_model(arch)), train_tokenizer(_texts(recs), TINY_MODEL["vocab_size"]), seed=0)
    tower = vision_modules(trained)[0].state_dict()
    assert arch != "fast_vlm" or any(k.endswith("running_mean") for k in tower)
    for (name, a), b in zip(tower.items(), vision_modules(fresh)[0].state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)
    assert not torch.equal(trained.lm_head.weight, fresh.lm_head.weight)


def test_bad_pretrain_params_name_the_fix():
    with pytest.raises(ValueError, match="unknown key"):
        BaseModelParams.from_dict({"pretrain": {"stepz": 3}})
    with pytest.raises(ValueError, match="max_minutes > 0"):
        BaseModelParams.from_dict({"pretrain": {"max_minutes": 0}})
    with pytest.raises(ValueError, match="allowed: model, pretrain"):
        BaseModelParams.from_dict({"tokenizer": {}})
    with pytest.raises(ValueError, match="tower_order: 'yes' must be true or false"):
        BaseModelParams.from_dict({"pretrain": {"tower_order": "yes"}})
    from sketch2minsurf.training.pretrain import pretrain_tiny

    trained_tower = BaseModelParams.from_dict({"pretrain": {"tower_order": True, "vision_lr_scale": 0.1}})
    with pytest.raises(ValueError, match="tower_order needs vision_lr_scale: 0"):
        pretrain_tiny(trained_tower, [], "unused", progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("arch", ["qwen2_5_vl", "llava", "fast_vlm"])
def test_other_architectures_pretrain_and_fine_tune(arch, tiny_data, tracking, tmp_path):
    """The default recipe (the dense vision phase, then the joint phase with the tower frozen),
    as the architecture profile (params.arch.yaml) runs it for every architecture."""
    from sketch2minsurf.training.pretrain import pretrain_tiny
    from sketch2minsurf.training.params import TrainParams
    from sketch2minsurf.training.run import run_stage

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    params = BaseModelParams.from_dict({"model": tiny_model(arch), "pretrain": {
        "steps": 2, "vision_steps": 2, "vision_batch_size": 2, "batch_size": 2, "log_every": 1}})
    summary = pretrain_tiny(params, recs, tmp_path / arch, progress=False)
    vision = [x for x in summary["log"] if x["phase"] == "vision"]
    assert summary["vision_steps_done"] == 2 and summary["steps_done"] == 2
    # the dense head found the vision tokens, the node count as a class among them
    assert len(vision) == 2 and all(x["dense_loss"] > 0 and x["count_class"] > 0 for x in vision)
    p = TrainParams.from_dict({"recipe": "single", "single": {"beta": 0.5, "steps": 1}, "batch_size": 2, "grad_accum": 1,
                               "tracking": tracking.__dict__, "lora": {"rank": 2, "alpha": 4}})
    info = run_stage("single", p.single, p, base_model=tmp_path / arch, records=recs, out_dir=tmp_path / f"{arch}_train")
    assert info["global_step"] == 1 and np.isfinite(info["train_loss"])


@pytest.mark.parametrize("vision_steps", [0, 3])
def test_the_time_cap_fails_the_stage_in_one_line_and_writes_no_model(vision_steps, tiny_data, tmp_path, capsys):
    """The budget is steps: when the wall-clock safety cap fires, the stage fails (exit 2, one
    line naming base_model.pretrain.max_minutes and how to raise it) and no model is written."""
    import yaml

    from sketch2minsurf.training.pretrain import PretrainCapError, pretrain_tiny
    from tasks.pretrain import main

    ds, renders = tiny_data
    pretrain = {**JOINT, "steps": 50, "vision_steps": vision_steps, "batch_size": 2, "max_minutes": 1e-6}
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"base_model": {"model": dict(TINY_MODEL), "pretrain": pretrain}}))
    out = tmp_path / "model"
    assert main(["--params", str(params), "--datasets", str(ds), "--renders", str(renders), "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error: ")]
    assert len(err) == 1 and "base_model.pretrain.max_minutes" in err[0] and "raise max_minutes" in err[0], err
    assert "step 1 of" in err[0] and ("vision" if vision_steps else "joint") in err[0]
    assert not out.exists() or not any(out.iterdir())  # no model, no pretrain.json
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    with pytest.raises(PretrainCapError, match="no model was written"):
        pretrain_tiny(BaseModelParams.from_dict({"model": dict(TINY_MODEL), "pretrain": pretrain}), recs, tmp_path / "m2", progress=False)
    assert not (tmp_path / "m2").exists()


def test_pointer_pairs_name_each_numbers_first_token_and_node(tiny_data):
    from sketch2minsurf.description import describe
    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.training.pretrain import pointer_pairs

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    tok = train_tokenizer([r.target for r in recs] + [recs[0].prompt], 300)
    sk = recs[0].gt
    text = describe(sk, "v4")
    ids = tok(text, add_special_tokens=False)["input_ids"]
    pairs = pointer_pairs(tok, text)
    assert len(pairs) == 4 * sk.n_nodes  # x, y, z and size of every node
    assert [k for _, k in pairs] == list(range(sk.n_nodes)) * 4
    d = __import__("json").loads(text)
    firsts = [tok.decode(ids[i:]) for i, _ in pairs]
    numbers = [str(v) for key in ("x", "y", "z", "size") for v in d[key]]
    assert all(f.startswith(n) for f, n in zip(firsts, numbers))  # each index is where its number starts


def test_pointer_loss_trains_attention_to_the_nodes_image_token(tiny_data, tmp_path):
    from sketch2minsurf.models.load import load_vlm
    from sketch2minsurf.training.pretrain import pretrain_tiny

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    fast = tiny_model("fast_vlm")
    params = BaseModelParams.from_dict({"model": fast, "pretrain": {**JOINT, "steps": 12, "batch_size": 2, "log_every": 1,
                                                                     "pointer_weight": 1.0, "learning_rate": 1e-2}})
    log = pretrain_tiny(params, recs, tmp_path / "m", progress=False)["log"]
    pointer = [e["pointer_loss"] for e in log if e["phase"] == "joint"]
    assert all(np.isfinite(pointer)) and pointer[0] > 0
    assert np.mean(pointer[-3:]) < pointer[0]  # the supervised heads learn to look at the node's cell
    model, _ = load_vlm(tmp_path / "m", dtype="float32")  # saved with its usual attention
    assert model.model.language_model.config._attn_implementation != "eager"
