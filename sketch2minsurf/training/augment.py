"""Photometric augmentation of training drawings: other paper, other ink, other scanners.

The training sets draw every skeleton in the renderer's few styles (black lines on white, grey
shading), while designers draw on tinted paper with a blue pen and scan it. A model that has only
seen the renderer's white and black reads a grey, noisy scan worse than it guesses
(docs/learning-check.md). :class:`DrawingAugment` changes what a picture looks like and never where
anything is in it (no crop, flip or warp), so the ground truth of every node stays true: paper
tint and uneven lighting, ink colour, strokes a pixel broader, blur, sensor noise,
contrast. Each picture is changed with probability ``p``; every draw comes from the generator it
was built with, so a seeded run sees the same pictures on any machine.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DrawingAugment"]


class DrawingAugment:
    """``augment(image) -> image`` (PIL RGB in and out, same size)."""

    def __init__(self, p: float, seed: int):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"augmentation probability {p} must lie in [0, 1]")
        self.p = p
        self.rng = np.random.default_rng(seed)

    def __call__(self, image):
        from PIL import Image, ImageFilter

        rng = self.rng
        if self.p == 0.0 or rng.random() >= self.p:
            return image
        im = image
        # Stroke width: a broader pen (a min filter widens dark lines). Never thinner: the
        # renderer's lines are one pixel wide at the model's resolution and would vanish.
        if rng.random() < 0.25:
            im = im.filter(ImageFilter.MinFilter(3))
        a = np.asarray(im, dtype=np.float32) / 255.0
        h, w = a.shape[:2]
        ink = 1.0 - a.mean(axis=2, keepdims=True)  # 0 on white paper, 1 on black ink
        # Ink colour: from black towards a random dark pen colour.
        if rng.random() < 0.5:
            pen = rng.uniform(0.0, 0.45, size=3).astype(np.float32)
            a = a * (1.0 - ink) + (a * 0.3 + pen * 0.7) * ink
        # Paper: a tint and uneven light (a smooth field from a coarse random grid).
        tint = rng.uniform(0.82, 1.0, size=3).astype(np.float32)
        coarse = rng.uniform(-1.0, 1.0, size=(4, 4)).astype(np.float32)
        field = np.asarray(Image.fromarray(coarse, mode="F").resize((w, h), Image.BICUBIC), dtype=np.float32)
        light = 1.0 + rng.uniform(0.0, 0.12) * field[..., None]
        a = a * tint * light
        # Contrast: faint pencil or a dark copy.
        c = rng.uniform(0.7, 1.15)
        a = 1.0 - (1.0 - a) * c
        # Sensor noise.
        a = a + rng.normal(0.0, rng.uniform(0.0, 0.05), size=a.shape).astype(np.float32)
        out = Image.fromarray((np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8), mode="RGB")
        if rng.random() < 0.3:
            out = out.filter(ImageFilter.GaussianBlur(rng.uniform(0.3, 1.0)))
        return out
