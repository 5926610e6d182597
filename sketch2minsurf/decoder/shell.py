"""Thickening: the open relaxed surface as a closed, watertight shell for fabrication.

The fast path offsets every vertex by half the thickness along its normal, both ways, and stitches
the two layers along each boundary loop with a strip of quads (two triangles each), so an open end
becomes a flat annulus. A closed surface gives two nested closed layers, the inner one reversed.
The result must pass trimesh's ``is_watertight`` and ``is_volume`` and have no self-intersection by
pymeshlab's count; where it does not (an offset larger than a local curvature radius folds), the
volumetric path takes over: the unsigned distance to the surface is sampled on a narrow band of a
grid and the shell is the marching-cubes level set at half the thickness. That shell is watertight
by construction but rounds its open ends, and on a coarse grid it can come out somewhat thicker;
the report records which path was taken and the thickness actually used.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import trimesh

from .checks import self_intersecting_faces

__all__ = ["thicken", "offset_shell", "volumetric_shell"]


def _boundary_edges_oriented(faces: np.ndarray) -> np.ndarray:
    """Directed boundary edges (in their face's winding order)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, axis=1).astype(np.int64)
    n = int(key.max()) + 1 if len(key) else 1
    # Integer keys: a 1-d unique is several times faster than numpy's row-wise unique.
    _, inv, counts = np.unique(key[:, 0] * n + key[:, 1], return_inverse=True, return_counts=True)
    return e[counts[inv.ravel()] == 1]


def smoothed_normals(surface: trimesh.Trimesh, rounds: int) -> np.ndarray:
    """Vertex normals averaged over the one-ring ``rounds`` times, then renormalised.

    Where the surface creases (a relaxed surface resting on the constraint can), plain vertex
    normals of neighbouring vertices diverge sharply and the inner offset folds over itself;
    averaged normals turn more slowly and keep the offset layer clean.
    """
    import scipy.sparse as sp

    nrm = np.asarray(surface.vertex_normals, float)
    if rounds <= 0:
        return nrm
    e = surface.edges_unique
    n = len(nrm)
    adj = sp.coo_matrix((np.ones(2 * len(e)), (e.ravel(), e[:, ::-1].ravel())), shape=(n, n)).tocsr()
    adj = adj + sp.identity(n, format="csr")
    for _ in range(rounds):
        nrm = adj @ nrm
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return nrm


def offset_shell(
    surface: trimesh.Trimesh, thickness: float, smooth: int = 0, outward: float = 0.5
) -> trimesh.Trimesh:
    """Two offset layers along the vertex normals, ``thickness`` apart, stitched at the boundary.

    ``smooth`` rounds of one-ring averaging are applied to the normals first (0: plain normals).
    ``outward`` is the share of the thickness on the normals' side: 0.5 puts the surface in the
    middle of the shell, 1.0 makes the surface itself the inner layer, 0.0 the outer one.
    """
    v = np.asarray(surface.vertices, float)
    f = np.asarray(surface.faces)
    n = len(v)
    nrm = smoothed_normals(surface, smooth)
    outer = v + outward * thickness * nrm
    inner = v - (1.0 - outward) * thickness * nrm
    faces = [f, f[:, ::-1] + n]
    be = _boundary_edges_oriented(f)
    if len(be):
        a, b = be[:, 0], be[:, 1]
        # The outer layer runs a->b along this edge, so the wall runs b->a on the outside.
        faces.append(np.column_stack([b, a, a + n]))
        faces.append(np.column_stack([b, a + n, b + n]))
    # Every vertex is distinct by construction (two layers apart by the thickness), so trimesh's
    # vertex merge would find nothing to merge; skipping it saves its hashing.
    return trimesh.Trimesh(np.vstack([outer, inner]), np.vstack(faces), process=False)


def volumetric_shell(
    surface: trimesh.Trimesh, thickness: float, max_cells: int = 200
) -> tuple[trimesh.Trimesh, float]:
    """Level set ``dist(x, surface) = t / 2`` on a narrow-band grid; returns (shell, thickness).

    The grid has at least 2.5 cells across the thickness unless that would exceed ``max_cells``
    along the longest side, in which case the thickness grows to fit the grid.
    """
    from scipy.ndimage import binary_dilation
    from scipy.spatial import cKDTree
    from skimage.measure import marching_cubes

    lo, hi = surface.bounds
    extent = float((hi - lo).max())
    h = thickness / 2.5
    if extent / h > max_cells:
        h = extent / max_cells
        thickness = 2.5 * h
    half = 0.5 * thickness
    origin = lo - half - 3 * h
    shape = tuple(int(math.ceil((hi[k] - lo[k] + 2 * half) / h)) + 7 for k in range(3))
    # Dense surface samples (spacing well under a cell) stand in for the exact distance.
    sv, _ = trimesh.remesh.subdivide_to_size(surface.vertices, surface.faces, max_edge=0.5 * h)
    pts = np.asarray(sv)
    occ = np.zeros(shape, bool)
    idx = np.clip(np.floor((pts - origin) / h).astype(int), 0, np.array(shape) - 1)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    band = binary_dilation(occ, iterations=int(math.ceil(half / h)) + 2)
    field = np.full(shape, 4.0 * half, dtype=np.float32)
    cells = np.argwhere(band)
    # Farther than the fill value (4 half-thicknesses) a distance never meets the level set: the
    # thickness is 2.5 cells, so a grid edge that crosses it joins a value under 1.25 cells to
    # one under 2.25 (the sampled distance moves at most a cell per cell), far below the fill of
    # 5 cells. The bounded query returns the same field up to that fill, and so the same shell.
    tree = cKDTree(pts, leafsize=32, balanced_tree=False, compact_nodes=False)
    d, _ = tree.query(origin + cells * h, k=1, distance_upper_bound=4.0 * half)
    field[cells[:, 0], cells[:, 1], cells[:, 2]] = np.minimum(d, 4.0 * half)
    verts, faces, _, _ = marching_cubes(field, level=half, spacing=(h,) * 3, gradient_direction="ascent")
    shell = trimesh.Trimesh(verts + origin, faces, process=True)
    if shell.volume < 0:
        shell.invert()
    return shell, float(thickness)


def thicken(surface: trimesh.Trimesh, thickness: float) -> tuple[trimesh.Trimesh, dict[str, Any]]:
    """The watertight shell of ``surface``: the offset if it passes its checks, else volumetric.

    The offset is tried with normals averaged over 2 rings, then over 10, with the surface in
    the middle of the shell, and then with the whole thickness on the outer side (the surface
    itself as the inner layer, normals over 2 rings); the first that is a closed volume
    without self-intersections is kept. (Plain vertex normals made an offset that cut through
    itself for 4 of 8 relaxed 16-node surfaces, next to the open ends and in tight saddles;
    two rounds of averaging made a clean one for all 8, and tilt the offset direction by a
    fraction of a degree on a smooth surface. Where the relaxed surface rests on the skeletal
    constraint it can ridge where two tubes' constraints meet, and an inner layer offset
    across a sharp ridge folds, whatever the smoothing; the one-sided offset only moves
    outwards there, where the layer spreads, and needs no volumetric shell, which takes 10 to
    50 times as long.) The returned dict holds the method, the thickness used, the share of it
    outside the surface and the self-intersection count of the shell.
    """
    if not thickness > 0:
        raise ValueError(f"thickness must be > 0, got {thickness}")
    reasons = []
    for rounds, outward in ((2, 0.5), (10, 0.5), (2, 1.0)):
        shell = offset_shell(surface, thickness, smooth=rounds, outward=outward)
        what = f"offset ({rounds} normal smoothing rounds, {outward:g} outward)"
        if not (shell.is_watertight and shell.is_volume):
            reasons.append(f"{what} not a closed volume")
            continue
        bad = self_intersecting_faces(shell)
        if bad == 0:
            info = {"method": "offset", "thickness": float(thickness), "normal_smoothing": rounds, "outward": outward}
            if reasons:
                info["fallback_reason"] = "; ".join(reasons)
            return shell, {**info, "self_intersecting_faces": 0}
        reasons.append(f"{what} had {bad} self-intersecting faces")
    shell, used = volumetric_shell(surface, thickness)
    info = {"method": "volumetric", "thickness": used, "fallback_reason": "; ".join(reasons)}
    return shell, {**info, "self_intersecting_faces": self_intersecting_faces(shell)}
