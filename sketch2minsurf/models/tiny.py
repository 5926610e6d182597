"""The tiny default VLM: a real transformers architecture built from a small config.

Four architectures are offered, so that the architecture comparison runs on a CPU
(the default, in params.yaml and here, is ``fast_vlm``):

- ``qwen2_vl``: Qwen2-VL (ViT with 2-D rotary patches, 2 x 2 patch merger, M-RoPE language model);
- ``qwen2_5_vl``: Qwen2.5-VL (window attention in the vision tower, SwiGLU, RMSNorm);
- ``llava``: LLaVA, a non-Qwen family (CLIP vision tower, MLP projector, a plain-RoPE Qwen2
  language model), with 28-pixel patches so that it sees as many image tokens as the others;
- ``fast_vlm``: FastVLM's wiring (transformers' ``FastVlmForConditionalGeneration``: the vision
  tower's last feature map, flattened, through a 2-layer MLP projector into a plain-RoPE Qwen2
  language model) with a small from-scratch **ResNet** (``ResNetConfig``, basic blocks) as the
  tower: a convolutional prior, which counts the nodes of a sketch where the from-scratch ViTs
  do not (``docs/learning-check.md``). Its stride is ``4 x 2 ** (len(conv_widths) - 1)`` (32
  with four stages), so a 224-pixel picture is 7 x 7 = 49 tokens.

The Qwen models read images through :class:`~sketch2minsurf.models.processor.S2MSVLProcessor`
(with ``coordinate_channels``: luminance and the pixel's x and y as the three channels, since
their vision towers know only relative positions),
LLaVA and FastVLM through the stock ``LlavaProcessor``; the image is resized to ``image_size`` square
(``image_size`` a multiple of 28, or of the ResNet's stride for ``fast_vlm``), so a picture is
``token_grid(cfg) ** 2`` tokens (``image_size / 28`` on a side, ``image_size / stride`` for ``fast_vlm``). :func:`save_tiny` writes a folder that :func:`load_vlm`
reads like any local Hugging Face model folder and plain ``transformers`` loads like a hub
checkpoint (stock processor files, :mod:`~sketch2minsurf.models.hub`), plus ``s2ms_model.json``
with how it was made and whether it reads coordinate channels.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..settings import reject_unknown_keys

__all__ = ["ARCHITECTURES", "TinyModelConfig", "build_tiny", "make_processor", "save_tiny", "MODEL_INFO", "vision_modules",
           "image_features", "vision_tokens_module", "token_grid", "token_stride", "processor_for", "node_token_count"]

ARCHITECTURES = ("qwen2_vl", "qwen2_5_vl", "llava", "fast_vlm")
#: Written beside the weights: which processor class to load, and how the model was made.
MODEL_INFO = "s2ms_model.json"


@dataclass(frozen=True)
class TinyModelConfig:
    """``params.yaml`` section ``base_model.model``: the size of the tiny VLM."""

    arch: str = field(default="fast_vlm", metadata={"help": f"one of {', '.join(ARCHITECTURES)}"})
    image_size: int = field(default=224, metadata={"help": "square input side in pixels, a multiple of 28"})
    vocab_size: int = field(default=2048, metadata={"help": "BPE vocabulary trained on the descriptions"})
    hidden_size: int = field(default=128, metadata={"help": "language model width"})
    layers: int = field(default=4, metadata={"help": "language model layers"})
    heads: int = field(default=4, metadata={"help": "attention heads (language)"})
    kv_heads: int = field(default=2, metadata={"help": "key/value heads (language)"})
    intermediate_size: int = field(default=384, metadata={"help": "language MLP width"})
    vision_width: int = field(default=96, metadata={"help": "vision tower width"})
    vision_layers: int = field(default=4, metadata={"help": "vision tower depth"})
    vision_heads: int = field(default=4, metadata={"help": "vision attention heads"})
    max_position_embeddings: int = field(default=4096, metadata={"help": "longest sequence"})
    conv_stem: int = field(default=16, metadata={"help": "fast_vlm: channels of the ResNet stem (7 x 7 conv, stride 2, max-pool)"})
    conv_widths: tuple[int, ...] = field(default=(32, 48, 64, 96), metadata={"help": "fast_vlm: ResNet stage widths; each stage after the first halves the grid"})
    conv_depth: int = field(default=2, metadata={"help": "fast_vlm: basic blocks (two 3 x 3 convs) per stage"})
    node_tokens: int = field(default=16, metadata={"help": "fast_vlm: this many node tokens after the grid tokens, one per detected node (models/node_tokens.py); 0: none"})
    node_threshold: float = field(default=0.4, metadata={"help": "fast_vlm with node_tokens: the heat above which a peak is a node"})
    node_copy: bool = field(default=True, metadata={"help": "fast_vlm with node_tokens (no effect without them): the output layer can copy a node token's x or y into a number (models/node_tokens.py)"})
    heat_stride: int = field(default=8, metadata={"help": "fast_vlm with node_tokens: the node heatmap's cell in pixels, 8 (the ResNet's second stage) or 4 (its first, which after the default 500 vision steps counted worse: docs/learning-check.md)"})
    heat_context: bool = field(default=True, metadata={"help": "fast_vlm with node_tokens: the heatmap head also reads the last stage, upsampled (a feature pyramid's top-down path; the tower's count on sketches 0.44 -> 0.52)"})

    def __post_init__(self) -> None:
        if self.arch not in ARCHITECTURES:
            raise ValueError(f"base_model.model.arch: {self.arch!r} is not built here; allowed: {', '.join(ARCHITECTURES)}")
        if self.image_size <= 0 or self.image_size % 28:
            raise ValueError(f"base_model.model.image_size: {self.image_size} must be a positive multiple of 28 (e.g. 224)")
        head_dim, rest = divmod(self.hidden_size, self.heads)
        if rest or head_dim % 4 or self.heads % self.kv_heads:
            raise ValueError(
                "base_model.model: hidden_size / heads must be a whole multiple of 4 and heads a multiple of kv_heads "
                f"(got hidden_size={self.hidden_size}, heads={self.heads}, kv_heads={self.kv_heads})"
            )
        if self.vision_width % self.vision_heads or (self.vision_width // self.vision_heads) % 4:
            raise ValueError("base_model.model: vision_width / vision_heads must be a whole multiple of 4")
        if isinstance(self.conv_widths, list):
            object.__setattr__(self, "conv_widths", tuple(self.conv_widths))
        if not self.conv_widths or min(self.conv_widths) < 1 or self.conv_stem < 1 or self.conv_depth < 1:
            raise ValueError("base_model.model: conv_widths (one or more positive widths), conv_stem >= 1 and conv_depth >= 1 needed")
        if self.arch == "fast_vlm" and self.image_size % token_stride(self):
            raise ValueError(f"base_model.model: fast_vlm's ResNet has stride {token_stride(self)} (4 x 2 per stage after the first); "
                             f"image_size {self.image_size} must be a multiple of it (e.g. 224 with 4 stages) or change conv_widths")
        if not 0 <= self.node_tokens <= 16 or (self.arch == "fast_vlm" and self.node_tokens and len(self.conv_widths) < 2):
            raise ValueError(f"base_model.model.node_tokens: {self.node_tokens} must be 0 to 16 (the node count's classes end at 16) "
                             "and needs two or more conv_widths (the heatmap reads the stride-8 stage); 0 gives the plain grid tokens")
        if not 0.0 < self.node_threshold < 1.0:
            raise ValueError(f"base_model.model.node_threshold: {self.node_threshold} must lie in (0, 1) (a heat)")
        if self.heat_stride not in (4, 8) or isinstance(self.heat_stride, bool):
            raise ValueError(f"base_model.model.heat_stride: {self.heat_stride!r} must be 8 or 4 (pixels per heatmap cell)")
        for name in ("node_copy", "heat_context"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"base_model.model.{name}: {getattr(self, name)!r} must be true or false")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "TinyModelConfig":
        d = dict(d or {})
        reject_unknown_keys(cls, d, "base_model.model: unknown key(s)")
        return cls(**d)


def heat_stage_index(stride: int) -> int:
    """Index into fast_vlm's ResNet hidden states (stem, stage 1, stage 2, ...) of the stage whose
    cells are ``stride`` pixels: the stem and the first stage are at 4, each later stage doubles it."""
    return {4: 1, 8: 2}[stride]


def token_stride(cfg: TinyModelConfig) -> int:
    """Pixels per image token on a side: 28 (Qwen's 14-pixel patches merged 2 x 2, LLaVA's 28-pixel
    patches), or fast_vlm's ResNet stride (the stem's 4, then 2 per stage after the first)."""
    return 4 * 2 ** (len(cfg.conv_widths) - 1) if cfg.arch == "fast_vlm" else 28


def node_token_count(cfg: TinyModelConfig) -> int:
    """Node tokens per picture: ``node_tokens`` for fast_vlm (the only tower with the heatmap), 0 for the others."""
    return cfg.node_tokens if cfg.arch == "fast_vlm" else 0


def token_grid(cfg: TinyModelConfig) -> int:
    """Image tokens on a side of the square picture (``token_grid ** 2`` per image)."""
    return cfg.image_size // token_stride(cfg)


def _mrope_section(head_dim: int) -> list[int]:
    # M-RoPE splits the rotary half-dimension into (time, height, width) parts; Qwen uses 1:1.5:1.5.
    half = head_dim // 2
    t = half // 4
    h = (half - t) // 2
    return [t, h, half - t - h]


def build_tiny(cfg: TinyModelConfig, tokenizer, seed: int = 0):
    """A freshly initialised tiny VLM whose vocabulary and special tokens are ``tokenizer``'s."""
    import torch
    from transformers import (
        Qwen2_5_VLConfig,
        Qwen2_5_VLForConditionalGeneration,
        Qwen2VLConfig,
        Qwen2VLForConditionalGeneration,
    )

    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in ("<|image_pad|>", "<|video_pad|>", "<|vision_start|>", "<|vision_end|>", "<|im_end|>", "<|endoftext|>")}
    head_dim = cfg.hidden_size // cfg.heads
    text = dict(
        vocab_size=len(tokenizer),
        hidden_size=cfg.hidden_size,
        intermediate_size=cfg.intermediate_size,
        num_hidden_layers=cfg.layers,
        num_attention_heads=cfg.heads,
        num_key_value_heads=cfg.kv_heads,
        max_position_embeddings=cfg.max_position_embeddings,
        rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": _mrope_section(head_dim)},
        bos_token_id=None,
        eos_token_id=ids["<|im_end|>"],
        pad_token_id=ids["<|endoftext|>"],
        # Untied: with tied embeddings a fresh model's argmax copies its input token, which makes
        # the teacher-forced decode look like a near-perfect description before any training.
        tie_word_embeddings=False,
    )
    common = dict(
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        tie_word_embeddings=False,
    )
    torch.manual_seed(seed)
    if cfg.arch == "qwen2_vl":
        vision = dict(
            depth=cfg.vision_layers, embed_dim=cfg.vision_width, hidden_size=cfg.hidden_size,
            num_heads=cfg.vision_heads, mlp_ratio=4, patch_size=14, spatial_merge_size=2, temporal_patch_size=2,
        )
        config = Qwen2VLConfig(text_config=text, vision_config=vision, **common)
        model = Qwen2VLForConditionalGeneration(config)
    elif cfg.arch == "fast_vlm":
        from transformers import FastVlmConfig, FastVlmForConditionalGeneration, Qwen2Config, ResNetConfig

        # hidden_size is what FastVLM's projector reads as the tower's output width.
        vision = ResNetConfig(
            num_channels=3, embedding_size=cfg.conv_stem, hidden_sizes=list(cfg.conv_widths), depths=[cfg.conv_depth] * len(cfg.conv_widths),
            layer_type="basic", downsample_in_first_stage=False, hidden_size=cfg.conv_widths[-1],
            **({"s2ms_node_tokens": cfg.node_tokens, "s2ms_node_threshold": cfg.node_threshold, "s2ms_node_copy": cfg.node_copy,
                "s2ms_copy_context": cfg.node_copy, "s2ms_heat_context": cfg.heat_context,
                "s2ms_heat_stage": heat_stage_index(cfg.heat_stride)}
               if cfg.node_tokens else {}),
        )
        plain_rope = {**text, "rope_parameters": {"rope_type": "default", "rope_theta": 10000.0}}
        config = FastVlmConfig(vision_config=vision, text_config=Qwen2Config(**plain_rope), image_token_id=ids["<|image_pad|>"],
                               image_seq_length=token_grid(cfg) ** 2 + cfg.node_tokens, tie_word_embeddings=False)
        if cfg.node_tokens:
            from .node_tokens import node_token_model_class

            model = node_token_model_class()(config)
            if cfg.node_copy:
                from .tokenizer import list_key_codes, number_values

                model.set_number_values(number_values(tokenizer), list_key_codes(tokenizer))
        else:
            model = FastVlmForConditionalGeneration(config)
    elif cfg.arch == "llava":
        from transformers import CLIPVisionConfig, LlavaConfig, LlavaForConditionalGeneration, Qwen2Config

        vision = CLIPVisionConfig(
            hidden_size=cfg.vision_width, intermediate_size=4 * cfg.vision_width, num_hidden_layers=cfg.vision_layers,
            num_attention_heads=cfg.vision_heads, image_size=cfg.image_size, patch_size=28, projection_dim=cfg.vision_width,
        )
        plain_rope = {**text, "rope_parameters": {"rope_type": "default", "rope_theta": 10000.0}}
        config = LlavaConfig(
            vision_config=vision, text_config=Qwen2Config(**plain_rope), image_token_id=ids["<|image_pad|>"],
            vision_feature_select_strategy="default", vision_feature_layer=-1, tie_word_embeddings=False,
        )
        model = LlavaForConditionalGeneration(config)
    else:
        vision = dict(
            depth=cfg.vision_layers, hidden_size=cfg.vision_width, intermediate_size=4 * cfg.vision_width,
            out_hidden_size=cfg.hidden_size, num_heads=cfg.vision_heads, patch_size=14, spatial_merge_size=2,
            temporal_patch_size=2, window_size=112, fullatt_block_indexes=[cfg.vision_layers - 1],
        )
        config = Qwen2_5_VLConfig(text_config=text, vision_config=vision, **common)
        model = Qwen2_5_VLForConditionalGeneration(config)
    model.generation_config.eos_token_id = ids["<|im_end|>"]
    model.generation_config.pad_token_id = ids["<|endoftext|>"]
    return model


def make_processor(tokenizer, image_size: int, arch: str = "qwen2_vl", coordinate_channels: bool = False, stride: int = 32,
                   node_tokens: int = 0):
    """The architecture's processor, resizing every image to ``image_size`` square; the Qwen ones
    optionally with coordinate channels (LLaVA's CLIP tower has absolute position embeddings).
    ``stride``: fast_vlm's pixels per token (:func:`token_stride`); ``node_tokens``: fast_vlm's
    node tokens after the grid's."""
    if arch == "fast_vlm":
        from transformers import LlavaProcessor
        from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil

        ip = CLIPImageProcessorPil(size={"height": image_size, "width": image_size}, do_center_crop=False)
        # The whole feature map, no class token: (image_size / stride) ** 2 tokens, then the node tokens.
        return LlavaProcessor(image_processor=ip, tokenizer=tokenizer, patch_size=stride, vision_feature_select_strategy="full",
                              num_additional_image_tokens=node_tokens, chat_template=tokenizer.chat_template)
    if arch == "llava":
        from transformers import LlavaProcessor
        from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil

        ip = CLIPImageProcessorPil(size={"height": image_size, "width": image_size}, do_center_crop=False)
        # "default" drops CLIP's class token, which the processor counts as the one extra token.
        return LlavaProcessor(image_processor=ip, tokenizer=tokenizer, patch_size=28, vision_feature_select_strategy="default",
                              num_additional_image_tokens=1, chat_template=tokenizer.chat_template)
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    from .processor import S2MSVLProcessor

    px = image_size * image_size
    ip = Qwen2VLImageProcessorPil(min_pixels=px, max_pixels=px, patch_size=14, merge_size=2, temporal_patch_size=2)
    return S2MSVLProcessor(ip, tokenizer, chat_template=tokenizer.chat_template, coordinate_channels=coordinate_channels)


def processor_for(cfg: TinyModelConfig, tokenizer):
    """:func:`make_processor` for the model ``cfg`` describes; the Qwen ones with coordinate
    channels, since their vision towers have no absolute position embedding."""
    return make_processor(tokenizer, cfg.image_size, cfg.arch, coordinate_channels=True, stride=token_stride(cfg),
                          node_tokens=node_token_count(cfg))


def save_tiny(model, processor, out_dir: str | Path, info: Mapping[str, Any]) -> None:
    """Write weights (safetensors), config, processor and ``s2ms_model.json`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(out, safe_serialization=True)
    _save_hub_files(model, processor, out, info)


def _save_hub_files(model, processor, out: Path, info: Mapping[str, Any]) -> None:
    """The processor as the family's stock one (``hub.save_processor``) and ``s2ms_model.json``
    with what no stock file holds (``coordinate_channels``, how the model was made)."""
    from sketch2minsurf.skeleton import atomic_write_text

    from .hub import save_processor

    save_processor(processor, out, model.config.model_type)
    meta = {"coordinate_channels": bool(getattr(processor, "coordinate_channels", False)), **dict(info)}
    atomic_write_text(out / MODEL_INFO, json.dumps(meta, indent=2, default=str) + "\n")


def vision_tokens_module(model):
    """The module whose output is one feature row per image token (for the dense pretraining head)."""
    inner = model.model
    if hasattr(inner, "visual"):  # Qwen: the patch merger's output, as pooler_output
        return inner.visual, lambda out: out.pooler_output
    from .node_tokens import node_tokens_of

    nodes = node_tokens_of(model.config)
    # LLaVA, FastVLM: (images, tokens, hidden); the grid's tokens only, without the node tokens.
    return inner.multi_modal_projector, lambda out: out[:, :out.shape[1] - nodes].reshape(-1, out.shape[-1])


def vision_modules(model) -> list:
    """The vision side's modules (tower and projector), for their own learning rate in pretraining."""
    inner = model.model
    if hasattr(inner, "visual"):  # Qwen: the patch merger is part of ``visual``
        return [inner.visual]
    return [inner.vision_tower, inner.multi_modal_projector]


def image_features(model, pixels: Mapping[str, Any]):
    """Run the vision side alone on the processor's pixel tensors (``pixel_values`` and, for Qwen,
    ``image_grid_thw``); the image-token rows reach :func:`vision_tokens_module`'s hook."""
    inner = model.model
    if hasattr(inner, "visual"):
        return inner.get_image_features(pixel_values=pixels["pixel_values"], image_grid_thw=pixels["image_grid_thw"])
    cfg = model.config
    return inner.get_image_features(pixel_values=pixels["pixel_values"], vision_feature_layer=cfg.vision_feature_layer,
                                    vision_feature_select_strategy=cfg.vision_feature_select_strategy)


def config_dict(cfg: TinyModelConfig) -> dict[str, Any]:
    return asdict(cfg)
