"""Baselines scored the same way as the models: one with no learning, and two priors.

**Classical** (:func:`classical_skeleton`): read the drawing with image processing alone.

1. Foreground is every pixel darker than near-white (strokes of a line drawing, or the whole
   surface of a shaded one); a small closing seals gaps between strokes.
2. Regions the strokes enclose are filled when they are tube insides, told from voids (the
   hole of a ring) by how many strokes lie between them and the outside (see :func:`_region`).
3. The region is thinned to a one-pixel skeleton (scikit-image); ends (one neighbour) and
   junctions (three or more, clustered) become nodes; the pixel runs between them become solid
   edges; short spurs are pruned; a run that closes on itself gets nodes along it so that every
   edge joins two distinct nodes.
4. Node sizes come from the distance transform (scipy) at the node, positions from the pixel
   through the camera frame (docs/frames.md), and z = 0: a drawing shows no depth.

**Prior** (:func:`most_common_skeleton`): always answer with the most common training skeleton:
skeletons are grouped by structure (node count, edge counts per type, degree sequence) and the
medoid of the largest group (the member with the best mean score against the others) answers.

**Best blind answer** (:func:`best_blind_skeleton`): among candidate training skeletons, the one
that scores highest on average when given for every training image. It is the bar a model that
ignores its input cannot pass.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .frames import pixel_to_camera
from .metrics import structural_metrics
from .skeleton import Skeleton

__all__ = [
    "ClassicalConfig",
    "classical_skeleton",
    "structure_key",
    "most_common_skeleton",
    "best_blind_skeleton",
]


@dataclass(frozen=True)
class ClassicalConfig:
    """Settings of the classical baseline (pixels of a 750 x 750 image unless said otherwise)."""

    white_level: int = 235  # pixels darker than this are foreground
    close_radius: int = 2  # closing that seals gaps between strokes
    stroke_gap: int = 6  # regions this close are neighbours across one stroke
    max_tube_radius: float = 45.0  # enclosed regions no stroke leads to are filled when thinner
    min_spur: float = 12.0  # end branches shorter than this are pruned
    min_region: int = 60  # foreground components smaller than this are noise
    loop_nodes: int = 4  # nodes placed along a closed run with no junction

    def __post_init__(self) -> None:
        if not 0 < self.white_level <= 255:
            raise ValueError(f"white_level {self.white_level} must be in 1..255")
        if self.loop_nodes < 3:
            raise ValueError(f"loop_nodes {self.loop_nodes} must be at least 3 (an edge joins two distinct nodes)")


def _region(gray: np.ndarray, cfg: ClassicalConfig) -> np.ndarray:
    """The drawn surface as a mask: foreground plus the enclosed regions that are tube insides.

    In a line drawing, crossing one stroke leads from the outside into a tube, and crossing the
    next from the tube into a void (the hole of a ring): so an enclosed region reached from the
    outside across an odd number of strokes is a tube inside and is filled, one reached across
    an even number is a void. A region no stroke leads to (the hole of a shaded ring, which
    thick shading surrounds) is filled only when it is thinner than a tube.
    """
    from collections import deque

    from scipy import ndimage as ndi
    from skimage.morphology import disk, remove_small_objects

    fg = gray < cfg.white_level
    if cfg.close_radius > 0:
        fg = ndi.binary_closing(fg, structure=disk(cfg.close_radius))
    bg, n_bg = ndi.label(~fg)
    if n_bg == 0:
        return fg
    h, w = bg.shape
    border = set(np.unique(np.concatenate([bg[0], bg[-1], bg[:, 0], bg[:, -1]])).tolist()) - {0}
    # neighbours across one stroke: labels within stroke_gap pixels of each component
    gap = cfg.stroke_gap
    near: list[set[int]] = [set() for _ in range(n_bg + 1)]
    for lab, sl in enumerate(ndi.find_objects(bg), start=1):
        r0, r1 = max(sl[0].start - gap, 0), min(sl[0].stop + gap, h)
        c0, c1 = max(sl[1].start - gap, 0), min(sl[1].stop + gap, w)
        window = bg[r0:r1, c0:c1]
        grown = ndi.binary_dilation(window == lab, structure=disk(1), iterations=gap)
        near[lab] = set(np.unique(window[grown]).tolist()) - {0, lab}
    depth = {lab: 0 for lab in border}
    queue = deque(border)
    while queue:
        lab = queue.popleft()
        for other in near[lab]:
            if other not in depth:
                depth[other] = depth[lab] + 1
                queue.append(other)
    dist = ndi.distance_transform_edt(~fg)
    thickness = np.atleast_1d(ndi.maximum(dist, labels=bg, index=np.arange(1, n_bg + 1)))
    fill = np.zeros(n_bg + 1, dtype=bool)
    for lab in range(1, n_bg + 1):
        if lab in depth:
            fill[lab] = depth[lab] % 2 == 1
        else:
            fill[lab] = thickness[lab - 1] <= cfg.max_tube_radius
    filled = fg | fill[bg]
    return remove_small_objects(filled, max_size=cfg.min_region)


def _trace_loop(mask: np.ndarray) -> np.ndarray:
    """Pixels of a closed one-pixel run, in order along it: (k, 2) rows and columns."""
    pts = {tuple(p) for p in np.argwhere(mask)}
    start = min(pts)
    order = [start]
    seen = {start}
    cur = start
    while True:
        nxt = None
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                q = (cur[0] + dr, cur[1] + dc)
                if q != cur and q in pts and q not in seen:
                    nxt = q
                    break
            if nxt is not None:
                break
        if nxt is None:
            return np.array(order)
        order.append(nxt)
        seen.add(nxt)
        cur = nxt


def _graph(skel: np.ndarray, cfg: ClassicalConfig):
    """Nodes (pixel rows/cols) and edges of a one-pixel skeleton image."""
    from scipy import ndimage as ndi

    eight = np.ones((3, 3), dtype=bool)
    neighbours = ndi.convolve(skel.astype(np.uint8), eight.astype(np.uint8), mode="constant") - 1
    ends = skel & (neighbours == 1)
    junctions = skel & (neighbours >= 3)
    node_mask = ends | junctions
    node_lab, n_nodes = ndi.label(node_mask, structure=eight)
    centres = [tuple(c) for c in ndi.center_of_mass(node_mask, node_lab, range(1, n_nodes + 1))] if n_nodes else []
    nodes: list[tuple[float, float]] = [(float(r), float(c)) for r, c in centres]
    # Pixel runs between nodes: the skeleton minus the node pixels.
    runs, n_runs = ndi.label(skel & ~node_mask, structure=eight)
    grown = ndi.grey_dilation(node_lab, footprint=eight)
    edges: list[tuple[int, int, int]] = []  # (a, b, length in pixels)
    for lab in range(1, n_runs + 1):
        run = runs == lab
        touch = np.unique(grown[run])
        touch = [int(t) - 1 for t in touch if t > 0]
        length = int(run.sum())
        if len(touch) == 2:
            edges.append((touch[0], touch[1], length))
        elif len(touch) <= 1:
            # a run that closes on itself (a ring): nodes along it, joined in a cycle
            loop = _trace_loop(run)
            k = cfg.loop_nodes if not touch else cfg.loop_nodes - 1
            picks = loop[np.linspace(0, len(loop), k, endpoint=False).astype(int)]
            ids = [len(nodes) + i for i in range(k)]
            nodes.extend((float(r), float(c)) for r, c in picks)
            chain = ([touch[0]] if touch else []) + ids
            for a, b in zip(chain, chain[1:] + chain[:1]):
                edges.append((a, b, length // max(len(chain), 1)))
        else:
            # a run touching three nodes or more: join them to the first (rare on thin skeletons)
            edges.extend((touch[0], t, length) for t in touch[1:])
    # Two adjacent node clusters (no run between them) still touch: join them.
    for a in range(n_nodes):
        near = np.unique(grown[node_lab == a + 1])
        for b in near:
            if b > a + 1:
                edges.append((a, int(b) - 1, 1))
    return nodes, edges, ends, node_lab


def _prune(nodes, edges, ends_lab: set[int], min_spur: float):
    """Drop end branches shorter than ``min_spur`` whose other end is a junction."""
    degree = Counter()
    for a, b, _ in edges:
        degree[a] += 1
        degree[b] += 1
    keep = []
    dropped: set[int] = set()
    for a, b, length in edges:
        spur = (a in ends_lab and degree[b] >= 3) or (b in ends_lab and degree[a] >= 3)
        if spur and length < min_spur:
            dropped.add(a if a in ends_lab else b)
            continue
        keep.append((a, b, length))
    return keep, dropped


def classical_skeleton(image: np.ndarray, cfg: ClassicalConfig = ClassicalConfig()) -> Skeleton | None:
    """The classical baseline's skeleton of a grayscale drawing (camera frame, z = 0).

    ``image`` is ``(H, W)`` uint8, dark strokes or shading on white. Returns ``None`` when the
    drawing shows nothing it can read (the caller scores that as a failed prediction).
    """
    from scipy import ndimage as ndi
    from skimage.morphology import skeletonize

    gray = np.asarray(image)
    if gray.ndim == 3:
        gray = gray[..., :3].mean(axis=2)
    if gray.ndim != 2:
        raise ValueError(f"expected a grayscale image, got shape {gray.shape}")
    h, w = gray.shape
    region = _region(gray, cfg)
    if not region.any():
        return None
    skel = skeletonize(region)
    nodes, edges, ends, node_lab = _graph(skel, cfg)
    end_ids = {int(node_lab[r, c]) - 1 for r, c in np.argwhere(ends)}
    edges, dropped = _prune(nodes, edges, end_ids, cfg.min_spur)
    used = sorted({a for a, b, _ in edges} | {b for a, b, _ in edges} | (set(range(len(nodes))) - dropped))
    if not used:
        return None
    index = {old: new for new, old in enumerate(used)}
    pairs = {}
    for a, b, _ in edges:
        if a != b and a in index and b in index:
            pairs[tuple(sorted((index[a], index[b])))] = None
    rc = np.array([nodes[i] for i in used])
    x, y = pixel_to_camera(rc[:, 1], rc[:, 0], width=w, height=h)
    dist = ndi.distance_transform_edt(region)
    radius_px = dist[np.clip(np.rint(rc[:, 0]).astype(int), 0, h - 1), np.clip(np.rint(rc[:, 1]).astype(int), 0, w - 1)]
    sizes = radius_px * 2.0 / (w - 1)
    pos = np.stack([x, y, np.zeros_like(x)], axis=1)
    edge_list = list(pairs)
    return Skeleton(pos, sizes, edge_list, ["solid"] * len(edge_list))


# --------------------------------------------------------------------------------- priors
def structure_key(s: Skeleton) -> tuple:
    """What "the same skeleton" means for the prior: node count, edges per type, degrees."""
    n_solid, n_virtual = s.type_counts
    return (s.n_nodes, n_solid, n_virtual, tuple(sorted(s.degree().tolist())))


def _medoid(members: Sequence[Skeleton], limit: int, rng: np.random.Generator) -> Skeleton:
    if len(members) > limit:
        members = [members[i] for i in rng.choice(len(members), limit, replace=False)]
    best, best_score = members[0], -1.0
    for cand in members:
        mean = float(np.mean([structural_metrics(cand, g)["score"] for g in members]))
        if mean > best_score:
            best, best_score = cand, mean
    return best


def most_common_skeleton(train: Sequence[Skeleton], limit: int = 200, seed: int = 0) -> Skeleton:
    """The medoid of the largest group of training skeletons of the same structure."""
    if not train:
        raise ValueError("the prior needs at least one training skeleton")
    groups: dict[tuple, list[Skeleton]] = {}
    for s in train:
        groups.setdefault(structure_key(s), []).append(s)
    largest = max(groups.values(), key=len)
    return _medoid(largest, limit, np.random.default_rng(seed))


def best_blind_skeleton(
    train: Sequence[Skeleton], candidates: int = 100, against: int = 300, seed: int = 0
) -> tuple[Skeleton, float]:
    """The candidate that scores best on average against the training skeletons, and its mean.

    ``candidates`` training skeletons (a random subset) are each scored against ``against``
    others; the search is a sample, so the bar it sets is a lower bound on the true best.
    """
    if not train:
        raise ValueError("the blind answer needs at least one training skeleton")
    rng = np.random.default_rng(seed)
    cand = [train[i] for i in rng.choice(len(train), min(candidates, len(train)), replace=False)]
    refs = [train[i] for i in rng.choice(len(train), min(against, len(train)), replace=False)]
    scored = [(float(np.mean([structural_metrics(c, g)["score"] for g in refs])), i) for i, c in enumerate(cand)]
    mean, i = max(scored)
    return cand[i], mean
