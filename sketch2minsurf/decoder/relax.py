"""Curvature relaxation: discrete minimal-surface flow with the boundary fixed, held by the skeleton.

Each step is a semi-implicit cotangent mean-curvature-flow step (Desbrun et al. 1999): solve
``(M - dt L) x' = M x`` by conjugate gradients for the free vertices, with ``L`` the cotangent
Laplacian and ``M`` the lumped (barycentric) mass of the current mesh and the boundary vertices as
Dirichlet values. The update keeps only its component along the vertex normals, so vertices do
not slide along the surface, plus a light tangential smoothing that keeps triangles even; a fixed
point is still a surface whose discrete mean curvature vanishes. A step is capped in length,
because a large implicit step can carry a neck vertex across the skeleton axis, where no
projection can repair it, and a vertex whose step would turn a face over, or push it into another
sheet of the surface (the web between tubes at an acute angle), stays where it is for that step.

The skeletal constraint keeps every vertex at least ``alpha x r`` from the nearest tube axis, with
``r`` the tube radius there: a violating vertex is moved radially onto that distance and joins an
active set held fixed until the flow pulls it outwards again. The stop rule reads curvature, not
area: the flow is ``converged`` only when the scale-free mean curvature of the free vertices is
small and the area has stopped changing (or, with vertices on the constraint, when the surface has
stopped moving). Slow creep before a pinch lowers the area by little per step but keeps the
curvature high, so it is never read as convergence. With ``alpha = 0`` the flow watches the
thinnest neck (distance to the axis over the tube radius), faces turning over, and sheets about
to touch, and stops on the first of them, keeping the last good surface: ``pinch``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import trimesh

from ..skeleton import Skeleton
from .checks import boundary_vertices
from .config import DEFAULT_CONFIG, DecodeConfig
from .pipes import Tubes, make_tubes

__all__ = ["RelaxResult", "relax", "cotan_laplacian", "mean_curvature", "axis_distance"]


@dataclass
class RelaxResult:
    mesh: trimesh.Trimesh
    iterations: int
    stopped: str
    constrained_fraction: float
    curvature_initial: float
    curvature_final: float
    neck_ratio: float
    #: Vertex positions after steps 1, 2, 4, 8, ... (same faces as ``mesh``), newest last: a
    #: caller that finds a fault in the final surface can fall back to an earlier one.
    snapshots: list[tuple[int, np.ndarray]] = field(default_factory=list, repr=False)


def cotan_laplacian(v: np.ndarray, f: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Cotangent Laplacian ``L`` (negative semi-definite, (n, n)) and lumped vertex areas (n,)."""
    L, area, _ = _MeshOps(f, len(v)).laplacian(v)
    return L, area


def mean_curvature(v: np.ndarray, f: np.ndarray, free: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Scale-free curvature: area-weighted mean |H| over ``free`` vertices times sqrt(total area).

    Also returns the per-vertex |H|: the normal part of the cotangent formula ``L x / (2 A)``;
    its tangential part measures how uneven the triangles are, not how curved the surface is.
    """
    value, hn, _ = _mean_curvature(_MeshOps(f, len(v)), v, free)
    return value, hn


def _mean_curvature(ops: "_MeshOps", v: np.ndarray, free: np.ndarray | None):
    """:func:`mean_curvature`, plus the operators ``(L, area, normals)`` it computed at ``v``."""
    L, area, nrm = ops_v = ops.laplacian(v)
    hn = np.abs(np.einsum("ij,ij->i", L @ v, nrm)) / (2.0 * np.maximum(area, 1e-300))
    sel = np.ones(len(v), bool) if free is None else free
    total = float(area.sum())
    if not sel.any() or total <= 0:
        return 0.0, hn, ops_v
    value = float((hn[sel] * area[sel]).sum() / area[sel].sum() * np.sqrt(total))
    return value, hn, ops_v


def axis_distance(points: np.ndarray, tubes: Tubes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point: distance to the nearest tube axis, the tube radius there, and the foot.

    "Nearest" is measured relative to the radius (distance / r), so that where a thin tube meets
    a fat one each point is judged against the tube it belongs to.
    """
    return _Constraint(tubes, keep=len(tubes.edge))(np.asarray(points, float))


#: Conjugate-gradient tolerance of each flow step, relative to the step's right-hand side.
CG_RTOL = 1e-2


class _MeshOps:
    """Per-mesh operators whose sparsity never changes during the flow, assembled once.

    The cotangent Laplacian's pattern is fixed by the faces, so each step only recomputes the
    weights and scatters them with ``bincount`` into a prepared CSR layout; this is several times
    faster than building a COO matrix and letting scipy sort and merge duplicates every step.
    """

    def __init__(self, f: np.ndarray, n: int) -> None:
        self.f, self.n = f, n
        ii = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        jj = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
        rows = np.concatenate([ii, jj, ii, jj])
        cols = np.concatenate([jj, ii, ii, jj])
        keys, self.inv = np.unique(rows.astype(np.int64) * n + cols, return_inverse=True)
        self.inv = self.inv.ravel()
        self.indices = (keys % n).astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(keys // n, minlength=n))]).astype(np.int32)
        self.nnz = len(keys)
        self.diag = np.flatnonzero(keys // n == keys % n)  # CSR slots of the diagonal, row order
        fcount = len(f)
        self.incidence = sp.csr_matrix(
            (np.ones(3 * fcount), (f.T.ravel(), np.tile(np.arange(fcount), 3))), shape=(n, fcount)
        )
        off = self.indices != np.repeat(np.arange(n), np.diff(self.indptr))
        self.adjacency = sp.csr_matrix((off.astype(float), self.indices, self.indptr), shape=(n, n))
        self.degree = np.maximum(np.asarray(self.adjacency.sum(axis=1)).ravel(), 1.0)

    def laplacian(self, v: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
        """Cotangent Laplacian, lumped vertex areas and area-weighted vertex normals at ``v``."""
        f = self.f
        p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0
        cr = cross_rows(e1, e2)
        dbl = np.sqrt(np.einsum("ij,ij->i", cr, cr))
        inv = 1.0 / np.maximum(dbl, 1e-300)
        w = 0.5 * np.concatenate(
            [
                -np.einsum("ij,ij->i", e1, e2) * inv,
                -np.einsum("ij,ij->i", e2, e0) * inv,
                -np.einsum("ij,ij->i", e0, e1) * inv,
            ]
        )
        data = np.bincount(self.inv, weights=np.concatenate([w, w, -w, -w]), minlength=self.nnz)
        L = sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))
        area = (self.incidence @ dbl) / 6.0
        # Face normal times twice the area, summed at the vertices: area-weighted normals.
        vn = self.incidence @ cr
        vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        return L, area, vn


class _Constraint:
    """Distance to the skeleton's tube axes, judged against the few nearest tubes only.

    Checking every tube for every vertex at every step dominates the flow's cost on larger
    skeletons. A vertex moves a fraction of a radius per step, so the three tubes nearest to it
    (relative to their radii) are kept as candidates and recomputed only once some vertex has
    moved more than a quarter of the smallest radius since the last time.
    """

    def __init__(self, tubes: Tubes, keep: int = 3) -> None:
        self.tubes = tubes
        self.table = _tube_table(tubes)
        self.keep = min(keep, len(tubes.edge))
        self.slack = 0.25 * float(tubes.radii.min())
        self.cand: np.ndarray | None = None
        self.ref: np.ndarray | None = None

    def _refresh(self, v: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Recompute the candidate tubes of ``v[ids]`` (every vertex by default)."""
        t = self.tubes
        pts = v if ids is None else v[ids]
        ratios = np.empty((len(pts), len(t.edge)))
        for k in range(len(t.edge)):
            d, r, _ = _tube_distance(pts, self.table, k)  # one tube's row, broadcast over the points
            ratios[:, k] = d / r
        if self.keep < len(t.edge):
            cand = np.argpartition(ratios, self.keep - 1, axis=1)[:, : self.keep]
        else:
            cand = np.broadcast_to(np.arange(len(t.edge)), ratios.shape).copy()
        if ids is None:
            self.cand, self.ref = cand, v.copy()
        else:
            self.cand[ids], self.ref[ids] = cand, pts

    def __call__(self, v: np.ndarray, idx: np.ndarray | None = None):
        """Distance to the axis, radius there and foot point, for ``v[idx]`` (all by default)."""
        if self.cand is None or len(v) != len(self.ref):
            self._refresh(v)  # candidates are kept for every vertex, whatever ``idx`` asks
        else:
            # Only the vertices that moved more than the slack since their last refresh.
            moved = np.flatnonzero(np.abs(v - self.ref).max(axis=1) > self.slack)
            if moved.size:
                self._refresh(v, moved)
        pts = v if idx is None else v[idx]
        cand = self.cand if idx is None else self.cand[idx]
        m, c = cand.shape
        # All candidates in one vectorised pass, then the best (smallest d / r) per point.
        d, r, foot = _tube_distance(np.repeat(pts, c, axis=0), self.table, cand.ravel())
        best = np.argmin((d / r).reshape(m, c), axis=1)
        pick = np.arange(m) * c + best
        return d[pick], r[pick], foot[pick]


def _tube_table(tubes: Tubes) -> np.ndarray:
    """Per-tube constants of :func:`_tube_distance`, one row each: p0, u, L, kn1, dkn, r1, dr."""
    p0 = tubes.start
    d = tubes.end - p0
    L = np.sqrt(np.einsum("ij,ij->i", d, d))
    u = d / np.maximum(L, 1e-300)[:, None]
    kn, rr = tubes.knots, tubes.radii
    return np.column_stack(
        [p0, u, L, kn[:, 1], np.maximum(kn[:, 2] - kn[:, 1], 1e-300), rr[:, 1], rr[:, 2] - rr[:, 1]]
    )


def _tube_distance(points: np.ndarray, tubes: Tubes | np.ndarray, k: np.ndarray | int):
    """Distance of ``points[i]`` to the axis of tube ``k[i]``, the radius there and the foot.

    ``tubes`` may also be its :func:`_tube_table`, which saves recomputing the constants. ``k``
    may be one tube's index for every point: its row is then broadcast, not gathered per point.
    """
    tab = (_tube_table(tubes) if isinstance(tubes, Tubes) else tubes)[k]
    p0, u = tab[..., 0:3], np.broadcast_to(tab[..., 3:6], points.shape)
    s = np.clip(np.einsum("ij,ij->i", points - p0, u), 0.0, tab[..., 6])
    foot = p0 + u * s[:, None]
    # The profile is flat over the open-end prolongations and linear in between.
    w = np.clip((s - tab[..., 7]) / tab[..., 8], 0.0, 1.0)
    r = tab[..., 9] + tab[..., 10] * w
    diff = points - foot
    return np.sqrt(np.einsum("ij,ij->i", diff, diff)), r, foot


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k, 3) arrays: the same numbers as ``np.cross``, which spends
    most of its time moving axes around for the general case (several times slower here)."""
    out = np.empty_like(a)
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    np.subtract(a1 * b2, a2 * b1, out=out[:, 0])
    np.subtract(a2 * b0, a0 * b2, out=out[:, 1])
    np.subtract(a0 * b1, a1 * b0, out=out[:, 2])
    return out


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    p0 = v[f[:, 0]]
    fn = cross_rows(v[f[:, 1]] - p0, v[f[:, 2]] - p0)
    return fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)


def _contacts(
    x: np.ndarray, nrm: np.ndarray, gap: np.ndarray, free: np.ndarray, inward: np.ndarray
) -> np.ndarray:
    """Free vertices moving ``inward`` with another sheet closer than ``gap`` behind them.

    "Another sheet" is a nearby vertex whose normal points the opposite way and which lies on
    the inner side of this vertex; vertices of the same sheet have nearly parallel normals. Only
    vertices that move inwards can run into a sheet behind them, so only they are queried.
    """
    from scipy.spatial import cKDTree

    out = np.zeros(len(x), bool)
    ids = np.flatnonzero(free & inward)
    if ids.size == 0:
        return out
    k = min(10, len(x))
    # Unbalanced, uncompacted, larger leaves: faster to build and to query, the same answers.
    tree = cKDTree(x, leafsize=32, balanced_tree=False, compact_nodes=False)
    dist, idx = tree.query(x[ids], k=k, distance_upper_bound=float(gap[ids].max()))
    valid = idx < len(x)
    j = np.where(valid, idx, 0)
    opposed = np.einsum("ij,ikj->ik", nrm[ids], nrm[j]) < -0.5
    behind = np.einsum("ij,ikj->ik", nrm[ids], x[ids, None, :] - x[j]) > 0
    out[ids] = (valid & opposed & behind & (dist < gap[ids, None])).any(axis=1)
    return out


def _block_cg(
    A: sp.csr_matrix, R: np.ndarray, mask: np.ndarray, rtol: float, maxiter: int = 500, precond=None,
    guess: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Solve ``A_mm D = R_m`` by preconditioned conjugate gradients, columns at once.

    ``m`` are the rows in ``mask``: the system is ``A`` restricted to those rows and columns,
    applied by zeroing the other rows instead of slicing the matrix. ``R`` and the returned ``D``
    are full-length, zero outside ``mask``. The three coordinates are independent systems with
    one matrix; iterating them together makes each step one sparse-times-dense product. The
    iteration stops once every column's residual is below ``rtol`` times the norm of ``R``;
    ``guess`` (full-length) is the starting point, zero by default.
    ``precond`` maps a residual to an approximate solution (any symmetric positive definite
    approximation of ``A``'s inverse); Jacobi by default. Returns ``D`` and the iterations used.
    """
    m = mask[:, None].astype(float)
    if precond is None:
        dinv = m / A.diagonal()[:, None]

        def apply(r):
            return r * dinv
    else:

        def apply(r):
            return precond(r) * m

    R = R * m
    stop = (rtol * np.linalg.norm(R, axis=0)) ** 2
    if guess is None:
        D = np.zeros_like(R)
    else:
        D = guess * m
        R = R - (A @ D) * m
    Z = apply(R)
    P = Z.copy()
    rz = np.einsum("ij,ij->j", R, Z)
    it = 0
    for it in range(maxiter):
        if (np.einsum("ij,ij->j", R, R) <= stop).all():
            break
        AP = (A @ P) * m
        pap = np.einsum("ij,ij->j", P, AP)
        a = rz / np.where(pap > 0, pap, 1.0)
        D += P * a
        R -= AP * a
        Z = apply(R)
        rz_new = np.einsum("ij,ij->j", R, Z)
        P = Z + P * (rz_new / np.where(rz > 0, rz, 1.0))
        rz = rz_new
    return D, it


def relax(
    mesh: trimesh.Trimesh,
    skeleton: Skeleton,
    alpha: float | None = None,
    config: DecodeConfig = DEFAULT_CONFIG,
    progress: bool = False,
) -> RelaxResult:
    """Relax ``mesh`` (built from ``skeleton``) towards a minimal surface; boundary fixed.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The multi-tube surface, outward normals; its boundary vertices stay where they are.
    skeleton : Skeleton
        The skeleton it was built from (the constraint's axes and radii).
    alpha : float, optional
        Constraint factor in [0, 1); 0 makes the flow free and turns on pinch detection.
        Default ``config.alpha``.
    """
    alpha = config.alpha if alpha is None else alpha
    if alpha < 0 or alpha >= 1:
        raise ValueError(f"alpha must be in [0, 1), got {alpha}")
    v = np.array(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    n = len(v)
    ops = _MeshOps(f, n)
    near = _Constraint(make_tubes(skeleton, extension=0.0))
    s_min = float(np.nanmin(skeleton.sizes))
    dt = config.time_step * s_min**2 * 50.0
    max_step = 0.2 * s_min

    boundary = np.zeros(n, bool)
    boundary[boundary_vertices(f, n)] = True
    free = ~boundary

    h0, _, first = _mean_curvature(ops, v, free)  # its operators are those of the first step: reused below
    area_prev = None
    last_step = np.inf
    stopped = "max_iterations"
    # Active set of the constraint: vertices resting on it are held like the boundary during a
    # solve, and let go once the flow would pull them outwards, away from the axis.
    active = np.zeros(n, bool)
    contact = np.zeros(n, bool)  # vertices ever held apart from another sheet
    snapshots: list[tuple[int, np.ndarray]] = []
    fadj = np.asarray(mesh.face_adjacency)
    steps = 0
    bar = None
    if progress:
        from sketch2minsurf.progress import progress

        bar = progress(total=config.max_iterations, desc="relax", leave=False)
    neck = float("inf")
    move = None
    fn_next = None  # face normals of ``v`` when the last step already computed them
    for _ in range(config.max_iterations + 1):
        L, area, nrm = first if first is not None else ops.laplacian(v)
        first = None
        Lv = L @ v
        # 1. Stop rule, read at the current surface: low curvature on the loose part and a
        # stalled area; or, with vertices on the constraint, a surface that no longer moves.
        area_now = float(area.sum())
        if area_prev is not None:
            change = abs(area_prev - area_now) / max(area_now, 1e-300)
            loose = free & ~active
            hval = 0.0
            if loose.any():
                hn = np.abs(np.einsum("ij,ij->i", Lv, nrm)) / (2.0 * np.maximum(area, 1e-300))
                hval = float((hn[loose] * area[loose]).sum() / area[loose].sum() * np.sqrt(area_now))
            if hval < config.converge_tol and change < 1e-4:
                stopped = "converged"
                break
            if active.any() and change < config.stall_tol and last_step < config.settle_step * s_min:
                stopped = "converged"
                break
        if steps == config.max_iterations:
            break
        area_prev = area_now
        # 2. Release active vertices whose curvature pull points away from the axis.
        if active.any():
            ids = np.flatnonzero(active)
            _, _, foot = near(v, ids)
            active[ids[np.einsum("ij,ij->i", Lv[ids], v[ids] - foot) > 0]] = False
        held = boundary | active
        fi = np.flatnonzero(~held)
        if fi.size == 0:
            stopped = "converged"
            break
        # 3. Semi-implicit step on the moving vertices, held vertices as Dirichlet values.
        data = -dt * L.data
        data[ops.diag] += area
        A = sp.csr_matrix((data, L.indices, L.indptr), shape=L.shape)
        # Solved for the move D = x' - x: (M - dt L) D = dt L x on the moving rows (held
        # vertices do not move, so they add nothing). The right-hand side vanishes with the
        # curvature, so a tolerance relative to it loses nothing near the fixed point.
        # The system is symmetric positive definite and well conditioned at this step size, so
        # Jacobi-preconditioned conjugate gradients beat a fresh sparse factorisation every step.
        # The previous step's move is the starting guess: the flow changes slowly.
        move, _ = _block_cg(A, dt * Lv, ~held, rtol=CG_RTOL, guess=move)
        new = v[fi] + move[fi]
        # 4. Keep the normal part of the move, each vertex's step capped in length.
        step = np.clip(np.einsum("ij,ij->i", new - v[fi], nrm[fi]), -max_step, max_step)
        v_prev = v
        cand = v.copy()
        cand[fi] += nrm[fi] * step[:, None]
        # Tangential smoothing towards the neighbours' centroid keeps triangles even where the
        # constraint squeezes the surface (a flare next to a fixed ring would fold otherwise).
        if config.tangential > 0:
            dlt = (ops.adjacency @ cand) / ops.degree[:, None] - cand
            dlt -= nrm * np.einsum("ij,ij->i", dlt, nrm)[:, None]
            cand[free] += config.tangential * dlt[free]
        # 5. Contact: where two sheets of the surface close in on each other (the web that the
        # smooth union leaves between tubes at an acute angle), the flow would push them through
        # each other, which no distance to the axes can see. Vertices with another sheet closer
        # than alpha r (pinch_ratio r in a free flow) behind them keep their place this step.
        d, r, foot = near(cand)
        gap = (alpha if alpha > 0 else config.pinch_ratio) * r
        inward = np.zeros(n, bool)
        inward[fi[step < 0]] = True
        touching = _contacts(cand, nrm, gap, free, inward)
        if alpha == 0 and touching.any():
            stopped = "pinch"  # two sheets about to meet: the surface would change topology
            break
        if touching.any():
            cand[touching] = v[touching]
            tid = np.flatnonzero(touching)
            d[tid], r[tid], foot[tid] = near(cand, tid)
        # 6. Skeletal constraint: vertices pushed below it go onto it and join the active set.
        if alpha > 0:
            low = free & ~touching & (d < alpha * r * (1 - 1e-9))
            if low.any():
                dirn = cand[low] - foot[low]
                nr = np.linalg.norm(dirn, axis=1, keepdims=True)
                cand[low] = foot[low] + dirn / np.maximum(nr, 1e-300) * (alpha * r[low])[:, None]
            active |= low
            contact |= touching
            # 7. No folds: where the step turns a face over (a tight fillet moving fast along
            # diverging normals), its vertices keep their place this step; repeat until clean.
            # A crease sharpening past 110 degrees between neighbouring faces counts as a fold too,
            # since a face can also turn over gradually, a little each step.
            if fn_next is None:
                fn_old = _face_normals(v, f)
                crease_old = np.einsum("ij,ij->i", fn_old[fadj[:, 0]], fn_old[fadj[:, 1]])
            else:
                fn_old, crease_old = fn_next
            fn_next = None
            for _ in range(6):
                fn_new = _face_normals(cand, f)
                turned = np.einsum("ij,ij->i", fn_new, fn_old) < 0.2
                crease = np.einsum("ij,ij->i", fn_new[fadj[:, 0]], fn_new[fadj[:, 1]])
                sharp = fadj[(crease < -0.35) & (crease < crease_old)].ravel()
                if not turned.any() and sharp.size == 0:
                    fn_next = fn_new, crease  # what the next step reads of the surface it starts from
                    break
                back = np.zeros(n, bool)
                back[f[turned].ravel()] = True
                back[f[sharp].ravel()] = True
                cand[back] = v[back]
            v = cand
        else:
            # 8. Free flow: pinch watch on the thinnest neck and on faces turned over.
            cand_neck = float((d[free] / r[free]).min()) if free.any() else float("inf")
            flipped = (np.einsum("ij,ij->i", _face_normals(cand, f), _face_normals(v, f)) < 0).any()
            if cand_neck < config.pinch_ratio or flipped:
                stopped = "pinch"  # keep the last surface before the neck gets too thin
                break
            v, neck = cand, cand_neck
        # The normal move actually taken: held, frozen and re-projected vertices count as
        # what they did, not what the solve asked of them.
        last_step = float(np.abs(np.einsum("ij,ij->i", v - v_prev, nrm)).max()) if n else 0.0
        steps += 1
        if steps & (steps - 1) == 0:  # a power of two
            snapshots.append((steps, v.copy()))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    out = trimesh.Trimesh(v, f, process=False)
    h1, _, (_, area, _) = _mean_curvature(ops, v, free)  # area at the final surface, for the constrained fraction
    d, r, _ = near(v)
    if alpha > 0:
        neck = float((d[free] / r[free]).min()) if free.any() else float("inf")
    # Constrained fraction: share of the area (lumped vertex areas) resting on the constraint.
    cf = 0.0
    if alpha > 0:
        on = free & ((d <= alpha * r * (1 + 1e-6)) | contact)
        cf = float(area[on].sum() / area.sum())
    return RelaxResult(out, steps, stopped, cf, h0, h1, neck, snapshots)
