"""Model folders shaped like the hub's: files that plain ``transformers`` and other tools load.

Every model folder this project writes (the tiny architectures, a merged adapter) holds what a
Hugging Face checkpoint of the same family holds: ``config.json`` and ``generation_config.json``,
safetensors weights, the tokenizer (``tokenizer.json``, ``tokenizer_config.json``), the chat
template (``chat_template.jinja``) and ``processor_config.json`` naming the family's **stock**
processor class (``Qwen2VLProcessor``, ``Qwen2_5_VLProcessor``, ``Qwen3VLProcessor``,
``LlavaProcessor``) with its image processor and, for the Qwen families, the video processor
config their processors require. ``AutoProcessor`` and ``AutoModelForImageTextToText`` then load
the folder without this package, and so do tools built on them (LLaMA-Factory, vLLM).

What this package adds beside the weights stays in ``s2ms_model.json`` (how the model was made,
and ``coordinate_channels``: the tiny Qwen models read the luminance and the pixel's x and y as
their three channels, an input transform no stock processor does; a tool that loads the folder
without this package must apply :func:`~sketch2minsurf.models.processor.with_coordinates` to
each image itself).

The stock Qwen processors need torchvision for their video side, which some machines cannot
install next to their torch. :func:`load_processor` then falls back to :func:`videoless`, the
same stock class without the video slot, reading the same files: the workaround lives in the
loader, never in the saved folder.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

__all__ = ["MODEL_INFO", "stock_processor_name", "videoless", "save_processor", "load_processor", "read_model_info",
           "save_merged", "VIDEO_FAMILIES"]

#: This package's notes beside the weights (never read by other tools).
MODEL_INFO = "s2ms_model.json"
#: Families whose stock processor has a video side (and so, without torchvision, no stock load).
VIDEO_FAMILIES = ("qwen2_vl", "qwen2_5_vl", "qwen3_vl")
# The image processor settings a Qwen video processor shares (the rest keep the class defaults).
_VIDEO_KEYS = ("do_convert_rgb", "do_normalize", "do_rescale", "do_resize", "image_mean", "image_std", "merge_size",
               "patch_size", "temporal_patch_size", "resample", "rescale_factor", "size")


def stock_processor_name(model_type: str) -> str | None:
    """The processor class ``transformers`` maps ``model_type`` to (None where it has none)."""
    from transformers.models.auto.processing_auto import PROCESSOR_MAPPING_NAMES

    name = PROCESSOR_MAPPING_NAMES.get(model_type)
    return name if isinstance(name, str) else None


def _video_processor_name(model_type: str) -> str | None:
    from transformers.models.auto.video_processing_auto import VIDEO_PROCESSOR_MAPPING_NAMES

    name = VIDEO_PROCESSOR_MAPPING_NAMES.get(model_type)
    if isinstance(name, Mapping):  # {backend: class name}
        name = next((v for v in name.values() if v), None)
    if name is None and model_type in VIDEO_FAMILIES:
        # The mapping names a class only where torchvision is importable; the class is the
        # family's own all the same (Qwen2.5-VL reuses Qwen2-VL's).
        name = {"qwen2_vl": "Qwen2VLVideoProcessor", "qwen2_5_vl": "Qwen2VLVideoProcessor",
                "qwen3_vl": "Qwen3VLVideoProcessor"}[model_type]
    return name


class _CoordinateChannels:
    """``coordinate_channels``: each image becomes luminance, x ramp, y ramp before the stock call."""

    coordinate_channels = False

    def __call__(self, images=None, text=None, **kwargs):
        if self.coordinate_channels and images is not None:
            from .processor import as_coordinate_images

            images = as_coordinate_images(images)
        return super().__call__(images=images, text=text, **kwargs)


@lru_cache(maxsize=None)
def videoless(cls: type) -> type:
    """``cls`` (a stock Qwen processor class) without its video slot, with ``coordinate_channels``.

    The stock ``__init__`` runs as it is, given no video processor; ``ProcessorMixin`` takes the
    subprocessors this signature names (image processor and tokenizer), so ``from_pretrained``
    reads the stock folder's files and never builds the torchvision video processor."""

    def __init__(self, image_processor=None, tokenizer=None, chat_template=None, coordinate_channels: bool = False, **kwargs):
        self.coordinate_channels = bool(coordinate_channels)
        cls.__init__(self, image_processor, tokenizer, None, chat_template=chat_template)

    return type(f"Videoless{cls.__name__}", (_CoordinateChannels, cls), {"__init__": __init__, "__module__": __name__})


def _atomic_json(path: Path, data: Mapping[str, Any]) -> None:
    from sketch2minsurf.io import atomic_write_text

    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def save_processor(processor, out_dir: str | Path, model_type: str) -> None:
    """``processor.save_pretrained(out_dir)``, then the files made stock: the processor class of
    ``model_type`` (not this package's), no ``coordinate_channels`` key (it lives in
    :data:`MODEL_INFO`), and for the Qwen families the video processor config their stock
    processor needs (the image processor's settings)."""
    out = Path(out_dir)
    processor.save_pretrained(str(out))
    stock = stock_processor_name(model_type)
    if stock is None:
        return
    cfg_path = out / "processor_config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["processor_class"] = stock
    cfg.pop("coordinate_channels", None)
    video = _video_processor_name(model_type)
    if video and "video_processor" not in cfg:
        image = cfg.get("image_processor") or {}
        cfg["video_processor"] = {"video_processor_type": video, **{k: image[k] for k in _VIDEO_KEYS if k in image}}
    _atomic_json(cfg_path, cfg)
    tok_path = out / "tokenizer_config.json"
    if tok_path.is_file():
        tok = json.loads(tok_path.read_text())
        if "processor_class" in tok:
            tok["processor_class"] = stock
            _atomic_json(tok_path, tok)


def read_model_info(folder: str | Path) -> dict[str, Any]:
    """``s2ms_model.json`` of ``folder`` (empty for a folder this package did not write)."""
    info = Path(folder) / MODEL_INFO
    if not info.is_file():
        return {}
    try:
        data = json.loads(info.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{info}: not JSON ({e.msg}, line {e.lineno}); rebuild the model folder (dvc repro base_model)") from e
    if not isinstance(data, dict):
        raise ValueError(f"{info}: not a JSON object; rebuild the model folder (dvc repro base_model)")
    return data


def _stock_class(folder: Path, model_type: str):
    import transformers

    name = None
    cfg = folder / "processor_config.json"
    if cfg.is_file():
        name = json.loads(cfg.read_text()).get("processor_class")
    name = name or stock_processor_name(model_type)
    cls = getattr(transformers, str(name), None) if name else None
    from transformers import ProcessorMixin

    if not (isinstance(cls, type) and issubclass(cls, ProcessorMixin)):
        raise ValueError(f"{folder}: processor_class {str(name)[:120]!r} is not a processor class of transformers; "
                         "check processor_config.json")
    return cls


def load_processor(folder: str | Path, model_type: str, *, trust_remote_code: bool = False):
    """The folder's processor: ``AutoProcessor``, or, for a Qwen family where that fails (no
    torchvision for the video side) or where :data:`MODEL_INFO` asks for ``coordinate_channels``,
    the folder's stock class without its video slot (:func:`videoless`)."""
    from transformers import AutoProcessor

    p = Path(folder)
    coords = bool(read_model_info(p).get("coordinate_channels", False))
    if model_type in VIDEO_FAMILIES and coords:
        return videoless(_stock_class(p, model_type)).from_pretrained(p, local_files_only=True, coordinate_channels=True)
    try:
        return AutoProcessor.from_pretrained(p, local_files_only=True, trust_remote_code=trust_remote_code)
    except (ImportError, ValueError, OSError) as e:
        if model_type not in VIDEO_FAMILIES:
            raise ValueError(f"{p}: the processor did not load ({str(e).splitlines()[0][:300]}); install what it names or check the folder") from e
        # The stock Qwen processors build their video side with torchvision; the video-less
        # class reads the same files.
        return videoless(_stock_class(p, model_type)).from_pretrained(p, local_files_only=True)


def save_merged(base_model: str | Path, adapter: str | Path, out_dir: str | Path, *, dtype: str = "auto") -> Path:
    """``base_model`` with the LoRA ``adapter`` merged in, written to ``out_dir`` as a hub-shaped
    folder (weights, config, stock processor files, :data:`MODEL_INFO` carried over)."""
    from sketch2minsurf.io import atomic_write_text

    from .load import _resolve_link, load_model

    model, processor = load_model(base_model, adapter, dtype=dtype, device="cpu")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(str(out), safe_serialization=True)
    save_processor(processor, out, model.config.model_type)
    info = read_model_info(_resolve_link(Path(base_model)))
    info = {**info, "merged_adapter": str(Path(adapter).resolve()), "base_model": str(Path(base_model).resolve())}
    atomic_write_text(out / MODEL_INFO, json.dumps(info, indent=2, default=str) + "\n")
    return out
