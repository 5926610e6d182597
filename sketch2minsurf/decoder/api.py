"""The decoder's entry points: ``decode`` a skeleton, then ``write_outputs`` to a folder.

``decode`` reads as the recipe of docs/decoder.md: check the skeleton, build the multi-tube surface,
relax it towards a minimal surface under the skeletal constraint, check the result, thicken it
into a shell, check that, and collect everything into the report. Nothing is written until
``write_outputs``, so bad input never leaves files behind.

One repair is documented and recorded in ``report["repairs"]``: if relaxation leaves faces that
cut through each other (the flow guards against folds and touching sheets, but not in every
case), the latest earlier iterate without self-intersections is used instead (step 8, 4, 2, 1,
or finally the unrelaxed multi-tube surface, which passed its own checks), and
``report["relaxation"]["surface_iteration"]`` says which. No other input is repaired; it
is rejected with a :class:`DecodeError` that names the nodes or edges.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import trimesh

from ..skeleton import Skeleton, SkeletonError
from .build import build_surface, expected_topology
from .checks import boundary_vertices, self_intersecting_faces, solid_checks, surface_checks
from .config import DEFAULT_CONFIG, DecodeConfig
from .export import FORMATS, atomic_write_bytes, write_3dm, write_mesh
from .pipes import DecodeError, open_ends
from .relax import mean_curvature, relax
from .shell import thicken

__all__ = ["DecodeResult", "decode", "write_outputs", "as_skeleton", "parse_formats", "is_output_file"]


@dataclass
class DecodeResult:
    """The relaxed open ``surface``, the closed ``solid`` shell, the ``report`` (docs/decoder.md)."""

    surface: trimesh.Trimesh
    solid: trimesh.Trimesh
    report: dict[str, Any]
    skeleton: Skeleton
    built: trimesh.Trimesh | None = field(default=None, repr=False)


def as_skeleton(obj: Skeleton | Mapping[str, Any] | str | os.PathLike[str]) -> Skeleton:
    """A :class:`Skeleton` from a skeleton, its JSON object or a JSON file path."""
    try:
        if isinstance(obj, Skeleton):
            return obj
        if isinstance(obj, Mapping):
            return Skeleton.from_dict(obj)
        return Skeleton.load(obj)
    except SkeletonError as e:
        raise DecodeError(str(e)) from e


def _progress(enabled: bool, total: int):
    if not enabled:
        return None
    from sketch2minsurf.progress import progress

    return progress(total=total, desc="decode", unit="step", leave=False)


def decode(
    skeleton: Skeleton | Mapping[str, Any] | str | os.PathLike[str],
    alpha: float | None = None,
    thickness: float | None = None,
    *,
    resolution: int | None = None,
    config: DecodeConfig = DEFAULT_CONFIG,
    progress: bool = False,
) -> DecodeResult:
    """Decode a skeleton into a relaxed surface and a watertight shell.

    Parameters
    ----------
    skeleton : Skeleton, dict or path
        Every node needs a size > 0.
    alpha : float, optional
        Skeletal constraint in [0, 1): cross-sections stay at least ``alpha x size`` from the
        skeleton. ``0`` leaves the flow free (a surface that would pinch stops as ``pinch``).
        Default ``config.alpha``; a value given here replaces it in ``config``.
    thickness : float, optional
        Shell thickness; default ``config.thickness_factor`` times the smallest node size.
    resolution : int, optional
        Grid cells along the longest side (see :func:`build_surface`).

    Raises
    ------
    DecodeError
        Invalid skeleton, missing or zero sizes, coincident nodes, pipes cutting through each
        other, or parameters out of range; the message names what is wrong.
    """
    t_start = time.perf_counter()
    sk = as_skeleton(skeleton)
    if alpha is not None:
        if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and 0 <= alpha < 1):
            raise DecodeError(f"alpha must be in [0, 1), got {alpha}")
        config = config.replace(alpha=alpha)
    alpha = config.alpha
    if thickness is not None and not (math.isfinite(thickness) and thickness > 0):
        raise DecodeError(f"thickness must be a number > 0, got {thickness}")
    if thickness is not None and sk.has_any_size and thickness > np.nanmin(sk.sizes) > 0:
        # A shell thicker than the thinnest tube's radius would fill the tube and cut itself.
        raise DecodeError(
            f"thickness {thickness:g} exceeds the smallest node size {np.nanmin(sk.sizes):g}; "
            "use a thickness in (0, smallest size]"
        )
    bar = _progress(progress, 4)
    timings: dict[str, float] = {}
    repairs: list[dict[str, Any]] = []

    # 1. Multi-tube build (checks the skeleton and the built topology).
    t = time.perf_counter()
    built = build_surface(sk, resolution, config=config)
    timings["build"] = time.perf_counter() - t
    if bar is not None:
        bar.update(1)

    # 2. Curvature relaxation.
    t = time.perf_counter()
    rel = relax(built, sk, alpha=alpha, config=config, progress=progress)
    timings["relax"] = time.perf_counter() - t
    if bar is not None:
        bar.update(1)

    # 3. Surface checks; the one documented repair: roll back to the latest clean iterate.
    t = time.perf_counter()
    surface = rel.mesh
    curvature_final = rel.curvature_final
    used_iteration = rel.iterations
    checks = surface_checks(surface)
    if checks["self_intersecting_faces"]:
        reason = f"relaxed surface had {checks['self_intersecting_faces']} self-intersecting faces"
        earlier = [(k, x) for k, x in rel.snapshots if k < rel.iterations][::-1] + [(0, None)]
        for k, x in earlier:
            candidate = built if x is None else trimesh.Trimesh(x, rel.mesh.faces, process=False)
            if self_intersecting_faces(candidate) == 0:
                break
        surface, used_iteration = candidate, k
        curvature_final = rel.curvature_initial if x is None else mean_curvature(
            np.asarray(candidate.vertices), np.asarray(candidate.faces), _interior(candidate)
        )[0]
        repairs.append({"repair": "relaxation rolled back", "to_iteration": k, "reason": reason})
        checks = surface_checks(surface)
    timings["checks"] = time.perf_counter() - t
    if bar is not None:
        bar.update(1)

    # 4. Shell.
    t = time.perf_counter()
    sizes = sk.sizes
    thick = float(thickness) if thickness is not None else config.thickness_factor * float(sizes.min())
    solid, shell_info = thicken(surface, thick)
    solid_report = {**solid_checks(solid, shell_info["self_intersecting_faces"]), **shell_info}
    timings["shell"] = time.perf_counter() - t
    if bar is not None:
        bar.update(1)
        bar.close()

    report: dict[str, Any] = {
        "genus": checks["genus"],
        "boundary_loops": checks["boundary_loops"],
        "components": checks["components"],
        "edge_manifold": checks["edge_manifold"],
        "oriented": checks["oriented"],
        "area": checks["area"],
        "self_intersecting_faces": checks["self_intersecting_faces"],
        "vertices": checks["vertices"],
        "faces": checks["faces"],
        "mean_curvature": {"initial": rel.curvature_initial, "final": curvature_final},
        "relaxation": {
            "iterations": rel.iterations,
            "stopped": rel.stopped,
            "constrained_fraction": rel.constrained_fraction,
            "alpha": float(alpha),
            "neck_ratio": rel.neck_ratio if math.isfinite(rel.neck_ratio) else None,
            "surface_iteration": used_iteration,
        },
        "solid": solid_report,
        "expected": expected_topology(sk),
        "skeleton": {
            "nodes": sk.n_nodes,
            "edges": sk.n_edges,
            "cycle_rank": sk.cycle_rank(),
            "open_ends": [e.node for e in open_ends(sk)],
        },
        "repairs": repairs,
        "timings": timings,
        "config": config.to_dict(),
        "seconds": time.perf_counter() - t_start,
    }
    return DecodeResult(surface, solid, report, sk, built)


def _interior(mesh: trimesh.Trimesh) -> np.ndarray:
    mask = np.ones(len(mesh.vertices), bool)
    mask[boundary_vertices(np.asarray(mesh.faces), len(mesh.vertices))] = False
    return mask


def parse_formats(formats: Iterable[str]) -> list[str]:
    """Extra output formats from ``--format`` values (repeatable, comma-separated); ``ply`` is implied."""
    out: list[str] = []
    for item in formats:
        for f in str(item).split(","):
            f = f.strip().lower().lstrip(".")
            if not f:
                continue
            if f == "ply":
                continue  # always written
            if f not in FORMATS:
                raise DecodeError(f"unknown format {f!r} (allowed: ply, {', '.join(FORMATS)})")
            if f not in out:
                out.append(f)
    return out


#: The files ``write_outputs`` owns in its folder (every format, written or not): a new result
#: replaces all of them, so files of an earlier ``--format`` never stand beside a new result.
OUTPUT_STEMS = ("surface", "solid")
OUTPUT_SUFFIXES = (".ply", ".obj", ".glb", ".stl", ".3dm")


def is_output_file(name: str) -> bool:
    """Whether ``name`` is one of the files a decode writes (see :data:`OUTPUT_STEMS`)."""
    stem, dot, ext = name.rpartition(".")
    return name == "report.json" or (stem in OUTPUT_STEMS and f"{dot}{ext}" in OUTPUT_SUFFIXES)


def write_outputs(
    result: DecodeResult,
    out_dir: str | os.PathLike[str],
    formats: Iterable[str] = (),
    preview: str | os.PathLike[str] | None = None,
) -> list[Path]:
    """Write ``surface.ply``, ``solid.ply``, ``report.json`` and the requested extra formats.

    ``formats`` takes any of ``obj``, ``glb``, ``stl`` (surface and solid each) and ``3dm``
    (one ``surface.3dm`` with both meshes and the skeleton); ``preview`` is a PNG path.

    The set is written into a temporary folder beside ``out_dir`` and swapped in whole
    (:func:`sketch2minsurf.io.atomic_dir`): at every moment, a kill included, the folder holds
    the previous result or the new one, never a mix; an error on any file (a full disk, a bad
    preview path) leaves the previous result as it was. The decoder's files of the previous
    result (:func:`is_output_file`) are dropped, any other file of the folder is kept. A preview
    inside the folder is part of the set; one elsewhere is written beside its target before the
    swap and renamed into place right after it.
    """
    from ..io import atomic_dir, fsync_dir

    fmts = parse_formats(formats)
    out = Path(out_dir)
    final = Path(os.path.realpath(out))
    pv = Path(os.path.realpath(preview)) if preview is not None else None
    pv_rel = pv.relative_to(final) if pv is not None and final in pv.parents else None
    names: list[str] = []
    pv_tmp: Path | None = None
    try:
        with atomic_dir(out, carry=lambda f: not is_output_file(f.name)) as tmp:
            for name, mesh in (("surface", result.surface), ("solid", result.solid)):
                for ext in ["ply"] + [f for f in fmts if f in ("obj", "glb", "stl")]:
                    write_mesh(mesh, tmp / f"{name}.{ext}")
                    names.append(f"{name}.{ext}")
            if "3dm" in fmts:
                write_3dm(tmp / "surface.3dm", result.skeleton, result.surface, result.solid)
                names.append("surface.3dm")
            if pv is not None:
                from .preview import write_preview

                if pv_rel is not None:
                    write_preview(result.surface, tmp / pv_rel)
                else:
                    import tempfile

                    pv.parent.mkdir(parents=True, exist_ok=True)
                    fd, name = tempfile.mkstemp(prefix=f".{pv.name}.", suffix=".tmp", dir=pv.parent)
                    os.close(fd)
                    pv_tmp = Path(name)
                    write_preview(result.surface, pv_tmp)
            atomic_write_bytes(tmp / "report.json", (json.dumps(_jsonable(result.report), indent=2) + "\n").encode("utf-8"))
            names.append("report.json")
        if pv_tmp is not None:
            os.replace(pv_tmp, pv)
            pv_tmp = None
            fsync_dir(pv.parent)
    finally:
        if pv_tmp is not None:
            pv_tmp.unlink(missing_ok=True)
    written = [out / n for n in names]
    if preview is not None:
        written.insert(len(written) - 1, Path(preview))
    return written


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
