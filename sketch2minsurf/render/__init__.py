"""Rendering subjects: cameras, the camera frame, the six image styles (docs/frames.md) and the
held-out ``freehand`` style of the test subjects.

The recipe for one subject:

1. :func:`~sketch2minsurf.render.camera.sample_camera` draws a view and fits the world skeleton
   into the camera frame (x, y in [-1, 1] across the image; z towards the viewer).
2. The decoder builds the surface of that camera-frame skeleton
   (:func:`sketch2minsurf.decoder.build.build_surface`), so the image shows exactly the surface
   the description decodes to.
3. :class:`~sketch2minsurf.render.raster.Rasterizer` draws it once with VTK, off screen, giving
   shading and depth; :mod:`~sketch2minsurf.render.lines` finds the visible silhouettes,
   boundaries and creases; :mod:`~sketch2minsurf.render.styles` composes every mode from those.
   The held-out ``freehand`` style (:mod:`~sketch2minsurf.render.freehand`, RGB) shares only the
   camera and the depth image: it finds its own outlines in the image and draws them with a
   hand of its own, so no training image comes from its pipeline.

A node at camera-frame (x, y) lands on pixel column (x + 1) / 2 x 749, row (1 - y) / 2 x 749 of
a 750 x 750 image, in every mode except ``scan`` (whose sheet is rotated a little on purpose).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..decoder.config import DecodeConfig
from ..io import atomic_write_bytes
from ..skeleton import Skeleton
from .camera import Camera, CameraRanges, fit_to_view, sample_camera, view_rotation
from .freehand import HELD_OUT_MODES, FreehandStyle
from .styles import MODES, RenderStyle

#: Every mode the renderer draws: the six styles of :mod:`.styles`, then the held-out ones.
ALL_MODES: tuple[str, ...] = MODES + HELD_OUT_MODES

__all__ = [
    "MODES",
    "ALL_MODES",
    "HELD_OUT_MODES",
    "FreehandStyle",
    "Camera",
    "CameraRanges",
    "RenderStyle",
    "fit_to_view",
    "sample_camera",
    "view_rotation",
    "render_mesh",
    "render_skeleton",
    "decode_for_render",
    "render_decode",
    "grid_resolution",
    "RENDER_DECODE",
    "save_png",
    "png_bytes",
]


def render_mesh(
    mesh: Any, modes: Sequence[str] = MODES, seed: int = 0, style: RenderStyle = RenderStyle(),
    freehand: FreehandStyle = FreehandStyle(),
) -> dict[str, np.ndarray]:
    """Images of a camera-frame ``trimesh.Trimesh`` in ``modes``: ``{mode: (size, size) uint8}``,
    ``(size, size, 3)`` RGB for the held-out ``freehand``."""
    from .raster import get_rasterizer

    bad = [m for m in modes if m not in ALL_MODES]
    if bad:
        raise ValueError(f"unknown render mode(s) {bad}; allowed: {', '.join(ALL_MODES)}")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    n = np.asarray(mesh.vertex_normals, dtype=np.float64)
    buf = get_rasterizer(style.size).draw(v, f, n)
    out: dict[str, np.ndarray] = {}
    drawn = tuple(m for m in modes if m in MODES)
    if drawn:
        from .lines import visible_strokes
        from .styles import compose

        strokes = visible_strokes(v, f, n, buf.depth, style.depth_eps, style.crease_deg)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
        out.update(compose(drawn, buf.gray, buf.mask, strokes, rng, style))
    if "freehand" in modes:
        from .freehand import draw_freehand

        # A stream of its own: the other modes' images stay the same with or without it.
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xF4EE]))
        out["freehand"] = draw_freehand(buf.depth, buf.mask, rng, freehand)
    return {m: out[m] for m in modes}


#: How the renderer decodes a surface for a picture: the decoder's build step on a coarser grid
#: than a decode's (2 cells across the thinnest tube's radius, 24 to 96 along the longest side:
#: at 750 pixels a finer grid looks the same, and the build's cost grows with the cube of the
#: resolution), the raw marching-cubes triangles (remeshing costs four times as much and shading
#: with vertex normals hides it; with ``remesh`` on, pymeshlab's isotropic remeshing), and up to
#: two grids 1.6 times finer when the built surface fails the topology check.
RENDER_DECODE = DecodeConfig(
    cells_per_radius=2.0, min_resolution=24, max_resolution=96, refine_factor=1.6, refine_retries=2,
    remesh=False, remesher="isotropic",
)


def grid_resolution(skeleton: Skeleton, config: DecodeConfig = RENDER_DECODE) -> int:
    """Decoder grid cells along the longest side so that the thinnest tube gets about
    ``config.cells_per_radius`` cells across its radius, within ``[config.min_resolution,
    config.max_resolution]``."""
    from .camera import surface_extent_points

    pts, rad = surface_extent_points(skeleton)
    extent = float(((pts + rad[:, None]).max(axis=0) - (pts - rad[:, None]).min(axis=0)).max())
    smallest = float(np.nanmin(skeleton.sizes)) if skeleton.has_any_size else 0.0
    if not smallest > 0:
        return int(config.max_resolution)  # the decoder rejects the skeleton with a message that names the node
    want = np.ceil(config.cells_per_radius * extent / smallest)
    if not np.isfinite(want):  # a size near the smallest float: the decoder's span check names it
        return int(config.max_resolution)
    return int(np.clip(want, config.min_resolution, config.max_resolution))


def render_decode(skeleton: Skeleton, config: DecodeConfig = RENDER_DECODE, resolution: int | None = None):
    """``(mesh, resolution, tries)``: the decoded surface of a camera-frame skeleton for a picture.

    The decoder's build step (topology checked) on ``resolution`` cells, by default
    :func:`grid_resolution`'s; when the built surface fails the decoder's topology check (a grid
    too coarse for two close pipes), up to ``config.refine_retries`` grids, each
    ``config.refine_factor`` times finer. Input errors are raised at once.
    """
    from ..decoder.build import build_surface
    from ..decoder.pipes import DecodeError

    res = grid_resolution(skeleton, config) if resolution is None else int(resolution)
    for k in range(config.refine_retries + 1):
        try:
            return build_surface(skeleton, res, config=config), res, k + 1
        except DecodeError as e:
            # Only the post-build topology check improves with resolution; input errors do not.
            if k == config.refine_retries or "built surface" not in str(e):
                raise
            res = int(np.ceil(res * config.refine_factor))
    raise AssertionError("unreachable")


def decode_for_render(skeleton: Skeleton, resolution: int | None = None, remesh: bool | None = None,
                      config: DecodeConfig = RENDER_DECODE):
    """The decoded surface of a camera-frame skeleton, as the renders stage draws it
    (:func:`render_decode`); ``remesh`` (default ``config.remesh``) evens out its triangles."""
    if remesh is not None:
        config = config.replace(remesh=remesh)
    return render_decode(skeleton, config, resolution)[0]


def render_skeleton(
    skeleton: Skeleton, modes: Sequence[str] = MODES, seed: int = 0,
    style: RenderStyle = RenderStyle(), resolution: int | None = None, remesh: bool | None = None,
    freehand: FreehandStyle = FreehandStyle(),
) -> dict[str, np.ndarray]:
    """Decode a camera-frame skeleton and render it with the camera-frame camera."""
    return render_mesh(decode_for_render(skeleton, resolution, remesh), modes, seed, style, freehand)


def png_bytes(image: np.ndarray) -> bytes:
    """An 8-bit grayscale PNG (an RGB one for an ``(h, w, 3)`` image), written with fixed settings
    so the same pixels give the same bytes.

    Compression level 1: the noisy ``scan`` images barely compress at any level, and level 6
    costs half again as much time for files a quarter smaller. zlib's run-length strategy
    (``compress_type`` 3, Z_RLE) suits PNG's filtered rows: about a fifth less encoding time
    than the default strategy and files a tenth smaller, the same pixels.
    """
    from PIL import Image

    a = np.asarray(image, dtype=np.uint8)
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise ValueError(f"png_bytes: an image must be (h, w) gray or (h, w, 3) RGB, got shape {a.shape}")
    buf = io.BytesIO()
    Image.fromarray(a, mode="L" if a.ndim == 2 else "RGB").save(
        buf, format="PNG", optimize=False, compress_level=1, compress_type=3
    )
    return buf.getvalue()


def save_png(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write ``image`` as PNG atomically (temporary file in the same folder, then rename)."""
    atomic_write_bytes(path, png_bytes(image))
