"""The collator's image cache: the same pixels as reading the files, at a fraction of the memory."""

from __future__ import annotations

import pytest
import torch

from sketch2minsurf.models.tiny import ARCHITECTURES, TinyModelConfig, processor_for
from sketch2minsurf.models.tokenizer import train_tokenizer
from sketch2minsurf.training.data import S2MSCollator, load_ground_truth, load_records

from tiny_fixtures import tiny_model


@pytest.mark.parametrize("arch", ["fast_vlm", "qwen2_vl"])
def test_cached_images_give_the_pixels_of_the_files(arch, tiny_data):
    assert arch in ARCHITECTURES
    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))[:3]
    cfg = TinyModelConfig(**tiny_model(arch))
    proc = processor_for(cfg, train_tokenizer([r.target for r in recs] + [recs[0].prompt], 300))
    plain = S2MSCollator(proc, 512)(recs)
    cached = S2MSCollator(proc, 512, cache=True, image_size=cfg.image_size)
    first, again = cached(recs), cached(recs)
    for k, v in plain.items():
        if isinstance(v, torch.Tensor):
            torch.testing.assert_close(first[k], v, rtol=0, atol=0)
            torch.testing.assert_close(again[k], v, rtol=0, atol=0)
    if getattr(proc, "coordinate_channels", False):  # ramps made before the resize: records are cached instead
        assert cached._image_cache is None and len(cached._enc_cache) == len(recs)
        return
    # One compressed image per file, far smaller than its float pixels.
    assert len(cached._image_cache) == len({p for r in recs for p in r.images})
    floats = plain["pixel_values"].numel() * 4 / len(cached._image_cache)
    assert max(len(b) for b in cached._image_cache.values()) < floats / 4
