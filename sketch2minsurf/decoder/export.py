"""Writing decoded meshes: PLY, OBJ, GLB, STL through trimesh, Rhino 3DM through rhino3dm.

Every file goes through a temporary file in the target folder and an ``os.replace``, so a reader
never sees half a file and a crash leaves the previous file in place. The 3DM file is meant to be
edited: it holds the relaxed surface and the solid shell as meshes on layers ``surface`` and
``solid``, the skeleton's solid and virtual edges as line curves on layers ``skeleton solid edges``
and ``skeleton virtual edges`` (each curve carries its edge index, node indices and operator as
user text), and one point per node on ``skeleton nodes`` with its ``size`` as user text, so that a
Grasshopper definition can read the skeleton back.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from ..io import atomic_write, atomic_write_bytes
from ..skeleton import SOLID, Skeleton

__all__ = ["FORMATS", "atomic_write_bytes", "write_mesh", "write_3dm"]

#: Optional output formats (``surface.ply``, ``solid.ply`` and ``report.json`` are always written).
FORMATS: tuple[str, ...] = ("obj", "glb", "stl", "3dm")


def write_mesh(mesh: trimesh.Trimesh, path: str | os.PathLike[str]) -> None:
    """Export ``mesh`` in the format its suffix names (ply, obj, glb, stl), atomically."""
    path = Path(path)
    kind = path.suffix.lstrip(".").lower()
    data = mesh.export(file_type=kind)
    atomic_write_bytes(path, data.encode("utf-8") if isinstance(data, str) else data)


def _rhino_mesh(mesh: trimesh.Trimesh):
    import rhino3dm

    rm = rhino3dm.Mesh()
    for x, y, z in np.asarray(mesh.vertices, float):
        rm.Vertices.Add(float(x), float(y), float(z))
    for a, b, c in np.asarray(mesh.faces, int):
        rm.Faces.AddFace(int(a), int(b), int(c))
    rm.Normals.ComputeNormals()
    rm.Compact()
    return rm


def write_3dm(
    path: str | os.PathLike[str],
    skeleton: Skeleton,
    surface: trimesh.Trimesh,
    solid: trimesh.Trimesh | None = None,
) -> None:
    """Rhino file with meshes and the skeleton on their own layers (see the module docstring)."""
    import rhino3dm

    model = rhino3dm.File3dm()
    # Skeleton coordinates carry no unit; say so rather than let Rhino assume millimetres.
    model.Settings.ModelUnitSystem = getattr(rhino3dm.UnitSystem, "None")

    def layer(name: str, rgb: tuple[int, int, int]) -> int:
        ly = rhino3dm.Layer()
        ly.Name = name
        ly.Color = (*rgb, 255)
        return model.Layers.Add(ly)

    def attrs(layer_index: int, name: str, **user: object):
        a = rhino3dm.ObjectAttributes()
        a.LayerIndex = layer_index
        a.Name = name
        for k, v in user.items():
            a.SetUserString(k, str(v))
        return a

    l_surf = layer("surface", (200, 200, 210))
    l_solid = layer("solid", (150, 150, 160))
    l_se = layer("skeleton solid edges", (20, 20, 20))
    l_ve = layer("skeleton virtual edges", (40, 110, 220))
    l_nodes = layer("skeleton nodes", (220, 60, 40))
    model.Objects.AddMesh(_rhino_mesh(surface), attrs(l_surf, "surface"))
    if solid is not None:
        model.Objects.AddMesh(_rhino_mesh(solid), attrs(l_solid, "solid"))
    pos = skeleton.positions
    for j, ((a, b), t, op) in enumerate(
        zip(skeleton.edges.tolist(), skeleton.edge_types.tolist(), skeleton.operators)
    ):
        line = rhino3dm.LineCurve(rhino3dm.Point3d(*map(float, pos[a])), rhino3dm.Point3d(*map(float, pos[b])))
        extra = {} if op is None else {"operator": op}
        model.Objects.AddCurve(
            line,
            attrs(
                l_se if t == SOLID else l_ve,
                f"edge {j}",
                edge=j,
                source=a,
                target=b,
                type="solid" if t == SOLID else "virtual",
                **extra,
            ),
        )
    for i, (p, s) in enumerate(zip(pos, skeleton.sizes)):
        model.Objects.AddPoint(
            rhino3dm.Point3d(*map(float, p)), attrs(l_nodes, f"node {i}", node=i, size=repr(float(s)))
        )
    # The canonical skeleton JSON as document user text: a lossless way back to the decoder.
    model.Strings["sketch2minsurf.skeleton"] = skeleton.to_json(indent=None)

    def write(tmp: Path) -> None:
        if not model.Write(str(tmp), 7):
            raise OSError(f"rhino3dm could not write {tmp}")

    atomic_write(Path(path), write)
