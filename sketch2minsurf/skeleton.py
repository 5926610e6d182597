"""The skeleton: nodes with positions and sizes, solid and virtual edges (docs/skeleton.md).

A :class:`Skeleton` is immutable and array-backed, in the manner of trimesh: ``positions`` is an
``(n, 3)`` float array, ``sizes`` an ``(n,)`` float array (``nan`` where a prediction gave no
size), ``edges`` an ``(m, 2)`` int array, ``edge_types`` an ``(m,)`` int8 array of
:data:`SOLID` / :data:`VIRTUAL` codes, and ``operators`` one string (or ``None`` for a solid
edge) per edge. Every constructor validates; a broken rule raises :class:`SkeletonError` whose
message names the node or edge and the rule, e.g. ``edge 3: target 9 is out of range (7 nodes)``.

Derived arrays (adjacency, Laplacian spectrum) are computed once and cached, because the metrics
ask for them for every pair they score. This module depends on numpy only: importing it never
imports torch.
"""

from __future__ import annotations

import json
import math
import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .io import atomic_write_text

__all__ = [
    "SOLID",
    "VIRTUAL",
    "EDGE_TYPES",
    "OPERATORS",
    "SkeletonError",
    "Skeleton",
    "MAX_COORD",
    "MAX_NODES",
    "MAX_FILE_BYTES",
    "check_bounds",
    "check_skeleton_bounds",
    "laplacian_spectra",
    "atomic_write_text",
]

#: Adjacency codes of the description format (docs/descriptions.md): 0 none, 1 solid, 2 virtual.
SOLID = 1
VIRTUAL = 2
EDGE_TYPES: dict[str, int] = {"solid": SOLID, "virtual": VIRTUAL}
TYPE_NAMES: dict[int, str] = {v: k for k, v in EDGE_TYPES.items()}
_NODE_KEYS = frozenset({"x", "y", "z", "size"})
_EDGE_KEYS = frozenset({"source", "target", "type", "operator"})
#: Operators of virtual edges; ``link`` is the default.
_DEFAULT_OPERATOR: dict[int, str | None] = {1: None, 2: "link"}
OPERATORS: tuple[str, ...] = ("link", "merge", "offlink")

#: Largest magnitude of a coordinate or a size read from JSON or a description (docs/skeleton.md).
#: The domain lies in [-1, 1]; the bound keeps every squared distance the metrics and the
#: decoder form far from float overflow (which starts near 1.3e154).
MAX_COORD = 1e6
#: Most nodes a skeleton read from JSON or a description may have (the domain has 3 to 16).
MAX_NODES = 256
#: Largest skeleton JSON file read, checked before parsing (a 256-node skeleton with every
#: possible edge is under 4 MB indented).
MAX_FILE_BYTES = 8 * 1024 * 1024


class _cached:
    """:func:`functools.cached_property` without its per-instance lock (Python 3.11 takes one
    on every first access, a measurable cost at the thousands of skeletons a second the metrics
    build). Skeletons are immutable, so two threads racing on a first access compute the same
    value and either store is right. Non-data descriptor: once stored, the instance's
    ``__dict__`` answers without a call."""

    def __init__(self, func: Any) -> None:
        self.func = func
        self.name = func.__name__
        self.__doc__ = func.__doc__

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, cls: type | None = None) -> Any:
        if obj is None:
            return self
        value = obj.__dict__[self.name] = self.func(obj)
        return value


class SkeletonError(ValueError):
    """A skeleton breaks a rule of docs/skeleton.md; the message names the node or edge."""


def _short(v: Any) -> str:
    """A number for a message: an integer with hundreds of digits is not echoed whole."""
    r = repr(v)
    return r if len(r) <= 24 else f"{r[:12]}...({len(r)} digits)"


def bound_error(i: int, key: str, value: Any, limit: float = MAX_COORD) -> SkeletonError:
    """The error for a coordinate or size beyond the bound (:data:`MAX_COORD`)."""
    return SkeletonError(
        f"node {i}: {key} = {_short(value)} is beyond the bound |{key}| <= {limit:g}; rescale the skeleton"
    )


def check_bounds(pos: np.ndarray, sz: np.ndarray, limit: float = MAX_COORD) -> None:
    """Raise :class:`SkeletonError` unless every coordinate and given size is within ``limit``
    (non-finite values are left to the finiteness checks)."""
    # two reductions answer the common case; only a failure looks for the culprit
    if pos.size and not (float(_maxr(pos, axis=None)) <= limit and float(_minr(pos, axis=None)) >= -limit):
        bad = np.abs(pos) > limit
        if bad.any():
            i, k = map(int, np.argwhere(bad)[0])
            raise bound_error(i, "xyz"[k], float(pos[i, k]), limit)
    if sz.size and not float(_maxr(sz)) <= limit:  # nan (a missing size) sends us to look closer
        big = np.abs(sz) > limit  # nan compares False
        if big.any():
            i = int(np.flatnonzero(big)[0])
            raise bound_error(i, "size", float(sz[i]), limit)


def check_skeleton_bounds(skeleton: "Skeleton", limit: float = MAX_COORD) -> None:
    """:func:`check_bounds` on a skeleton's nodes; free for one that the parser or
    :meth:`Skeleton.from_dict` built (they check the bound as they read)."""
    if "_bounded" not in skeleton.__dict__ or limit < MAX_COORD:
        check_bounds(skeleton.positions, skeleton.sizes, limit)


_maxr = np.maximum.reduce
_minr = np.minimum.reduce


def _check_nodes(pos: np.ndarray, sz: np.ndarray, bounded: bool = False) -> None:
    """Finite positions; sizes finite and >= 0 where present (nan marks a missing size);
    with ``bounded``, also within :data:`MAX_COORD`."""
    n = pos.shape[0]
    if not np.isfinite(pos).all():
        i, k = map(int, np.argwhere(~np.isfinite(pos))[0])
        raise SkeletonError(f"node {i}: {'xyz'[k]} is not a finite number (got {pos[i, k]})")
    if sz.shape != (n,):
        raise SkeletonError(f"sizes has {sz.size} entries for {n} nodes")
    if (sz < 0).any() or np.isinf(sz).any():
        i = int(np.flatnonzero((sz < 0) | np.isinf(sz))[0])
        if np.isinf(sz[i]):
            raise SkeletonError(f"node {i}: size is not a finite number (got {sz[i]})")
        raise SkeletonError(f"node {i}: size must be >= 0 (got {sz[i]})")
    if bounded:
        check_bounds(pos, sz)


class Skeleton:
    """An immutable, validated skeleton.

    Parameters
    ----------
    positions : (n, 3) float
        Node coordinates.
    sizes : (n,) float or None
        Node sizes (tube radii); ``nan`` or ``None`` entries mean "no size" (allowed in
        predictions only; the decoder and the ground truth need them).
    edges : (m, 2) int
        Node index pairs.
    edge_types : (m,) int or str
        ``1``/``"solid"`` or ``2``/``"virtual"`` per edge.
    operators : sequence of (str or None), optional
        Operator per edge: ``None`` for solid edges, one of :data:`OPERATORS` for virtual edges
        (``None`` there means the default ``link``).
    """

    __slots__ = ("positions", "sizes", "edges", "edge_types", "operators", "__dict__")

    def __init__(
        self,
        positions: Any,
        sizes: Any = None,
        edges: Any = (),
        edge_types: Any = (),
        operators: Sequence[str | None] | None = None,
    ) -> None:
        # Each check is one cheap vectorised test; only a failing one looks for the culprit,
        # because the metrics build thousands of skeletons a second.
        # 1. Positions: (n, 3) finite floats, at least one node.
        try:
            pos = np.array(positions, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as e:
            raise SkeletonError(f"positions must be an (n, 3) array of numbers: {e}") from e
        if pos.ndim != 2 or pos.shape[1] != 3:
            if pos.size == 0:
                raise SkeletonError("skeleton has no nodes; give at least one node")
            raise SkeletonError(f"positions must have shape (n, 3), got {pos.shape}")
        n = pos.shape[0]
        if n == 0:
            raise SkeletonError("skeleton has no nodes; give at least one node")

        # 2. Sizes: finite and >= 0 where present.
        if sizes is None:
            sz = np.full(n, np.nan)
        else:
            try:
                if isinstance(sizes, np.ndarray):
                    sz = np.array(sizes, dtype=np.float64)
                else:
                    sz = np.array([np.nan if v is None else v for v in sizes], dtype=np.float64)
            except (TypeError, ValueError, OverflowError) as e:
                raise SkeletonError(f"sizes must be numbers or null: {e}") from e
        _check_nodes(pos, sz)

        # 3. Edges: known types, indices in range, no self-loops, one edge per unordered pair.
        m = len(edges)
        try:
            e = np.array(edges, dtype=np.int64).reshape(-1, 2) if m else np.zeros((0, 2), np.int64)
        except (TypeError, ValueError, OverflowError) as err:
            raise SkeletonError(f"edges must be an (m, 2) array of node indices: {err}") from err
        m = e.shape[0]
        if isinstance(edge_types, np.ndarray) and edge_types.dtype.kind in "iu":
            types = edge_types.astype(np.int64)
        else:
            try:
                types = np.array([EDGE_TYPES.get(t, -1) if isinstance(t, str) else t for t in edge_types], dtype=np.int64)
            except (TypeError, ValueError, OverflowError) as err:
                raise SkeletonError(f"edge_types must be solid/virtual or the codes 1/2: {err}") from err
        if types.shape != (m,):
            raise SkeletonError(f"edge_types has {types.size} entries for {m} edges")
        if m:
            if ((types != SOLID) & (types != VIRTUAL)).any():
                j = int(np.flatnonzero((types != SOLID) & (types != VIRTUAL))[0])
                raise SkeletonError(f"edge {j}: unknown type {list(edge_types)[j]!r} (allowed: solid, virtual)")
            if e.min() < 0 or e.max() >= n:
                j, k = map(int, np.argwhere((e < 0) | (e >= n))[0])
                raise SkeletonError(
                    f"edge {j}: {('source', 'target')[k]} {e[j, k]} is out of range "
                    f"({n} node{'s' if n != 1 else ''})"
                )
            lo = np.minimum(e[:, 0], e[:, 1])
            hi = np.maximum(e[:, 0], e[:, 1])
            if (lo == hi).any():
                j = int(np.flatnonzero(lo == hi)[0])
                raise SkeletonError(f"edge {j}: self-loop on node {e[j, 0]}; an edge joins two distinct nodes")
            codes = (lo * n + hi).tolist()
            if len(set(codes)) != m:
                seen: dict[int, int] = {}
                for j, c in enumerate(codes):
                    if c in seen:
                        raise SkeletonError(
                            f"edge {j}: duplicates edge {seen[c]} (nodes {lo[j]}-{hi[j]}); "
                            "keep at most one edge per pair"
                        )
                    seen[c] = j

        # 4. Operators: virtual edges only, from OPERATORS.
        if operators is None:
            ops: tuple[str | None, ...] = tuple("link" if t == VIRTUAL else None for t in types.tolist())
        else:
            ops_list = list(operators)
            if len(ops_list) != m:
                raise SkeletonError(f"operators has {len(ops_list)} entries for {m} edges")
            fixed: list[str | None] = []
            for j, (t, op) in enumerate(zip(types.tolist(), ops_list)):
                if t == SOLID:
                    if op is not None:
                        raise SkeletonError(
                            f"edge {j}: operator {op!r} applies to virtual edges only; "
                            "drop it or make the edge virtual"
                        )
                    fixed.append(None)
                else:
                    op = "link" if op is None else op
                    if op not in OPERATORS:
                        raise SkeletonError(
                            f"edge {j}: unknown operator {op!r} (allowed: {', '.join(OPERATORS)})"
                        )
                    fixed.append(op)
            ops = tuple(fixed)

        self._set(pos, sz, e, types.astype(np.int8), ops)

    def _set(self, pos: np.ndarray, sz: np.ndarray, e: np.ndarray, types8: np.ndarray,
             ops: tuple[str | None, ...]) -> None:
        for a in (pos, sz, e, types8):
            a.setflags(write=False)  # quicker than assigning flags.writeable
        self.positions: np.ndarray = pos
        self.sizes: np.ndarray = sz
        self.edges: np.ndarray = e
        self.edge_types: np.ndarray = types8
        self.operators: tuple[str | None, ...] = ops

    @classmethod
    def _from_matrix_parts(cls, pos: np.ndarray, sz: np.ndarray | None, edges: np.ndarray,
                           types: np.ndarray, nodes_checked: bool = False) -> "Skeleton":
        """Internal fast path for the description parser.

        The edges come from the strict upper triangle of a checked adjacency matrix, so they
        are in range, loop-free, unique and typed 1 or 2 by construction; the nodes are still
        checked, bounds included, unless the caller has just checked them (``nodes_checked``).
        Virtual edges get the default operator.
        """
        n = pos.shape[0]
        if n == 0:
            raise SkeletonError("skeleton has no nodes; give at least one node")
        sz = np.full(n, np.nan) if sz is None else sz
        if not nodes_checked:
            _check_nodes(pos, sz, bounded=True)
        types8 = types.astype(np.int8, copy=False)
        self = object.__new__(cls)
        self._set(pos, sz, edges, types8, tuple(map(_DEFAULT_OPERATOR.__getitem__, types8.tolist())))
        self.__dict__["_bounded"] = True
        return self

    # ----------------------------------------------------------------- construction / export
    @classmethod
    def from_dict(cls, obj: Any) -> "Skeleton":
        """Build from the canonical JSON object ``{"nodes": [...], "edges": [...]}``.

        Bounded: at most :data:`MAX_NODES` nodes, coordinates and sizes within :data:`MAX_COORD`.
        """
        if not isinstance(obj, dict):
            raise SkeletonError(f"a skeleton is a JSON object with 'nodes' and 'edges', got {type(obj).__name__}")
        unknown = set(obj) - {"nodes", "edges"}
        if unknown:
            raise SkeletonError(f"unknown skeleton key(s) {sorted(unknown)}; allowed: nodes, edges")
        nodes = obj.get("nodes")
        if not isinstance(nodes, list):
            raise SkeletonError("'nodes' must be a list of {x, y, z, size} objects")
        edges = obj.get("edges", [])
        if not isinstance(edges, list):
            raise SkeletonError("'edges' must be a list of {source, target, type} objects")
        n = len(nodes)
        if n > MAX_NODES:
            raise SkeletonError(f"too many nodes ({n}; at most {MAX_NODES})")
        if len(edges) > MAX_NODES * (MAX_NODES - 1) // 2:  # bounds the work; the loop words the rest
            raise SkeletonError(f"too many edges ({len(edges)}; at most one per pair of {MAX_NODES} nodes)")
        pos: list[tuple[float, float, float]] = []
        sizes: list[float] = []
        for i, nd in enumerate(nodes):
            if not isinstance(nd, dict):
                raise SkeletonError(f"node {i}: must be an object with x, y, z and size")
            if len(nd) > 3 and not nd.keys() <= _NODE_KEYS:
                extra = sorted(set(nd) - _NODE_KEYS)
                raise SkeletonError(f"node {i}: unknown key(s) {extra}; allowed: x, y, z, size")
            try:
                x, y, z = nd["x"], nd["y"], nd["z"]
            except KeyError as e:
                raise SkeletonError(f"node {i}: missing {e.args[0]}") from None
            for k, v in (("x", x), ("y", y), ("z", z)):
                if not isinstance(v, (int, float)) or isinstance(v, bool):
                    raise SkeletonError(f"node {i}: {k} must be a number (got {v!r})")
                if abs(v) > MAX_COORD and (type(v) is int or math.isfinite(v)):
                    raise bound_error(i, k, v)
            s = nd.get("size")
            if s is None:
                s = math.nan
            elif not isinstance(s, (int, float)) or isinstance(s, bool):
                raise SkeletonError(f"node {i}: size must be a number or null (got {s!r})")
            elif abs(s) > MAX_COORD and (type(s) is int or math.isfinite(s)):
                raise bound_error(i, "size", s)
            pos.append((x, y, z))
            sizes.append(s)
        pairs: list[tuple[int, int]] = []
        types: list[int] = []
        ops: list[str | None] = []
        for j, ed in enumerate(edges):
            if not isinstance(ed, dict):
                raise SkeletonError(f"edge {j}: must be an object with source, target and type")
            if len(ed) > 3 and not ed.keys() <= _EDGE_KEYS:
                extra = sorted(set(ed) - _EDGE_KEYS)
                raise SkeletonError(
                    f"edge {j}: unknown key(s) {extra}; allowed: source, target, type, operator"
                )
            a, b = ed.get("source"), ed.get("target")
            for k, v in (("source", a), ("target", b)):
                if not isinstance(v, int) or isinstance(v, bool):
                    raise SkeletonError(f"edge {j}: {k} must be a node index (got {v!r})")
                if not 0 <= v < n:
                    raise SkeletonError(f"edge {j}: {k} {_short(v)} is out of range ({n} node{'s' if n != 1 else ''})")
            t = ed.get("type")
            code = EDGE_TYPES.get(t) if isinstance(t, str) else None
            if code is None:
                raise SkeletonError(f"edge {j}: unknown type {t!r} (allowed: solid, virtual)")
            pairs.append((a, b))
            types.append(code)
            ops.append(ed.get("operator"))
        out = cls(pos if pos else np.zeros((0, 3)), np.array(sizes, dtype=np.float64), pairs,
                  np.array(types, dtype=np.int64), ops)
        out.__dict__["_bounded"] = True  # every value was held to MAX_COORD above
        return out

    def to_dict(self) -> dict[str, Any]:
        """The canonical JSON object; sizes that are absent come out as ``null``."""
        nodes = [
            {"x": float(p[0]), "y": float(p[1]), "z": float(p[2]),
             "size": None if math.isnan(s) else float(s)}
            for p, s in zip(self.positions, self.sizes)
        ]
        edges: list[dict[str, Any]] = []
        for (a, b), t, op in zip(self.edges.tolist(), self.edge_types.tolist(), self.operators):
            ed: dict[str, Any] = {"source": a, "target": b, "type": TYPE_NAMES[t]}
            if op is not None:
                ed["operator"] = op
            edges.append(ed)
        return {"nodes": nodes, "edges": edges}

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "Skeleton":
        """Read and validate a skeleton JSON file; errors name the file. Files over
        :data:`MAX_FILE_BYTES` are refused before they are read."""
        path = Path(path)
        obj = read_json_file(path)
        try:
            return cls.from_dict(obj)
        except SkeletonError as e:
            raise SkeletonError(f"{path}: {e}") from e

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the canonical JSON atomically (temporary file, then rename)."""
        atomic_write_text(path, self.to_json() + "\n")

    @classmethod
    def from_adjacency(
        cls,
        adjacency: Any,
        positions: Any,
        sizes: Any = None,
        operators: Mapping[tuple[int, int], str] | None = None,
    ) -> "Skeleton":
        """Build from an adjacency matrix of codes 0/1/2 whose upper triangle is authoritative."""
        adj = np.asarray(adjacency)
        iu, ju = np.nonzero(np.triu(adj, 1))
        types = adj[iu, ju]
        ops = None
        if operators:
            ops = [
                (operators.get((int(i), int(j)), operators.get((int(j), int(i)))) if t == VIRTUAL else None)
                for i, j, t in zip(iu, ju, types)
            ]
        return cls(positions, sizes, np.stack([iu, ju], axis=1), types, ops)

    # ----------------------------------------------------------------------------- queries
    @property
    def n_nodes(self) -> int:
        return len(self.positions)

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    @_cached
    def _size_summary(self) -> tuple[bool, bool, float]:
        # one reduction answers all three questions the metrics ask when every size is given
        # (the maximum is nan exactly when a size is missing); only then look closer
        top = float(np.maximum.reduce(self.sizes))
        if not math.isnan(top):
            return True, True, top
        missing = np.isnan(self.sizes)
        n_missing = int(np.count_nonzero(missing))
        if n_missing == self.n_nodes:
            return False, False, math.nan
        return n_missing == 0, True, float(self.sizes.max() if n_missing == 0 else np.nanmax(self.sizes))

    @property
    def has_sizes(self) -> bool:
        """True when every node has a size."""
        return self._size_summary[0]

    @property
    def has_any_size(self) -> bool:
        """True when at least one node has a size."""
        return self._size_summary[1]

    @property
    def max_size(self) -> float:
        """Largest given size (nan when no node has one)."""
        return self._size_summary[2]

    @_cached
    def type_counts(self) -> tuple[int, int]:
        """Number of solid and of virtual edges."""
        n_solid = self.edge_types.tolist().count(SOLID)  # a list count beats numpy at this size
        return n_solid, self.n_edges - n_solid

    @_cached
    def bbox(self) -> tuple[np.ndarray, float]:
        """Minimum corner and largest extent of the node positions."""
        # the ufunc reductions themselves: the ndarray methods wrap them in Python
        lo = np.minimum.reduce(self.positions, axis=0)
        return lo, float(np.maximum.reduce(np.maximum.reduce(self.positions, axis=0) - lo))

    @_cached
    def _extent(self) -> float:
        """Largest extent of the node positions along x, y or z (``bbox[1]``, computed from
        Python floats: at 16 nodes that is quicker than numpy's reductions, and exact)."""
        xs, ys, zs = self.positions.T.tolist()
        return max(max(xs) - min(xs), max(ys) - min(ys), max(zs) - min(zs))

    @_cached
    def adjacency(self) -> np.ndarray:
        """(n, n) int8 matrix of edge codes: 0 none, 1 solid, 2 virtual; symmetric."""
        n = self.n_nodes
        adj = np.zeros((n, n), dtype=np.int8)
        if self.n_edges:
            a, b = self.edges.T
            adj[a, b] = self.edge_types
            adj[b, a] = self.edge_types
        adj.flags.writeable = False
        return adj

    @_cached
    def laplacian_spectrum(self) -> np.ndarray:
        """Ascending eigenvalues of the combinatorial Laplacian of the union graph (unweighted)."""
        n = self.n_nodes
        if n == 1:
            ev = np.zeros(1)
        else:
            lap = self._laplacian_flat().reshape(n, n)
            # The spectrum of a Laplacian is >= 0; clipping the round-off keeps it sorted when
            # the metrics pad it with zeros in front.
            ev = np.maximum(np.linalg.eigvalsh(lap), 0.0)
        ev.flags.writeable = False
        return ev

    def _laplacian_flat(self) -> np.ndarray:
        """The combinatorial Laplacian of the union graph, row-major flattened to n * n.

        One ``bincount`` builds it: each edge (a, b) adds -1 at (a, b) and (b, a) and +1 at
        (a, a) and (b, b), the four flat indices coming from one product with a small integer
        matrix. The entries are the same exact small integers as building the matrix cell by
        cell, at half the numpy calls.
        """
        n = len(self.positions)
        return np.bincount((self.edges @ _laplacian_index(n)).ravel(), _laplacian_weights(len(self.edges)), n * n)

    def edges_of_type(self, code: int) -> np.ndarray:
        """(k, 2) edges of one type code."""
        return self.edges[self.edge_types == code]

    def degree(self, code: int | None = None) -> np.ndarray:
        """Per-node degree over all edges, or over edges of one type code."""
        e = self.edges if code is None else self.edges_of_type(code)
        return np.bincount(e.ravel(), minlength=self.n_nodes)

    def components(self) -> int:
        """Number of connected components of the union graph."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        n = self.n_nodes
        g = coo_matrix((np.ones(self.n_edges), (self.edges[:, 0], self.edges[:, 1])), shape=(n, n))
        return int(connected_components(g, directed=False)[0])

    def cycle_rank(self) -> int:
        """E - V + C of the union graph (the surface genus for a connected skeleton)."""
        return self.n_edges - self.n_nodes + self.components()

    # ----------------------------------------------------------------------- transforms
    def with_positions(self, positions: Any) -> "Skeleton":
        """Same graph and sizes, new positions (validated)."""
        return Skeleton(positions, self.sizes, self.edges, self.edge_types, self.operators)

    def with_sizes(self, sizes: Iterable[float | None] | None) -> "Skeleton":
        return Skeleton(self.positions, sizes, self.edges, self.edge_types, self.operators)

    def permuted(self, order: Sequence[int]) -> "Skeleton":
        """Renumber nodes: new node ``k`` is old node ``order[k]``. Same skeleton, other labels."""
        order = np.asarray(order, dtype=np.int64)
        if sorted(order.tolist()) != list(range(self.n_nodes)):
            raise SkeletonError(f"order must be a permutation of 0..{self.n_nodes - 1}")
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        return Skeleton(self.positions[order], self.sizes[order], inv[self.edges], self.edge_types, self.operators)

    # ------------------------------------------------------------------------ dunder
    def edge_set(self) -> frozenset[tuple[int, int, int, str | None]]:
        """Edges as an order-free set of ``(low, high, type code, operator)``."""
        lo = np.minimum(self.edges[:, 0], self.edges[:, 1]).tolist()
        hi = np.maximum(self.edges[:, 0], self.edges[:, 1]).tolist()
        return frozenset(zip(lo, hi, self.edge_types.tolist(), self.operators))

    def __eq__(self, other: object) -> bool:
        """Same nodes (positions and sizes, in order) and the same edges, listed in any order."""
        if not isinstance(other, Skeleton):
            return NotImplemented
        return (
            np.array_equal(self.positions, other.positions)
            and np.array_equal(self.sizes, other.sizes, equal_nan=True)
            and self.edge_set() == other.edge_set()
        )

    def __hash__(self) -> int:
        return hash((self.positions.tobytes(), np.nan_to_num(self.sizes, nan=-1.0).tobytes(), self.edge_set()))

    def __repr__(self) -> str:
        ns = int(np.sum(self.edge_types == SOLID))
        return f"Skeleton({self.n_nodes} nodes, {ns} solid, {self.n_edges - ns} virtual edges)"


def read_bounded(path: Path, limit: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of ``path``; :class:`SkeletonError` without reading it when it is larger
    than ``limit`` bytes (a file of megabytes of JSON would take gigabytes to parse)."""
    size = path.stat().st_size
    if size > limit:
        raise SkeletonError(
            f"{path}: file too large ({size / 1e6:.1f} MB; at most {limit / 1e6:.1f} MB for a skeleton of at most {MAX_NODES} nodes)"
        )
    return path.read_text(encoding="utf-8")


def read_json_file(path: str | os.PathLike[str]) -> Any:
    """The JSON value in the file at ``path``, read within :data:`MAX_FILE_BYTES`; every failure
    (missing, unreadable, too large, nested too deeply, not JSON) is a one-line
    :class:`SkeletonError` naming the file."""
    path = Path(path)
    try:
        return json.loads(read_bounded(path))
    except RecursionError:
        raise SkeletonError(f"{path}: JSON nested too deeply; a skeleton nests three levels") from None
    except FileNotFoundError as e:
        raise SkeletonError(f"{path}: no such file") from e
    except IsADirectoryError as e:
        raise SkeletonError(f"{path}: is a directory, expected a skeleton JSON file") from e
    except (OSError, UnicodeDecodeError) as e:
        raise SkeletonError(f"{path}: cannot read ({e})") from e
    except json.JSONDecodeError as e:
        raise SkeletonError(f"{path}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from e


@lru_cache(maxsize=1024)
def _laplacian_index(n: int) -> np.ndarray:
    """(2, 4) ints: edge (a, b) @ this = flat indices of (a, b), (b, a), (a, a), (b, b)."""
    return np.array([[n, 1, n + 1, 0], [1, n, 0, n + 1]], dtype=np.int64)


@lru_cache(maxsize=1024)
def _laplacian_weights(m: int) -> np.ndarray:
    """The bincount weights matching :func:`_laplacian_index` for m edges: -1, -1, 1, 1 each."""
    w = np.tile(np.array([-1.0, -1.0, 1.0, 1.0]), m)
    w.flags.writeable = False
    return w


def laplacian_spectra(*skeletons: Skeleton) -> list[np.ndarray]:
    """:attr:`Skeleton.laplacian_spectrum` of each skeleton, with one batched LAPACK call.

    When none of them has its spectrum cached yet and all have the same node count (above 1),
    their Laplacians are stacked and solved together, which pays numpy's per-call cost once
    (per-matrix results are bit-identical to solving one at a time); the spectra are then
    cached on each skeleton as the property would cache them. Otherwise each is the property.
    """
    if len(skeletons) == 2:  # the metrics' case, a pair, without the general bookkeeping
        a, b = skeletons
        cache_a, cache_b = a.__dict__, b.__dict__
        n = len(a.positions)
        if (n > 1 and n == len(b.positions) and "laplacian_spectrum" not in cache_a
                and "laplacian_spectrum" not in cache_b):
            ev = np.linalg.eigvalsh(np.concatenate((a._laplacian_flat(), b._laplacian_flat())).reshape(2, n, n))
            np.maximum(ev, 0.0, out=ev)  # as the property clips the round-off
            ev.setflags(write=False)
            spectrum_a, spectrum_b = ev
            cache_a["laplacian_spectrum"] = spectrum_a
            cache_b["laplacian_spectrum"] = spectrum_b
            return [spectrum_a, spectrum_b]
    todo = [s for s in skeletons if "laplacian_spectrum" not in s.__dict__]
    if len(todo) > 1:
        n = len(todo[0].positions)
        if n > 1 and all(len(s.positions) == n for s in todo):
            ev = np.linalg.eigvalsh(np.concatenate([s._laplacian_flat() for s in todo]).reshape(len(todo), n, n))
            np.maximum(ev, 0.0, out=ev)  # as the property clips the round-off
            ev.setflags(write=False)
            for s, spectrum in zip(todo, ev):
                s.__dict__["laplacian_spectrum"] = spectrum
    return [s.laplacian_spectrum for s in skeletons]
