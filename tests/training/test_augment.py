"""The drawing augmentation: changes how a picture looks, never where its strokes are; seeded."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageDraw

from sketch2minsurf.training.augment import DrawingAugment


def drawing() -> Image.Image:
    im = Image.new("RGB", (112, 112), "white")
    ImageDraw.Draw(im).line([(10, 20), (90, 80)], fill="black", width=2)
    return im


def test_same_seed_same_pictures_and_p0_is_the_identity():
    a, b = DrawingAugment(1.0, 7), DrawingAugment(1.0, 7)
    for _ in range(5):
        assert np.array_equal(np.asarray(a(drawing())), np.asarray(b(drawing())))
    im = drawing()
    assert DrawingAugment(0.0, 7)(im) is im
    with pytest.raises(ValueError, match="must lie in"):
        DrawingAugment(1.5, 0)


def test_it_changes_the_look_and_keeps_the_stroke_where_it_was():
    aug = DrawingAugment(1.0, 3)
    src = np.asarray(drawing(), dtype=np.float32).mean(axis=2)
    stroke = src < 128
    changed = 0
    for _ in range(20):
        out = aug(drawing())
        assert out.size == (112, 112) and out.mode == "RGB"
        lum = np.asarray(out, dtype=np.float32).mean(axis=2)
        changed += not np.array_equal(lum, src)
        # The stroke is still the darkest part of the picture, where it was.
        assert lum[stroke].mean() < lum[~stroke].mean() - 40
        far = np.ones_like(stroke)
        far[5:95, 5:100] = False  # well away from the line
        assert lum[far].mean() > lum[stroke].mean() + 40
    assert changed == 20


def test_collator_applies_it_and_does_not_cache_augmented_pixels(tiny_model_dir, tiny_data):
    import torch

    from sketch2minsurf.models.load import load_vlm
    from sketch2minsurf.training.data import S2MSCollator, load_records

    _, proc = load_vlm(tiny_model_dir, dtype="float32")
    rec = load_records(tiny_data[0] / "train.jsonl")[0]
    plain = S2MSCollator(proc, 512, cache=True).encode(rec)["extra"]["pixel_values"]
    col = S2MSCollator(proc, 512, cache=True, augment=DrawingAugment(1.0, 0))
    first, second = (col.encode(rec)["extra"]["pixel_values"] for _ in range(2))
    assert not torch.equal(first, plain) and not torch.equal(first, second)
