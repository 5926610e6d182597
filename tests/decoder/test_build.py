"""The multi-tube build alone: topology for every operator and case, closed parts, render speed path."""

from __future__ import annotations

import numpy as np
import pytest

from sketch2minsurf.decoder import DEFAULT_CONFIG, DecodeError, build_surface
from sketch2minsurf.decoder.checks import self_intersecting_faces, topology
from sketch2minsurf.decoder.examples import SKELETONS
from sketch2minsurf.skeleton import Skeleton

RENDER = DEFAULT_CONFIG.replace(remesh=False)


@pytest.mark.parametrize("name", sorted(SKELETONS))
def test_render_build_topology(name):
    # The unremeshed marching-cubes build, as a renderer would use it, is already correct.
    sk = SKELETONS[name]()
    m = build_surface(sk, resolution=48, config=RENDER)
    top = topology(m)
    assert top["genus"] == sk.cycle_rank() and top["nonmanifold_edges"] == 0
    assert m.is_winding_consistent


def test_virtual_only_skeleton_is_closed_and_outward():
    # Virtual edges never open the surface: a virtual-only ring is a closed torus.
    sk = Skeleton([(0, 0, 0), (1, 0, 0), (0.5, 0.8, 0)], [0.12] * 3, [(0, 1), (1, 2), (2, 0)], ["virtual"] * 3)
    m = build_surface(sk)
    assert m.is_watertight and m.volume > 0  # closed, normals outward
    assert topology(m)["genus"] == 1


def test_isolated_node_is_a_ball_component():
    sk = Skeleton([(0, 0, 0), (0, 0, 1), (1.5, 0, 0.5)], [0.2, 0.2, 0.25], [(0, 1)], ["solid"])
    m = build_surface(sk)
    top = topology(m)
    assert top == {"components": 2, "boundary_loops": 2, "genus": 0, "nonmanifold_edges": 0}


def test_build_has_no_self_intersections():
    m = build_surface(SKELETONS["cube_frame"]())
    assert self_intersecting_faces(m) == 0


def test_sizes_scale_the_tube():
    sk = Skeleton([(0, 0, 0), (0, 0, 2)], [0.2, 0.2], [(0, 1)], ["solid"])
    m = build_surface(sk)
    r = np.hypot(m.vertices[:, 0], m.vertices[:, 1])
    assert np.allclose(r, 0.2, rtol=0.02)  # a plain cylinder between the two rings
    assert m.vertices[:, 2].min() == pytest.approx(0) and m.vertices[:, 2].max() == pytest.approx(2)


def test_too_coarse_resolution_is_an_error():
    with pytest.raises(DecodeError, match="resolution 4 is too coarse"):
        build_surface(SKELETONS["pipe"](), resolution=4)
