"""What a decoder process does for the studio: the decoder's own calls, nothing more.

The functions run in a worker of the studio's process pool (:mod:`.decodes`), so the event loop
never waits on a decode; their arguments and results are plain JSON-able values. A decode writes
what the page shows (:func:`decode_to_folder`: the PLY and GLB meshes, the report, the skeleton)
and answers; the other download formats are written by a second task (:func:`write_downloads`)
when the first of them is downloaded, because the Rhino file alone takes longer to write than a
16-node decode takes to compute, and a designer decodes many times for each download.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["warm_up", "rehearse", "decode_to_folder", "write_downloads", "SHOWN_FORMATS", "LATER_FORMATS", "FILES"]

#: Written with the decode (the page loads the GLB meshes) ...
SHOWN_FORMATS = ("glb",)
#: ... and by :func:`write_downloads` when one of them is first asked for.
LATER_FORMATS = ("obj", "stl", "3dm")
#: Every file of a decode's folder, in the order the page lists the downloads.
FILES = ("surface.3dm", "surface.glb", "surface.obj", "surface.stl", "surface.ply",
         "solid.glb", "solid.obj", "solid.stl", "solid.ply", "skeleton.json", "report.json")
LATER_FILES = ("surface.3dm", "surface.obj", "surface.stl", "solid.obj", "solid.stl")


def warm_up() -> None:
    """Import the decoder and its writers once per worker, so that no request pays for it."""
    import rhino3dm  # noqa: F401

    from sketch2minsurf.decoder import api, export, repair  # noqa: F401


def rehearse() -> None:
    """One small decode, written and thrown away: the first decode of a worker pays for lazy
    imports and first-call set-up (about 2 s more than the next), so a worker does it at server
    start instead of on the designer's first click."""
    import tempfile

    from sketch2minsurf.decoder.examples import SKELETONS

    with tempfile.TemporaryDirectory(prefix="s2ms-studio-rehearsal-") as tmp:
        decode_to_folder(SKELETONS["pipe"]().to_dict(), tmp, None, None, repair=True, resolution=None)


def decode_to_folder(skeleton: dict[str, Any], out: str, alpha: float | None, thickness: float | None,
                     repair: bool, resolution: int | None) -> dict[str, Any]:
    """Decode ``skeleton`` (with ``repair``: as ``s2ms decode --repair`` does) and write the
    decoder's files with the GLB meshes and ``skeleton.json`` into ``out``; returns ``{"report",
    "skeleton"}``, the report as written and the skeleton the surface was made from.

    Raises :class:`~sketch2minsurf.decoder.DecodeError` (a ``ValueError``) for what the decoder
    refuses, with its one-line reason.
    """
    import json

    from sketch2minsurf.decoder.api import as_skeleton, decode, write_outputs

    if repair:
        from sketch2minsurf.decoder.repair import clean_edges, decode_repaired

        obj, dropped = clean_edges(skeleton)
        result, _ = decode_repaired(as_skeleton(obj), alpha, thickness, resolution=resolution)
        result.report["repair"] = [a.to_dict() for a in dropped] + result.report["repair"]
    else:
        result = decode(skeleton, alpha, thickness, resolution=resolution)
    folder = Path(out)
    write_outputs(result, folder, SHOWN_FORMATS)
    # The skeleton the surface was made from: the repaired one where repair changed it.
    result.skeleton.save(folder / "skeleton.json")
    return {"report": json.loads((folder / "report.json").read_text(encoding="utf-8")),
            "skeleton": result.skeleton.to_dict()}


def write_downloads(out: str) -> list[str]:
    """The OBJ, STL and Rhino files of the decode in ``out``, written by the decoder's writers from
    its PLY meshes (single-precision vertices: within 1e-7 of the decoder's) and ``skeleton.json``."""
    import trimesh

    from sketch2minsurf.decoder.export import write_3dm, write_mesh
    from sketch2minsurf.skeleton import Skeleton

    folder = Path(out)
    meshes = {n: trimesh.load_mesh(folder / f"{n}.ply", process=False) for n in ("surface", "solid")}
    for name, mesh in meshes.items():
        for ext in ("obj", "stl"):
            write_mesh(mesh, folder / f"{name}.{ext}")
    write_3dm(folder / "surface.3dm", Skeleton.load(folder / "skeleton.json"), meshes["surface"], meshes["solid"])
    return list(LATER_FILES)
