"""A quick look at a decoded surface: an orthographic, flat-shaded PNG drawn with Pillow.

The view is the camera frame of docs/frames.md (x right, y up, z towards the viewer), so the
picture lines up with the sketch the skeleton came from. Faces are painted back to front (the
painter's algorithm) with a two-sided Lambert shade; this is a preview for a person, not the
renderer that produces training images, and it needs nothing beyond numpy and Pillow.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np
import trimesh

if TYPE_CHECKING:
    from PIL import Image

__all__ = ["render_preview", "write_preview"]


def render_preview(
    mesh: trimesh.Trimesh, size: int = 512, skeleton_lines: np.ndarray | None = None
) -> "Image.Image":
    """Render ``mesh`` to a ``size`` x ``size`` RGB image; optional (k, 2, 3) segments on top."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (size, size), (255, 255, 255))
    if len(mesh.faces) == 0:
        return img
    v = np.asarray(mesh.vertices, float)
    lo, hi = v[:, :2].min(axis=0), v[:, :2].max(axis=0)
    centre = 0.5 * (lo + hi)
    scale = 0.9 * size / max(float((hi - lo).max()), 1e-12)

    def to_px(p: np.ndarray) -> np.ndarray:
        xy = (p[..., :2] - centre) * scale
        return np.stack([size / 2 + xy[..., 0], size / 2 - xy[..., 1]], axis=-1)

    tri = v[mesh.faces]
    order = np.argsort(tri[:, :, 2].mean(axis=1))  # far (small z) first
    light = np.array([-0.4, 0.5, 0.77])
    light /= np.linalg.norm(light)
    shade = np.abs(mesh.face_normals @ light)
    grey = (60 + 180 * shade).astype(int)
    px = to_px(tri)
    draw = ImageDraw.Draw(img)
    for k in order:
        g = int(grey[k])
        draw.polygon([tuple(p) for p in px[k]], fill=(g, g, min(255, g + 12)))
    if skeleton_lines is not None:
        for a, b in to_px(np.asarray(skeleton_lines, float)):
            draw.line([tuple(a), tuple(b)], fill=(200, 40, 30), width=max(1, size // 300))
    return img


def write_preview(mesh: trimesh.Trimesh, path: str | os.PathLike[str], size: int = 512) -> None:
    """Render and save a PNG atomically."""
    from .export import atomic_write_bytes

    buf = io.BytesIO()
    render_preview(mesh, size).save(buf, format="PNG")
    atomic_write_bytes(Path(path), buf.getvalue())
