"""Curvature relaxation: discrete minimal-surface flow with the boundary fixed, held by the skeleton.

Each step is a semi-implicit cotangent mean-curvature-flow step (Desbrun et al. 1999): solve
``(M - dt L) x' = M x`` for the free vertices with ``L`` the cotangent Laplacian and ``M`` the
lumped (barycentric) mass of the current mesh, boundary vertices held as Dirichlet values. The
update is projected on the vertex normals, so vertices do not slide along the surface and the
triangles stay as well shaped as the remesher left them; a fixed point is still a surface whose
discrete mean curvature vanishes. A step is also capped in length, because a large implicit step
can carry a neck vertex across the skeleton axis, where no projection can repair it.

The skeletal constraint keeps every vertex at least ``alpha x r`` from the nearest tube axis, with
``r`` the tube radius there: a violating vertex is moved radially onto that distance. The stop rule
reads curvature, not area: the flow is ``converged`` only when the scale-free mean curvature of the
free vertices is small and the area has stopped changing. Slow creep before a pinch lowers the area
by little per step but keeps the curvature high, so it is never read as convergence. With
``alpha = 0`` the flow watches the thinnest neck (distance to the axis over the tube radius) and
stops, keeping the last good surface, once it falls below ``config.pinch_ratio``: ``pinch``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import trimesh

from ..skeleton import Skeleton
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


def cotan_laplacian(v: np.ndarray, f: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Cotangent Laplacian ``L`` (negative semi-definite, (n, n)) and lumped vertex areas (n,)."""
    n = len(v)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0  # edge opposite each corner
    cr = np.cross(e1, e2)
    dbl = np.linalg.norm(cr, axis=1)  # twice the triangle area
    dbl_safe = np.maximum(dbl, 1e-300)
    # cot of the angle at corner i = dot(adjacent edges) / |cross|
    cot0 = -np.einsum("ij,ij->i", e1, e2) / dbl_safe
    cot1 = -np.einsum("ij,ij->i", e2, e0) / dbl_safe
    cot2 = -np.einsum("ij,ij->i", e0, e1) / dbl_safe
    ii = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    jj = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    w = 0.5 * np.concatenate([cot0, cot1, cot2])
    W = sp.coo_matrix((w, (ii, jj)), shape=(n, n))
    W = (W + W.T).tocsr()
    L = W - sp.diags(np.asarray(W.sum(axis=1)).ravel())
    area = np.bincount(f.ravel(), weights=np.repeat(dbl / 6.0, 3), minlength=n)
    return L.tocsr(), area


def mean_curvature(v: np.ndarray, f: np.ndarray, free: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Scale-free curvature: area-weighted mean |H| over ``free`` vertices times sqrt(total area).

    Also returns the per-vertex |H| (the normal part of the cotangent formula ``L x / (2 A)``).
    """
    L, area = cotan_laplacian(v, f)
    # Normal part of the curvature vector only: its tangential part measures how uneven the
    # triangles are, not how curved the surface is.
    hn = np.abs(np.einsum("ij,ij->i", L @ v, _vertex_normals(v, f))) / (2.0 * np.maximum(area, 1e-300))
    sel = np.ones(len(v), bool) if free is None else free
    total = float(area.sum())
    if not sel.any() or total <= 0:
        return 0.0, hn
    value = float((hn[sel] * area[sel]).sum() / area[sel].sum() * np.sqrt(total))
    return value, hn


def axis_distance(points: np.ndarray, tubes: Tubes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point: distance to the nearest tube axis, the tube radius there, and the foot.

    "Nearest" is measured relative to the radius (distance / r), so that where a thin tube meets
    a fat one each point is judged against the tube it belongs to.
    """
    best_ratio = np.full(len(points), np.inf)
    best_d = np.zeros(len(points))
    best_r = np.ones(len(points))
    best_foot = np.zeros_like(points)
    for k in range(len(tubes.edge)):
        p0, p1 = tubes.start[k], tubes.end[k]
        d = p1 - p0
        L = float(np.linalg.norm(d))
        rel = points - p0
        if L > 0:
            u = d / L
            s = np.clip(rel @ u, 0.0, L)
            foot = p0 + np.outer(s, u)
            r = np.interp(s, tubes.knots[k], tubes.radii[k])
        else:
            foot = np.broadcast_to(p0, points.shape)
            r = np.full(len(points), tubes.radii[k, 0])
        dist = np.linalg.norm(points - foot, axis=1)
        ratio = dist / r
        better = ratio < best_ratio
        best_ratio[better] = ratio[better]
        best_d[better] = dist[better]
        best_r[better] = r[better]
        best_foot[better] = foot[better]
    return best_d, best_r, best_foot


def _project(v: np.ndarray, free: np.ndarray, tubes: Tubes, alpha: float) -> np.ndarray:
    """Move free vertices closer than ``alpha r`` to an axis out onto that distance; mask of moved."""
    d, r, foot = axis_distance(v, tubes)
    low = free & (d < alpha * r * (1 - 1e-9))
    if low.any():
        dirn = v[low] - foot[low]
        nrm = np.linalg.norm(dirn, axis=1, keepdims=True)
        v[low] = foot[low] + dirn / np.maximum(nrm, 1e-300) * (alpha * r[low])[:, None]
    return low


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # area-weighted
    vn = np.zeros_like(v)
    for c in range(3):
        np.add.at(vn, f[:, c], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)


def relax(
    mesh: trimesh.Trimesh,
    skeleton: Skeleton,
    alpha: float = 0.6,
    config: DecodeConfig = DEFAULT_CONFIG,
    progress: bool = False,
) -> RelaxResult:
    """Relax ``mesh`` (built from ``skeleton``) towards a minimal surface; boundary fixed."""
    if alpha < 0 or alpha >= 1:
        raise ValueError(f"alpha must be in [0, 1), got {alpha}")
    v = np.array(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    n = len(v)
    tubes = make_tubes(skeleton, extension=0.0)
    s_min = float(np.nanmin(skeleton.sizes))
    dt = config.time_step * s_min**2 * 50.0
    max_step = 0.2 * s_min

    uniq, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    boundary = np.zeros(n, bool)
    boundary[np.unique(uniq[counts == 1])] = True
    free = ~boundary
    ee = mesh.edges_unique
    adj = sp.coo_matrix((np.ones(2 * len(ee)), (ee.ravel(), ee[:, ::-1].ravel())), shape=(n, n)).tocsr()
    deg = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)

    h0, _ = mean_curvature(v, f, free)
    area_prev = float(trimesh.triangles.area(v[f]).sum())
    stopped = "max_iterations"
    # Active set of the constraint: vertices resting on it are held like the boundary during a
    # solve, and let go once the flow would pull them outwards, away from the axis.
    active = np.zeros(n, bool)
    it = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.max_iterations, desc="relax", leave=False)
    neck = float("inf")
    for it in range(1, config.max_iterations + 1):
        L, area = cotan_laplacian(v, f)
        nrm = _vertex_normals(v, f)
        # 1. Release active vertices whose curvature pull points away from the axis.
        if active.any():
            _, _, foot = axis_distance(v[active], tubes)
            pull = (L @ v)[active]
            ids = np.flatnonzero(active)
            active[ids[np.einsum("ij,ij->i", pull, v[active] - foot) > 0]] = False
        held = boundary | active
        fi = np.flatnonzero(~held)
        if fi.size == 0:
            stopped = "converged"
            break
        # 2. Semi-implicit step on the moving vertices, held vertices as Dirichlet values.
        A = (sp.diags(area) - dt * L).tocsr()
        Aff = A[fi][:, fi]
        rhs = area[fi, None] * v[fi] + dt * (L[fi][:, held] @ v[held])
        solve = spla.factorized(Aff.tocsc())
        new = np.column_stack([solve(rhs[:, c]) for c in range(3)])
        # 3. Keep the normal part of the move, each vertex's step capped in length.
        step = np.clip(np.einsum("ij,ij->i", new - v[fi], nrm[fi]), -max_step, max_step)
        cand = v.copy()
        cand[fi] += nrm[fi] * step[:, None]
        # Tangential smoothing towards the neighbours' centroid keeps triangles even where the
        # constraint squeezes the surface (a flare next to a fixed ring would fold otherwise).
        if config.tangential > 0:
            cen = (adj @ cand) / deg[:, None]
            dlt = cen[~boundary] - cand[~boundary]
            nb = nrm[~boundary]
            cand[~boundary] += config.tangential * (dlt - nb * np.einsum("ij,ij->i", dlt, nb)[:, None])
        # 4. Skeletal constraint: vertices pushed below it go onto it and join the active set.
        if alpha > 0:
            active |= _project(cand, free, tubes, alpha)
        # 5. Pinch watch: thinnest neck, and faces turned over by the step.
        d, r, _ = axis_distance(cand[free], tubes)
        cand_neck = float((d / r).min()) if free.any() else float("inf")
        flipped = (np.einsum("ij,ij->i", _face_normals(cand, f), _face_normals(v, f)) < 0).any()
        if alpha == 0 and (cand_neck < config.pinch_ratio or flipped):
            stopped = "pinch"  # keep the last surface before the neck gets too thin
            break
        v, neck = cand, cand_neck
        # 6. Stop rule: low curvature on the loose part and a stalled area.
        area_now = float(area.sum())
        loose = free & ~active
        hval, _ = mean_curvature(v, f, loose) if loose.any() else (0.0, None)
        change = abs(area_prev - area_now) / max(area_now, 1e-300)
        area_prev = area_now
        if bar is not None:
            bar.update(1)
        if hval < config.converge_tol and change < config.stall_tol * 100:
            stopped = "converged"
            break
        if active.any() and change < config.stall_tol and np.abs(step).max() < 1e-4 * s_min:
            stopped = "converged"
            break
    if bar is not None:
        bar.close()
    out = trimesh.Trimesh(v, f, process=False)
    h1, _ = mean_curvature(v, f, free)
    # Constrained fraction: share of the area (by lumped vertex area) resting on the constraint.
    cf = 0.0
    if alpha > 0:
        d, r, _ = axis_distance(v, tubes)
        on = free & (d <= alpha * r * (1 + 1e-6))
        _, area = cotan_laplacian(v, f)
        cf = float(area[on].sum() / area.sum())
    return RelaxResult(out, it, stopped, cf, h0, h1, neck)
