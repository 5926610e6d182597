"""The six image styles, drawn from one rasterisation and one set of visible strokes.

- ``line``: the visible strokes in black on white, anti-aliased (drawn at twice the size, then
  reduced).
- ``shaded``: the lit surface in grays from ``shade_range``, pure white elsewhere, so "on the
  surface" and "empty" can be told apart by value alone.
- ``overlay``: ``line`` over a lightened ``shaded`` (the paper's shadow overlay).
- ``sketch``: the strokes as a hand would draw them: cut into pen strokes of random length, each
  wobbling along its normal, overshooting its ends, with pressure varying along it, and now and
  then drawn twice.
- ``sketch_overlay``: ``sketch`` over the lightened shading.
- ``scan``: ``sketch`` as if photographed: slight rotation, blur, paper grain and uneven light.

Every random choice comes from the generator passed in, so one seed gives one image, byte for
byte.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from ..settings import reject_unknown_keys

__all__ = ["MODES", "RenderStyle", "compose"]

MODES: tuple[str, ...] = ("line", "shaded", "overlay", "sketch", "sketch_overlay", "scan")


@dataclass(frozen=True)
class RenderStyle:
    """Look of the images (``params.yaml``: ``renders.style``); lengths in output pixels."""

    size: int = field(default=750, metadata={"help": "image width and height"})
    line_width: float = field(default=2.0, metadata={"help": "clean stroke width"})
    crease_deg: float = field(default=50.0, metadata={"help": "fold angle drawn as a crease line"})
    min_stroke: float = field(default=6.0, metadata={"help": "shorter lines are dropped (mesh noise)"})
    depth_eps: float = field(default=0.02, metadata={"help": "hidden-line depth tolerance (camera units)"})
    shade_range: tuple[int, int] = field(default=(40, 235), metadata={"help": "gray levels of the surface"})
    overlay_lightness: float = field(default=0.55, metadata={"help": "shading strength under lines, 0..1"})
    stroke_len: tuple[float, float] = field(default=(60.0, 220.0), metadata={"help": "pen stroke length"})
    wobble: float = field(default=1.6, metadata={"help": "amplitude of the hand's wobble"})
    overshoot: tuple[float, float] = field(default=(1.0, 8.0), metadata={"help": "stroke overshoot at ends"})
    pressure: tuple[float, float] = field(default=(0.5, 1.4), metadata={"help": "width factor range"})
    double_prob: float = field(default=0.15, metadata={"help": "chance that a stroke is drawn twice"})
    scan_rotation: float = field(default=3.0, metadata={"help": "largest sheet rotation (degrees)"})
    scan_blur: tuple[float, float] = field(default=(0.5, 1.1), metadata={"help": "Gaussian blur radius"})
    scan_noise: float = field(default=5.0, metadata={"help": "paper grain, gray levels"})
    scan_light: tuple[float, float] = field(default=(0.78, 1.0), metadata={"help": "darkest, brightest light"})

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RenderStyle":
        reject_unknown_keys(cls, d, "unknown style setting(s)")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_SS = 2  # supersampling factor for anti-aliased strokes


def _shaded(gray: np.ndarray, mask: np.ndarray, style: RenderStyle) -> np.ndarray:
    lo, hi = style.shade_range
    g = lo + (hi - lo) * np.clip(gray, 0.0, 1.0)
    return np.where(mask, g, 255.0).astype(np.uint8)


# PIL is imported inside the drawing functions so that `s2ms` can list MODES without loading it.
def _canvas(style: RenderStyle):
    from PIL import Image, ImageDraw

    img = Image.new("L", (style.size * _SS, style.size * _SS), 255)
    return img, ImageDraw.Draw(img)


def _reduce(img, style: RenderStyle) -> np.ndarray:
    # Image.reduce is a box filter by an integer factor: the same pixels as resize(BOX), faster.
    return np.asarray(img.reduce(_SS), dtype=np.uint8)


def _clean_lines(strokes: list[np.ndarray], style: RenderStyle) -> np.ndarray:
    img, draw = _canvas(style)
    w = max(1, int(round(style.line_width * _SS)))
    for s in strokes:
        # Pixel centres sit at integer coordinates; PIL's at +0.5, hence the shift.
        p = (s + 0.5) * _SS
        if len(p) >= 2:
            draw.line([tuple(q) for q in p], fill=0, width=w, joint="curve")
    return _reduce(img, style)


def _resample(poly: np.ndarray, step: float) -> np.ndarray:
    d = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)])
    if s[-1] <= 0:
        return poly[:1]
    t = np.linspace(0, s[-1], max(2, int(np.ceil(s[-1] / step)) + 1))
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


def _hand_stroke(p: np.ndarray, rng: np.random.Generator, style: RenderStyle) -> tuple[np.ndarray, np.ndarray]:
    """One pen stroke along ``p`` (resampled, 2 px steps): wobbled points and widths."""
    tang = np.gradient(p, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    # Overshoot: the pen runs on past both ends along the tangent.
    a, b = rng.uniform(*style.overshoot, size=2)
    k0, k1 = max(1, int(a / 2)), max(1, int(b / 2))
    head = p[0] - tang[0] * np.arange(k0, 0, -1)[:, None] * 2.0
    tail = p[-1] + tang[-1] * np.arange(1, k1 + 1)[:, None] * 2.0
    q = np.concatenate([head, p, tail])
    tq = np.concatenate([np.repeat(tang[:1], k0, 0), tang, np.repeat(tang[-1:], k1, 0)])
    nrm = np.stack([-tq[:, 1], tq[:, 0]], axis=1)
    # Wobble: two slow sines of random wavelength plus a little tremor.
    s = np.arange(len(q)) * 2.0
    off = np.zeros(len(q))
    for _ in range(2):
        off += style.wobble * rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * s / rng.uniform(40, 160) + rng.uniform(0, 2 * np.pi))
    off += rng.normal(0, style.wobble * 0.12, len(q))
    q = q + nrm * off[:, None]
    # Pressure: light at the start and end, heavier in the middle, varying between strokes.
    t = np.linspace(0, 1, len(q))
    lo, hi = style.pressure
    peak = rng.uniform((lo + hi) / 2, hi)
    width = style.line_width * (lo + (peak - lo) * np.sin(np.pi * t) ** 0.6)
    return q, width


def _sketch_lines(strokes: list[np.ndarray], rng: np.random.Generator, style: RenderStyle) -> np.ndarray:
    img, draw = _canvas(style)
    for poly in strokes:
        if len(poly) < 2:
            continue
        p = _resample(poly, 2.0)
        # Cut long lines where a hand would lift the pen.
        i = 0
        while i < len(p) - 1:
            n = max(3, int(rng.uniform(*style.stroke_len) / 2))
            piece = p[i : i + n + 1]
            i += n
            if len(piece) < 2:
                break
            passes = 2 if rng.random() < style.double_prob else 1
            for k in range(passes):
                q, width = _hand_stroke(piece, rng, style)
                if k:
                    q = q + rng.normal(0, 1.2, 2)
                ink = int(rng.uniform(10, 60)) + 40 * k
                qq = ((q + 0.5) * _SS).tolist()
                ww = np.maximum(1.0, width * _SS)
                # Pressure changes in steps of a few points: one draw call per step, joined
                # with round joints, costs a tenth of one call per segment and looks the same.
                # Each step's width is the mean of its five points' widths, all steps at once
                # (summed in the same order as a per-step mean, so the same integers).
                starts = np.arange(0, len(ww) - 1, 4)
                ends = np.minimum(starts + 5, len(ww))
                sums = np.add.reduceat(ww, starts)
                # reduceat sums [start, next start); the fifth point is shared with the next step.
                sums[:-1] += ww[starts[1:]]
                widths = np.rint(sums / (ends - starts)).astype(int).tolist()
                for j, wj in zip(starts.tolist(), widths):
                    draw.line([tuple(x) for x in qq[j : j + 5]], fill=ink, width=wj, joint="curve")
    return _reduce(img, style)


def _under(shaded: np.ndarray, style: RenderStyle) -> np.ndarray:
    """Lightened shading to sit under lines."""
    return 255.0 - (255.0 - shaded.astype(np.float64)) * style.overlay_lightness


def _over(lines: np.ndarray, base: np.ndarray) -> np.ndarray:
    # Ink darkens what is under it (multiply), like graphite over a wash.
    return np.clip(base * (lines.astype(np.float64) / 255.0), 0, 255).astype(np.uint8)


def _scan(sketch: np.ndarray, rng: np.random.Generator, style: RenderStyle) -> np.ndarray:
    from PIL import Image, ImageFilter

    n = style.size
    img = Image.fromarray(sketch)
    angle = rng.uniform(-style.scan_rotation, style.scan_rotation)
    img = img.rotate(angle, resample=Image.Resampling.BILINEAR, fillcolor=255)
    img = img.filter(ImageFilter.GaussianBlur(rng.uniform(*style.scan_blur)))
    a = np.asarray(img, dtype=np.float32) * np.float32(1 / 255)
    # Paper: off-white with ink that is never quite black.
    paper, ink = rng.uniform(225, 245), rng.uniform(35, 70)
    a = np.float32(ink) + np.float32(paper - ink) * a
    # Uneven light: a tilted gradient times a soft vignette (broadcast, not a full grid).
    t = (np.arange(n, dtype=np.float32) / (n - 1) - 0.5)
    xx, yy = t[None, :], t[:, None]
    th = rng.uniform(0, 2 * np.pi)
    lo, hi = style.scan_light
    grad = xx * np.float32(np.cos(th)) + yy * np.float32(np.sin(th)) + np.float32(0.5)
    light = np.float32(hi) - np.float32(hi - lo) * (np.float32(0.7) * grad + np.float32(0.6) * (xx * xx + yy * yy))
    a *= np.clip(light, lo, hi)
    # Grain: fine noise plus a faint blotchy texture.
    coarse = rng.standard_normal((n // 25 + 1, n // 25 + 1))
    blot = Image.fromarray(((coarse + 4) * 32).clip(0, 255).astype(np.uint8)).resize((n, n), Image.Resampling.BILINEAR)
    blot_f = np.asarray(blot, dtype=np.float32) * np.float32(1 / 32) - np.float32(4)
    a += rng.standard_normal((n, n), dtype=np.float32) * np.float32(style.scan_noise)
    a += blot_f * np.float32(style.scan_noise * 0.6)
    return np.clip(np.rint(a), 0, 255).astype(np.uint8)


def compose(
    modes: tuple[str, ...] | list[str], gray: np.ndarray, mask: np.ndarray, strokes: list[np.ndarray],
    rng: np.random.Generator, style: RenderStyle,
) -> dict[str, np.ndarray]:
    """The requested modes as ``(size, size)`` uint8 images, from one rasterisation."""
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise ValueError(f"unknown render mode(s) {bad}; allowed: {', '.join(MODES)}")
    out: dict[str, np.ndarray] = {}
    need = set(modes)
    strokes = [s for s in strokes if len(s) > 1 and np.linalg.norm(np.diff(s, axis=0), axis=1).sum() >= style.min_stroke]
    shaded = _shaded(gray, mask, style)
    if need & {"line", "overlay"}:
        line = _clean_lines(strokes, style)
        if "line" in need:
            out["line"] = line
        if "overlay" in need:
            out["overlay"] = _over(line, _under(shaded, style))
    if "shaded" in need:
        out["shaded"] = shaded
    if need & {"sketch", "sketch_overlay", "scan"}:
        # Drawn from a stream of its own so adding a mode never changes the other images.
        sk = _sketch_lines(strokes, np.random.default_rng(rng.integers(2**63)), style)
        if "sketch" in need:
            out["sketch"] = sk
        if "sketch_overlay" in need:
            out["sketch_overlay"] = _over(sk, _under(shaded, style))
        if "scan" in need:
            out["scan"] = _scan(sk, np.random.default_rng(rng.integers(2**63)), style)
    return {m: out[m] for m in modes}
