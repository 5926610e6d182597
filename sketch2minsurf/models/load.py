"""Load any local Hugging Face VLM folder: the tiny model of this project or a real one.

The model goes through ``AutoModelForImageTextToText`` (Qwen2-VL, Qwen2.5-VL, Qwen3-VL, LLaVA,
Idefics3 and the other image-text-to-text families), weights from safetensors only (a folder
with only pickled ``.bin`` weights is refused: unpickling runs code), nothing fetched from a hub
(``local_files_only``), and ``trust_remote_code`` off unless the caller turns it on. The
processor is ``AutoProcessor``, except for folders written by :func:`~.tiny.save_tiny`, whose
``s2ms_model.json`` names the video-less processor class to use.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

__all__ = ["load_vlm", "load_model", "resolve_dtype"]


def resolve_dtype(name: str):
    import torch

    table = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
    if name == "auto":
        return torch.bfloat16 if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else torch.float32
    if name not in table:
        raise ValueError(f"dtype {name!r}: allowed are auto, {', '.join(table)}")
    return table[name]


def load_vlm(path: str | Path, *, dtype: str = "auto", device: str | None = None, trust_remote_code: bool = False,
             attn_implementation: str | None = None):
    """``(model, processor)`` from the local folder ``path``."""
    from transformers import AutoModelForImageTextToText, AutoProcessor

    p = Path(path)
    link = p / "s2ms_link.json"
    if link.is_file() and not (p / "config.json").is_file():
        # A base_models entry with `path:` (a real VLM on a GPU node): the stage links, not copies.
        p = Path(json.loads(link.read_text())["path"])
    if not (p / "config.json").is_file():
        raise ValueError(f"{p}: not a model folder (no config.json); give a local Hugging Face VLM folder or build the tiny one (dvc repro base_model)")
    if not any(p.glob("*.safetensors")):
        raise ValueError(f"{p}: no .safetensors weights; convert the checkpoint to safetensors (pickled .bin weights are not loaded)")
    kwargs = dict(dtype=resolve_dtype(dtype), use_safetensors=True, local_files_only=True, trust_remote_code=trust_remote_code)
    if attn_implementation:
        kwargs["attn_implementation"] = attn_implementation
    if device and device.startswith("cuda"):
        kwargs["device_map"] = device
    model = AutoModelForImageTextToText.from_pretrained(p, **kwargs)
    info = p / "s2ms_model.json"
    if info.is_file():
        mod, _, cls = json.loads(info.read_text())["processor_class"].rpartition(".")
        processor = getattr(importlib.import_module(mod), cls).from_pretrained(p, local_files_only=True)
    else:
        try:
            processor = AutoProcessor.from_pretrained(p, local_files_only=True, trust_remote_code=trust_remote_code)
        except (ImportError, ValueError, OSError) as e:
            # Without torchvision the stock Qwen2-VL / Qwen2.5-VL processors cannot build their video
            # side; the video-less subclass reads the same files.
            if json.loads((p / "config.json").read_text()).get("model_type") not in ("qwen2_vl", "qwen2_5_vl"):
                raise ValueError(f"{p}: the processor did not load ({e}); install what it names or check the folder") from e
            from .processor import S2MSVLProcessor

            processor = S2MSVLProcessor.from_pretrained(p, local_files_only=True)
    if device and not device.startswith("cuda"):
        model.to(device)
    return model, processor


def load_model(base_model: str | Path, adapter: str | Path | None = None, *, dtype: str = "auto",
               device: str | None = None, trust_remote_code: bool = False):
    """``(model, processor)`` in eval mode: ``base_model`` with the LoRA ``adapter`` merged in.

    What generation and the learning check read; merging (``merge_and_unload``) makes generation
    as fast as the base model's. ``device`` defaults to the GPU when there is one.
    """
    import torch

    if device is None:
        device = "cuda" if torch.cuda.is_available() else None
    model, proc = load_vlm(base_model, dtype=dtype, device=device, trust_remote_code=trust_remote_code)
    if adapter:
        if not (Path(adapter) / "adapter_config.json").is_file():
            raise ValueError(f"{adapter}: not a LoRA adapter folder (no adapter_config.json)")
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, str(adapter)).merge_and_unload()
    return model.eval(), proc
