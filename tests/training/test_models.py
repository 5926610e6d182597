"""Tiny VLMs from config, the video-less processor, and safetensors-only local loading."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from sketch2minsurf.models.load import load_vlm
from sketch2minsurf.models.tiny import ARCHITECTURES, TinyModelConfig, build_tiny, make_processor, processor_for, save_tiny, token_grid
from sketch2minsurf.models.tokenizer import train_tokenizer
from sketch2minsurf.training.data import S2MSCollator, load_ground_truth, load_records

from tiny_fixtures import TINY_MODEL, tiny_model


def test_tokenizer_round_trips_descriptions(tiny_data):
    recs = load_records(tiny_data[0] / "train.jsonl")
    tok = train_tokenizer([r.target for r in recs], 300)
    for r in recs:
        ids = tok(r.target, add_special_tokens=False)["input_ids"]
        assert tok.decode(ids) == r.target
        assert len(ids) < len(r.target)  # merges across digits and commas
    assert tok.convert_tokens_to_ids("<|image_pad|>") != tok.unk_token_id


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_build_save_load_same_logits(arch, tiny_data, tmp_path):
    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    tok = train_tokenizer([r.target for r in recs] + [recs[0].prompt], 300)
    cfg = TinyModelConfig(**tiny_model(arch))
    model = build_tiny(cfg, tok).eval()
    proc = processor_for(cfg, tok)
    assert not hasattr(proc, "video_processor") or proc.video_processor is None
    save_tiny(model, proc, tmp_path / "m", {"kind": "test"})
    assert list((tmp_path / "m").glob("*.safetensors"))
    loaded, proc2 = load_vlm(tmp_path / "m", dtype="float32")
    stock = {"qwen2_vl": "Qwen2VLProcessor", "qwen2_5_vl": "Qwen2_5_VLProcessor"}
    assert type(proc2).__name__ == ("LlavaProcessor" if arch in ("llava", "fast_vlm") else f"Videoless{stock[arch]}")
    assert loaded.config.model_type == arch
    batch = S2MSCollator(proc2, 512)(recs[:2])
    batch.pop("labels"), batch.pop("s2ms_gt")
    with torch.no_grad():
        a, b = model(**batch).logits, loaded.eval()(**batch).logits
    # Image tokens: (56 / 28)^2 = 4 per image (fast_vlm: (56 / 8)^2 = 49), wrapped in vision start/end.
    assert token_grid(cfg) == (7 if arch == "fast_vlm" else 2)
    assert int((batch["input_ids"] == tok.convert_tokens_to_ids("<|image_pad|>")).sum()) == 2 * token_grid(cfg) ** 2
    torch.testing.assert_close(a, b)


def test_coordinate_channels_put_position_into_pixels_and_survive_saving(tmp_path):
    from PIL import Image

    from sketch2minsurf.models.processor import S2MSVLProcessor

    tok = train_tokenizer(["{\"x\":[0.1,-0.2]}"] * 4, 300)
    white = Image.new("L", (112, 112), 255)
    text = ["<|vision_start|><|image_pad|><|vision_end|>"]

    def channels(proc):  # (patches, channel) means of the flattened (C, T, 14, 14) patches
        return proc(text=text, images=[white], return_tensors="pt")["pixel_values"].reshape(-1, 3, 2, 14, 14).mean((2, 3, 4))

    plain = channels(make_processor(tok, 56, "qwen2_vl"))
    assert torch.allclose(plain, plain[:1].expand_as(plain))  # a white picture: every patch alike
    coords = make_processor(tok, 56, "qwen2_vl", coordinate_channels=True)
    coords.save_pretrained(tmp_path / "p")
    loaded = S2MSVLProcessor.from_pretrained(tmp_path / "p", local_files_only=True)
    assert loaded.coordinate_channels
    c = channels(loaded)
    assert torch.allclose(c[:, 0], plain[:, 0])  # luminance kept in red
    # Patches come in 2 x 2 merge groups, row-major: x grows within a group's row, y down the groups.
    assert c[1, 1] > c[0, 1] and c[4, 1] > c[1, 1] and c[2, 2] > c[0, 2] and c[8, 2] > c[2, 2]


def test_load_refuses_pickled_weights_and_non_folders(tiny_model_dir, tmp_path):
    with pytest.raises(ValueError, match="config.json"):
        load_vlm(tmp_path)
    bare = tmp_path / "bin_only"
    shutil.copytree(tiny_model_dir, bare)
    for f in bare.glob("*.safetensors"):
        f.rename(f.with_suffix(".bin"))
    with pytest.raises(ValueError, match="safetensors"):
        load_vlm(bare)


def test_bad_model_config_names_the_fix():
    with pytest.raises(ValueError, match="allowed: qwen2_vl, qwen2_5_vl, llava, fast_vlm"):
        TinyModelConfig(arch="llama")
    with pytest.raises(ValueError, match="multiple of 28"):
        TinyModelConfig(image_size=100)
    with pytest.raises(ValueError, match="unknown key"):
        TinyModelConfig.from_dict({"layerz": 3})
    with pytest.raises(ValueError, match="stride 32 .* image_size 252 must be a multiple"):
        TinyModelConfig(arch="fast_vlm", image_size=252)
    with pytest.raises(ValueError, match="conv_widths"):
        TinyModelConfig.from_dict({"arch": "fast_vlm", "conv_widths": []})


def test_fast_vlm_is_a_resnet_tower_with_a_qwen2_language_model(tmp_path):
    """fast_vlm without node tokens: a stride-32 ResNet whose 7 x 7 feature map is the 49 image tokens;
    LoRA (all-linear) reaches the projector and the language model, not the convolutions."""
    from peft import LoraConfig, get_peft_model

    tok = train_tokenizer(['{"node_count":3,"x":[0.1,-0.2]}'] * 4, 300)
    cfg = TinyModelConfig.from_dict({**TINY_MODEL, "image_size": 224, "arch": "fast_vlm", "conv_widths": [32, 48, 64, 96],
                                     "node_tokens": 0})
    model = build_tiny(cfg, tok).eval()
    assert type(model.model.vision_tower).__name__ == "ResNetModel" and type(model.model.language_model).__name__ == "Qwen2Model"
    assert model.model.multi_modal_projector.linear_1.in_features == 96
    feats = model.model.get_image_features(pixel_values=torch.randn(2, 3, 224, 224)).pooler_output
    assert feats.shape == (2, 49, TINY_MODEL["hidden_size"]) and token_grid(cfg) == 7
    n_tower = sum(p.numel() for p in model.model.vision_tower.parameters())
    assert 400_000 < n_tower < 800_000  # two basic blocks a stage: about twice the CNN that first counted (docs/learning-check.md)
    lora = get_peft_model(model, LoraConfig(r=2, lora_alpha=4, target_modules="all-linear"))
    names = [n for n, _ in lora.named_modules() if n.endswith("lora_A")]
    assert any("multi_modal_projector" in n for n in names) and any("language_model" in n for n in names)
    assert not any("vision_tower" in n for n in names)
    from sketch2minsurf.training.s2ms_trainer import freeze_frozen_batch_norms

    lora.train()
    norms = [m for m in lora.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert norms and all(m.training for m in norms)
    assert freeze_frozen_batch_norms(lora) == len(norms)
    assert not any(m.training for m in norms) and all(m.training for n, m in lora.named_modules() if n.endswith("lora_A"))


def test_saved_files_name_the_stock_processor(tiny_model_dir):
    info = json.loads((tiny_model_dir / "s2ms_model.json").read_text())
    assert "processor_class" not in info and info["coordinate_channels"] is False
    assert json.loads((tiny_model_dir / "processor_config.json").read_text())["processor_class"] == "Qwen2VLProcessor"


def test_plain_hf_folder_loads_through_auto_classes(tiny_model_dir, tmp_path):
    """A folder as a hub download would have it (stock processor class, no s2ms_model.json)."""
    plain = tmp_path / "plain"
    shutil.copytree(tiny_model_dir, plain)
    (plain / "s2ms_model.json").unlink()
    for name in ("processor_config.json", "tokenizer_config.json"):
        f = plain / name
        if f.is_file():
            d = json.loads(f.read_text())
            if "processor_class" in d:
                d["processor_class"] = "Qwen2VLProcessor"
            f.write_text(json.dumps(d))
    model, proc = load_vlm(plain, dtype="float32")
    assert type(model).__name__ == "Qwen2VLForConditionalGeneration"
    assert proc.tokenizer.convert_tokens_to_ids("<|image_pad|>") == model.config.image_token_id
