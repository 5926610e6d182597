"""Load any local Hugging Face VLM folder: the tiny model of this project or a real one.

The model goes through ``AutoModelForImageTextToText`` (Qwen2-VL, Qwen2.5-VL, Qwen3-VL, LLaVA,
Idefics3 and the other image-text-to-text families), weights from safetensors only (a folder
with only pickled ``.bin`` weights is refused: unpickling runs code), nothing fetched from a hub
(``local_files_only``), and ``trust_remote_code`` off unless the caller turns it on. The
processor is the folder's stock one (:func:`~.hub.load_processor`: ``AutoProcessor``, or the
stock Qwen class without its video side where torchvision is missing or the folder's
``s2ms_model.json`` asks for coordinate channels). A folder written before the folders became
hub-shaped names its processor class in ``s2ms_model.json``: only a processor class of this
package or one that ``transformers`` exports by that name is taken (:func:`processor_class`), so
a model folder cannot make the loader import code of its choosing, whatever
``trust_remote_code`` says. A LoRA adapter must hold ``adapter_model.safetensors``
(:func:`check_adapter`): peft would otherwise fall back to a pickled ``adapter_model.bin``.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

__all__ = ["load_vlm", "load_model", "resolve_dtype", "processor_class", "check_adapter"]


def resolve_dtype(name: str):
    import torch

    table = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
    if name == "auto":
        return torch.bfloat16 if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else torch.float32
    if name not in table:
        raise ValueError(f"dtype {name!r}: allowed are auto, {', '.join(table)}")
    return table[name]


def processor_class(name: object, where: str | Path = "s2ms_model.json"):
    """The class ``processor_class`` names: a processor of ``sketch2minsurf``, or one of the
    classes ``transformers`` exports at its top level (looked up by name, never imported from
    the module the file names). Anything else is refused with one line."""
    from transformers import ProcessorMixin

    mod, _, cls = str(name).rpartition(".")
    obj = None
    try:
        if mod == "sketch2minsurf" or mod.startswith("sketch2minsurf."):
            obj = getattr(importlib.import_module(mod), cls, None)
        elif mod == "transformers" or mod.startswith("transformers."):
            import transformers

            obj = getattr(transformers, cls, None)
    except (ImportError, ValueError):
        obj = None
    if not (isinstance(obj, type) and issubclass(obj, ProcessorMixin)):
        raise ValueError(f"{where}: processor_class {str(name)[:120]!r} is not a processor class of sketch2minsurf "
                         "or transformers; rebuild the model folder (dvc repro base_model) or remove the file")
    return obj


def check_adapter(path: str | Path) -> Path:
    """``path`` if it is a LoRA adapter folder with safetensors weights; one-line ValueError otherwise."""
    p = Path(path)
    if not (p / "adapter_config.json").is_file():
        raise ValueError(f"{p}: not a LoRA adapter folder (no adapter_config.json)")
    if not (p / "adapter_model.safetensors").is_file():
        raise ValueError(f"{p}: no adapter_model.safetensors; convert the adapter to safetensors "
                         "(pickled adapter_model.bin weights are not loaded: unpickling runs code)")
    return p


def _resolve_link(p: Path) -> Path:
    """The folder a ``base_models`` entry with ``path:`` links to (the stage links, not copies)."""
    link = p / "s2ms_link.json"
    if link.is_file() and not (p / "config.json").is_file():
        try:
            return Path(json.loads(link.read_text())["path"])
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise ValueError(f"{link}: no 'path' ({type(e).__name__}); rebuild it (dvc repro base_model)") from e
    return p


def _model_class(p: Path, auto):
    """``auto``, or the node-token FastVLM for a folder whose vision config asks for node tokens
    (``models/node_tokens.py``; its tower is no stock class)."""
    try:
        vision = json.loads((p / "config.json").read_text()).get("vision_config") or {}
    except (json.JSONDecodeError, AttributeError) as e:
        raise ValueError(f"{p / 'config.json'}: not a JSON object ({e}); rebuild the model folder (dvc repro base_model)") from e
    if isinstance(vision, dict) and vision.get("s2ms_node_tokens"):
        from .node_tokens import node_token_model_class

        return node_token_model_class()
    return auto


def load_vlm(path: str | Path, *, dtype: str = "auto", device: str | None = None, trust_remote_code: bool = False,
             attn_implementation: str | None = None):
    """``(model, processor)`` from the local folder ``path``."""
    from transformers import AutoModelForImageTextToText

    from .hub import load_processor, read_model_info

    p = _resolve_link(Path(path))
    if not (p / "config.json").is_file():
        raise ValueError(f"{p}: not a model folder (no config.json); give a local Hugging Face VLM folder or build the tiny one (dvc repro base_model)")
    if not any(p.glob("*.safetensors")):
        raise ValueError(f"{p}: no .safetensors weights; convert the checkpoint to safetensors (pickled .bin weights are not loaded)")
    kwargs = dict(dtype=resolve_dtype(dtype), use_safetensors=True, local_files_only=True, trust_remote_code=trust_remote_code)
    if attn_implementation:
        kwargs["attn_implementation"] = attn_implementation
    if device and device.startswith("cuda"):
        kwargs["device_map"] = device
    model = _model_class(p, AutoModelForImageTextToText).from_pretrained(p, **kwargs)
    info = read_model_info(p)
    if "processor_class" in info:  # a folder written before they were hub-shaped
        processor = processor_class(info["processor_class"], p / "s2ms_model.json").from_pretrained(p, local_files_only=True)
    else:
        processor = load_processor(p, model.config.model_type, trust_remote_code=trust_remote_code)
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
        check_adapter(adapter)
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, str(adapter)).merge_and_unload()
    return model.eval(), proc
