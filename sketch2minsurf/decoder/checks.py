"""Mesh checks behind the report: topology, manifoldness, orientation, self-intersections.

Topology is counted directly from the face list (Euler characteristic, boundary-edge loops, face
components) so that it holds for open surfaces, where trimesh's own ``euler_number`` shortcuts
assume a closed mesh. Self-intersections are counted by pymeshlab, an independent implementation,
so a bug in the decoder's own geometry cannot hide itself from the check.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

__all__ = ["topology", "self_intersecting_faces", "surface_checks", "solid_checks"]


def _edge_counts(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges (k, 2) and how many faces use each, via integer keys."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    keys, counts = np.unique(e[:, 0].astype(np.int64) * n + e[:, 1], return_counts=True)
    return np.stack([keys // n, keys % n], axis=1), counts


def boundary_vertices(faces: np.ndarray, n: int) -> np.ndarray:
    """Indices of vertices on a boundary edge (an edge used by one face)."""
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    uniq, counts = _edge_counts(np.asarray(faces), n)
    return np.unique(uniq[counts == 1])


def topology(mesh: trimesh.Trimesh) -> dict[str, Any]:
    """Components, boundary loops, genus (summed over components) and non-manifold edge count.

    Genus follows chi = 2 C - 2 g - b; a half-integer would mean the mesh is not orientable.
    Components are counted over vertices joined by edges (for an edge-manifold mesh the same as
    face components).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(mesh.faces)
    if len(f) == 0:
        return {"components": 0, "boundary_loops": 0, "genus": 0, "nonmanifold_edges": 0}
    n = len(mesh.vertices)
    uniq, counts = _edge_counts(f, n)
    used = np.unique(f)

    def count(edges: np.ndarray, nodes: np.ndarray) -> int:
        g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
        labels = connected_components(g, directed=False)[1]
        return len(np.unique(labels[nodes]))

    bnd = uniq[counts == 1]
    loops = count(bnd, np.unique(bnd)) if len(bnd) else 0
    comps = count(uniq, used)
    chi = len(used) - len(uniq) + len(f)
    g2 = 2 * comps - loops - chi
    return {
        "components": int(comps),
        "boundary_loops": int(loops),
        "genus": int(g2 // 2) if g2 % 2 == 0 else g2 / 2,
        "nonmanifold_edges": int((counts > 2).sum()),
    }


def self_intersecting_faces(mesh: trimesh.Trimesh) -> int:
    """Number of faces pymeshlab flags as intersecting another face of the same mesh."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return int(ms.current_mesh().selected_face_number())


def surface_checks(mesh: trimesh.Trimesh) -> dict[str, Any]:
    """The report's surface keys: topology, ``edge_manifold``, ``oriented``, ``area``, intersections."""
    top = topology(mesh)
    return {
        "genus": top["genus"],
        "boundary_loops": top["boundary_loops"],
        "components": top["components"],
        "edge_manifold": top["nonmanifold_edges"] == 0,
        "oriented": bool(mesh.is_winding_consistent),
        "area": float(mesh.area),
        "self_intersecting_faces": self_intersecting_faces(mesh),
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
    }


def solid_checks(solid: trimesh.Trimesh, self_intersections: int | None = None) -> dict[str, Any]:
    """The report's ``solid`` keys: ``watertight``, ``volume`` and the checks behind them.

    ``self_intersections`` passes on a count already made (the shell builder makes one).
    """
    watertight = bool(solid.is_watertight)
    if self_intersections is None:
        self_intersections = self_intersecting_faces(solid)
    return {
        "watertight": watertight,
        "is_volume": bool(solid.is_volume),
        "volume": float(solid.volume) if watertight else None,
        "self_intersecting_faces": int(self_intersections),
        "vertices": int(len(solid.vertices)),
        "faces": int(len(solid.faces)),
    }
