"""Thickening: the offset shell, its stitched open ends, and the volumetric fallback."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sketch2minsurf.decoder.build import build_surface
from sketch2minsurf.decoder.checks import self_intersecting_faces, topology
from sketch2minsurf.decoder.shell import offset_shell, thicken, volumetric_shell
from sketch2minsurf.skeleton import Skeleton


@pytest.fixture(scope="module")
def tube():
    return build_surface(Skeleton([(0, 0, 0), (0, 0, 1)], [0.3, 0.3], [(0, 1)], ["solid"]))


def test_offset_shell_of_open_tube_is_an_annular_solid(tube):
    shell = offset_shell(tube, 0.03)
    assert shell.is_watertight and shell.is_volume
    # A thickened open cylinder is a solid torus topologically: one closed genus-1 surface.
    assert topology(shell) == {"components": 1, "boundary_loops": 0, "genus": 1, "nonmanifold_edges": 0}
    # Volume of a thin shell ~ area x thickness.
    assert shell.volume == pytest.approx(tube.area * 0.03, rel=0.03)


def test_offset_shell_of_closed_surface_has_two_layers():
    ring = Skeleton([(0, 0, 0), (1, 0, 0), (0.5, 0.8, 0)], [0.12] * 3, [(0, 1), (1, 2), (2, 0)], ["virtual"] * 3)
    surf = build_surface(ring)
    shell, info = thicken(surf, 0.01)
    assert info["method"] == "offset"
    assert shell.is_watertight and shell.is_volume
    assert topology(shell)["components"] == 2  # outer and (reversed) inner layer


def test_one_sided_offset_when_the_inner_layer_folds(tube):
    # Thicker than the tube's radius: an inner layer turns inside out, with the surface in the
    # middle of the shell (0.35 > 0.3) as with the whole thickness inside; the one-sided offset
    # outwards, with the surface itself as the inner layer, is a clean solid.
    shell, info = thicken(tube, 0.7)
    assert info["method"] == "offset" and info["outward"] == 1.0
    assert "self-intersecting" in info["fallback_reason"] or "closed volume" in info["fallback_reason"]
    assert shell.is_watertight and shell.is_volume
    assert self_intersecting_faces(shell) == 0
    n = len(tube.vertices)
    assert np.allclose(shell.vertices[n:], tube.vertices)  # the inner layer is the surface
    assert shell.volume == pytest.approx(np.pi * ((0.3 + 0.7) ** 2 - 0.3**2) * 1.0, rel=0.05)  # length 1


def test_fallback_to_volumetric_when_offset_folds():
    # A closed ring of thin tubes, much thicker than a tube: the inner layer turns inside out,
    # and the outward one closes the ring's hole, so every offset fails its checks and the
    # volumetric method must give a clean closed shell instead.
    ring = Skeleton([(0, 0, 0), (1, 0, 0), (0.5, 0.8, 0)], [0.12] * 3, [(0, 1), (1, 2), (2, 0)], ["virtual"] * 3)
    surf = build_surface(ring)
    t0 = time.perf_counter()
    shell, info = thicken(surf, 0.6)
    assert info["method"] == "volumetric"
    assert info["fallback_reason"].count("offset") == 3
    assert shell.is_watertight and shell.is_volume
    assert self_intersecting_faces(shell) == 0
    assert info["thickness"] >= 0.6
    assert time.perf_counter() - t0 < 60  # generous: a fallback, not a hot path


def test_volumetric_shell_direct(tube):
    shell, used = volumetric_shell(tube, 0.1, max_cells=80)
    assert shell.is_watertight and shell.is_volume
    assert used >= 0.1


def test_thickness_must_be_positive(tube):
    with pytest.raises(ValueError, match="thickness must be > 0"):
        thicken(tube, 0.0)


@pytest.mark.parametrize("thickness, max_cells", [(0.1, 80), (0.02, 60)])
def test_volumetric_shell_matches_the_unbounded_distance_field(tube, thickness, max_cells):
    """The shell's distance query stops at the field's fill value; the shell must be exactly the
    level set of the unbounded nearest-sample distance (computed here the long way)."""
    import math

    import trimesh
    from scipy.ndimage import binary_dilation
    from scipy.spatial import cKDTree
    from skimage.measure import marching_cubes

    shell, used = volumetric_shell(tube, thickness, max_cells=max_cells)
    lo, hi = tube.bounds
    h = used / 2.5
    half = 0.5 * used
    origin = lo - half - 3 * h
    shape = tuple(int(math.ceil((hi[k] - lo[k] + 2 * half) / h)) + 7 for k in range(3))
    pts = np.asarray(trimesh.remesh.subdivide_to_size(tube.vertices, tube.faces, max_edge=0.5 * h)[0])
    occ = np.zeros(shape, bool)
    idx = np.clip(np.floor((pts - origin) / h).astype(int), 0, np.array(shape) - 1)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    cells = np.argwhere(binary_dilation(occ, iterations=int(math.ceil(half / h)) + 2))
    field = np.full(shape, 4.0 * half, dtype=np.float32)
    field[cells[:, 0], cells[:, 1], cells[:, 2]] = cKDTree(pts).query(origin + cells * h, k=1)[0]
    verts, faces, _, _ = marching_cubes(field, level=half, spacing=(h,) * 3, gradient_direction="ascent")
    ref = trimesh.Trimesh(verts + origin, faces, process=True)
    if ref.volume < 0:
        ref.invert()
    assert np.array_equal(shell.faces, ref.faces) and np.allclose(shell.vertices, ref.vertices, rtol=0, atol=1e-12)
