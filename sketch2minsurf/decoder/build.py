"""Multi-tube build: the skeleton's tubes as one implicit field, meshed by marching cubes.

Each tube contributes ``exp(-(d / r) / blend)``, where ``d`` is the distance to its axis minus its
radius ``r`` and both are taken at the nearest axis point; the surface is the level set where the
sum of contributions is 1. With a single tube nearby this is exactly the tube, and where tubes meet
the sum rises smoothly, so junctions become saddle-like blends whose width scales with each tube's
own radius. Contributions are only added inside each tube's bounding box (a narrow band), so the
cost grows with the tubes' volume, not the grid's.

The closed level set is then cut by the plane at every open end, locally (only faces of that
tube's prolongation are touched), and the boundary vertices are snapped onto the exact circle of
radius ``size``. A few rounds of tangential smoothing, each followed by a Newton step back onto
the exact level set (the field's value and gradient are analytic), even out marching cubes'
slivers and put every vertex on the true surface rather than on marching cubes' flat facets;
valence-equalising edge flips between the rounds bring most vertices to six neighbours. Neither
changes the topology or the boundary, and together they cost a fraction of a remesher
(pymeshlab's isotropic remeshing remains available as ``remesher="isotropic"``). A
final check compares genus, boundary loops and components with the skeleton's, so a wrong
surface raises instead of being written.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from ..skeleton import Skeleton
from .checks import boundary_vertices, topology
from .config import DEFAULT_CONFIG, DecodeConfig
from .pipes import EXTENSION, DecodeError, OpenEnd, Tubes, check_skeleton, make_tubes, open_ends
from .relax import cross_rows

__all__ = [
    "build_surface",
    "Grid",
    "grid_for",
    "tube_field",
    "cut_open_ends",
    "snap_boundaries",
    "expected_topology",
]


class Grid:
    """An axis-aligned grid: ``origin`` (3,), cell size ``h`` and ``shape`` (3,) of samples."""

    def __init__(self, origin: np.ndarray, h: float, shape: tuple[int, int, int]) -> None:
        self.origin = np.asarray(origin, float)
        self.h = float(h)
        self.shape = tuple(int(s) for s in shape)


def _band(tubes: Tubes, blend: float) -> np.ndarray:
    # Past (1 + 6 blend) radii a tube's term is below e^-6 of its surface value: negligible.
    return tubes.max_radius * (1.0 + 6.0 * blend)


# Largest ratio of the grid's extent to the thinnest tube radius: at the finest grid (256 cells)
# that tube is then still half a cell across, below which the level set can miss it.
_MAX_SPAN = 512


def grid_for(tubes: Tubes, resolution: int | None, config: DecodeConfig) -> Grid:
    """The grid that holds every tube's band, with ``resolution`` cells along its longest side.

    By default the cell size is the smallest tube radius over ``config.cells_per_radius``, with
    the cell count along the longest side clamped to ``[min_resolution, max_resolution]``.
    """
    band = _band(tubes, config.blend)
    lo = np.minimum(tubes.start, tubes.end) - band[:, None]
    hi = np.maximum(tubes.start, tubes.end) + band[:, None]
    lo, hi = lo.min(axis=0), hi.max(axis=0)
    extent = float((hi - lo).max())
    r_min = float(tubes.radii.min())
    span = extent / r_min if r_min > 0 else math.inf
    if not span <= _MAX_SPAN:
        raise DecodeError(
            f"the skeleton spans {span:.3g} times its smallest size (at most {_MAX_SPAN}): even the finest "
            "grid would not resolve the thinnest tube; enlarge the smallest sizes or bring the nodes closer"
        )
    if resolution is None:
        resolution = int(math.ceil(extent / (r_min / config.cells_per_radius)))
        resolution = min(max(resolution, config.min_resolution), config.max_resolution)
    if resolution < 8:
        raise DecodeError(f"resolution {resolution} is too coarse; use at least 8 cells")
    if resolution > 256:
        # (res + 5)^3 float64 samples, and relaxation on a mesh that grows with res^2: 512 cells
        # took about a gigabyte and over six minutes, 256 is an eighth of the grid.
        raise DecodeError(f"resolution {resolution} is too fine; use at most 256 cells")
    h = extent / resolution
    if r_min < 0.5 * h:
        raise DecodeError(
            f"at resolution {resolution} a grid cell ({h:.3g}) is more than twice the thinnest tube's "
            f"radius ({r_min:.3g}); give a finer --resolution (at most 256) or larger sizes", "grid"
        )
    # Two empty cells on every side keep the level set closed inside the grid.
    origin = lo - 2 * h
    shape = tuple(int(math.ceil((hi[k] - lo[k]) / h)) + 5 for k in range(3))
    return Grid(origin, h, shape)


def tube_field(tubes: Tubes, grid: Grid, blend: float) -> np.ndarray:
    """Sum of the tubes' exponential contributions on the grid samples, (nx, ny, nz) float64."""
    total = np.zeros(grid.shape, dtype=np.float64)
    band = _band(tubes, blend)
    for k in range(len(tubes.edge)):
        p0, p1 = tubes.start[k], tubes.end[k]
        lo = np.floor((np.minimum(p0, p1) - band[k] - grid.origin) / grid.h).astype(int)
        hi = np.ceil((np.maximum(p0, p1) + band[k] - grid.origin) / grid.h).astype(int) + 1
        lo = np.clip(lo, 0, grid.shape)
        hi = np.clip(hi, 0, grid.shape)
        axes = [grid.origin[i] + grid.h * np.arange(lo[i], hi[i]) for i in range(3)]
        X, Y, Z = np.meshgrid(*axes, indexing="ij", sparse=True)
        d = p1 - p0
        L = float(np.linalg.norm(d))
        rx, ry, rz = X - p0[0], Y - p0[1], Z - p0[2]
        if L > 0:
            u = d / L
            s = np.clip(rx * u[0] + ry * u[1] + rz * u[2], 0.0, L)
            dist = np.sqrt((rx - s * u[0]) ** 2 + (ry - s * u[1]) ** 2 + (rz - s * u[2]) ** 2)
            r = np.interp(s, tubes.knots[k], tubes.radii[k])
        else:
            dist = np.sqrt(rx**2 + ry**2 + rz**2)
            r = tubes.radii[k, 0]
        total[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] += np.exp(-((dist - r) / r) / blend)
    return total


def field_and_gradient(points: np.ndarray, tubes: Tubes, blend: float) -> tuple[np.ndarray, np.ndarray]:
    """The log field ``F = -log(sum of terms)`` of :func:`tube_field` at ``points`` and its gradient.

    ``F`` is 0 on the surface and, next to a single tube, equals ``(d - r) / (r blend)``; the
    gradient is exact (the terms are smooth away from the axes), so a Newton step along it puts a
    point on the level set itself rather than on marching cubes' piecewise-flat copy of it.
    """
    allpts = np.asarray(points, float)
    total = np.zeros(len(allpts))
    grad = np.zeros_like(allpts)
    band = _band(tubes, blend)
    for k in range(len(tubes.edge)):
        p0, p1 = tubes.start[k], tubes.end[k]
        # Only the points inside the tube's band, as in tube_field (outside it the term is < e^-6).
        lo, hi = np.minimum(p0, p1) - band[k], np.maximum(p0, p1) + band[k]
        inside = np.flatnonzero(((allpts >= lo) & (allpts <= hi)).all(axis=1))
        if inside.size == 0:
            continue
        pts = allpts[inside]
        d = p1 - p0
        L = float(np.linalg.norm(d))
        rel = pts - p0
        kn, rr = tubes.knots[k], tubes.radii[k]
        if L > 0:
            u = d / L
            s = np.clip(rel @ u, 0.0, L)
            diff = rel - s[:, None] * u
            # The profile is flat over the open-end prolongations (knots 0-1 and 2-3) and linear
            # in between, so its value and slope follow from where s falls in the middle part.
            width = kn[2] - kn[1]
            if width > 0:
                w = (s - kn[1]) / width
                r = rr[1] + (rr[2] - rr[1]) * np.clip(w, 0.0, 1.0)
                slope = np.where((w > 0) & (w < 1), (rr[2] - rr[1]) / width, 0.0)
            else:
                r = np.where(s <= kn[1], rr[1], rr[2])
                slope = np.zeros(len(pts))
        else:
            u = np.zeros(3)
            diff = rel
            r = np.full(len(pts), rr[0])
            slope = np.zeros(len(pts))
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        term = np.exp(-(dist / r - 1.0) / blend)
        # grad of (d / r - 1): the radial direction over r, minus d r' / r^2 along the axis.
        g = diff / (np.maximum(dist, 1e-300) * r)[:, None] - (dist * slope / r**2)[:, None] * u
        total[inside] += term
        grad[inside] -= (term / blend)[:, None] * g
    F = -np.log(total + 1e-30)
    return F, -grad / np.maximum(total, 1e-300)[:, None]


def _newton(v: np.ndarray, ids: np.ndarray, tubes: Tubes, blend: float, cap: float) -> np.ndarray:
    """One Newton step of ``v[ids]`` towards ``F = 0`` (capped at ``cap``); returns the unit normals."""
    F, g = field_and_gradient(v[ids], tubes, blend)
    gg = np.maximum(np.einsum("ij,ij->i", g, g), 1e-300)
    step = (F / gg)[:, None] * g
    n = np.sqrt(np.einsum("ij,ij->i", step, step))
    v[ids] -= step * np.minimum(1.0, cap / np.maximum(n, 1e-300))[:, None]
    return g / np.sqrt(gg)[:, None]


def equalise_valence(v: np.ndarray, f: np.ndarray, boundary: np.ndarray, passes: int = 6) -> np.ndarray:
    """Flip interior edges towards valence 6 (4 on the boundary); returns the new faces.

    Marching cubes leaves vertices with 3 to 8 neighbours, and smoothing keeps them; the
    relaxation later folds such irregular spots into creases. An edge ``a-b`` between faces
    ``(a, b, c)`` and ``(b, a, d)`` becomes ``c-d`` when that lowers the summed squared
    deviation of the four valences from their targets (the edge flip of isotropic remeshing),
    provided ``c-d`` is not an edge already, no vertex drops below three neighbours, and both
    new faces keep the orientation of the old pair (a non-convex quad would fold). Each pass
    flips an independent set (no two flips share a vertex, best gain first), so valences read
    at the start of the pass stay exact; flips never touch boundary edges, so the topology and
    the boundary loops stay as they are.
    """
    f = np.array(f, dtype=np.int64)
    n = len(v)
    target = np.where(boundary, 4, 6)
    rng = np.random.default_rng(0)
    m = len(f)
    for _ in range(passes):
        # Half-edges a->b of face fi with opposite vertex c, paired by undirected key.
        a = f.T.ravel()
        b = f[:, [1, 2, 0]].T.ravel()
        c = f[:, [2, 0, 1]].T.ravel()
        fi = np.tile(np.arange(m), 3)
        key = np.minimum(a, b) * n + np.maximum(a, b)
        order = np.argsort(key, kind="stable")
        ks = key[order]
        pair = np.flatnonzero(ks[1:] == ks[:-1])  # interior edges: two half-edges in a row
        h1, h2 = order[pair], order[pair + 1]
        ukeys = ks[np.concatenate([[True], ks[1:] != ks[:-1]])]
        val = np.bincount(np.concatenate([ukeys // n, ukeys % n]), minlength=n)
        dev = val - target
        ea, eb, ec, ed = a[h1], b[h1], c[h1], c[h2]
        gain = 2 * (dev[ea] + dev[eb] - dev[ec] - dev[ed]) - 4
        ok = (gain > 0) & (val[ea] > 3) & (val[eb] > 3) & (ec != ed)
        if not ok.any():
            break
        cand = np.flatnonzero(ok)
        ea, eb, ec, ed, f1, f2 = ea[cand], eb[cand], ec[cand], ed[cand], fi[h1[cand]], fi[h2[cand]]
        # c-d must not be an edge already.
        kcd = np.minimum(ec, ed) * n + np.maximum(ec, ed)
        pos = np.clip(np.searchsorted(ukeys, kcd), 0, len(ukeys) - 1)
        fresh = ukeys[pos] != kcd
        # Both new faces (c, a, d) and (b, c, d) must face the way the old pair did.
        pa, pb, pc, pd = v[ea], v[eb], v[ec], v[ed]
        n_old = cross_rows(pb - pa, pc - pa) + cross_rows(pa - pb, pd - pb)
        n1 = cross_rows(pa - pc, pd - pc)
        n2 = cross_rows(pc - pb, pd - pb)
        l_old = np.linalg.norm(n_old, axis=1)
        good = (
            fresh
            & (np.einsum("ij,ij->i", n1, n_old) > 0.5 * np.linalg.norm(n1, axis=1) * l_old)
            & (np.einsum("ij,ij->i", n2, n_old) > 0.5 * np.linalg.norm(n2, axis=1) * l_old)
        )
        if not good.any():
            break
        sel = np.flatnonzero(good)
        # Independent set: an edge flips when its priority is the highest at all four vertices.
        prio = gain[cand[sel]] + rng.random(len(sel))
        quad = np.stack([ea[sel], eb[sel], ec[sel], ed[sel]], axis=1)
        best = np.full(n, -np.inf)
        np.maximum.at(best, quad.ravel(), np.repeat(prio, 4))
        win = (best[quad] == prio[:, None]).all(axis=1)
        sel = sel[win]
        if sel.size == 0:
            break
        f[f1[sel]] = np.stack([ec[sel], ea[sel], ed[sel]], axis=1)
        f[f2[sel]] = np.stack([eb[sel], ec[sel], ed[sel]], axis=1)
    return f


def project_to_level_set(
    mesh: trimesh.Trimesh,
    tubes: Tubes,
    blend: float,
    iterations: int = 2,
    smooth_rounds: int = 0,
    ends: list[OpenEnd] | None = None,
    flip_passes: int = 0,
) -> trimesh.Trimesh:
    """Move the interior vertices onto the exact level set ``F = 0``, evening the triangles on the way.

    Marching cubes (and a remesher that keeps vertices on its mesh) leaves vertices on flat facets
    up to about ``h^2 / 8r`` inside the true tube; Newton steps on the field itself remove that
    error, so a coarser grid gives the same vertex accuracy. Each of the ``smooth_rounds`` first
    moves every interior vertex towards the centroid of its neighbours, tangentially (the field's
    gradient is the exact normal), then back onto the level set: marching cubes' slivers, made
    where the surface passes close to a grid sample, open up into well-shaped triangles. Before
    every round but the last, ``flip_passes`` passes of :func:`equalise_valence` flip interior
    edges towards valence 6 (marching cubes leaves 3 to 8 neighbours, which smoothing alone
    keeps and the constrained flow later folds into creases); flips and smoothing never change
    the topology or the boundary. Boundary vertices move along their loop
    towards the midpoint of their two neighbours and back onto the exact circle of their open
    end (``ends``), which evens out the short edges the plane cut leaves. ``iterations`` further
    Newton steps follow. Steps are capped at a quarter of the smallest radius.
    """
    v = np.array(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    n = len(v)
    bverts = boundary_vertices(f, n)
    interior = np.ones(n, bool)
    interior[bverts] = False
    ids = np.flatnonzero(interior)
    cap = 0.25 * float(tubes.radii.min())
    if smooth_rounds > 0:
        import scipy.sparse as sp

        def adjacency(f):
            e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
            # Every interior edge is listed twice (once per face), every boundary edge once.
            return sp.csr_matrix((np.ones(2 * len(e)), (e.ravel(), e[:, ::-1].ravel())), shape=(n, n))

        adj = adjacency(f)
        loop = adj.copy()
        loop.data[loop.data != 1.0] = 0.0  # boundary edges only: each boundary vertex's two loop neighbours
        loop.eliminate_zeros()
        loop = loop[bverts]  # edge flips never touch the boundary, so the loops stay as they are
        ldeg = np.maximum(np.asarray(loop.sum(axis=1)).ravel(), 1.0)
        nrm = _newton(v, ids, tubes, blend, cap)
        for k in range(smooth_rounds):
            # Flips before every round but the last (which finds a few dozen flips of 12 000
            # faces), so the last round evens out the triangles of the final connectivity.
            flips = flip_passes > 0 and (k < smooth_rounds - 1 or smooth_rounds == 1)
            if flips:
                f = equalise_valence(v, f, ~interior, flip_passes)
                adj = adjacency(f)
            if k == 0 or flips:
                adj.data[:] = 1.0
                adj_i = adj[ids]
                deg = np.maximum(np.asarray(adj_i.sum(axis=1)).ravel(), 1.0)
            d = (adj_i @ v) / deg[:, None] - v[ids]
            d -= nrm * np.einsum("ij,ij->i", d, nrm)[:, None]
            if ends and len(bverts):
                v[bverts] = 0.5 * (v[bverts] + (loop @ v) / ldeg[:, None])
                v = np.array(snap_boundaries(trimesh.Trimesh(v, f, process=False), ends, bverts).vertices)
            v[ids] += d
            nrm = _newton(v, ids, tubes, blend, cap)
    for _ in range(iterations):
        _newton(v, ids, tubes, blend, cap)
    return trimesh.Trimesh(v, f, process=False)


def _closed_level_set(tubes: Tubes, grid: Grid, config: DecodeConfig) -> trimesh.Trimesh:
    total = tube_field(tubes, grid, config.blend)
    # log turns the sum into a field that is 0 on the surface and grows with distance; the tiny
    # floor keeps empty cells finite. A level a hair off 0 avoids vertices exactly on samples.
    field = -np.log(total + 1e-30)
    try:
        verts, faces, _, _ = marching_cubes(
            field, level=1e-7, spacing=(grid.h,) * 3, gradient_direction="ascent", allow_degenerate=False
        )
    except ValueError as e:  # no sample inside any tube: the grid is too coarse for the sizes
        raise DecodeError(f"the grid ({grid.h:.3g} per cell) misses the tubes ({e}); give larger sizes or a finer --resolution") from e
    # Lewiner marching cubes already shares vertices between cells, so no merging is needed.
    verts = verts + grid.origin
    tri = verts[faces]
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    if signed < 0:  # outward normals: a closed surface encloses a positive volume
        faces = faces[:, ::-1]
    return trimesh.Trimesh(verts, faces, process=False)


def _split_by_plane(v: np.ndarray, f: np.ndarray, side: np.ndarray, d: np.ndarray, region: np.ndarray):
    """Cut the faces in ``region`` where signed distance ``d`` changes sign; keep ``side`` (d > 0).

    No vertex of the region lies on the plane (the caller nudges them off), so every face is
    either kept, dropped, or crossed by the plane on exactly two of its edges. One new vertex is
    made per crossed edge and shared by both faces on it, so the result needs no vertex merging.
    """
    pos = side[f]
    npos = pos.sum(axis=1)
    keep = ~region | (npos == 3)
    cross = region & (npos > 0) & (npos < 3)
    cf = f[cross]
    cp = pos[cross]
    # Rotate each crossed face so its odd vertex (the lone kept or lone dropped one) comes first;
    # rotation keeps the winding.
    odd_is_pos = cp.sum(axis=1) == 1
    odd = np.where(odd_is_pos, np.argmax(cp, axis=1), np.argmin(cp, axis=1))
    r = (odd[:, None] + np.arange(3)) % 3
    cf = np.take_along_axis(cf, r, axis=1)
    a, b, c = cf[:, 0], cf[:, 1], cf[:, 2]
    # New vertices on edges a-b and a-c, one per undirected edge.
    e = np.concatenate([np.stack([a, b], 1), np.stack([a, c], 1)])
    key = np.sort(e, axis=1)
    uk, inv = np.unique(key[:, 0].astype(np.int64) * len(v) + key[:, 1], return_inverse=True)
    inv = inv.ravel()
    i0, i1 = uk // len(v), uk % len(v)
    t = d[i0] / (d[i0] - d[i1])
    newv = v[i0] + (v[i1] - v[i0]) * t[:, None]
    ids = len(v) + inv
    ab, ac = ids[: len(a)], ids[len(a) :]
    tri_pos = odd_is_pos
    # Lone kept vertex: one triangle (a, ab, ac). Lone dropped vertex: quad (ab, b, c, ac).
    t1 = np.stack([a, ab, ac], 1)[tri_pos]
    q = ~tri_pos
    t2 = np.stack([ab[q], b[q], c[q]], 1)
    t3 = np.stack([ab[q], c[q], ac[q]], 1)
    faces = np.vstack([f[keep], t1, t2, t3])
    return np.vstack([v, newv]), faces


def _owner(points: np.ndarray, tubes: Tubes) -> np.ndarray:
    """Index of the tube whose term dominates the field at each point (smallest d / r)."""
    best = np.full(len(points), np.inf)
    owner = np.full(len(points), -1)
    for k in range(len(tubes.edge)):
        p0, p1 = tubes.start[k], tubes.end[k]
        d = p1 - p0
        L = float(np.linalg.norm(d))
        rel = points - p0
        if L > 0:
            u = d / L
            s = np.clip(rel @ u, 0.0, L)
            dist = np.linalg.norm(rel - np.outer(s, u), axis=1)
            r = np.interp(s, tubes.knots[k], tubes.radii[k])
        else:
            dist = np.linalg.norm(rel, axis=1)
            r = tubes.radii[k, 0]
        ratio = dist / r
        better = ratio < best
        best[better] = ratio[better]
        owner[better] = k
    return owner


def cut_open_ends(
    mesh: trimesh.Trimesh, ends: list[OpenEnd], h: float, tubes: Tubes | None = None
) -> trimesh.Trimesh:
    """Remove each open end's prolongation by a local plane cut at the end node.

    Only faces of the prolongation are cut: those near its cylinder and, when ``tubes`` is given,
    made of vertices that belong to the end's own tube (its term dominates the field there), so
    another tube passing close by, or crossing the same plane elsewhere, is left alone. Vertices
    closer than 0.3 h to a cutting plane are first nudged off it so the cut makes no slivers.
    """
    v = np.array(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    for end in ends:
        rel = v - end.center
        along = rel @ end.axis
        radial = np.linalg.norm(rel - np.outer(along, end.axis), axis=1)
        # The prolongation is a cylinder of length EXTENSION x radius plus a round cap.
        reach = (EXTENSION + 1.0) * end.radius + 3 * h
        near = (radial < 1.6 * end.radius + 2 * h) & (along < 2 * h) & (along > -reach)
        if tubes is not None and near.any():
            own = np.flatnonzero(tubes.edge == end.edge)
            ids = np.flatnonzero(near)
            near[ids[~np.isin(_owner(v[ids], tubes), own)]] = False
        close = near & (np.abs(along) < 0.3 * h)
        shift = np.where(along[close] >= 0, 0.3 * h, -0.3 * h) - along[close]
        v[close] += np.outer(shift, end.axis)
        along[close] += shift
        region = near[f].any(axis=1)
        v, f = _split_by_plane(v, f, along > 0, along, region)
        if len(v) > len(along):
            along = np.concatenate([along, np.zeros(len(v) - len(along))])
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return trimesh.Trimesh(v[used], remap[f], process=False)


def snap_boundaries(
    mesh: trimesh.Trimesh, ends: list[OpenEnd], bverts: np.ndarray | None = None
) -> trimesh.Trimesh:
    """Move boundary vertices onto the exact circle (plane and radius) of their open end.

    ``bverts`` passes the boundary vertices when the caller already has them.
    """
    if not ends:
        return mesh
    if bverts is None:
        bverts = boundary_vertices(mesh.faces, len(mesh.vertices))
    if bverts.size == 0:
        return mesh
    v = np.array(mesh.vertices, dtype=np.float64)
    centers = np.array([e.center for e in ends])
    which = np.argmin(np.linalg.norm(v[bverts, None, :] - centers[None], axis=2), axis=1)
    for k, end in enumerate(ends):
        ids = bverts[which == k]
        rel = v[ids] - end.center
        rel -= np.outer(rel @ end.axis, end.axis)
        n = np.linalg.norm(rel, axis=1, keepdims=True)
        v[ids] = end.center + rel / np.maximum(n, 1e-300) * end.radius
    return trimesh.Trimesh(v, mesh.faces, process=False)


def remesh(mesh: trimesh.Trimesh, target: float, iterations: int) -> trimesh.Trimesh:
    """Isotropic remeshing (pymeshlab) to edge length ``target``; the boundary stays in place."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations,
        targetlen=pymeshlab.PureValue(target),
        featuredeg=180.0,  # a smooth tube surface has no creases to keep
        checksurfdist=False,
    )
    m = ms.current_mesh()
    return trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)


def expected_topology(skeleton: Skeleton) -> dict[str, int]:
    return {
        "components": skeleton.components(),
        "boundary_loops": len(open_ends(skeleton)),
        "genus": skeleton.cycle_rank(),
    }


def build_surface(
    skeleton: Skeleton,
    resolution: int | None = None,
    *,
    config: DecodeConfig = DEFAULT_CONFIG,
    check: bool = True,
) -> trimesh.Trimesh:
    """The multi-tube surface of ``skeleton`` (no relaxation): open at open ends, outward normals.

    Parameters
    ----------
    skeleton : Skeleton
        Needs a size > 0 on every node.
    resolution : int, optional
        Grid cells along the longest side of the tubes' bounding box (the skeleton's, padded by
        about 2.5 sizes); the default follows the smallest size (``config.cells_per_radius``
        cells per radius, clamped to ``[min_resolution, max_resolution]``). The default
        remesher keeps marching cubes' vertices (edges of about one cell) and evens out the
        triangles on the exact level set; ``remesher="isotropic"`` remeshes with pymeshlab to
        ``config.edge_factor`` cells instead. For a quick picture, pass
        ``config=DEFAULT_CONFIG.replace(remesh=False)``: the marching-cubes mesh is already
        correct, only less evenly triangulated.
    config : DecodeConfig
        Tolerances and defaults.
    check : bool
        Reject bad skeletons first and verify the result's topology (both raise
        :class:`DecodeError`).
    """
    # 1. Validate, 2. tubes and grid, 3. marching cubes, 4. cut and snap, 5. even out, 6. verify.
    if check:
        check_skeleton(skeleton, config)
    tubes = make_tubes(skeleton)
    mesh = _even_level_set(skeleton, tubes, grid_for(tubes, resolution, config), config)
    if not check:
        return mesh
    want = expected_topology(skeleton)
    wrong = _wrong_topology(mesh, want)
    if wrong and resolution is None and config.refine_factor > 1.0:
        # The default grid is as coarse as the usual skeleton allows (it sets the mesh density);
        # where two tubes come close it can fuse them, so try finer grids.
        for k in range(1, config.refine_retries + 1):
            finer = config.replace(cells_per_radius=config.cells_per_radius * config.refine_factor**k)
            retry = _even_level_set(skeleton, tubes, grid_for(tubes, None, finer), finer)
            if not _wrong_topology(retry, want):
                return retry
    if wrong:
        raise DecodeError(
            f"the built surface has {wrong}; pipes probably touch where the skeleton has no "
            "edge, or the resolution is too coarse for the smallest size", "topology"
        )
    return mesh


def _even_level_set(skeleton: Skeleton, tubes: Tubes, grid: Grid, config: DecodeConfig) -> trimesh.Trimesh:
    """Steps 3-5 of :func:`build_surface` on ``grid``: marching cubes, cuts and snaps, remeshing."""
    mesh = _closed_level_set(tubes, grid, config)
    ends = open_ends(skeleton)
    if ends:
        mesh = cut_open_ends(mesh, ends, grid.h, tubes)
        mesh = snap_boundaries(mesh, ends)
    if config.remesh and config.remesher == "isotropic":
        mesh = remesh(mesh, config.edge_factor * grid.h, config.remesh_iterations)
        mesh = project_to_level_set(mesh, tubes, config.blend)
        mesh = snap_boundaries(mesh, ends)
    elif config.remesh:
        mesh = project_to_level_set(
            # Every smoothing round ends with a Newton step (residual below 1e-5 of the field,
            # about 3e-6 radii), so no further steps are needed.
            mesh, tubes, config.blend, iterations=0, smooth_rounds=config.smooth_rounds, ends=ends,
            flip_passes=config.flip_passes,
        )
    return mesh


def _wrong_topology(mesh: trimesh.Trimesh, want: dict[str, int]) -> str:
    """What differs from the expected topology, in words (empty when nothing does)."""
    got = topology(mesh)
    detail = ", ".join(f"{k} {got[k]} (expected {v})" for k, v in want.items() if got[k] != v)
    if got["nonmanifold_edges"]:
        detail = (detail + ", " if detail else "") + f"{got['nonmanifold_edges']} non-manifold edges"
    return detail
