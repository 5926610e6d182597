"""Random-weight VLMs of the real hub families, saved as the hub ships them (nothing downloaded).

Used by the tests (tiny shapes, on CPU) and by ``benchmarks/gpu_smoke.py`` (Qwen2-VL-2B and
-7B shapes, on a GPU): the architecture, processor and chat template are the real ones, so what
runs on them runs on the downloaded checkpoint of the same shape; only the weights are random.

Each builder uses the family's own transformers classes (``Qwen2VLForConditionalGeneration``,
``Qwen2_5_VLForConditionalGeneration``, ``Qwen3VLForConditionalGeneration``,
``LlavaForConditionalGeneration``), its own processor and image processor classes at a tiny image
size, and the family's chat template (the hub's Qwen2-VL / Qwen2.5-VL template, Qwen3-VL's without
its tool-call branches, LLaVA-1.5's). Nothing is downloaded: the tokenizer is a byte-level BPE
trained here on the descriptions with the family's special tokens, and the weights are random.
The folder is written by :func:`sketch2minsurf.models.hub.save_processor` and
``save_pretrained`` (stock processor class and, for Qwen, its video processor config), with no
``s2ms_model.json``: to the project it is a downloaded hub folder.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["FAMILIES", "SHAPES", "build", "build_model", "QWEN2_VL_TEMPLATE", "QWEN3_VL_TEMPLATE", "LLAVA_TEMPLATE"]

FAMILIES = ("qwen2_vl", "qwen2_5_vl", "qwen3_vl", "llava")
#: Qwen2-VL sizes: ``tiny`` for CPU tests, and the language and vision shapes of the published
#: Qwen2-VL-2B and -7B configs (their vocabularies included: the embedding is part of the cost).
SHAPES = {
    "tiny": {"text": dict(hidden=32, layers=2, heads=2, kv=1, intermediate=64), "vision": dict(depth=1, embed_dim=32, num_heads=2)},
    "2b": {"text": dict(hidden=1536, layers=28, heads=12, kv=2, intermediate=8960, vocab=151936),
           "vision": dict(depth=32, embed_dim=1280, num_heads=16)},
    "7b": {"text": dict(hidden=3584, layers=28, heads=28, kv=4, intermediate=18944, vocab=152064),
           "vision": dict(depth=32, embed_dim=1280, num_heads=16)},
}

QWEN2_VL_TEMPLATE = (
    "{% set image_count = namespace(value=0) %}{% set video_count = namespace(value=0) %}{% for message in messages %}"
    "{% if loop.first and message['role'] != 'system' %}<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
    "<|im_start|>{{ message['role'] }}\n{% if message['content'] is string %}{{ message['content'] }}<|im_end|>\n"
    "{% else %}{% for content in message['content'] %}"
    "{% if content['type'] == 'image' or 'image' in content or 'image_url' in content %}{% set image_count.value = image_count.value + 1 %}"
    "{% if add_vision_id %}Picture {{ image_count.value }}: {% endif %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif content['type'] == 'video' or 'video' in content %}{% set video_count.value = video_count.value + 1 %}"
    "{% if add_vision_id %}Video {{ video_count.value }}: {% endif %}<|vision_start|><|video_pad|><|vision_end|>"
    "{% elif 'text' in content %}{{ content['text'] }}{% endif %}{% endfor %}<|im_end|>\n{% endif %}{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

QWEN3_VL_TEMPLATE = (
    "{%- if messages[0].role == 'system' %}{{- '<|im_start|>system\\n' }}{%- if messages[0].content is string %}"
    "{{- messages[0].content }}{%- else %}{%- for content in messages[0].content %}{%- if 'text' in content %}{{- content.text }}"
    "{%- endif %}{%- endfor %}{%- endif %}{{- '<|im_end|>\\n' }}{%- endif %}"
    "{%- set image_count = namespace(value=0) %}{%- set video_count = namespace(value=0) %}"
    "{%- for message in messages %}{%- if message.role == 'user' or message.role == 'assistant' %}"
    "{{- '<|im_start|>' + message.role + '\\n' }}{%- if message.content is string %}{{- message.content }}{%- else %}"
    "{%- for content in message.content %}{%- if content.type == 'image' or 'image' in content or 'image_url' in content %}"
    "{%- set image_count.value = image_count.value + 1 %}{%- if add_vision_id %}Picture {{ image_count.value }}: {% endif -%}"
    "<|vision_start|><|image_pad|><|vision_end|>{%- elif content.type == 'video' or 'video' in content %}"
    "{%- set video_count.value = video_count.value + 1 %}{%- if add_vision_id %}Video {{ video_count.value }}: {% endif -%}"
    "<|vision_start|><|video_pad|><|vision_end|>{%- elif 'text' in content %}{{- content.text }}{%- endif %}{%- endfor %}"
    "{%- endif %}{{- '<|im_end|>\\n' }}{%- endif %}{%- endfor %}{%- if add_generation_prompt %}{{- '<|im_start|>assistant\\n' }}{%- endif %}"
)

LLAVA_TEMPLATE = (
    "{% for message in messages %}{% if message['role'] != 'system' %}{{ message['role'].upper() + ': '}}{% endif %}"
    "{% for content in message['content'] | selectattr('type', 'equalto', 'image') %}{{ '<image>\n' }}{% endfor %}"
    "{% if message['role'] != 'assistant' %}{% for content in message['content'] | selectattr('type', 'equalto', 'text') %}"
    "{{ content['text'] + ' '}}{% endfor %}{% else %}{% for content in message['content'] | selectattr('type', 'equalto', 'text') %}"
    "{% generation %}{{ content['text'] + ' '}}{% endgeneration %}{% endfor %}{% endif %}{% endfor %}"
    "{% if add_generation_prompt %}{{ 'ASSISTANT:' }}{% endif %}"
)

#: Pixels on a side of the square test images after resizing: 2 x 2 merged tokens for Qwen2/2.5
#: (14-pixel patches), 2 x 2 for Qwen3 (16-pixel patches), 2 x 2 patches for the CLIP tower.
SIDE = {"qwen2_vl": 56, "qwen2_5_vl": 56, "qwen3_vl": 64, "llava": 56}


def _text(tok, hidden: int = 32, layers: int = 2, heads: int = 2, kv: int = 1, intermediate: int | None = None,
          vocab: int | None = None) -> dict:
    return dict(vocab_size=max(len(tok), vocab or 0), hidden_size=hidden, intermediate_size=intermediate or 2 * hidden, num_hidden_layers=layers,
                num_attention_heads=heads, num_key_value_heads=kv, max_position_embeddings=4096,
                eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id, bos_token_id=None, tie_word_embeddings=False)


def build(family: str, tok, out: Path, seed: int = 0, shape: str = "tiny", image_side: int | None = None,
          dtype: str = "float32", device: str | None = None) -> Path:
    """Write a random ``family`` model with ``tok`` into ``out`` (:func:`build_model`); returns ``out``."""
    from .hub import save_processor

    model, proc = build_model(family, tok, seed=seed, shape=shape, image_side=image_side, dtype=dtype, device=device)
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(out, safe_serialization=True)
    save_processor(proc, out, model.config.model_type)
    return out


def build_model(family: str, tok, seed: int = 0, shape: str = "tiny", image_side: int | None = None,
                dtype: str = "float32", device: str | None = None):
    """``(model, processor)``: a random ``family`` model with ``tok``. ``shape`` (a key of
    :data:`SHAPES`, Qwen2-VL only beyond ``tiny``), ``image_side`` (pixels on a side after
    resizing; the family's tiny default otherwise), ``dtype`` and ``device`` of the weights."""
    import torch
    import transformers as tf

    torch.manual_seed(seed)
    ids = {t: tok.convert_tokens_to_ids(t) for t in ("<|image_pad|>", "<|video_pad|>", "<|vision_start|>", "<|vision_end|>")}
    qwen = dict(image_token_id=ids["<|image_pad|>"], video_token_id=ids["<|video_pad|>"],
                vision_start_token_id=ids["<|vision_start|>"], vision_end_token_id=ids["<|vision_end|>"], tie_word_embeddings=False)
    if shape not in SHAPES or (shape != "tiny" and family != "qwen2_vl"):
        raise ValueError(f"shape {shape!r} of {family}: tiny for every family, 2b and 7b for qwen2_vl")
    px = (image_side or SIDE[family]) ** 2
    torch_dtype = {"float32": torch.float32, "bfloat16": torch.bfloat16}[dtype]
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch_dtype)
    try:
        with torch.device(device or "cpu"):
            model, proc = _model_and_processor(family, tok, tf, qwen, px, SHAPES[shape], image_side)
    finally:
        torch.set_default_dtype(previous)
    tok.chat_template = proc.chat_template  # one template in the folder, the family's
    model.generation_config.eos_token_id = tok.eos_token_id
    model.generation_config.pad_token_id = tok.pad_token_id
    return model, proc


def _model_and_processor(family: str, tok, tf, qwen: dict, px: int, shape: dict, image_side: int | None):
    from .hub import videoless

    if family == "qwen2_vl":
        t, v = shape["text"], shape["vision"]
        half = t["hidden"] // t["heads"] // 2
        t_part = half // 4
        section = [t_part, (half - t_part) // 2, half - t_part - (half - t_part) // 2]  # Qwen's 1 : 1.5 : 1.5
        text = {**_text(tok, **t), "rope_parameters": {"rope_type": "default", "rope_theta": 1e6, "mrope_section": section}}
        config = tf.Qwen2VLConfig(text_config=text, vision_config=dict(depth=v["depth"], embed_dim=v["embed_dim"], hidden_size=t["hidden"],
                                                                      num_heads=v["num_heads"], mlp_ratio=4, patch_size=14,
                                                                      spatial_merge_size=2, temporal_patch_size=2), **qwen)
        model = tf.Qwen2VLForConditionalGeneration(config)
        ip = tf.Qwen2VLImageProcessorPil(min_pixels=px, max_pixels=px, patch_size=14, merge_size=2, temporal_patch_size=2)
        proc = videoless(tf.Qwen2VLProcessor)(ip, tok, chat_template=QWEN2_VL_TEMPLATE)
    elif family == "qwen2_5_vl":
        text = {**_text(tok), "rope_parameters": {"rope_type": "default", "rope_theta": 1e6, "mrope_section": [2, 3, 3]}}
        vision = dict(depth=2, hidden_size=32, intermediate_size=64, out_hidden_size=32, num_heads=2, patch_size=14, spatial_merge_size=2,
                      temporal_patch_size=2, window_size=56, fullatt_block_indexes=[1])
        config = tf.Qwen2_5_VLConfig(text_config=text, vision_config=vision, **qwen)
        model = tf.Qwen2_5_VLForConditionalGeneration(config)
        ip = tf.Qwen2VLImageProcessorPil(min_pixels=px, max_pixels=px, patch_size=14, merge_size=2, temporal_patch_size=2)
        proc = videoless(tf.Qwen2_5_VLProcessor)(ip, tok, chat_template=QWEN2_VL_TEMPLATE)
    elif family == "qwen3_vl":
        text = {**_text(tok), "head_dim": 16,
                "rope_parameters": {"rope_type": "default", "rope_theta": 5e6, "mrope_section": [2, 3, 3], "mrope_interleaved": True}}
        vision = dict(depth=2, hidden_size=32, intermediate_size=64, out_hidden_size=32, num_heads=2, patch_size=16, spatial_merge_size=2,
                      temporal_patch_size=2, num_position_embeddings=16, deepstack_visual_indexes=[0])
        config = tf.Qwen3VLConfig(text_config=text, vision_config=vision, **qwen)
        model = tf.Qwen3VLForConditionalGeneration(config)
        ip = tf.Qwen2VLImageProcessorPil(min_pixels=px, max_pixels=px, patch_size=16, merge_size=2, temporal_patch_size=2)
        proc = videoless(tf.Qwen3VLProcessor)(ip, tok, chat_template=QWEN3_VL_TEMPLATE)
    elif family == "llava":
        from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil

        tok.add_tokens(["<image>"], special_tokens=True)
        tok.image_token = "<image>"  # LLaVA's image token; the processor takes the tokenizer's
        vision = tf.CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                                     image_size=image_side or SIDE[family], patch_size=28, projection_dim=32)
        config = tf.LlavaConfig(vision_config=vision, text_config=tf.Qwen2Config(**_text(tok)), image_token_id=tok.convert_tokens_to_ids("<image>"),
                                vision_feature_select_strategy="default", vision_feature_layer=-2, tie_word_embeddings=False)
        model = tf.LlavaForConditionalGeneration(config)
        side = image_side or SIDE[family]
        ip = CLIPImageProcessorPil(size={"shortest_edge": side}, crop_size={"height": side, "width": side})
        proc = tf.LlavaProcessor(image_processor=ip, tokenizer=tok, patch_size=28, vision_feature_select_strategy="default",
                                 num_additional_image_tokens=1, image_token="<image>", chat_template=LLAVA_TEMPLATE)
    else:
        raise ValueError(f"family {family!r}: one of {', '.join(FAMILIES)}")
    return model, proc
