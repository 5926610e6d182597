"""Synthetic subject skeletons: the minimal-surface forms the datasets are rendered from.

A *subject* is a world-frame :class:`~sketch2minsurf.skeleton.Skeleton` of 3 to 16 nodes drawn
from one of the families architects sketch: dendritic trees, rings, rings with spokes, porous
grids, frames of cells, stars, and mixtures of two of them. Solid edges carry the main pipes;
virtual edges run roughly perpendicular to the solid edges at both of their ends (a second layer
linked to the first, a stub standing off a junction, a bridge between two nodes), each with one
of the operators ``link``, ``merge`` or ``offlink``.

Generation is deterministic: subject ``k`` of a run is drawn from
``numpy.random.SeedSequence([seed, k])`` and a family's draw is retried (with the attempt number
mixed into the seed) until it passes :func:`check_subject`, which holds the shape to the rules
the decoder enforces (no two pipes cut through each other, open ends clear of junctions) plus
our own (virtual edges perpendicular to solid ones, nodes spread apart). Every subject carries a
content hash of its canonical, node-order-free JSON, so splits can be proven disjoint.

World units: edges are about 1 long and sizes (tube radii) 0.08 to 0.18; the renderer rescales
every subject into the camera frame, so only proportions matter.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from .skeleton import SOLID, VIRTUAL, OPERATORS, Skeleton, SkeletonError
from .settings import reject_unknown_keys

__all__ = [
    "FAMILIES",
    "SubjectConfig",
    "Subject",
    "SubjectError",
    "generate_subject",
    "generate_subjects",
    "check_subject",
    "content_hash",
]

FAMILIES: tuple[str, ...] = ("dendritic", "ring", "ring_spokes", "grid", "cells", "star", "mixture")


class SubjectError(ValueError):
    """A generated skeleton breaks a subject rule; the message names the rule."""


@dataclass(frozen=True)
class SubjectConfig:
    """Settings of the generator; ``params.yaml`` section ``subjects`` loads into this."""

    families: tuple[str, ...] = field(default=FAMILIES, metadata={"help": "families to draw from"})
    family_weights: tuple[float, ...] | None = field(
        default=None, metadata={"help": "relative weight per family (uniform when omitted)"}
    )
    min_nodes: int = field(default=3, metadata={"help": "fewest nodes of a subject"})
    max_nodes: int = field(default=16, metadata={"help": "most nodes of a subject"})
    size_range: tuple[float, float] = field(
        default=(0.08, 0.18), metadata={"help": "node sizes, for edges about 1 long"}
    )
    virtual_prob: float = field(
        default=0.7, metadata={"help": "probability that a subject gets virtual edges"}
    )
    operator_weights: Mapping[str, float] = field(
        default_factory=lambda: {"link": 0.5, "merge": 0.25, "offlink": 0.25},
        metadata={"help": "relative weight of each virtual-edge operator"},
    )
    perpendicular_tol_deg: float = field(
        default=25.0,
        metadata={"help": "a virtual edge may deviate this much from perpendicular to solid edges"},
    )
    min_node_gap: float = field(
        default=0.35, metadata={"help": "smallest distance between two nodes (world units)"}
    )
    max_extent_ratio: float = field(
        default=40.0,
        metadata={"help": "largest extent of the surface over the smallest size; thinner tubes would "
                  "need a finer decoder grid and vanish at 750 pixels"},
    )
    max_attempts: int = field(default=200, metadata={"help": "draws per subject before giving up"})

    def __post_init__(self) -> None:
        unknown = [f for f in self.families if f not in FAMILIES]
        if unknown or not self.families:
            raise SubjectError(
                f"unknown or empty families {unknown or list(self.families)}; allowed: {', '.join(FAMILIES)}"
            )
        if self.family_weights is not None and (
            len(self.family_weights) != len(self.families) or min(self.family_weights) < 0
            or sum(self.family_weights) <= 0
        ):
            raise SubjectError("family_weights needs one weight >= 0 per family, not all zero")
        if not (3 <= self.min_nodes <= self.max_nodes <= 16):
            raise SubjectError(
                f"node range {self.min_nodes}..{self.max_nodes} must lie within 3..16 with min <= max"
            )
        lo, hi = self.size_range
        if not (0 < lo <= hi < 0.3):
            raise SubjectError(f"size_range {self.size_range} must satisfy 0 < low <= high < 0.3")
        bad_ops = set(self.operator_weights) - set(OPERATORS)
        if bad_ops or not self.operator_weights or sum(self.operator_weights.values()) <= 0:
            raise SubjectError(
                f"operator_weights keys must be among {', '.join(OPERATORS)} with a positive total"
            )
        if not 0 <= self.virtual_prob <= 1:
            raise SubjectError(f"virtual_prob {self.virtual_prob} must be in [0, 1]")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SubjectConfig":
        reject_unknown_keys(cls, d, "unknown subjects setting(s)", SubjectError)
        kw = dict(d)
        for k in ("families", "family_weights", "size_range"):
            if kw.get(k) is not None:
                kw[k] = tuple(kw[k])
        return cls(**kw)


@dataclass(frozen=True)
class Subject:
    """One subject: its index and seed in the run, its family, its world skeleton and hash."""

    index: int
    seed: int
    family: str
    skeleton: Skeleton
    hash: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "seed": self.seed,
            "family": self.family,
            "hash": self.hash,
            "n_nodes": self.skeleton.n_nodes,
            "skeleton": self.skeleton.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Subject":
        return cls(int(d["index"]), int(d["seed"]), str(d["family"]), Skeleton.from_dict(d["skeleton"]), str(d["hash"]))


# ------------------------------------------------------------------------------ hashing
def content_hash(skeleton: Skeleton, decimals: int = 6) -> str:
    """SHA-256 (16 hex digits) of the skeleton's canonical JSON, independent of node order.

    Nodes are sorted by their rounded (x, y, z, size) and edges renumbered and sorted, so two
    labellings of one shape share a hash: disjointness by hash is disjointness by content.
    """
    pos = np.round(skeleton.positions, decimals) + 0.0
    sz = np.round(np.nan_to_num(skeleton.sizes, nan=-1.0), decimals) + 0.0
    order = np.lexsort((sz, pos[:, 2], pos[:, 1], pos[:, 0]))
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    edges = sorted(
        (min(rank[a], rank[b]), max(rank[a], rank[b]), int(t), op or "")
        for (a, b), t, op in zip(skeleton.edges.tolist(), skeleton.edge_types.tolist(), skeleton.operators)
    )
    canon = {
        "nodes": [pos[i].tolist() + [float(sz[i])] for i in order],
        "edges": [[int(a), int(b), t, op] for a, b, t, op in edges],
    }
    return hashlib.sha256(json.dumps(canon, separators=(",", ":")).encode()).hexdigest()[:16]


# ------------------------------------------------------------------ building blocks
class _Draft:
    """A skeleton under construction: lists of positions, sizes and typed edges."""

    def __init__(self) -> None:
        self.pos: list[np.ndarray] = []
        self.size: list[float] = []
        self.edges: list[tuple[int, int, int, str | None]] = []

    def node(self, p: Sequence[float], s: float) -> int:
        self.pos.append(np.asarray(p, dtype=np.float64))
        self.size.append(float(s))
        return len(self.pos) - 1

    def edge(self, a: int, b: int, t: int = SOLID, op: str | None = None) -> None:
        if a != b and not self.has_edge(a, b):
            self.edges.append((a, b, t, op if t == VIRTUAL else None))

    def has_edge(self, a: int, b: int) -> bool:
        return any({a, b} == {e[0], e[1]} for e in self.edges)

    @property
    def n(self) -> int:
        return len(self.pos)

    def solid_dirs(self, i: int) -> list[np.ndarray]:
        out = []
        for a, b, t, _ in self.edges:
            if t == SOLID and i in (a, b):
                d = self.pos[b if a == i else a] - self.pos[i]
                out.append(d / np.linalg.norm(d))
        return out

    def extend(self, other: "_Draft", offset: np.ndarray | None = None) -> int:
        """Append another draft (shifted by ``offset``); returns the index shift."""
        k = self.n
        off = np.zeros(3) if offset is None else offset
        for p, s in zip(other.pos, other.size):
            self.node(p + off, s)
        for a, b, t, op in other.edges:
            self.edges.append((a + k, b + k, t, op))
        return k

    def skeleton(self) -> Skeleton:
        return Skeleton(
            np.array(self.pos).reshape(-1, 3),
            self.size,
            [(a, b) for a, b, _, _ in self.edges],
            [t for _, _, t, _ in self.edges],
            [op for _, _, _, op in self.edges],
        )


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _sizes(rng: np.random.Generator, cfg: SubjectConfig) -> Callable[[], float]:
    # One base size per subject with mild per-node variation reads as one designed object.
    lo, hi = cfg.size_range
    base = rng.uniform(lo, hi)
    return lambda: float(np.clip(base * rng.uniform(0.8, 1.2), lo, hi))


def _randint(rng: np.random.Generator, lo: int, hi: int) -> int:
    """An integer in [lo, hi]; a budget below a family's minimum gives the minimum (the node
    count check then rejects the draw if it ends up too large)."""
    return int(rng.integers(lo, max(lo, hi) + 1))


def _polygon(k: int, radius: float, rng: np.random.Generator, jitter: float = 0.08) -> np.ndarray:
    """k points on a jittered ellipse in the z = 0 plane."""
    phase = rng.uniform(0, 2 * np.pi)
    ang = phase + 2 * np.pi * np.arange(k) / k + rng.uniform(-jitter, jitter, k)
    squash = rng.uniform(0.8, 1.0)
    return np.stack([radius * np.cos(ang), radius * squash * np.sin(ang), np.zeros(k)], axis=1)


# ------------------------------------------------------------------------- families
def _dendritic(rng: np.random.Generator, cfg: SubjectConfig, budget: int) -> _Draft:
    """A branching tree grown from a root, mostly in a plane with a slight lift."""
    d, size = _Draft(), _sizes(rng, cfg)
    target = _randint(rng, max(3, cfg.min_nodes), min(budget, 11))
    root = d.node([0, 0, 0], size() * 1.15)
    first = d.node([0, 1.0, 0], size())
    d.edge(root, first)
    frontier = [(first, np.array([0.0, 1.0, 0.0]), 1.0)]
    while frontier and d.n < target:
        parent, heading, length = frontier.pop(0)
        n_child = int(rng.choice([1, 2, 2, 3]))
        spread = rng.uniform(np.radians(35), np.radians(60))
        for c in range(n_child):
            if d.n >= target:
                break
            turn = (c - (n_child - 1) / 2) * spread * (2 if n_child == 2 else 1) + rng.normal(0, 0.1)
            h = _rot(np.array([0.0, 0.0, 1.0]), turn) @ heading
            h[2] += rng.normal(0, 0.15)  # a little depth so the tree is not perfectly flat
            h /= np.linalg.norm(h)
            L = length * rng.uniform(0.75, 0.95)
            child = d.node(d.pos[parent] + L * h, size())
            d.edge(parent, child)
            frontier.append((child, h, L))
    return d


def _ring(rng: np.random.Generator, cfg: SubjectConfig, budget: int) -> _Draft:
    """A closed loop of solid edges, sometimes with open-ended tails pointing outwards."""
    d, size = _Draft(), _sizes(rng, cfg)
    k = _randint(rng, 3, min(8, budget))
    radius = 1.0 / (2 * np.sin(np.pi / k))  # side length about 1
    ring = [d.node(p, size()) for p in _polygon(k, radius, rng)]
    for i in range(k):
        d.edge(ring[i], ring[(i + 1) % k])
    tails = _randint(rng, 0, min(3, budget - k))
    for i in rng.choice(k, size=min(tails, k), replace=False):
        out = d.pos[ring[i]] / np.linalg.norm(d.pos[ring[i]])
        t = d.node(d.pos[ring[i]] + rng.uniform(0.8, 1.1) * out, size())
        d.edge(ring[i], t)
    return d


def _ring_spokes(rng: np.random.Generator, cfg: SubjectConfig, budget: int) -> _Draft:
    """A ring with a hub joined to some or all of its nodes (a wheel)."""
    d, size = _Draft(), _sizes(rng, cfg)
    k = _randint(rng, 4, min(8, budget - 1))
    radius = rng.uniform(1.0, 1.3)
    hub = d.node([0, 0, rng.normal(0, 0.1)], size() * 1.1)
    ring = [d.node(p, size()) for p in _polygon(k, radius, rng, jitter=0.05)]
    for i in range(k):
        d.edge(ring[i], ring[(i + 1) % k])
    n_spokes = int(rng.integers(2, k + 1))
    step = k / n_spokes
    for s in range(n_spokes):
        d.edge(hub, ring[int(round(s * step)) % k])
    return d


def _grid(rng: np.random.Generator, cfg: SubjectConfig, budget: int) -> _Draft:
    """A porous planar lattice: a rows x cols grid with some edges left out (kept connected)."""
    d, size = _Draft(), _sizes(rng, cfg)
    shapes = [(a, b) for a in range(2, 5) for b in range(2, 5) if a * b <= budget and a * b >= cfg.min_nodes]
    a, b = shapes[int(rng.integers(len(shapes)))] if shapes else (2, 2)
    ids = {}
    for i in range(a):
        for j in range(b):
            p = np.array([j * 1.0, i * 1.0, 0.0]) + rng.normal(0, 0.05, 3) * [1, 1, 0.5]
            ids[i, j] = d.node(p, size())
    cand = [(ids[i, j], ids[i, j + 1]) for i in range(a) for j in range(b - 1)]
    cand += [(ids[i, j], ids[i + 1, j]) for i in range(a - 1) for j in range(b)]
    keep = [e for e in cand if rng.random() > 0.2]
    for u, v in keep:
        d.edge(u, v)
    _connect_missing(d, cand)
    return d


def _cells(rng: np.random.Generator, cfg: SubjectConfig, budget: int) -> _Draft:
    """A frame of cells: a base polygon or two-cell strip repeated in layers, joined upright.

    The layers are solid; the uprights are mostly virtual (they stand perpendicular to every
    layer edge, the way the paper's virtual edges join stacked saddle patches).
    """
    d, size = _Draft(), _sizes(rng, cfg)
    kind = rng.choice(["triangle", "square", "strip"])
    if kind == "triangle":
        base = _polygon(3, 1 / np.sqrt(3) * 1.1, rng, jitter=0.03)
        base_edges = [(0, 1), (1, 2), (2, 0)]
    elif kind == "square":
        base = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float) + rng.normal(0, 0.03, (4, 3))
        base_edges = [(0, 1), (1, 2), (2, 3), (3, 0)]
    else:
        base = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
        base += rng.normal(0, 0.03, base.shape)
        base_edges = [(0, 1), (1, 2), (3, 4), (4, 5), (0, 3), (1, 4), (2, 5)]
    m = len(base)
    layers = _randint(rng, 2, min(3, budget // m))
    upright_virtual = rng.random() < 0.75
    h = rng.uniform(0.9, 1.2)
    for L in range(layers):
        off = d.n
        for p in base:
            d.node(p + [0, 0, L * h], size())
        for u, v in base_edges:
            d.edge(off + u, off + v)
        if L:
            for u in range(m):
                if upright_virtual:
                    d.edge(off - m + u, off + u, VIRTUAL, None)  # operator drawn later
                else:
                    d.edge(off - m + u, off + u)
    return d


def _star(rng: np.random.Generator, cfg: SubjectConfig, budget: int) -> _Draft:
    """A hub with 3 to 6 arms of one or two segments, spread in 3D."""
    d, size = _Draft(), _sizes(rng, cfg)
    arms = _randint(rng, 3, min(6, budget - 1))
    hub = d.node([0, 0, 0], size() * 1.2)
    # Directions on a tilted cone around the up axis, evenly spread so arms never crowd.
    tilt = rng.uniform(np.radians(50), np.radians(90))
    phase = rng.uniform(0, 2 * np.pi)
    for a in range(arms):
        phi = phase + 2 * np.pi * a / arms + rng.normal(0, 0.08)
        t = tilt + rng.normal(0, 0.1)
        u = np.array([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)])
        L = rng.uniform(0.9, 1.2)
        tip = d.node(u * L, size())
        d.edge(hub, tip)
        if d.n < budget and rng.random() < 0.4:
            far = d.node(u * L * 2 + rng.normal(0, 0.1, 3), size())
            d.edge(tip, far)
    return d


_BASE = {
    "dendritic": _dendritic,
    "ring": _ring,
    "ring_spokes": _ring_spokes,
    "grid": _grid,
    "cells": _cells,
    "star": _star,
}


def _mixture(rng: np.random.Generator, cfg: SubjectConfig, budget: int) -> _Draft:
    """Two small members of other families side by side, joined by one solid edge."""
    a_name, b_name = rng.choice(["dendritic", "ring", "star", "grid"], size=2)
    half = max(3, budget // 2)
    a = _BASE[a_name](rng, cfg, half)
    b = _BASE[b_name](rng, cfg, max(3, budget - a.n))
    pa, pb = np.array(a.pos), np.array(b.pos)
    # Put b beside a with a gap, then join the two closest nodes.
    gap = rng.uniform(1.0, 1.3)
    shift = np.array([pa[:, 0].max() - pb[:, 0].min() + gap, rng.normal(0, 0.2), 0.0])
    k = a.extend(b, shift)
    pos = np.array(a.pos)
    ia = int(np.argmax(pos[:k, 0]))
    ib = k + int(np.argmin(pos[k:, 0]))
    a.edge(ia, ib)
    return a


_FAMILY_FN: dict[str, Callable[[np.random.Generator, SubjectConfig, int], _Draft]] = {**_BASE, "mixture": _mixture}


def _connect_missing(d: _Draft, cand: list[tuple[int, int]]) -> None:
    """Add candidate edges until the draft is one component (union-find)."""
    parent = list(range(d.n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b, _, _ in d.edges:
        parent[find(a)] = find(b)
    for a, b in cand:
        if find(a) != find(b):
            d.edge(a, b)
            parent[find(a)] = find(b)


# ------------------------------------------------------------------- virtual edges
def _plane_normal(pos: np.ndarray) -> np.ndarray | None:
    """Normal of the best-fit plane when the points are nearly planar, else None."""
    c = pos - pos.mean(axis=0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    if len(s) < 3 or s[2] < 0.08 * max(s[0], 1e-9):
        return vt[-1] if len(s) >= 3 else None
    return None


def _perp_dir(d: _Draft, i: int, rng: np.random.Generator) -> np.ndarray:
    """A unit direction perpendicular to every solid edge at node i (or as near as it gets)."""
    dirs = d.solid_dirs(i)
    if not dirs:
        v = rng.normal(size=3)
        return v / np.linalg.norm(v)
    if len(dirs) >= 2:
        n = np.cross(dirs[0], dirs[1])
        if np.linalg.norm(n) > 0.2:
            n /= np.linalg.norm(n)
            return n if rng.random() < 0.5 else -n
    u = dirs[0]
    v = rng.normal(size=3)
    v -= u * (v @ u)
    return v / np.linalg.norm(v)


def _add_virtuals(d: _Draft, rng: np.random.Generator, cfg: SubjectConfig, budget: int, family: str) -> None:
    """Add virtual edges of one of three patterns: a linked second layer, stubs, or bridges."""
    pos = np.array(d.pos)
    normal = _plane_normal(pos)
    patterns = ["stub", "bridge"]
    if normal is not None and 2 * d.n <= budget and family != "cells":
        patterns += ["layer", "layer"]
    pattern = rng.choice(patterns)
    if pattern == "layer":
        # Copy the planar structure one step along its normal and link some node pairs.
        h = rng.uniform(0.9, 1.2) * (1 if rng.random() < 0.5 else -1)
        src = _Draft()
        src.pos, src.size, src.edges = list(d.pos), list(d.size), [e for e in d.edges if e[2] == SOLID]
        n0 = d.n
        k = d.extend(src, normal * h)
        picks = rng.choice(n0, size=int(rng.integers(1, n0 + 1)), replace=False)
        for i in sorted(picks.tolist()):
            d.edge(i, i + k, VIRTUAL, None)
    elif pattern == "stub":
        # A short virtual tube standing off a node, perpendicular to its solid edges.
        for _ in range(int(rng.integers(1, 3))):
            if d.n >= budget:
                break
            i = int(rng.integers(d.n))
            u = _perp_dir(d, i, rng)
            j = d.node(d.pos[i] + rng.uniform(0.8, 1.1) * u, d.size[i] * rng.uniform(0.85, 1.1))
            d.edge(i, j, VIRTUAL, None)
    else:
        # A bridge between two existing nodes whose join is near-perpendicular at both ends.
        pos = np.array(d.pos)
        best = []
        cos_tol = np.sin(np.radians(cfg.perpendicular_tol_deg))
        for i in range(d.n):
            for j in range(i + 1, d.n):
                if d.has_edge(i, j):
                    continue
                v = pos[j] - pos[i]
                L = np.linalg.norm(v)
                if not 0.6 < L < 1.8:
                    continue
                v /= L
                if all(abs(v @ w) <= cos_tol for w in d.solid_dirs(i) + d.solid_dirs(j)):
                    best.append((i, j))
        if best:
            for t in rng.permutation(len(best))[: int(rng.integers(1, 3))]:
                i, j = best[int(t)]
                d.edge(i, j, VIRTUAL, None)


def _draw_operators(d: _Draft, rng: np.random.Generator, cfg: SubjectConfig) -> None:
    names = list(cfg.operator_weights)
    w = np.array([cfg.operator_weights[k] for k in names], float)
    w /= w.sum()
    d.edges = [
        (a, b, t, (str(rng.choice(names, p=w)) if op is None else op) if t == VIRTUAL else None)
        for a, b, t, op in d.edges
    ]


# ---------------------------------------------------------------------------- checks
def check_subject(skeleton: Skeleton, cfg: SubjectConfig = SubjectConfig()) -> None:
    """Raise :class:`SubjectError` unless ``skeleton`` is a valid subject.

    The rules: node count within the configured range; one connected component; every node has a
    size; no two nodes closer than ``min_node_gap``; the surface's extent at most
    ``max_extent_ratio`` times the smallest size; every virtual edge within
    ``perpendicular_tol_deg`` of perpendicular to each solid edge at its ends; unrelated pipes
    clear of every open end (its cut plane would cut them too); and the decoder's
    own check (:func:`sketch2minsurf.decoder.pipes.check_skeleton`): no pipes cutting through
    each other, open ends clear of junctions.
    """
    n = skeleton.n_nodes
    if not cfg.min_nodes <= n <= cfg.max_nodes:
        raise SubjectError(f"{n} nodes, outside {cfg.min_nodes}..{cfg.max_nodes}")
    if skeleton.components() != 1:
        raise SubjectError(f"{skeleton.components()} components; a subject is one connected piece")
    if not skeleton.has_sizes:
        raise SubjectError("a node has no size")
    pos = skeleton.positions
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(n) * 1e9
    if dist.min() < cfg.min_node_gap:
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        raise SubjectError(f"nodes {i} and {j} are {dist[i, j]:.3g} apart (< {cfg.min_node_gap})")
    from .render.camera import surface_extent_points

    pts, rad = surface_extent_points(skeleton)
    extent = float(((pts + rad[:, None]).max(axis=0) - (pts - rad[:, None]).min(axis=0)).max())
    if extent > cfg.max_extent_ratio * skeleton.sizes.min():
        raise SubjectError(
            f"extent {extent:.3g} is more than {cfg.max_extent_ratio} x the smallest size {skeleton.sizes.min():.3g}"
        )
    cos_tol = np.sin(np.radians(cfg.perpendicular_tol_deg))
    solid = skeleton.edges_of_type(SOLID)
    for j, ((a, b), t) in enumerate(zip(skeleton.edges.tolist(), skeleton.edge_types.tolist())):
        if t != VIRTUAL:
            continue
        v = pos[b] - pos[a]
        v /= np.linalg.norm(v)
        for s0, s1 in solid.tolist():
            if {s0, s1} & {a, b}:
                w = pos[s1] - pos[s0]
                if abs(v @ w) / np.linalg.norm(w) > cos_tol:
                    raise SubjectError(
                        f"virtual edge {j} (nodes {a}-{b}) is not perpendicular to solid edge {s0}-{s1}"
                    )
    # Open ends: the decoder cuts each one with a plane; another pipe near that cut would be cut
    # too (an extra boundary loop), so keep unrelated pipes clear of every open end.
    deg = skeleton.degree()
    sizes = skeleton.sizes
    for (a, b), t in zip(skeleton.edges.tolist(), skeleton.edge_types.tolist()):
        for n in (a, b):
            if t != SOLID or deg[n] != 1:
                continue
            for j, (c, d) in enumerate(skeleton.edges.tolist()):
                if n in (c, d):
                    continue
                gap = _point_segment_distance(pos[n], pos[c], pos[d])
                need = 2.5 * sizes[n] + max(sizes[c], sizes[d]) * 2
                if gap < need:
                    raise SubjectError(
                        f"open end at node {n} is {gap:.3g} from edge {j} (nodes {c}-{d}); needs {need:.3g}"
                    )
    # Imported here: the decoder pulls in trimesh, which plain skeleton users need not load.
    from .decoder.pipes import DecodeError, check_skeleton

    try:
        check_skeleton(skeleton)
    except DecodeError as e:
        raise SubjectError(f"decoder check: {e}") from e


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


# ------------------------------------------------------------------------ generation
def _pick_family(rng: np.random.Generator, cfg: SubjectConfig) -> str:
    w = np.ones(len(cfg.families)) if cfg.family_weights is None else np.array(cfg.family_weights, float)
    return str(cfg.families[int(rng.choice(len(cfg.families), p=w / w.sum()))])


def generate_subject(seed: int, index: int, cfg: SubjectConfig = SubjectConfig()) -> Subject:
    """Subject ``index`` of the run seeded with ``seed``; the same arguments give the same bytes.

    The family is drawn once from ``SeedSequence([seed, index])``; each attempt at a valid shape
    then gets its own stream ``SeedSequence([seed, index, attempt])``, so a rejection never
    shifts the draws of other subjects.
    """
    fam_rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    family = _pick_family(fam_rng, cfg)
    last: Exception | None = None
    for attempt in range(cfg.max_attempts):
        rng = np.random.default_rng(np.random.SeedSequence([seed, index, attempt + 1]))
        budget = int(rng.integers(cfg.min_nodes, cfg.max_nodes + 1))
        try:
            d = _FAMILY_FN[family](rng, cfg, budget)
            if d.n < budget and rng.random() < cfg.virtual_prob:
                _add_virtuals(d, rng, cfg, cfg.max_nodes, family)
            elif family == "cells" or rng.random() < cfg.virtual_prob * 0.5:
                _add_virtuals(d, rng, cfg, d.n, family)  # bridges only add edges, never nodes
            _draw_operators(d, rng, cfg)
            # A random orientation: upright or lying, turned about the vertical.
            R = _rot(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * np.pi))
            if rng.random() < 0.35:
                R = R @ _rot(np.array([1.0, 0.0, 0.0]), np.pi / 2)
            pos = np.array(d.pos) @ R.T
            pos -= pos.mean(axis=0)
            sk = d.skeleton().with_positions(pos)
            check_subject(sk, cfg)
        except (SubjectError, SkeletonError) as e:
            last = e
            continue
        return Subject(index, seed, family, sk, content_hash(sk))
    raise SubjectError(
        f"subject {index} (seed {seed}, family {family}): no valid shape in {cfg.max_attempts} "
        f"attempts (last: {last}); raise max_attempts or widen size_range/min_node_gap"
    )


def generate_subjects(
    seed: int, count: int, cfg: SubjectConfig = SubjectConfig(), start: int = 0,
    exclude: set[str] | None = None,
) -> Iterator[Subject]:
    """``count`` subjects with distinct hashes, indices from ``start`` on; hashes in ``exclude``
    (and repeats) are skipped by moving on to the next index, so the result stays deterministic."""
    seen = set() if exclude is None else set(exclude)
    index, made = start, 0
    while made < count:
        s = generate_subject(seed, index, cfg)
        index += 1
        if s.hash in seen:
            continue
        seen.add(s.hash)
        made += 1
        yield s
