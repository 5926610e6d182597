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


def topology(mesh: trimesh.Trimesh) -> dict[str, Any]:
    """Components, boundary loops, genus (summed over components) and non-manifold edge count.

    Genus follows chi = 2 C - 2 g - b; a half-integer would mean the mesh is not orientable.
    """
    f = np.asarray(mesh.faces)
    if len(f) == 0:
        return {"components": 0, "boundary_loops": 0, "genus": 0, "nonmanifold_edges": 0}
    uniq, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    bnd = uniq[counts == 1]
    loops = 0
    if len(bnd):
        loops = len(trimesh.graph.connected_components(bnd, min_len=1, nodes=np.unique(bnd)))
    comps = len(
        trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(f)), min_len=1)
    )
    used = len(np.unique(f))
    chi = used - len(uniq) + len(f)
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
