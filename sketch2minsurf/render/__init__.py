"""Rendering subjects: cameras, the camera frame, and the six image styles (docs/frames.md).

The recipe for one subject:

1. :func:`~sketch2minsurf.render.camera.sample_camera` draws a view and fits the world skeleton
   into the camera frame (x, y in [-1, 1] across the image; z towards the viewer).
2. The decoder builds the surface of that camera-frame skeleton
   (:func:`sketch2minsurf.decoder.build.build_surface`), so the image shows exactly the surface
   the description decodes to.
3. :class:`~sketch2minsurf.render.raster.Rasterizer` draws it once with VTK, off screen, giving
   shading and depth; :mod:`~sketch2minsurf.render.lines` finds the visible silhouettes,
   boundaries and creases; :mod:`~sketch2minsurf.render.styles` composes every mode from those.

A node at camera-frame (x, y) lands on pixel column (x + 1) / 2 x 749, row (1 - y) / 2 x 749 of
a 750 x 750 image, in every mode except ``scan`` (whose sheet is rotated a little on purpose).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..io import atomic_write_bytes
from ..skeleton import Skeleton
from .camera import Camera, CameraRanges, fit_to_view, sample_camera, view_rotation
from .styles import MODES, RenderStyle

__all__ = [
    "MODES",
    "Camera",
    "CameraRanges",
    "RenderStyle",
    "fit_to_view",
    "sample_camera",
    "view_rotation",
    "render_mesh",
    "render_skeleton",
    "decode_for_render",
    "grid_resolution",
    "save_png",
    "png_bytes",
]


def render_mesh(
    mesh: Any, modes: Sequence[str] = MODES, seed: int = 0, style: RenderStyle = RenderStyle()
) -> dict[str, np.ndarray]:
    """Images of a camera-frame ``trimesh.Trimesh`` in ``modes``: ``{mode: (size, size) uint8}``."""
    from .lines import visible_strokes
    from .raster import get_rasterizer
    from .styles import compose

    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    n = np.asarray(mesh.vertex_normals, dtype=np.float64)
    buf = get_rasterizer(style.size).draw(v, f, n)
    strokes = visible_strokes(v, f, n, buf.depth, style.depth_eps, style.crease_deg)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
    return compose(tuple(modes), buf.gray, buf.mask, strokes, rng, style)


def grid_resolution(skeleton: Skeleton, cells_per_radius: float = 2.0, bounds: tuple[int, int] = (24, 96)) -> int:
    """Decoder grid cells along the longest side so that the thinnest tube gets about
    ``cells_per_radius`` cells across its radius, within ``bounds``.

    An image needs less than the decoder's default (4 cells per radius): at 750 pixels a coarser
    grid looks the same, and the build's cost grows with the cube of the resolution.
    """
    from .camera import surface_extent_points

    pts, rad = surface_extent_points(skeleton)
    extent = float(((pts + rad[:, None]).max(axis=0) - (pts - rad[:, None]).min(axis=0)).max())
    smallest = float(np.nanmin(skeleton.sizes)) if skeleton.has_any_size else 0.0
    if not smallest > 0:
        return int(bounds[1])  # the decoder rejects the skeleton with a message that names the node
    want = int(np.ceil(cells_per_radius * extent / smallest))
    return int(np.clip(want, *bounds))


def decode_for_render(skeleton: Skeleton, resolution: int | None = None, remesh: bool = True):
    """The decoded surface of a camera-frame skeleton (the decoder's build step, topology checked).

    ``remesh=False`` skips the decoder's isotropic remeshing: the surface is the same level set,
    only its triangles are less even, which shading with vertex normals does not show at 750
    pixels, and it is four times cheaper.
    """
    from ..decoder.build import build_surface
    from ..decoder.config import DEFAULT_CONFIG

    # The render's own mesh settings (pymeshlab's isotropic remeshing at 3 cells per radius), so
    # that the decoder's speed defaults do not change how a rendered surface looks.
    config = DEFAULT_CONFIG.replace(remesher="isotropic", cells_per_radius=3.0, remesh=remesh)
    return build_surface(skeleton, resolution, config=config)


def render_skeleton(
    skeleton: Skeleton, modes: Sequence[str] = MODES, seed: int = 0,
    style: RenderStyle = RenderStyle(), resolution: int | None = None, remesh: bool = True,
) -> dict[str, np.ndarray]:
    """Decode a camera-frame skeleton and render it with the camera-frame camera."""
    return render_mesh(decode_for_render(skeleton, resolution, remesh), modes, seed, style)


def png_bytes(image: np.ndarray) -> bytes:
    """An 8-bit grayscale PNG, written with fixed settings so the same pixels give the same bytes.

    Compression level 1: the noisy ``scan`` images barely compress at any level, and level 6
    costs half again as much time for files a quarter smaller. zlib's run-length strategy
    (``compress_type`` 3, Z_RLE) suits PNG's filtered rows: about a fifth less encoding time
    than the default strategy and files a tenth smaller, the same pixels.
    """
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8), mode="L").save(
        buf, format="PNG", optimize=False, compress_level=1, compress_type=3
    )
    return buf.getvalue()


def save_png(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write ``image`` as PNG atomically (temporary file in the same folder, then rename)."""
    atomic_write_bytes(path, png_bytes(image))
