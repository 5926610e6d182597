"""Vision-language models: the tiny default built here, and real VLMs loaded from a local folder.

No weights can be downloaded in this project, so the default model (``tiny``) is built from a
small config of a real architecture (FastVLM with a small ResNet tower, set in params.yaml;
Qwen2-VL, Qwen2.5-VL and LLaVA for the architecture comparison), with a byte-level BPE
tokenizer trained on the descriptions and, for the Qwen models, a processor that has no video
side (the stock one needs torchvision). Real VLMs (Qwen2-VL, Qwen2.5-VL, Qwen3-VL, LLaVA, ...)
load from a local Hugging Face folder through :func:`load_vlm`, safetensors only.

Importing this package imports neither torch nor transformers; the submodules do.
"""

from __future__ import annotations

__all__ = ["load_vlm", "load_model", "build_tiny", "TinyModelConfig", "train_tokenizer", "S2MSVLProcessor"]


def __getattr__(name: str):
    # Lazy, so that `import sketch2minsurf.models` stays cheap for the CLI's --help.
    if name in ("load_vlm", "load_model"):
        from . import load

        return getattr(load, name)
    if name in ("build_tiny", "TinyModelConfig"):
        from . import tiny

        return getattr(tiny, name)
    if name == "train_tokenizer":
        from .tokenizer import train_tokenizer

        return train_tokenizer
    if name == "S2MSVLProcessor":
        from .processor import S2MSVLProcessor

        return S2MSVLProcessor
    raise AttributeError(name)
