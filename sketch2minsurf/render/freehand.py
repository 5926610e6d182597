"""The held-out drawing style ``freehand``: a second, independent hand for the test subjects.

Every training and test style of :mod:`.styles` starts from the same strokes: the mesh's
silhouettes, rims and creases that :mod:`.lines` finds on the triangles and chains into
polylines. A model trained on those images could learn the quirks of that one extraction (its
line placement, its pen model) instead of reading the surface. This style shares only the camera
and the rasterised depth image (:class:`~sketch2minsurf.render.raster.Buffers`, so a node at
camera-frame (x, y) still lands on pixel ((x + 1) / 2 x 749, (1 - y) / 2 x 749) and the ground
truth applies unchanged); everything after that is done differently, in the image:

1. **Outlines from the depth image.** The covered pixels are cut into patches of continuous
   depth (a pixel that lies more than ``depth_jump_px`` pixel widths behind a neighbour starts a
   new patch, and so does a sharp fold of the surface normal estimated from the depth
   gradient); :func:`skimage.measure.find_contours` traces each patch's outline, the parts of it
   that lie just behind a nearer surface are dropped (the nearer patch draws that edge), and
   :func:`skimage.measure.approximate_polygon` simplifies what is left, as a hand draws a curve
   as a few confident strokes.
2. **A marker hand.** Each outline is drawn as overlapping strokes of nearly constant width with
   a quick attack and a tapering flick, bowed a little and jittered by a smoothed random walk;
   many strokes are traced again with an offset, and outlines overshoot their open ends.
3. **Shading by hand.** A light of the drawer's own (from above, left or right, not the
   rasteriser's lights) lights the depth image's normals; the side away from it is hatched in
   short parallel strokes (cross-hatched where darkest) or, for some drawers, stippled.
4. **Paper and ink.** Off-white paper with a faint mottle, and one of a few inks (blue ballpoint,
   graphite, brown fineliner) with a grain that breaks the strokes, composed in colour (RGB).

Every random choice comes from the generator passed in, so one seed gives one image, byte for
byte. The style is meant for test subjects only (``renders.modes.test``); the renders stage
refuses it in the training and validation splits, so no model is trained on it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from ..settings import reject_unknown_keys

__all__ = ["HELD_OUT_MODES", "FreehandStyle", "draw_freehand", "outlines"]

#: Modes drawn by this module: test subjects only, never trained on.
HELD_OUT_MODES: tuple[str, ...] = ("freehand",)

# Ink colours (RGB) a drawer may pick, and how grainy each one is (graphite breaks up on paper,
# ballpoint and fineliner much less).
_INKS: tuple[tuple[tuple[int, int, int], float], ...] = (
    ((28, 52, 140), 0.25),    # blue ballpoint
    ((62, 62, 68), 0.7),      # graphite
    ((74, 46, 30), 0.3),      # brown fineliner
)


@dataclass(frozen=True)
class FreehandStyle:
    """Look of the held-out ``freehand`` images (``params.yaml``: ``renders.freehand``); lengths
    in output pixels."""

    depth_jump_px: float = field(default=14.0, metadata={"help": "depth step (in pixel widths) that starts a new outline"})
    fold_deg: float = field(default=75.0, metadata={"help": "normal fold (degrees) drawn as an outline"})
    simplify_px: float = field(default=1.2, metadata={"help": "outline simplification tolerance"})
    min_outline: float = field(default=12.0, metadata={"help": "shorter outlines are dropped"})
    stroke_len: tuple[float, float] = field(default=(45.0, 160.0), metadata={"help": "length of one stroke"})
    width: tuple[float, float] = field(default=(1.6, 3.0), metadata={"help": "marker width, drawn per subject"})
    retrace_prob: float = field(default=0.55, metadata={"help": "chance that a stroke is drawn again"})
    retrace_offset: tuple[float, float] = field(default=(0.7, 2.4), metadata={"help": "offset of a retraced stroke"})
    jitter: float = field(default=0.9, metadata={"help": "amplitude of the hand's drift"})
    overshoot: tuple[float, float] = field(default=(3.0, 14.0), metadata={"help": "run-on past an open end"})
    shadow_level: tuple[float, float] = field(default=(0.15, 0.35), metadata={"help": "lit fraction below which a drawer shades"})
    hatch_spacing: tuple[float, float] = field(default=(6.0, 10.0), metadata={"help": "distance of hatch lines"})
    hatch_len: float = field(default=55.0, metadata={"help": "longest single hatch stroke"})
    stipple_prob: float = field(default=0.3, metadata={"help": "chance that a drawer stipples instead of hatching"})
    paper: tuple[int, int] = field(default=(232, 250), metadata={"help": "paper lightness range"})
    grain: float = field(default=4.0, metadata={"help": "paper mottle, levels"})

    def __post_init__(self) -> None:
        for name in ("stroke_len", "width", "retrace_offset", "overshoot", "shadow_level", "hatch_spacing", "paper"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"freehand {name} = [{lo}, {hi}]: low must be <= high")
        if not self.depth_jump_px > 0 or not 0 < self.fold_deg < 180:
            raise ValueError(f"freehand depth_jump_px = {self.depth_jump_px} must be > 0 and fold_deg = {self.fold_deg} in (0, 180)")
        if self.hatch_spacing[0] < 2 or self.stroke_len[0] < 4:
            raise ValueError(f"freehand hatch_spacing {self.hatch_spacing} must be >= 2 and stroke_len {self.stroke_len} >= 4")
        if not (0 <= self.retrace_prob <= 1 and 0 <= self.stipple_prob <= 1):
            raise ValueError("freehand retrace_prob and stipple_prob must lie in [0, 1]")
        if not 0 <= self.paper[0] <= self.paper[1] <= 255:
            raise ValueError(f"freehand paper = {list(self.paper)} must lie in [0, 255]")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FreehandStyle":
        reject_unknown_keys(cls, d, "unknown freehand setting(s)")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_SS = 2  # supersampling of the ink layers


# ------------------------------------------------------------------------------ geometry
def _filled_depth(depth: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """``depth`` smoothed over the surface only (normalised convolution); background keeps its
    nearest surface's value so that gradients stay finite."""
    from scipy.ndimage import gaussian_filter

    m = mask.astype(np.float32)
    d = np.where(mask, depth, 0.0).astype(np.float32)
    num = gaussian_filter(d, sigma, mode="nearest", truncate=2.5)
    den = gaussian_filter(m, sigma, mode="nearest", truncate=2.5)
    return num / np.maximum(den, 1e-6)


def _normals(depth: np.ndarray, mask: np.ndarray, px: float) -> np.ndarray:
    """(h, w, 3) camera-frame unit normals from the depth image's gradient (x right, y up)."""
    z = _filled_depth(depth, mask, 1.2)
    dz_row, dz_col = np.gradient(z)
    # Rows run down the image, y up: dz/dy = -dz/drow; both divided by the pixel's width.
    n = np.stack([-dz_col / np.float32(px), dz_row / np.float32(px), np.ones_like(z)], axis=-1)
    return n / np.sqrt(np.einsum("ijk,ijk->ij", n, n))[..., None]


def _patches(depth: np.ndarray, mask: np.ndarray, normals: np.ndarray, jump: float, fold_deg: float) -> np.ndarray:
    """Labels of the patches of continuous depth (0: background and the cut pixels)."""
    from scipy.ndimage import label

    d = np.where(mask, depth, 0.0)  # the background's value is never compared (both must be covered)
    behind = np.zeros_like(mask)
    # A pixel lies behind a neighbour when that neighbour is nearer by more than ``jump``.
    for sl_a, sl_b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                       ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        a, b = d[sl_a], d[sl_b]
        behind[sl_a] |= mask[sl_a] & mask[sl_b] & (b - a > jump)
        behind[sl_b] |= mask[sl_a] & mask[sl_b] & (a - b > jump)
    # Folds: the normals two pixels apart turn by more than fold_deg (rims seen edge-on, creases).
    c = np.cos(np.radians(fold_deg))
    fold = np.zeros_like(mask)
    dot_c = np.einsum("ijk,ijk->ij", normals[:, 2:], normals[:, :-2])
    dot_r = np.einsum("ijk,ijk->ij", normals[2:], normals[:-2])
    fold[:, 1:-1] |= dot_c < c
    fold[1:-1] |= dot_r < c
    keep = mask & ~behind & ~fold
    labels, _ = label(keep)
    return labels


def outlines(depth: np.ndarray, mask: np.ndarray, style: FreehandStyle = FreehandStyle(),
             normals: np.ndarray | None = None, px: float | None = None) -> list[np.ndarray]:
    """The drawing's outlines: polylines of (col, row) pixel coordinates, ``(k_i, 2)`` each.

    Silhouettes against the paper, the near side of every depth step, and sharp folds, traced on
    the patches of continuous depth (module docstring, step 1).
    """
    from scipy.ndimage import find_objects, maximum_filter
    from skimage.measure import approximate_polygon, find_contours

    h, w = depth.shape
    # The width of a pixel in camera units (a crop of an image passes its image's).
    px = 2.0 / (w - 1) if px is None else px
    jump = style.depth_jump_px * px
    if normals is None:
        normals = _normals(depth, mask, px)
    labels = _patches(depth, mask, normals, jump, style.fold_deg)
    d = np.where(mask, depth, -np.inf)
    nearest = maximum_filter(d, size=5)
    out: list[np.ndarray] = []
    for k, sl in enumerate(find_objects(labels), start=1):
        if sl is None:
            continue
        r0, r1 = max(sl[0].start - 3, 0), min(sl[0].stop + 3, h)
        c0, c1 = max(sl[1].start - 3, 0), min(sl[1].stop + 3, w)
        region = labels[r0:r1, c0:c1] == k
        if region.sum() < 30:
            continue
        own_d = np.where(region, d[r0:r1, c0:c1], -np.inf)
        hh, ww = region.shape
        # Traced at full resolution: a trace on the patch's 2 x 2 coverage costs half as much
        # but loses thin patches (a sixth of the outline length on a cells subject).
        for cont in find_contours(region.astype(np.float32), 0.5):
            if len(cont) < 4:  # a speck: shorter than any outline kept
                continue
            # The patch's depth at a contour point: the nearest of its pixels in the same 5 x 5
            # window as ``nearest`` (a smaller one would miss the patch's own nearer pixels where
            # it turns away steeply, and drop the patch's own outline as hidden).
            rr = np.clip(np.rint(cont[:, 0]).astype(int), 0, hh - 1)
            cc = np.clip(np.rint(cont[:, 1]).astype(int), 0, ww - 1)
            rows = [np.clip(rr + dr, 0, hh - 1) for dr in range(-2, 3)]
            cols = [np.clip(cc + dc, 0, ww - 1) for dc in range(-2, 3)]
            own = np.max([own_d[r_, c_] for r_ in rows for c_ in cols], axis=0)
            # Drop the stretches that lie just behind a nearer patch: that patch draws the edge.
            hidden = nearest[rr + r0, cc + c0] > own + jump
            pts = cont[:, ::-1] + (c0, r0)
            closed = np.allclose(pts[0], pts[-1])
            runs = _runs(~hidden)
            if closed and len(runs) > 1 and runs[0][0] == 0 and runs[-1][1] == len(pts):
                # A closed outline cut once: its first and last stretch are one line.
                a, b = runs.pop(), runs.pop(0)
                out.append(np.concatenate([pts[a[0]:a[1]], pts[b[0]:b[1]]]))
            for a, b in runs:
                out.append(pts[a:b])
    simplified = []
    for p in out:
        if len(p) < 3 or np.linalg.norm(np.diff(p, axis=0), axis=1).sum() < style.min_outline:
            continue
        # Every other point of the traced outline (2 pixels apart) is plenty for a tolerance
        # above a pixel, and half the work for the simplification.
        sub = np.concatenate([p[:-1:2], p[-1:]])
        simplified.append(approximate_polygon(sub, tolerance=style.simplify_px))
    return simplified


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of True in ``flags``."""
    f = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(f))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


# ------------------------------------------------------------------------------ the hand
def _resample(poly: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return poly[:1]
    t = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step)) + 1))
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


def _unit_normals(p: np.ndarray) -> np.ndarray:
    tang = np.gradient(p, axis=0)
    tang /= np.maximum(np.hypot(tang[:, 0], tang[:, 1]), 1e-9)[:, None]
    return np.stack([-tang[:, 1], tang[:, 0]], axis=1)


def _drift(n: int, rng: np.random.Generator, amp: float) -> np.ndarray:
    """A drifting offset along a line of ``n`` points: a random walk, smoothed, at most ``amp``."""
    walk = np.cumsum(rng.normal(0.0, 1.0, n))
    k = min(n, 15)
    walk = np.convolve(walk - walk.mean(), np.ones(k) / k, mode="same")
    peak = np.abs(walk).max()
    return walk * (amp / peak) if peak > 0 else walk


class _Layer:
    """An ink layer: coverage 0..255 on a supersampled canvas; later strokes replace earlier ones
    within a layer, and layers darken each other when combined."""

    def __init__(self, size: int) -> None:
        from PIL import Image, ImageDraw

        self.img = Image.new("L", (size * _SS, size * _SS), 0)
        self.draw = ImageDraw.Draw(self.img)

    def stroke(self, q: np.ndarray, nrm: np.ndarray, width: np.ndarray, ink: float) -> None:
        """A filled stroke through points ``q`` (pixels) with unit normals ``nrm`` and ``width``."""
        off = nrm * (np.maximum(width, 0.5) / 2)[:, None]
        ring = (np.concatenate([q + off, (q - off)[::-1]]) + 0.5) * _SS  # PIL's pixel centres at +0.5
        self.draw.polygon(ring.ravel().tolist(), fill=int(ink * 255))

    def line(self, p0: np.ndarray, p1: np.ndarray, width: int, ink: float) -> None:
        xy = ((np.concatenate([p0, p1]) + 0.5) * _SS).tolist()
        self.draw.line(xy, fill=int(ink * 255), width=max(1, width))

    def dot(self, c: float, r: float, rad: float, ink: float) -> None:
        x, y, rr = (c + 0.5) * _SS, (r + 0.5) * _SS, max(rad * _SS, 0.8)
        self.draw.ellipse([x - rr, y - rr, x + rr, y + rr], fill=int(ink * 255))

    def coverage(self) -> np.ndarray:
        return np.asarray(self.img.reduce(_SS), dtype=np.float32) * np.float32(1 / 255)


def _width_profile(n: int, rng: np.random.Generator, w0: float) -> np.ndarray:
    """A marker's width along ``n`` points: a quick attack, then a flick thinning out at the end."""
    t = np.linspace(0.0, 1.0, n)
    attack = np.clip(t / rng.uniform(0.03, 0.1), 0.35, 1.0)
    flick = 1.0 - 0.7 * np.clip((t - rng.uniform(0.6, 0.85)) / 0.3, 0.0, 1.0)
    return w0 * rng.uniform(0.85, 1.15) * attack * flick


def _draw_outlines(layers: tuple[_Layer, _Layer], polys: list[np.ndarray], rng: np.random.Generator,
                   style: FreehandStyle, w0: float) -> None:
    """Each outline as overlapping marker strokes, some traced again beside themselves."""
    first, again = layers
    step = 1.5
    for poly in polys:
        p = _resample(poly, step)
        if len(p) < 3:
            continue
        if np.hypot(*(p[0] - p[-1])) >= 2.0:  # run on past open ends, as a quick hand does
            parts = [p]
            for end, nb in ((0, 1), (-1, -2)):
                u = p[end] - p[nb]
                u /= max(np.hypot(*u), 1e-9)
                k = max(1, int(rng.uniform(*style.overshoot) / step))
                ext = p[end] + u * (np.arange(1, k + 1)[:, None] * step)
                parts.insert(0, ext[::-1]) if end == 0 else parts.append(ext)
            p = np.concatenate(parts)
        nrm = _unit_normals(p)
        # The hand drifts slowly along the whole line; each stroke adds a bow of its own.
        q = p + nrm * _drift(len(p), rng, style.jitter)[:, None]
        i = 0
        while i < len(p) - 2:
            n = max(4, int(rng.uniform(*style.stroke_len) / step))
            j = min(len(p), i + n + 1)
            m = j - i
            bow = rng.uniform(-1.0, 1.0) * style.jitter * np.sin(np.linspace(0, np.pi, m))
            first.stroke(q[i:j] + nrm[i:j] * bow[:, None], nrm[i:j], _width_profile(m, rng, w0), rng.uniform(0.7, 0.95))
            if rng.random() < style.retrace_prob:
                side = rng.choice((-1.0, 1.0)) * rng.uniform(*style.retrace_offset)
                a = i + int(rng.integers(0, m // 5 + 1))
                b = j - int(rng.integers(0, m // 5 + 1))
                if b - a >= 3:
                    bow2 = side + rng.uniform(-1.0, 1.0) * style.jitter * np.sin(np.linspace(0, np.pi, b - a))
                    again.stroke(q[a:b] + nrm[a:b] * bow2[:, None], nrm[a:b], _width_profile(b - a, rng, 0.75 * w0),
                                 rng.uniform(0.35, 0.7))
            # The next stroke starts a little before this one ended: strokes overlap.
            i += max(3, n - int(rng.integers(2, 8)))


def _light(rng: np.random.Generator) -> np.ndarray:
    """The drawer's light: from above, to the left or right, a little towards the viewer."""
    az = np.radians(rng.uniform(25.0, 70.0)) * rng.choice((-1.0, 1.0))
    el = np.radians(rng.uniform(25.0, 45.0))
    v = np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])
    return v / np.linalg.norm(v)


def _hatch(layer: _Layer, shadow: np.ndarray, rng: np.random.Generator, style: FreehandStyle, w0: float,
           angle: float, spacing: float) -> None:
    """Short parallel strokes at ``angle`` wherever a hatch line crosses ``shadow``."""
    h, w = shadow.shape
    u = np.array([np.cos(angle), np.sin(angle)])   # along the hatch (col, row)
    v = np.array([-u[1], u[0]])                    # across
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    half = 0.75 * max(h, w)
    offsets = np.arange(-half, half, spacing)
    offsets = offsets + rng.normal(0, spacing * 0.12, len(offsets))
    step = 1.5
    s = np.arange(-half, half, step)
    pts = centre + offsets[:, None, None] * v + s[None, :, None] * u   # (lines, samples, 2)
    c = np.rint(pts[..., 0]).astype(int)
    r = np.rint(pts[..., 1]).astype(int)
    inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    on = np.zeros(inside.shape, np.int8)
    on[inside] = shadow[r[inside], c[inside]]
    edges = np.diff(np.pad(on, ((0, 0), (1, 1))), axis=1)
    li, a = np.nonzero(edges == 1)
    _, b = np.nonzero(edges == -1)  # row-major order: the k-th end belongs to the k-th start
    # Long runs are hatched in several short strokes, as a wrist does.
    max_n = max(4, int(style.hatch_len / step))
    pieces = -(-(b - a) // max_n)
    li, a0 = np.repeat(li, pieces), np.repeat(a, pieces)
    k = np.arange(len(li)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    a2 = a0 + k * max_n
    b2 = np.minimum(np.repeat(b, pieces), a2 + max_n)
    ok = b2 - a2 >= 4
    li, a2, b2 = li[ok], a2[ok], b2[ok]
    n = len(li)
    p0 = pts[li, a2] - u * rng.uniform(-1.5, 2.5, n)[:, None] + v * rng.normal(0, 0.5, n)[:, None]
    p1 = pts[li, b2 - 1] + u * rng.uniform(-1.5, 2.5, n)[:, None] + v * rng.normal(0, 1.0, n)[:, None]
    ink = rng.uniform(0.35, 0.65, n)
    width = max(1, int(round(w0 * 0.55 * _SS)))
    for k in range(n):
        layer.line(p0[k], p1[k], width, float(ink[k]))


def _stipple(layer: _Layer, darkness: np.ndarray, rng: np.random.Generator, w0: float) -> None:
    """Dots where the surface is dark, more where darker."""
    rr, cc = np.nonzero(darkness > 0)
    if not len(rr):
        return
    weight = darkness[rr, cc].astype(np.float64)
    n = int(min(1800, weight.sum() / 16.0))
    if n <= 0:
        return
    pick = rng.choice(len(rr), size=n, replace=True, p=weight / weight.sum())
    jit = rng.uniform(-0.5, 0.5, (n, 2))
    rad = w0 * rng.uniform(0.3, 0.55, n)
    ink = rng.uniform(0.5, 0.9, n)
    for k in range(n):
        layer.dot(cc[pick[k]] + jit[k, 0], rr[pick[k]] + jit[k, 1], rad[k], ink[k])


def draw_freehand(depth: np.ndarray, mask: np.ndarray, rng: np.random.Generator,
                  style: FreehandStyle = FreehandStyle()) -> np.ndarray:
    """The ``freehand`` image, ``(h, w, 3)`` uint8 RGB, of a rasterised depth image (module docstring)."""
    from PIL import Image
    from scipy.ndimage import binary_erosion, gaussian_filter

    h, w = depth.shape
    if h != w:
        raise ValueError(f"freehand drawing needs a square depth image, got {h} x {w}")
    px = 2.0 / (w - 1)
    # Everything is found inside the surface's box (and a margin): a fraction of the image.
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    if len(rows):
        r0, r1 = max(int(rows[0]) - 8, 0), min(int(rows[-1]) + 9, h)
        c0, c1 = max(int(cols[0]) - 8, 0), min(int(cols[-1]) + 9, w)
    else:
        r0, r1, c0, c1 = 0, 1, 0, 1
    box_depth, box_mask = depth[r0:r1, c0:c1], mask[r0:r1, c0:c1]
    box_normals = _normals(box_depth, box_mask, px)
    polys = [p + (c0, r0) for p in outlines(box_depth, box_mask, style, box_normals, px)]
    # The drawer: ink, marker width, light, shading habit.
    colour, grain_amount = _INKS[int(rng.integers(len(_INKS)))]
    w0 = rng.uniform(*style.width)
    lines, again, shade = _Layer(w), _Layer(w), _Layer(w)
    _draw_outlines((lines, again), polys, rng, style, w0)

    lit = np.ones((h, w), np.float32)
    lit[r0:r1, c0:c1] = np.clip(box_normals @ _light(rng).astype(np.float32), 0.0, 1.0)
    level = rng.uniform(*style.shadow_level)
    # Shade a little inside the outline: a hand stops short of its own line.
    inner = np.zeros_like(mask)
    inner[r0:r1, c0:c1] = binary_erosion(box_mask, iterations=3)
    dark = inner & (lit < level)
    if rng.random() < style.stipple_prob:
        _stipple(shade, np.where(dark, (level - lit) / max(level, 1e-6) + 0.3, 0.0), rng, w0)
    else:
        angle = np.radians(rng.uniform(35.0, 65.0)) * rng.choice((-1.0, 1.0))
        spacing = rng.uniform(*style.hatch_spacing)
        _hatch(shade, dark, rng, style, w0, angle, spacing)
        darker = inner & (lit < level * 0.4)
        if darker.sum() > 200:
            _hatch(shade, darker, rng, style, w0, angle + np.radians(rng.uniform(70, 100)), spacing * 1.2)

    # The paper's tooth: one texture that lightens and darkens the paper and bites into the ink.
    tooth = rng.standard_normal((h, w), dtype=np.float32)
    a = 1.0 - (1.0 - lines.coverage()) * (1.0 - again.coverage()) * (1.0 - shade.coverage())
    a *= np.clip(1.0 - np.float32(grain_amount) * np.maximum(tooth, 0.0), 0.0, 1.0)
    # Paper: warm off-white with a faint mottle.
    tone = rng.uniform(*style.paper)
    warm = (1.0, rng.uniform(0.975, 0.995), rng.uniform(0.92, 0.975))
    coarse = rng.standard_normal((h // 20 + 2, w // 20 + 2)).astype(np.float32)
    mottle = np.asarray(Image.fromarray(coarse, mode="F").resize((w, h), Image.Resampling.BILINEAR), np.float32)
    # The tooth shows in the ink only: per-pixel noise in the paper would triple the PNG's size
    # and encoding time for a texture the paper's mottle already gives.
    value = np.float32(tone) + np.float32(style.grain * 0.5) * mottle
    paper = Image.merge("RGB", [Image.fromarray(np.clip(np.rint(value * np.float32(f)), 0, 255).astype(np.uint8))
                                for f in warm])
    alpha = Image.fromarray(np.clip(np.rint(a * 255), 0, 255).astype(np.uint8))
    return np.asarray(Image.composite(Image.new("RGB", (w, h), colour), paper, alpha))
