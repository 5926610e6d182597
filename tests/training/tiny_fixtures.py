"""Tiny training data and model sizes shared by the training tests (imported by conftest too)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from sketch2minsurf.description import describe
from sketch2minsurf.frames import camera_to_pixel
from sketch2minsurf.skeleton import Skeleton

TINY_MODEL = dict(arch="qwen2_vl", image_size=56, vocab_size=320, hidden_size=32, layers=2, heads=2, kv_heads=1,
                  intermediate_size=64, vision_width=32, vision_layers=1, vision_heads=2)
#: fast_vlm's ResNet for the tests: two stages, stride 8, so a 56-pixel picture is 7 x 7 tokens;
#: the plain grid tokens (tests/training/test_node_tokens.py turns the node tokens on).
TINY_CONV = dict(conv_stem=4, conv_widths=(8, 16), node_tokens=0)


def tiny_model(arch: str = "qwen2_vl") -> dict:
    """TINY_MODEL for ``arch`` (fast_vlm with TINY_CONV's tower)."""
    return {**TINY_MODEL, "arch": arch, **(TINY_CONV if arch == "fast_vlm" else {})}


def _skeleton(rng: np.random.Generator, n: int) -> Skeleton:
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(0.3, 0.7, n)
    nodes = [{"x": float(r[i] * np.cos(ang[i])), "y": float(r[i] * np.sin(ang[i])), "z": float(rng.uniform(-0.2, 0.2)),
              "size": float(rng.uniform(0.08, 0.15))} for i in range(n)]
    edges = [{"source": i, "target": i + 1, "type": "solid"} for i in range(n - 1)]
    edges.append({"source": 0, "target": n - 1, "type": "virtual", "operator": "link"})
    return Skeleton.from_dict({"nodes": nodes, "edges": edges})


def make_tiny_dataset(root: Path, n: int = 6, version: str = "v4", seed: int = 0) -> tuple[Path, Path]:
    """``(dataset_dir, renders_dir)`` with ``n`` records of line drawings of random skeletons."""
    from PIL import Image, ImageDraw

    rng = np.random.default_rng(seed)
    renders, ds = root / "renders", root / "datasets" / version
    (renders / "images" / "train").mkdir(parents=True, exist_ok=True)
    ds.mkdir(parents=True, exist_ok=True)
    index, recs = [], []
    for k in range(n):
        sk = _skeleton(rng, int(rng.integers(3, 6)))
        im = Image.new("RGB", (112, 112), (255, 255, 255))
        d = ImageDraw.Draw(im)
        col, row = camera_to_pixel(sk.positions[:, 0], sk.positions[:, 1], 112, 112)
        for a, b in sk.edges.tolist():
            d.line([(col[a], row[a]), (col[b], row[b])], fill=(0, 0, 0), width=3)
        rel = f"images/train/s{k:03d}_line.png"
        im.save(renders / rel)
        index.append({"id": f"s{k:03d}", "split": "train", "skeleton": sk.to_dict(), "images": {"line": rel}})
        recs.append({"messages": [{"role": "user", "content": "<image>Describe the skeleton."},
                                  {"role": "assistant", "content": describe(sk, version)}],
                     "images": [os.path.relpath(renders / rel, ds)], "id": f"s{k:03d}"})
    (renders / "index.jsonl").write_text("".join(json.dumps(e) + "\n" for e in index))
    (ds / "train.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return ds, renders


