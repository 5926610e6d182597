"""Skeleton repair: the fewest changes that turn a refused skeleton into one the decoder accepts.

A weak model's skeleton often breaks the decoder's input rules: v1/v2 descriptions carry no
sizes, coordinates pulled towards their mean make pipes cut through each other, nodes land on
one point. :func:`repair` asks the decoder itself (:func:`~.pipes.check_skeleton`) whether it
accepts the skeleton; while it refuses, the rule it names is fixed everywhere it is broken,
with the decoder's own violation finders (:mod:`.pipes`) saying where, and the decoder is asked
again. The fixes, in the decoder's order of rules:

``fill_sizes``
    Nodes without a size (or with size 0) get the median of the given sizes; where no node has
    one, ``size_factor`` times the median edge length (the skeleton's extent where it has no
    edge of any length, ``fallback_edge`` where its nodes all sit at one point).
``merge_nodes`` / ``spread_nodes``
    Two coincident nodes joined by an edge are one node written twice: they merge, the
    zero-length edge goes and duplicate edges left by the merge go too. Other coincident nodes
    move apart on a small circle in the image plane. A skeleton whose nodes all sit at one point,
    or within ``collapse`` sizes of each other, has lost its shape: it is laid out afresh from its
    graph (classical scaling of the graph distances, per component, in the image plane).
``shrink_sizes``
    Sizes that do not fit their edges (pipes cutting through each other, an open end too close
    to a junction or to another pipe, neighbours overlapping beyond their shared node) shrink
    just enough, never below what the decoder's grid resolves (``min_cells`` grid cells).
``separate_pipes`` / ``lengthen_edge`` / ``open_angle`` / ``move_open_end``
    Where shrinking cannot help (pipes that cross, a node lying on another pipe) the nodes move
    just enough apart.

Every change is a :class:`RepairAction` naming the input's node or edge indices. The loop runs
at most ``max_rounds`` rounds (a count, so a repair is deterministic); a skeleton still refused
then raises :class:`RepairError` with the decoder's last reason. :func:`decode_repaired` adds the
one check the skeleton rules cannot make in advance, the built surface's topology: when the build
reports the wrong topology the sizes shrink and the skeleton is decoded again, at most
``max_decodes`` times. Disconnected skeletons are accepted by the decoder (one surface per
component) and are left as they are.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from ..skeleton import SOLID, Skeleton
from .config import DEFAULT_CONFIG, DecodeConfig
from .pipes import (
    DecodeError,
    EXTENSION,
    check_skeleton,
    clearance_violations,
    coincident_pairs,
    junction_violations,
    make_tubes,
    open_end_violations,
)

__all__ = [
    "RepairConfig", "RepairAction", "RepairError", "repair", "repair_topology", "decode_repaired", "clean_edges",
    "DEFAULT_REPAIR",
]


@dataclass(frozen=True)
class RepairConfig:
    """Settings of the repair; every one is a ratio or a count, so a repair is deterministic."""

    size_factor: float | None = field(
        default=0.15,
        # the subjects' sizes are 0.10 to 0.18 of their median edge length (median 0.13)
        metadata={"help": "size for nodes without one, x the median edge length (None: leave them, refused)"},
    )
    fallback_edge: float = field(
        default=0.6,
        # the median edge length of the test subjects in the camera frame
        metadata={"help": "edge length assumed for a skeleton whose nodes all sit at one point and carry no size"},
    )
    slack: float = field(
        default=0.9,
        metadata={"help": "shrunk sizes and moved nodes clear the decoder's limit by this factor"},
    )
    min_cells: float = field(
        default=1.6,
        metadata={"help": "sizes never shrink below this many grid cells of the decoder's finest default grid"},
    )
    collapse: float = field(
        default=2.0,
        # under one tube's diameter the positions say nothing of the shape; above it, sizes
        # shrink to fit and the shape the model drew is kept
        metadata={"help": "a skeleton whose extent is under this many median sizes has lost its shape: laid out afresh"},
    )
    max_rounds: int = field(default=40, metadata={"help": "most check-and-fix rounds before giving up"})
    max_decodes: int = field(default=4, metadata={"help": "decode_repaired: most decodes before giving up"})
    topology_shrink: float = field(
        default=0.6, metadata={"help": "decode_repaired: size factor after a build with the wrong topology"}
    )

    def __post_init__(self) -> None:
        if self.size_factor is not None and not (isinstance(self.size_factor, (int, float)) and self.size_factor > 0):
            raise ValueError(f"repair size_factor must be a number > 0 or None, got {self.size_factor!r}")
        if not self.fallback_edge > 0:
            raise ValueError(f"repair fallback_edge must be > 0, got {self.fallback_edge!r}")
        if not 0 < self.slack < 1 or not 0 < self.topology_shrink < 1:
            raise ValueError("repair slack and topology_shrink must lie in (0, 1)")
        if not (isinstance(self.max_rounds, int) and self.max_rounds >= 1 and isinstance(self.max_decodes, int)
                and self.max_decodes >= 1):
            raise ValueError("repair max_rounds and max_decodes must be integers >= 1")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


DEFAULT_REPAIR = RepairConfig()


@dataclass(frozen=True)
class RepairAction:
    """One change: ``action``, the input's ``nodes`` or ``edges`` it touched, and a ``detail``."""

    action: str
    nodes: tuple[int, ...] = ()
    edges: tuple[int, ...] = ()
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        """``{"action", "nodes" or "edges", "detail"}`` (report.json's ``repair`` entries)."""
        key = ("edges", list(self.edges)) if self.edges and not self.nodes else ("nodes", list(self.nodes))
        return {"action": self.action, key[0]: key[1], "detail": self.detail}


class RepairError(DecodeError):
    """The skeleton is still refused after the repair's last round; the message says why."""


class _Work:
    """The skeleton being repaired, as mutable arrays, with the input index of every node and edge."""

    def __init__(self, sk: Skeleton) -> None:
        self.pos = np.array(sk.positions, float)
        self.sz = np.array(sk.sizes, float)
        self.edges = np.array(sk.edges, np.int64).reshape(-1, 2)
        self.types = np.array(sk.edge_types, np.int64)
        self.ops = list(sk.operators)
        self.node_id = np.arange(sk.n_nodes)
        self.edge_id = np.arange(sk.n_edges)

    def skeleton(self) -> Skeleton:
        return Skeleton(self.pos, self.sz, self.edges, self.types, self.ops)

    def nodes_of(self, idx) -> tuple[int, ...]:
        return tuple(sorted({int(self.node_id[i]) for i in np.atleast_1d(idx)}))

    def edges_of(self, idx) -> tuple[int, ...]:
        return tuple(sorted({int(self.edge_id[j]) for j in np.atleast_1d(idx)}))

    def scale(self) -> float:
        """The skeleton's length scale: its median positive edge length, else its extent."""
        if len(self.edges):
            L = np.linalg.norm(self.pos[self.edges[:, 0]] - self.pos[self.edges[:, 1]], axis=1)
            L = L[L > 1e-9 * max(1.0, float(np.abs(self.pos).max()))]
            if L.size:
                return float(np.median(L))
        return float(np.ptp(self.pos, axis=0).max()) if len(self.pos) > 1 else 0.0

    def floor(self, config: DecodeConfig, cells: float) -> float:
        """The smallest size the decoder's finest default grid still resolves with ``cells`` cells."""
        pad = 2 * (1 + 6 * config.blend + EXTENSION) * float(np.nanmax(self.sz))
        extent = float(np.ptp(self.pos, axis=0).max()) + pad
        return extent * cells / config.max_resolution


# ----------------------------------------------------------------------------------- fixes
def _fill_sizes(w: _Work, s: RepairConfig) -> list[RepairAction]:
    bad = np.flatnonzero(~(w.sz > 0))  # nan or <= 0
    if not bad.size or s.size_factor is None:
        return []
    given = w.sz[w.sz > 0]
    if given.size:
        value, why = float(np.median(given)), "median of the given sizes"
    else:
        L = w.scale()
        if L > 0:
            value, why = s.size_factor * L, f"{s.size_factor:g} x the median edge length {L:.3g}"
        else:
            value, why = s.size_factor * s.fallback_edge, (
                f"{s.size_factor:g} x {s.fallback_edge:g} (all nodes at one point: no length to scale from)")
    w.sz[bad] = value
    return [RepairAction("fill_sizes", w.nodes_of(bad), detail=f"size {value:.3g} ({why})")]


def _clusters(n: int, pairs: np.ndarray) -> list[list[int]]:
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in pairs.tolist():
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return [g for g in groups.values() if len(g) > 1]


def _layout(n: int, edges: np.ndarray) -> np.ndarray:
    """(n, 2) positions from the graph alone: classical scaling of graph distances per component,
    components side by side along x, median edge length 1."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, shortest_path

    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    k, labels = connected_components(g, directed=False)
    dist = shortest_path(g, directed=False, unweighted=True)
    out = np.zeros((n, 2))
    x0 = 0.0
    for c in range(k):
        idx = np.flatnonzero(labels == c)
        m = len(idx)
        if m == 1:
            xy = np.zeros((1, 2))
        else:
            d2 = dist[np.ix_(idx, idx)] ** 2
            j = np.eye(m) - 1.0 / m
            b = -0.5 * j @ d2 @ j
            val, vec = np.linalg.eigh(b)
            top = np.argsort(val)[::-1][:2]
            xy = vec[:, top] * np.sqrt(np.maximum(val[top], 0.0))
            xy *= np.where(xy[np.argmax(np.abs(xy), axis=0), [0, 1]] < 0, -1.0, 1.0)  # a fixed sign
            if m == 2 or np.ptp(xy[:, 1]) < 1e-9:
                xy[:, 1] = 0.0
        # Nodes the graph cannot tell apart (two leaves of one node) land on one point: put
        # them on a small circle, a quarter edge out, so the layout never merges them.
        from scipy.spatial import cKDTree

        for g in _clusters(m, cKDTree(xy).query_pairs(1e-6, output_type="ndarray")):
            ang = 2 * math.pi * np.arange(len(g)) / len(g)
            xy[g] += 0.25 * np.column_stack([np.cos(ang), np.sin(ang)])
        xy[:, 0] += x0 - xy[:, 0].min()
        out[idx] = xy
        x0 = float(xy[:, 0].max()) + 1.5
    return out


def _collapsed(w: _Work, s: RepairConfig) -> bool:
    """Whether every node lies within ``collapse`` median sizes of the others (no shape survives)."""
    return len(w.pos) > 2 and float(np.ptp(w.pos, axis=0).max()) < s.collapse * float(np.median(w.sz))


def _relayout(w: _Work, s: RepairConfig, why: str) -> list[RepairAction]:
    """Nothing of the geometry survives: lay the graph out afresh, about the old centre, at the
    edge length the sizes imply (the median size is ``size_factor`` of an edge)."""
    n = len(w.pos)
    L = float(np.median(w.sz)) / (s.size_factor or DEFAULT_REPAIR.size_factor)
    xy = _layout(n, w.edges) * L
    c = w.pos.mean(axis=0)
    xy -= xy.mean(axis=0)
    w.pos = np.column_stack([c[0] + xy[:, 0], c[1] + xy[:, 1], np.full(n, c[2])])
    return [RepairAction("spread_nodes", w.nodes_of(range(n)),
                         detail=f"{why}: laid out from the graph, edges about {L:.3g} long")]


def _separate_coincident(w: _Work, s: RepairConfig) -> list[RepairAction]:
    pairs = coincident_pairs(w.skeleton())
    if not len(pairs):
        return []
    n = len(w.pos)
    groups = _clusters(n, pairs)
    acts: list[RepairAction] = []
    if len(groups) == 1 and len(groups[0]) == n:
        return _relayout(w, s, f"all {n} nodes at one point")
    adj = {(int(min(a, b)), int(max(a, b))) for a, b in w.edges.tolist()}
    merges: list[tuple[int, int]] = []
    for g in groups:
        if len(g) == 2 and (g[0], g[1]) in adj:
            merges.append((g[0], g[1]))
            continue
        # k nodes on a circle in the image plane, neighbours three sizes apart.
        k = len(g)
        r = 3.0 * float(w.sz[g].max()) / (2 * math.sin(math.pi / k))
        ang = 2 * math.pi * np.arange(k) / k
        w.pos[g, 0] += r * np.cos(ang)
        w.pos[g, 1] += r * np.sin(ang)
        acts.append(RepairAction("spread_nodes", w.nodes_of(g),
                                 detail=f"{k} coincident nodes moved apart onto a circle of radius {r:.3g}"))
    if merges:
        acts += _merge(w, merges)
    return acts


def _merge(w: _Work, merges: list[tuple[int, int]]) -> list[RepairAction]:
    acts = []
    keep_of = np.arange(len(w.pos))
    for a, b in merges:
        keep_of[b] = a
    e = keep_of[w.edges]
    drop = e[:, 0] == e[:, 1]  # the zero-length edges
    seen: dict[tuple[int, int], int] = {}
    for j, (a, b) in enumerate(e.tolist()):
        if drop[j]:
            continue
        key = (min(a, b), max(a, b))
        if key in seen:  # a duplicate left by the merge: keep the first edge of the pair
            drop[j] = True
        else:
            seen[key] = j
    for a, b in merges:
        w.sz[a] = max(w.sz[a], w.sz[b])
        gone = [j for j in np.flatnonzero(drop) if b in w.edges[j] or a in w.edges[j]]
        acts.append(RepairAction(
            "merge_nodes", w.nodes_of([a, b]),
            detail=f"coincident nodes {w.node_id[a]} and {w.node_id[b]} joined by an edge merged into node "
                   f"{w.node_id[a]}; edges {', '.join(map(str, w.edges_of(gone))) or 'none'} removed "
                   "(zero length or duplicate)"))
    removed = np.array(sorted(b for _, b in merges))
    keep_nodes = np.setdiff1d(np.arange(len(w.pos)), removed)
    renum = np.full(len(w.pos), -1)
    renum[keep_nodes] = np.arange(len(keep_nodes))
    ke = ~drop
    w.edges = renum[e[ke]].reshape(-1, 2)
    w.types = w.types[ke]
    w.ops = [op for op, k in zip(w.ops, ke) if k]
    w.edge_id = w.edge_id[ke]
    w.pos, w.sz, w.node_id = w.pos[keep_nodes], w.sz[keep_nodes], w.node_id[keep_nodes]
    return acts


def _perp(d: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to ``d``: z where it can be (the view direction), else y."""
    for cand in (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])):
        v = cand - d * (cand @ d) / max(float(d @ d), 1e-300)
        if np.linalg.norm(v) > 1e-6:
            return v / np.linalg.norm(v)
    raise AssertionError("unreachable: z and y cannot both be parallel to d")


def _away(p: np.ndarray, q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Unit vector from ``q`` to ``p``; where they (nearly) meet, one perpendicular to ``axis``."""
    d = p - q
    n = float(np.linalg.norm(d))
    if n > 1e-9 * max(1.0, float(np.abs(p).max())):
        return d / n
    return _perp(axis)


class _Fixer:
    """Collects, for one rule, the size caps and node moves that clear every violation of it."""

    def __init__(self, w: _Work, config: DecodeConfig, s: RepairConfig) -> None:
        self.w, self.s = w, s
        self.floor = w.floor(config, s.min_cells)
        self.cap = np.full(len(w.pos), np.inf)
        self.move = np.zeros_like(w.pos)
        self.moved: dict[str, set[int]] = {}
        self.capped: set[int] = set()

    def shrink_or_move(self, nodes, dist: float, need: float, moves, how: str) -> None:
        """Shrink ``nodes`` so ``need`` falls under ``dist``; where that would take a size below
        the floor, move instead: each ``(node list, vector)`` of ``moves`` by the missing gap
        times its vector."""
        nodes = sorted({int(i) for i in np.atleast_1d(nodes)})
        f = self.s.slack * dist / need
        new = self.w.sz[nodes] * f
        if f > 0 and new.min() >= self.floor:
            self.cap[nodes] = np.minimum(self.cap[nodes], new)
            self.capped.update(nodes)
            return
        gap = need / self.s.slack - dist
        for group, vec in moves:
            for i in {int(k) for k in np.atleast_1d(group)}:
                self.move[i] += gap * np.asarray(vec, float)
                self.moved.setdefault(how, set()).add(i)

    def apply(self, rule: str) -> list[RepairAction]:
        w, acts = self.w, []
        if self.capped:
            idx = sorted(self.capped)
            f = float((self.cap[idx] / w.sz[idx]).min())
            w.sz[idx] = np.minimum(w.sz[idx], self.cap[idx])
            acts.append(RepairAction("shrink_sizes", w.nodes_of(idx),
                                     detail=f"{rule}: sizes shrunk to fit (by up to x{f:.3g})"))
        for how, nodes in self.moved.items():
            idx = sorted(nodes)
            step = float(np.linalg.norm(self.move[idx], axis=1).max())
            w.pos[idx] += self.move[idx]
            acts.append(RepairAction(how, w.nodes_of(idx), detail=f"{rule}: moved up to {step:.3g}"))
        return acts


def _fix_junctions(w: _Work, config: DecodeConfig, s: RepairConfig) -> list[RepairAction]:
    bad = junction_violations(w.skeleton())
    if not bad:
        return []
    fx = _Fixer(w, config, s)
    for end, other, L in bad:
        need = 1.5 * max(w.sz[end.node], w.sz[other])
        axis = w.pos[end.node] - w.pos[other]
        fx.shrink_or_move([end.node, other], L, need, [([end.node], axis / max(L, 1e-300))], "lengthen_edge")
    return fx.apply("open end too close to a junction")


def _fix_clearance(w: _Work, config: DecodeConfig, s: RepairConfig) -> list[RepairAction]:
    sk = w.skeleton()
    tubes = make_tubes(sk)
    v = clearance_violations(sk, tubes, config)
    fx = _Fixer(w, config, s)
    cr = v.cross
    if len(cr["i"]):
        for i, j, dist, need, pi, pj in zip(cr["i"], cr["j"], cr["dist"], cr["need"], cr["pi"], cr["pj"]):
            d1 = tubes.end[i] - tubes.start[i]
            d2 = tubes.end[j] - tubes.start[j]
            normal = np.cross(d1, d2)
            # Apart along the line of closest approach; pipes that cross move apart along their
            # common normal (out of the image plane for a crossing drawn in it).
            axis = normal if np.linalg.norm(normal) > 1e-12 else (d1 if d1 @ d1 > 0 else d2)
            u = _away(pi, pj, axis) if np.linalg.norm(normal) <= 1e-12 else (
                (pi - pj) / np.linalg.norm(pi - pj) if np.linalg.norm(pi - pj) > 1e-9 * max(1.0, float(np.abs(pi).max()))
                else normal / np.linalg.norm(normal))
            ni, nj = sorted(set(tubes.nodes[i].tolist())), sorted(set(tubes.nodes[j].tolist()))
            fx.shrink_or_move(ni + nj, float(dist), float(need), [(ni, 0.5 * u), (nj, -0.5 * u)], "separate_pipes")
        return fx.apply("pipes cutting through each other")
    ov = v.overlap
    if ov and len(ov["x"]):
        for x, y, c, far, dist, need, fp, yp in zip(ov["x"], ov["y"], ov["c"], ov["far"], ov["dist"], ov["need"],
                                                    ov["far_pt"], ov["y_pt"]):
            nodes = set(tubes.nodes[x].tolist()) | set(tubes.nodes[y].tolist())
            nodes.discard(int(c))
            u = _away(fp, yp, tubes.end[y] - tubes.start[y])
            fx.shrink_or_move(sorted(nodes), float(dist), float(need), [([int(far)], u)], "open_angle")
        return fx.apply("neighbouring pipes overlapping beyond their shared node")
    return []


def _fix_open_ends(w: _Work, config: DecodeConfig, s: RepairConfig) -> list[RepairAction]:
    sk = w.skeleton()
    tubes = make_tubes(sk)
    bad = open_end_violations(sk, tubes, config)
    if not bad:
        return []
    fx = _Fixer(w, config, s)
    for v in bad:
        nodes = {v.end.node} | set(tubes.nodes[v.tube].tolist())
        u = _away(v.point, v.other_point, tubes.end[v.tube] - tubes.start[v.tube])
        fx.shrink_or_move(sorted(nodes), v.dist, v.need, [([v.end.node], u)], "move_open_end")
    return fx.apply("open end too close to another pipe")


_FIXES = {
    "size": lambda w, c, s: _fill_sizes(w, s),
    "coincide": lambda w, c, s: _separate_coincident(w, s),
    "junction": _fix_junctions,
    "clearance": _fix_clearance,
    "overlap": _fix_clearance,
    "open_end": _fix_open_ends,
}

#: The rules about where nodes are (a collapsed skeleton is laid out afresh before any of them).
_GEOMETRIC = frozenset({"coincide", "junction", "clearance", "overlap", "open_end"})


def clean_edges(obj: Any) -> tuple[Any, list[RepairAction]]:
    """A skeleton JSON object without the edges a skeleton may not have: self-loops and second
    edges between the same two nodes (the first one stays). Anything else is left for
    :meth:`Skeleton.from_dict` to accept or refuse."""
    if not isinstance(obj, Mapping) or not isinstance(obj.get("edges"), list):
        return obj, []
    keep, loops, dupes = [], [], []
    seen: set[tuple[Any, Any]] = set()
    for j, ed in enumerate(obj["edges"]):
        a, b = (ed.get("source"), ed.get("target")) if isinstance(ed, Mapping) else (None, None)
        if not (isinstance(a, int) and isinstance(b, int)):
            keep.append(ed)
            continue
        if a == b:
            loops.append(j)
        elif (min(a, b), max(a, b)) in seen:
            dupes.append(j)
        else:
            seen.add((min(a, b), max(a, b)))
            keep.append(ed)
    acts = []
    if loops:
        acts.append(RepairAction("drop_edges", edges=tuple(loops), detail="self-loops (an edge joins two distinct nodes)"))
    if dupes:
        acts.append(RepairAction("drop_edges", edges=tuple(dupes), detail="second edges between the same two nodes"))
    return ({**obj, "edges": keep} if acts else obj), acts


def repair(skeleton: Skeleton | Mapping[str, Any], config: DecodeConfig = DEFAULT_CONFIG,
           settings: RepairConfig = DEFAULT_REPAIR) -> tuple[Skeleton, list[RepairAction]]:
    """The skeleton the decoder accepts, with the fewest changes, and the changes made.

    A skeleton the decoder already accepts comes back as it is, with no actions. Raises
    :class:`RepairError` (a :class:`DecodeError`) when the decoder still refuses after
    ``settings.max_rounds`` rounds, or when the rule it names has no repair here.
    """
    from .api import as_skeleton

    sk = as_skeleton(skeleton)
    w = _Work(sk)
    actions: list[RepairAction] = []
    for _ in range(settings.max_rounds):
        try:
            check_skeleton(sk, config)
            return sk, actions
        except DecodeError as e:
            err = e
        fix = _FIXES.get(err.rule)
        if err.rule in _GEOMETRIC and _collapsed(w, settings):
            done = _relayout(w, settings, f"all {len(w.pos)} nodes within {settings.collapse:g} sizes of each other")
        else:
            done = fix(w, config, settings) if fix is not None else []
        if not done:
            raise RepairError(f"cannot repair the skeleton: {err}", err.rule)
        actions += done
        sk = w.skeleton()
    try:
        check_skeleton(sk, config)
        return sk, actions
    except DecodeError as e:
        raise RepairError(f"repair gave up after {settings.max_rounds} rounds; the decoder still refuses: {e}",
                          e.rule) from None


def repair_topology(skeleton: Skeleton, config: DecodeConfig = DEFAULT_CONFIG,
                    settings: RepairConfig = DEFAULT_REPAIR,
                    reason: str = "built surface had the wrong topology") -> tuple[Skeleton, list[RepairAction]]:
    """After a decode the skeleton rules could not foresee failing (a build of the wrong
    topology, or a surface without an edge-manifold, watertight result: ``reason``): a collapsed
    skeleton is laid out afresh, sizes below the grid's floor grow to it, or else every size
    shrinks by ``settings.topology_shrink`` (the pipes then stand further apart, small loops keep
    their holes and the shell's sheets their room); then :func:`repair` again."""
    w = _Work(skeleton)
    floor = w.floor(config, settings.min_cells)
    low = np.flatnonzero(w.sz < floor)
    if _collapsed(w, settings):
        # a loop of pipes this small closes its own hole, which no input rule catches
        act = _relayout(w, settings, f"{reason} and all {len(w.pos)} nodes lie within "
                        f"{settings.collapse:g} sizes of each other")[0]
    elif low.size:
        w.sz[low] = floor
        act = RepairAction("grow_sizes", w.nodes_of(low), detail=f"{reason}: sizes below the grid's {floor:.3g} raised to it")
    else:
        w.sz *= settings.topology_shrink
        act = RepairAction("shrink_sizes", w.nodes_of(range(len(w.sz))),
                           detail=f"{reason}: every size x{settings.topology_shrink:g}")
    sk, more = repair(w.skeleton(), config, settings)
    return sk, [act] + more


def _good(report: Mapping[str, Any]) -> bool:
    return bool(report["edge_manifold"]) and bool(report["solid"]["watertight"])


def decode_repaired(skeleton: Skeleton | Mapping[str, Any], alpha: float | None = None, thickness: float | None = None, *,
                    resolution: int | None = None, config: DecodeConfig = DEFAULT_CONFIG,
                    settings: RepairConfig = DEFAULT_REPAIR, progress: bool = False):
    """:func:`repair`, then :func:`~.api.decode`; a build with the wrong topology, or a decode
    whose surface is not edge-manifold or whose shell is not watertight, is repaired by
    :func:`repair_topology` and decoded again, at most ``settings.max_decodes`` decodes in all.

    ``alpha`` None is ``config.alpha``, as for :func:`~.api.decode`.
    Returns ``(DecodeResult, actions)``; the result's report gets ``"repair"``, the actions as
    dicts (the last decode's result where none was edge-manifold and watertight: the decoder
    accepted it, its report says what is wrong). Raises :class:`RepairError` when no decode
    succeeds.
    """
    from .api import decode

    sk, actions = repair(skeleton, config, settings)
    for k in range(settings.max_decodes):
        last = k + 1 == settings.max_decodes
        try:
            res = decode(sk, alpha, thickness, resolution=resolution, config=config, progress=progress)
        except DecodeError as e:
            if e.rule != "topology" or last:
                raise RepairError(f"repaired skeleton still refused after {k + 1} decode(s): {e}", e.rule) from e
            sk, more = repair_topology(sk, config, settings)
            actions += more
            continue
        if not _good(res.report) and not last:
            why = "surface not edge-manifold" if not res.report["edge_manifold"] else "shell not watertight"
            sk, more = repair_topology(sk, config, settings, reason=why)
            actions += more
            continue
        res.report["repair"] = [a.to_dict() for a in actions]
        return res, actions
    raise AssertionError("unreachable: the loop returns or raises")
