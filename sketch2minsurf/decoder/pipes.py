"""From a skeleton to the tubes the decoder builds, and the checks that reject bad skeletons.

Each solid edge and each virtual edge becomes one straight tube: a segment with a radius profile
that interpolates the two node sizes (``link``), keeps the larger size all along so that the two
junctions fuse into one saddle region (``merge``), or is shifted sideways by the smaller size
(``offlink``; "sideways" is the direction away from the skeleton's centroid, perpendicular to the
edge, so the shift is deterministic). An open end, a node whose only edge is solid, gets its tube
prolonged past the node as a cylinder of radius ``size``, so that the later plane cut at the node
meets a clean circle. A node without edges is a ball.

Before anything is built, :func:`check_skeleton` rejects input the build cannot turn into a
surface of the right topology: missing or zero sizes, coincident nodes, pipes that would cut
through each other, open ends too close to a junction. Each :class:`DecodeError` names the nodes
or edges and the fix, because the usual cause is a model prediction a person has to edit, and
its ``rule``. The finders behind the checks (:func:`coincident_pairs`, :func:`junction_violations`,
:func:`clearance_violations`, :func:`open_end_violations`) list every violation, not only the
first, so the skeleton repair (:mod:`.repair`) fixes exactly what the checks refuse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..skeleton import MAX_NODES, SOLID, Skeleton, SkeletonError, check_bounds
from .config import DEFAULT_CONFIG, DecodeConfig

__all__ = [
    "DecodeError", "Tubes", "OpenEnd", "make_tubes", "check_skeleton", "open_ends", "EXTENSION",
    "coincident_pairs", "junction_violations", "clearance_violations", "open_end_violations",
    "MAX_DECODE_NODES", "MAX_DECODE_EDGES",
]

#: Most nodes a decoded skeleton may have (docs/decoder.md): the parser's limit. A 256-node
#: tree decodes in about 8 s within 0.35 GB.
MAX_DECODE_NODES = MAX_NODES
#: Most edges a decoded skeleton may have. The pipe clearance check compares every pair of
#: pipes, so its memory grows with the square of the edge count: 512 edges on 256 nodes peak
#: near 0.2 GB, 2,048 near 1 GB. The domain has a few dozen at most.
MAX_DECODE_EDGES = 512

#: Length of an open end's prolongation past its node, in units of the node's size.
EXTENSION = 1.5


class DecodeError(ValueError):
    """The skeleton cannot be decoded as given; the message names the nodes or edges and the rule.

    ``rule`` names the broken rule for code that reacts to it (the skeleton repair): one of
    ``size``, ``coincide``, ``junction``, ``clearance``, ``overlap``, ``open_end``, ``topology``,
    or ``None`` for errors that are not about the skeleton's shape.
    """

    def __init__(self, message: str, rule: str | None = None) -> None:
        super().__init__(message)
        self.rule = rule


@dataclass(frozen=True)
class OpenEnd:
    """A boundary circle: centre ``node`` position, unit ``axis`` pointing into the surface."""

    node: int
    edge: int
    center: np.ndarray
    axis: np.ndarray
    radius: float


@dataclass(frozen=True)
class Tubes:
    """Tube primitives as arrays, one row per tube.

    Attributes
    ----------
    start, end : (k, 3) float
        Segment ends, extensions at open ends included.
    knots : (k, 4) float
        Arc-length positions (from ``start``) of the radius profile's break points.
    radii : (k, 4) float
        Radii at those break points (piecewise linear between them).
    edge : (k,) int
        Skeleton edge of each tube, ``-1`` for the ball of an isolated node.
    nodes : (k, 2) int
        The two skeleton nodes of each tube (equal for a ball).
    """

    start: np.ndarray
    end: np.ndarray
    knots: np.ndarray
    radii: np.ndarray
    edge: np.ndarray
    nodes: np.ndarray

    @property
    def length(self) -> np.ndarray:
        return np.linalg.norm(self.end - self.start, axis=1)

    @property
    def max_radius(self) -> np.ndarray:
        return self.radii.max(axis=1)

    def radius_at(self, k: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Radius of tube ``k[i]`` at arc length ``s[i]``: flat, linear, flat along the knots."""
        kn, rr = self.knots[k], self.radii[k]
        w = np.clip((s - kn[:, 1]) / np.maximum(kn[:, 2] - kn[:, 1], 1e-300), 0.0, 1.0)
        return rr[:, 1] + (rr[:, 2] - rr[:, 1]) * w


def open_ends(skeleton: Skeleton) -> list[OpenEnd]:
    """Nodes whose only edge is solid, with the boundary circle each one carries."""
    deg = skeleton.degree()
    out: list[OpenEnd] = []
    for j, ((a, b), t) in enumerate(zip(skeleton.edges.tolist(), skeleton.edge_types.tolist())):
        if t != SOLID:
            continue
        for n, m in ((a, b), (b, a)):
            if deg[n] == 1:
                p, q = skeleton.positions[n], skeleton.positions[m]
                axis = (q - p) / np.linalg.norm(q - p)
                out.append(OpenEnd(n, j, p.copy(), axis, float(skeleton.sizes[n])))
    out.sort(key=lambda e: e.node)
    return out


def _sideways(d: np.ndarray, mid: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """Unit vector perpendicular to ``d``: away from the centroid, else a fixed fallback axis."""
    d = d / np.linalg.norm(d)
    for cand in (mid - centroid, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
        w = cand - d * (cand @ d)
        n = np.linalg.norm(w)
        if n > 1e-6 * max(1.0, np.linalg.norm(cand)):
            return w / n
    raise AssertionError("unreachable: two fixed axes cannot both be parallel to d")


def make_tubes(skeleton: Skeleton, extension: float | None = None) -> Tubes:
    """Tube primitives of a (checked) skeleton; ``extension`` is the open-end prolongation factor."""
    pos, sz = skeleton.positions, skeleton.sizes
    deg = skeleton.degree()
    centroid = pos.mean(axis=0)
    ext_f = EXTENSION if extension is None else extension
    starts, ends, knots, radii, edge_ids, nodes = [], [], [], [], [], []
    for j, ((a, b), t, op) in enumerate(
        zip(skeleton.edges.tolist(), skeleton.edge_types.tolist(), skeleton.operators)
    ):
        p, q = pos[a].copy(), pos[b].copy()
        ra, rb = float(sz[a]), float(sz[b])
        d = q - p
        L = float(np.linalg.norm(d))
        u = d / L
        if op == "merge":
            ra = rb = max(ra, rb)
        elif op == "offlink":
            shift = min(ra, rb) * _sideways(d, 0.5 * (p + q), centroid)
            p, q = p + shift, q + shift
        # Open ends only on solid edges; the prolongation is a cylinder of the end's own size.
        e0 = ext_f * ra if (t == SOLID and deg[a] == 1) else 0.0
        e1 = ext_f * rb if (t == SOLID and deg[b] == 1) else 0.0
        starts.append(p - u * e0)
        ends.append(q + u * e1)
        knots.append([0.0, e0, e0 + L, e0 + L + e1])
        radii.append([ra, ra, rb, rb])
        edge_ids.append(j)
        nodes.append((a, b))
    for n in np.flatnonzero(deg == 0):
        starts.append(pos[n].copy())
        ends.append(pos[n].copy())
        knots.append([0.0, 0.0, 0.0, 0.0])
        radii.append([float(sz[n])] * 4)
        edge_ids.append(-1)
        nodes.append((int(n), int(n)))
    return Tubes(
        np.array(starts, float).reshape(-1, 3),
        np.array(ends, float).reshape(-1, 3),
        np.array(knots, float).reshape(-1, 4),
        np.array(radii, float).reshape(-1, 4),
        np.array(edge_ids, int),
        np.array(nodes, int).reshape(-1, 2),
    )


def _segment_closest(p1, q1, p2, q2):
    """Closest points between segment pairs (Ericson, Real-Time Collision Detection 5.1.9).

    All arguments are (k, 3); returns the parameters ``s, t`` in [0, 1] and the distances.
    Degenerate segments (points) are handled as in the book's special cases.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    eps = 1e-18
    pa, pe = a <= eps, e <= eps
    a_ = np.where(pa, 1.0, a)
    e_ = np.where(pe, 1.0, e)
    denom = a * e - b * b
    # General case: s from the infinite lines, clamped; t follows; re-clamp t and redo s.
    s = np.where(denom > eps * np.maximum(a * e, eps), (b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    t = (b * s + f) / e_
    s = np.where(t < 0, np.clip(-c / a_, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / a_, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # Second segment a point: project it on the first.
    s = np.where(pe, np.clip(-c / a_, 0.0, 1.0), s)
    t = np.where(pe, 0.0, t)
    # First segment a point: project it on the second.
    t = np.where(pa, np.clip(f / e_, 0.0, 1.0), t)
    s = np.where(pa, 0.0, s)
    t = np.where(pa & pe, 0.0, t)
    c1 = p1 + d1 * s[:, None]
    c2 = p2 + d2 * t[:, None]
    return s, t, np.linalg.norm(c1 - c2, axis=1)


def check_skeleton(skeleton: Skeleton, config: DecodeConfig = DEFAULT_CONFIG) -> None:
    """Raise :class:`DecodeError` unless the skeleton decodes to a surface of the right topology.

    The rules, in order: at most :data:`MAX_DECODE_NODES` nodes and :data:`MAX_DECODE_EDGES`
    edges, coordinates and sizes within the skeleton's bound, every node has a size, every size is > 0, no two nodes coincide, an open
    end is not closer to a junction than 1.5 sizes, no two tubes that share no node come closer
    than ``(1 + config.clearance)`` times the sum of their radii, a tube's far end does not enter
    a neighbouring tube beyond their shared node, and no other tube comes into the disc (1.6
    sizes) that the plane cut at an open end sweeps.
    """
    if skeleton.n_nodes > MAX_DECODE_NODES:
        raise DecodeError(f"too many nodes to decode ({skeleton.n_nodes}; at most {MAX_DECODE_NODES})")
    if skeleton.n_edges > MAX_DECODE_EDGES:
        raise DecodeError(f"too many edges to decode ({skeleton.n_edges}; at most {MAX_DECODE_EDGES})")
    try:
        check_bounds(skeleton.positions, skeleton.sizes)
    except SkeletonError as e:
        raise DecodeError(str(e)) from e
    sz = skeleton.sizes
    missing = np.flatnonzero(np.isnan(sz))
    if missing.size:
        raise DecodeError(
            f"node{'s' if missing.size > 1 else ''} {_list(missing)} ha{'ve' if missing.size > 1 else 's'} "
            "no size; the decoder needs a size (tube radius) on every node", "size"
        )
    zero = np.flatnonzero(sz <= 0)
    if zero.size:
        raise DecodeError(
            f"node{'s' if zero.size > 1 else ''} {_list(zero)}: size is 0; give every node a size > 0", "size"
        )
    pairs = coincident_pairs(skeleton)
    if len(pairs):
        i, j = sorted(map(int, pairs[0]))
        raise DecodeError(f"nodes {i} and {j} coincide; move one of them or delete it", "coincide")
    for end, other, L in junction_violations(skeleton):
        a, b = skeleton.edges[end.edge]
        raise DecodeError(
            f"edge {end.edge} (nodes {a}-{b}): open end at node {end.node} is too close to the "
            f"junction at node {other} (length {L:.3g} < 1.5 x size); lengthen the edge or "
            "make it virtual", "junction"
        )
    tubes = make_tubes(skeleton)
    _check_tube_clearance(skeleton, tubes, config)
    _check_open_end_clearance(skeleton, tubes, config)


def coincident_pairs(skeleton: Skeleton) -> np.ndarray:
    """(k, 2) pairs of nodes closer than 1e-6 of the skeleton's scale: the decoder's "coincide"."""
    pos, sz = skeleton.positions, skeleton.sizes
    if skeleton.n_nodes < 2:
        return np.zeros((0, 2), dtype=np.int64)
    from scipy.spatial import cKDTree

    scale = max(float(np.ptp(pos, axis=0).max()), float(np.nanmax(sz)) if not np.isnan(sz).all() else 0.0)
    return cKDTree(pos).query_pairs(1e-6 * scale, output_type="ndarray")


def junction_violations(skeleton: Skeleton) -> list[tuple[OpenEnd, int, float]]:
    """``(open end, junction node, edge length)`` of every open end closer than 1.5 sizes to a junction."""
    pos, sz = skeleton.positions, skeleton.sizes
    deg = skeleton.degree()
    out = []
    for end in open_ends(skeleton):
        a, b = skeleton.edges[end.edge]
        other = int(b if a == end.node else a)
        L = float(np.linalg.norm(pos[other] - pos[end.node]))
        if deg[other] > 1 and L < 1.5 * max(sz[end.node], sz[other]):
            out.append((end, other, L))
    return out


@dataclass(frozen=True)
class OpenEndViolation:
    """Another tube ``tube`` inside the cut disc of open end ``end``: ``dist`` < ``need``."""

    end: OpenEnd
    tube: int
    dist: float
    need: float
    point: np.ndarray  # closest point on the end's prolongation
    other_point: np.ndarray  # closest point on the other tube's axis


def open_end_violations(skeleton: Skeleton, tubes: Tubes, config: DecodeConfig = DEFAULT_CONFIG) -> list[OpenEndViolation]:
    """Every open end whose cut disc another tube enters (the closest such tube per end)."""
    # The plane cut at an open end reaches 1.6 sizes from the end's axis (build.cut_open_ends);
    # no other tube may come into that disc, or the cut would open a hole in it too.
    ends = open_ends(skeleton)
    if not ends or len(tubes.edge) < 2:
        return []
    margin = 1.0 + config.clearance
    out = []
    for end in ends:
        tip = end.center - end.axis * EXTENSION * end.radius
        others = np.flatnonzero(tubes.edge != end.edge)
        k = len(others)
        s, t, dist = _segment_closest(
            np.repeat(end.center[None], k, 0), np.repeat(tip[None], k, 0), tubes.start[others], tubes.end[others]
        )
        ry = tubes.radius_at(others, t * tubes.length[others])
        need = 1.6 * end.radius + margin * ry
        bad = np.flatnonzero(dist < need)
        if bad.size:
            w = bad[np.argmin(dist[bad])]
            y = others[w]
            out.append(OpenEndViolation(
                end, int(y), float(dist[w]), float(need[w]), end.center + (tip - end.center) * s[w],
                tubes.start[y] + (tubes.end[y] - tubes.start[y]) * t[w]))
    return out


def _check_open_end_clearance(skeleton: Skeleton, tubes: Tubes, config: DecodeConfig) -> None:
    for v in open_end_violations(skeleton, tubes, config):
        a, b = skeleton.edges[v.end.edge]
        raise DecodeError(
            f"edge {v.end.edge} (nodes {a}-{b}): the open end at node {v.end.node} is too close to "
            f"the pipe of {_label(tubes, v.tube)}; move them apart, reduce the sizes or make the "
            "edge virtual", "open_end"
        )


def _label(tubes: Tubes, k: int) -> str:
    a, b = tubes.nodes[k]
    if tubes.edge[k] < 0:
        return f"node {a}"
    return f"edge {tubes.edge[k]} (nodes {a}-{b})"


@dataclass(frozen=True)
class ClearanceViolations:
    """Tube pairs the clearance rules refuse, as arrays (one entry per offending pair).

    ``cross``: tubes ``i``, ``j`` sharing no node whose axes come ``dist`` close, under
    ``need``; ``pi``, ``pj`` are the closest points on the two axes. ``overlap``: tube ``x``'s far
    end (``far_pt``) comes ``dist`` close to tube ``y`` (closest axis point ``y_pt``) beyond
    their shared node ``c``, under ``need``.
    """

    cross: dict[str, np.ndarray]
    overlap: dict[str, np.ndarray]


def clearance_violations(skeleton: Skeleton, tubes: Tubes, config: DecodeConfig = DEFAULT_CONFIG) -> ClearanceViolations:
    """All tube pairs that cut through each other or overlap beyond a shared node."""
    empty = {k: np.zeros(0) for k in ("i", "j", "dist", "need", "ri", "rj")}
    k = len(tubes.edge)
    if k < 2:
        return ClearanceViolations(empty, {})
    ii, jj = np.triu_indices(k, 1)
    na, nb = tubes.nodes[ii], tubes.nodes[jj]
    shared = (na[:, :1] == nb).any(axis=1) | (na[:, 1:] == nb).any(axis=1)
    margin = 1.0 + config.clearance
    # 1. Tubes with no node in common must stay apart.
    cross = empty
    sel = ~shared
    if sel.any():
        i, j = ii[sel], jj[sel]
        s, t, dist = _segment_closest(tubes.start[i], tubes.end[i], tubes.start[j], tubes.end[j])
        ri = tubes.radius_at(i, s * tubes.length[i])
        rj = tubes.radius_at(j, t * tubes.length[j])
        bad = dist < margin * (ri + rj)
        pi = tubes.start[i] + (tubes.end[i] - tubes.start[i]) * s[:, None]
        pj = tubes.start[j] + (tubes.end[j] - tubes.start[j]) * t[:, None]
        cross = {"i": i[bad], "j": j[bad], "dist": dist[bad], "need": (margin * (ri + rj))[bad],
                 "ri": ri[bad], "rj": rj[bad], "pi": pi[bad], "pj": pj[bad]}
    # 2. Tubes sharing a node: the far end of one must not enter the other. For two straight
    # segments from one point the closest approach away from that point is at a far end.
    sel = shared & (tubes.edge[ii] >= 0) & (tubes.edge[jj] >= 0)
    xs = np.concatenate([ii[sel], jj[sel]])
    ys = np.concatenate([jj[sel], ii[sel]])
    if xs.size == 0:
        return ClearanceViolations(cross, {})
    nx, ny = tubes.nodes[xs], tubes.nodes[ys]
    # The shared node: whichever of x's two nodes also belongs to y (pairs sharing both nodes
    # cannot occur: one edge per pair of nodes).
    c_is_0 = (nx[:, :1] == ny).any(axis=1)
    c = np.where(c_is_0, nx[:, 0], nx[:, 1])
    far_pt = np.where(c_is_0[:, None], tubes.end[xs], tubes.start[xs])
    far_s = np.where(c_is_0, tubes.length[xs], 0.0)
    r_far = tubes.radius_at(xs, far_s)
    s, _, dist = _segment_closest(tubes.start[ys], tubes.end[ys], far_pt, far_pt)
    ry = tubes.radius_at(ys, s * tubes.length[ys])
    # Overlap next to the shared node is the junction itself; only an overlap further along
    # ``y`` closes a loop that the skeleton does not have.
    along = np.where(ny[:, 0] == c, s, 1 - s) * tubes.length[ys]
    r_c = skeleton.sizes[c]
    bad = (dist < margin * (r_far + ry)) & (along > r_c + r_far)
    y_pt = tubes.start[ys] + (tubes.end[ys] - tubes.start[ys]) * s[:, None]
    overlap = {"x": xs[bad], "y": ys[bad], "c": c[bad], "dist": dist[bad], "need": (margin * (r_far + ry))[bad],
               "far": np.where(c_is_0, nx[:, 1], nx[:, 0])[bad], "far_pt": far_pt[bad], "y_pt": y_pt[bad]}
    return ClearanceViolations(cross, overlap)


def _check_tube_clearance(skeleton: Skeleton, tubes: Tubes, config: DecodeConfig) -> None:
    v = clearance_violations(skeleton, tubes, config)
    cr = v.cross
    if len(cr["i"]):
        w = int(np.argmin(cr["dist"] - cr["need"]))
        raise DecodeError(
            f"pipes of {_label(tubes, cr['i'][w])} and {_label(tubes, cr['j'][w])} cut through each other "
            f"(axes {cr['dist'][w]:.3g} apart, radii {cr['ri'][w]:.3g} + {cr['rj'][w]:.3g}); move the nodes apart "
            "or reduce their sizes", "clearance"
        )
    ov = v.overlap
    if ov and len(ov["x"]):
        raise DecodeError(
            f"pipes of {_label(tubes, ov['x'][0])} and {_label(tubes, ov['y'][0])} overlap beyond their "
            f"shared node {ov['c'][0]} (the angle between them is too small for their sizes); "
            "open the angle or reduce the sizes", "overlap"
        )


def _list(idx: np.ndarray, most: int = 8) -> str:
    idx = [int(i) for i in idx]
    s = ", ".join(map(str, idx[:most]))
    return s + (f" and {len(idx) - most} more" if len(idx) > most else "")
