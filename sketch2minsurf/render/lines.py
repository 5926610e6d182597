"""Visible feature lines of a camera-frame mesh, as polylines in pixel coordinates.

Three kinds of line make a drawing of a minimal surface read: **silhouettes** (where the surface
turns away from the viewer), **open boundaries** (the rims at open ends) and **creases** (sharp
folds; rare on a smooth surface, but a coarse mesh or a merge junction can have them).

Silhouettes are the zero set of ``n . v`` interpolated across each face from the vertex normals
(v = +z for the orthographic camera), which gives smooth curves instead of the zig-zag of mesh
edges between front and back faces. Hidden lines are removed against the rasterised depth image:
a segment is kept when its midpoint is no deeper than the nearest surface in the 3 x 3 pixels
around it, within ``depth_eps``. Segments are then chained into polylines by their shared end
points, so that the sketch styles can treat each polyline as one pen stroke.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from ..frames import camera_to_pixel

__all__ = ["feature_segments", "visible", "chain", "visible_strokes"]


def _edge_key(a: np.ndarray, b: np.ndarray, nv: int) -> np.ndarray:
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return lo.astype(np.int64) * nv + hi


def feature_segments(
    vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, crease_deg: float = 50.0
) -> tuple[np.ndarray, np.ndarray]:
    """All candidate line segments, visible or not.

    Returns
    -------
    segs : (k, 2, 3) float
        Segment end points in the camera frame.
    keys : (k, 2) int
        An id per end point, shared by segments that meet there (for chaining).
    """
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    nv = len(v)
    out_s, out_k = [], []
    # 1. Silhouettes: per face, the segment where g = n.z changes sign along two of its edges.
    g = np.asarray(normals, float)[:, 2]
    gf = g[f]
    pos = gf > 0
    cross = pos.any(axis=1) & ~pos.all(axis=1)
    if cross.any():
        fc, gc = f[cross], gf[cross]
        pts, keys = [], []
        for e0, e1 in ((0, 1), (1, 2), (2, 0)):
            a, b = fc[:, e0], fc[:, e1]
            ga, gb = gc[:, e0], gc[:, e1]
            has = (ga > 0) != (gb > 0)
            t = np.where(has, ga / np.where(has, ga - gb, 1.0), 0.0)[:, None]
            pts.append((v[a] * (1 - t) + v[b] * t, has))
            # Shifted by nv so silhouette ids (one per mesh edge) never collide with vertex ids.
            keys.append(_edge_key(a, b, nv) + nv)
        P = np.stack([p for p, _ in pts], axis=1)  # (k, 3, 3)
        H = np.stack([h for _, h in pts], axis=1)  # (k, 3)
        K = np.stack(keys, axis=1)
        two = H.sum(axis=1) == 2
        P, H, K = P[two], H[two], K[two]
        order = np.argsort(~H, axis=1, kind="stable")[:, :2]
        r = np.arange(len(P))[:, None]
        out_s.append(P[r, order])
        out_k.append(K[r, order])
    # 2. Open boundaries: edges used by one face only.
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    ek = _edge_key(e[:, 0], e[:, 1], nv)
    uniq, inv, counts = np.unique(ek, return_inverse=True, return_counts=True)
    once = counts[inv] == 1
    be = e[once]
    if len(be):
        out_s.append(v[be])
        out_k.append(be.astype(np.int64))
    # 3. Creases: interior edges whose two faces fold by more than crease_deg.
    twice = np.flatnonzero(counts == 2)
    if len(twice) and crease_deg < 180:
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        face_of = np.tile(np.arange(len(f)), 3)
        sel = np.isin(inv, twice)
        order = np.argsort(inv[sel], kind="stable")
        fe = face_of[sel][order].reshape(-1, 2)
        ee = e[sel][order][::2]
        cosang = np.einsum("ij,ij->i", fn[fe[:, 0]], fn[fe[:, 1]])
        sharp = cosang < np.cos(np.radians(crease_deg))
        if sharp.any():
            out_s.append(v[ee[sharp]])
            out_k.append(ee[sharp].astype(np.int64))
    if not out_s:
        return np.zeros((0, 2, 3)), np.zeros((0, 2), np.int64)
    return np.concatenate(out_s), np.concatenate(out_k)


def visible(segs: np.ndarray, depth: np.ndarray, depth_eps: float) -> np.ndarray:
    """(k,) bool: segments whose midpoint is not hidden behind the surface in ``depth``.

    A point is visible when at least one of the 3 x 3 pixels around it shows nothing nearer
    than the point itself (within ``depth_eps``): background, the point's own surface, or a
    surface behind it. Looking at the neighbourhood, not the one pixel, matters for silhouettes:
    they lie where the surface turns away, so the pixel on one side is always the surface
    rising steeply towards the viewer and the pixel on the other side is what lies beyond.
    """
    h, w = depth.shape
    mid = segs.mean(axis=1)
    col, row = camera_to_pixel(mid[:, 0], mid[:, 1], w, h)
    c = np.clip(np.rint(col).astype(int), 0, w - 1)
    r = np.clip(np.rint(row).astype(int), 0, h - 1)
    lowest = np.full(len(mid), np.inf)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            lowest = np.minimum(lowest, depth[np.clip(r + dr, 0, h - 1), np.clip(c + dc, 0, w - 1)])
    return lowest <= mid[:, 2] + depth_eps


def chain(keys: np.ndarray) -> list[np.ndarray]:
    """Group segments into chains: lists of end-point ids, each chain a walk through segments."""
    adj: dict[int, list[int]] = defaultdict(list)
    for s, (a, b) in enumerate(keys.tolist()):
        adj[a].append(s)
        adj[b].append(s)
    used = np.zeros(len(keys), bool)
    chains: list[list[int]] = []

    def walk(start: int, s: int) -> list[int]:
        path = [start]
        cur = start
        while True:
            used[s] = True
            a, b = keys[s]
            nxt = int(b if a == cur else a)
            path.append(nxt)
            cur = nxt
            cand = [t for t in adj[cur] if not used[t]]
            if len(adj[cur]) != 2 or not cand:
                return path
            s = cand[0]

    # Open chains start at ends and junctions; what is left are closed loops.
    for node, segs in adj.items():
        if len(segs) != 2:
            for s in segs:
                if not used[s]:
                    chains.append(walk(node, s))
    for s in range(len(keys)):
        if not used[s]:
            chains.append(walk(int(keys[s][0]), s))
    return [np.array(c) for c in chains]


def visible_strokes(
    vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, depth: np.ndarray,
    depth_eps: float = 0.02, crease_deg: float = 50.0,
) -> list[np.ndarray]:
    """Visible feature lines as polylines of (col, row) pixel coordinates, ``(k_i, 2)`` each."""
    segs, keys = feature_segments(vertices, faces, normals, crease_deg)
    if not len(segs):
        return []
    vis = visible(segs, depth, depth_eps)
    segs, keys = segs[vis], keys[vis]
    if not len(segs):
        return []
    # Coordinates per end-point id (the same id always names the same point).
    flat_k = keys.ravel()
    flat_p = segs.reshape(-1, 3)
    uk, first = np.unique(flat_k, return_index=True)
    h, w = depth.shape
    col, row = camera_to_pixel(flat_p[first, 0], flat_p[first, 1], w, h)
    lut = dict(zip(uk.tolist(), range(len(uk))))
    xy = np.stack([col, row], axis=1)
    out = []
    for c in chain(keys):
        idx = np.array([lut[int(k)] for k in c])
        out.append(xy[idx])
    return out
