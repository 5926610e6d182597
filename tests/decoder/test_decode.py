"""Full decode of hand-made skeletons: topology, manifoldness, intersections, shell, band, report."""

from __future__ import annotations

import numpy as np
import pytest

from sketch2minsurf.decoder.checks import self_intersecting_faces, topology
from sketch2minsurf.decoder.pipes import make_tubes, open_ends
from sketch2minsurf.decoder.relax import _Constraint

from sketch2minsurf.decoder.examples import SKELETONS

NAMES = sorted(SKELETONS)

REPORT_KEYS = {
    "genus",
    "boundary_loops",
    "components",
    "edge_manifold",
    "area",
    "self_intersecting_faces",
    "mean_curvature",
    "relaxation",
    "solid",
    "seconds",
}


@pytest.mark.parametrize("name", NAMES)
def test_surface_topology(decoded, name):
    r = decoded(name)
    sk = r.skeleton
    top = topology(r.surface)
    assert top["nonmanifold_edges"] == 0
    assert top["genus"] == sk.cycle_rank()
    assert top["boundary_loops"] == len(open_ends(sk))
    assert top["components"] == sk.components() == 1
    assert r.surface.is_winding_consistent
    assert self_intersecting_faces(r.surface) == 0
    # The report says the same as an independent count.
    rep = r.report
    assert (rep["genus"], rep["boundary_loops"], rep["components"]) == (
        top["genus"],
        top["boundary_loops"],
        top["components"],
    )
    assert rep["edge_manifold"] is True and rep["self_intersecting_faces"] == 0


@pytest.mark.parametrize("name", NAMES)
def test_solid_is_a_clean_closed_volume(decoded, name):
    solid = decoded(name).solid
    assert solid.is_watertight
    assert solid.is_volume
    assert solid.volume > 0
    assert self_intersecting_faces(solid) == 0
    rep = decoded(name).report["solid"]
    assert rep["watertight"] and rep["volume"] == pytest.approx(solid.volume)


@pytest.mark.parametrize("name", NAMES)
def test_surface_stays_in_band_around_skeleton(decoded, name):
    r = decoded(name)
    alpha = r.report["relaxation"]["alpha"]
    d, rad, _ = _Constraint(make_tubes(r.skeleton, extension=0.0))(np.asarray(r.surface.vertices))
    ratio = d / rad
    # Lower edge: the skeletal constraint; upper: the tube plus the junction blends.
    assert ratio.min() >= alpha * (1 - 1e-6)
    assert ratio.max() <= 1.6


@pytest.mark.parametrize("name", ["pipe", "tree5", "mixed"])
def test_open_ends_are_exact_circles(decoded, name):
    r = decoded(name)
    v = np.asarray(r.surface.vertices)
    uniq, counts = np.unique(r.surface.edges_sorted, axis=0, return_counts=True)
    bv = v[np.unique(uniq[counts == 1])]
    for end in open_ends(r.skeleton):
        rel = bv - end.center
        mine = np.linalg.norm(rel, axis=1) < 1.01 * end.radius
        assert mine.sum() >= 12
        along = rel[mine] @ end.axis
        radial = np.linalg.norm(rel[mine] - np.outer(along, end.axis), axis=1)
        assert np.abs(along).max() < 1e-9
        assert np.abs(radial - end.radius).max() < 1e-9


@pytest.mark.parametrize("name", NAMES)
def test_report_keys_and_relaxation(decoded, name):
    rep = decoded(name).report
    assert REPORT_KEYS <= set(rep)
    assert set(rep["mean_curvature"]) >= {"initial", "final"}
    rel = rep["relaxation"]
    assert rel["stopped"] in ("converged", "max_iterations", "pinch")
    assert rel["stopped"] != "pinch"  # alpha > 0 holds the surface
    assert 0.0 <= rel["constrained_fraction"] <= 1.0
    assert rel["iterations"] >= 1
    assert rep["seconds"] > 0
    assert rep["repairs"] == []
    assert decoded(name).surface.area < decoded(name).built.area  # relaxation lowered the area


def test_rollback_to_latest_clean_iterate(monkeypatch):
    # Pretend the final relaxed surface cuts through itself: decode must fall back to the
    # latest earlier iterate that is clean and record the repair.
    from sketch2minsurf.decoder import api
    from sketch2minsurf.decoder.examples import square_ring

    real_checks, real_si = api.surface_checks, api.self_intersecting_faces
    state = {"first": True}

    def fake_checks(mesh):
        out = real_checks(mesh)
        if state.pop("first", False):
            out["self_intersecting_faces"] = 7
        return out

    monkeypatch.setattr(api, "surface_checks", fake_checks)
    res = api.decode(square_ring())
    rep = res.report
    assert rep["repairs"] and rep["repairs"][0]["repair"] == "relaxation rolled back"
    used = rep["relaxation"]["surface_iteration"]
    assert used == rep["repairs"][0]["to_iteration"] < rep["relaxation"]["iterations"]
    assert used & (used - 1) == 0  # snapshots are kept at powers of two
    assert rep["self_intersecting_faces"] == 0 and real_si(res.surface) == 0
    assert rep["genus"] == 1


def test_benchmark_skeleton_converges():
    # Vertices held back by the fold and contact guards must still let the stop rule see a
    # settled surface; otherwise the flow runs to max_iterations on an ordinary skeleton.
    from sketch2minsurf.decoder import decode
    from sketch2minsurf.decoder.examples import grid16

    rep = decode(grid16(0)).report
    assert rep["relaxation"]["stopped"] == "converged"
    assert rep["relaxation"]["iterations"] < 60
    assert rep["genus"] == rep["expected"]["genus"] and rep["self_intersecting_faces"] == 0
