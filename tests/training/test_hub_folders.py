"""The model folders this project writes load with plain transformers, as hub checkpoints do.

A subprocess that never imports ``sketch2minsurf`` loads each tiny architecture's folder with
``AutoConfig``, ``AutoModelForImageTextToText``, ``AutoTokenizer``, ``AutoImageProcessor`` and
``AutoProcessor``. The stock Qwen processors build a torchvision video processor; where
torchvision cannot be imported (this CPU machine) the subprocess checks instead that
``AutoProcessor`` fails for that reason alone and that the files name the stock classes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sketch2minsurf.models.hub import VIDEO_FAMILIES, save_merged
from sketch2minsurf.models.load import load_vlm
from sketch2minsurf.models.tiny import ARCHITECTURES, TinyModelConfig, build_tiny, processor_for, save_tiny
from sketch2minsurf.models.tokenizer import train_tokenizer
from sketch2minsurf.training.data import S2MSCollator, load_ground_truth, load_records

from tiny_fixtures import tiny_model

STOCK = {"qwen2_vl": "Qwen2VLProcessor", "qwen2_5_vl": "Qwen2_5_VLProcessor", "llava": "LlavaProcessor",
         "fast_vlm": "LlavaProcessor"}

# Run in a fresh interpreter with no project path: plain transformers only. One interpreter
# for every folder (starting one costs most of the test's time on two shared cores).
PLAIN = r"""
import json, sys
from pathlib import Path
import torch
from PIL import Image
from transformers import AutoConfig, AutoImageProcessor, AutoModelForImageTextToText, AutoProcessor, AutoTokenizer
image = Image.open(sys.argv[1]).convert("RGB")
msgs = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "Describe the skeleton."}]}]
report = {}
for folder in map(Path, sys.argv[2:]):
    out = report[folder.name] = {}
    cfg = AutoConfig.from_pretrained(folder, local_files_only=True)
    model = AutoModelForImageTextToText.from_pretrained(folder, local_files_only=True, use_safetensors=True, dtype=torch.float32).eval()
    tok = AutoTokenizer.from_pretrained(folder, local_files_only=True)
    ip = AutoImageProcessor.from_pretrained(folder, local_files_only=True)
    out.update(model_class=type(model).__name__, tokenizer_image_id=tok.convert_tokens_to_ids("<|image_pad|>"),
               image_token_id=cfg.image_token_id, image_processor=type(ip).__name__, has_template=bool(tok.chat_template))
    try:
        proc = AutoProcessor.from_pretrained(folder, local_files_only=True)
    except ImportError as e:
        out["processor_error"] = " ".join(str(e).split())[:300]
        continue
    out["processor_class"] = type(proc).__name__
    batch = proc(text=[proc.apply_chat_template(msgs, add_generation_prompt=True)], images=[image], return_tensors="pt")
    with torch.no_grad():
        logits = model(**batch).logits
    torch.save({"batch": dict(batch), "logits": logits}, folder.parent / f"{folder.name}.plain.pt")
report["sketch2minsurf_imported"] = any(m.startswith("sketch2minsurf") for m in sys.modules)
print(json.dumps(report))
"""


def _plain_load(folders: list[Path], image: Path, cwd: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    res = subprocess.run([sys.executable, "-c", PLAIN, str(image), *map(str, folders)],
                         cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def _torchvision() -> bool:
    try:
        import torchvision  # noqa: F401
    except Exception:  # a CUDA build next to a CPU torch fails with RuntimeError, not ImportError
        return False
    return True


@pytest.mark.slow
def test_saved_folders_load_with_plain_transformers(tiny_data, tmp_path):
    """Every tiny architecture, saved by save_tiny, loads in an interpreter without this package."""
    from PIL import Image

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl")
    tokenizer = train_tokenizer([r.target for r in recs] + [recs[0].prompt], 300)
    models = {}
    for arch in ARCHITECTURES:
        cfg = TinyModelConfig(**tiny_model(arch))
        models[arch] = build_tiny(cfg, tokenizer).eval()
        folder = tmp_path / arch
        save_tiny(models[arch], processor_for(cfg, tokenizer), folder, {"kind": "test"})
        files = json.loads((folder / "processor_config.json").read_text())
        assert files["processor_class"] == STOCK[arch] and "coordinate_channels" not in files
        assert json.loads((folder / "tokenizer_config.json").read_text()).get("processor_class", STOCK[arch]) == STOCK[arch]
        info = json.loads((folder / "s2ms_model.json").read_text())
        assert info["coordinate_channels"] is (arch in VIDEO_FAMILIES) and "processor_class" not in info
        if arch in VIDEO_FAMILIES:
            assert files["video_processor"]["video_processor_type"] == "Qwen2VLVideoProcessor"
            assert files["video_processor"]["patch_size"] == files["image_processor"]["patch_size"] == 14
    image = next((renders / "images" / "train").glob("*.png"))
    report = _plain_load([tmp_path / a for a in ARCHITECTURES], image, tmp_path)
    assert report.pop("sketch2minsurf_imported") is False
    msgs = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "Describe the skeleton."}]}]
    for arch, got in report.items():
        model = models[arch]
        assert got["model_class"] == type(model).__name__ and got["has_template"], got
        assert got["tokenizer_image_id"] == got["image_token_id"] == model.config.image_token_id
        loaded, proc = load_vlm(tmp_path / arch, dtype="float32")
        if arch in VIDEO_FAMILIES and not _torchvision():
            # The only thing missing is the video side's torchvision; this package's loader
            # reads the same files without it.
            assert "torchvision" in got["processor_error"].lower(), got
            assert type(proc).__name__ == f"Videoless{STOCK[arch]}" and proc.coordinate_channels
            continue
        assert got["processor_class"] == STOCK[arch]
        if arch in VIDEO_FAMILIES:
            continue  # the coordinate channels are this package's input transform (docs/models.md)
        # Same files, same tensors: plain transformers sees what this package's loader sees.
        plain = torch.load(tmp_path / f"{arch}.plain.pt")
        ours = proc(text=[proc.apply_chat_template(msgs, add_generation_prompt=True)], images=[Image.open(image).convert("RGB")],
                    return_tensors="pt")
        assert torch.equal(ours["input_ids"], plain["batch"]["input_ids"])
        torch.testing.assert_close(ours["pixel_values"], plain["batch"]["pixel_values"])
        with torch.no_grad():
            torch.testing.assert_close(loaded.eval()(**ours).logits, plain["logits"])


def test_merged_adapter_folder_is_hub_shaped(tiny_model_dir, tiny_data, tmp_path):
    """A LoRA adapter merged into its base and saved: the plain model has the merged weights."""
    from peft import LoraConfig, get_peft_model

    model, proc = load_vlm(tiny_model_dir, dtype="float32")
    peft = get_peft_model(model, LoraConfig(r=2, lora_alpha=4, target_modules="all-linear", init_lora_weights=False))
    peft.save_pretrained(str(tmp_path / "adapter"), safe_serialization=True)
    merged = save_merged(tiny_model_dir, tmp_path / "adapter", tmp_path / "merged", dtype="float32")
    assert json.loads((merged / "processor_config.json").read_text())["processor_class"] == "Qwen2VLProcessor"
    info = json.loads((merged / "s2ms_model.json").read_text())
    assert info["kind"] == "tiny-test" and info["merged_adapter"].endswith("adapter")
    again, proc2 = load_vlm(merged, dtype="float32")
    ds, renders = tiny_data
    batch = S2MSCollator(proc2, 512)(load_records(ds / "train.jsonl", load_ground_truth(renders))[:1])
    batch.pop("labels"), batch.pop("s2ms_gt")
    with torch.no_grad():
        want = peft.eval()(**batch).logits
        base = load_vlm(tiny_model_dir, dtype="float32")[0].eval()(**batch).logits
        got = again.eval()(**batch).logits
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)
    assert not torch.allclose(got, base, atol=1e-4)  # the adapter did change the model
